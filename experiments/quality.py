"""How the character moves: trained networks side by side on the same scripted controls.

    python -m experiments.quality [--model NAME=DIR ...] [--frames 3000] [--out runs/quality]
                                  [--ik FIELD=VALUE ...]
    python -m experiments.bench --suite quality          (the same, default models)

Speed is the root velocity along the target direction over the frames the stick is held
(signed: walking backwards when asked forwards is negative); the table also gives its
magnitude, whatever its direction (what turning and reversing lose is the difference).

Default models: ``holden`` (his released weights, ``../shared/pfnn-release/network``, CMU
rig) and ``bandai`` (``runs/bandai/export`` of ``train_pfnn --preset bandai``); a missing
one is skipped with the reason. Each runs ``walk_forward``, ``jog_forward``, ``circle``,
``zigzag``, ``stop_and_go`` and ``strafe`` for ``--frames`` frames (60 fps) on flat
ground, and ``walk_forward`` and ``stop_and_go`` on the ``noise`` terrain, through the
controller with foot IK (cubic phase function; ``--ik FIELD=VALUE`` sets the IK's constants:
``--ik lock_now=0`` for the IK of the figures of 2026-12-25's afternoon, and with
``--ik toe_pivot=0 --ik drop_at_once=0`` too for those before 2026-12-25),
and is measured with
:mod:`pfnn_jax.controller.metrics`: speed achieved / target (after 1 s), cadence, foot skating
before and after IK (after IK also split into the contact frames whose foot is locked and
the others), contact height error, bone-length error, jitter, time to stop (root
< 0.2 cm/frame after each release of the stick) and to start again (root at half the
target speed after each press), non-finite frames.

The data's own floor: the same skating and cadence figures computed on the training rows
themselves (the database beside the run for a trained model; for Holden's network, his
labelled clips in ``../shared/mocap/pfnn`` built with his labels): skating = mean
horizontal speed of each heel / toe joint over the frames its contact label is on,
cadence = mean phase change of the walk (or jog) rows in cycles per second; and the
data's sidesteps, what ``strafe`` asks for: the share of the moving rows (root faster
than 0.3 cm/frame) whose root velocity points sideways (its sideways component more than
twice its forward one), and their speeds' median and 90th percentile.

Writes ``quality.md`` (the table and the targets of the real-data issue, met or not),
``quality.json`` and ``quality.png`` into ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from experiments.paths import REPO, shared_dir, shown
from experiments.rollouts import CONTROLS, run_model
from experiments.trainer.runlog import database_of
from pfnn_jax.base import outputs
from pfnn_jax.base.atomic import write_text
from pfnn_jax.base.errors import MissingInput, guard
from pfnn_jax.runtime import compile_cache, runinfo
from pfnn_jax.solvers.foot_ik import FootIKConfig


def default_models():
    """Holden's released weights (in ``../shared`` or ``$PFNN_SHARED``) and the bandai
    preset's export."""
    return {"holden": shared_dir() / "pfnn-release" / "network",
            "bandai": REPO / "runs" / "bandai" / "export"}


# --- the data's own floor --------------------------------------------------------------


def floor_from_rows(X, Y, rig, max_rows=300_000, seed=0):
    """Skating (cm/frame) and walk / jog cadence (Hz) of database rows (see the module
    docstring); the rows are a sample of at most ``max_rows``."""
    lay = rig.layout
    n = X.shape[0]
    rows = np.sort(np.random.default_rng(seed).choice(n, min(n, max_rows), replace=False))
    x, y = np.asarray(X[rows], np.float64), np.asarray(Y[rows], np.float64)
    vel = y[:, lay.y_joint_vel : lay.y_joint_rot].reshape(len(rows), rig.n_joints, 3)
    c = y[:, lay.y_contacts : lay.y_contacts + 4] >= 0.5
    per = []
    for k, j in enumerate(rig.contact_joints):
        on = c[:, k]
        per.append(float(np.linalg.norm(vel[on, j][:, [0, 2]], axis=-1).mean()) if on.any() else np.nan)
    dphase = y[:, lay.y_dphase]
    out = {"rows": int(n), "skating_cm_per_frame": float(np.nanmean(per)), **sidesteps(y[:, 0:2])}
    for g, name in ((1, "walk"), (2, "jog")):
        sel = x[:, lay.x_gait(g)] > 0.5
        out[f"cadence_{name}_hz"] = float(dphase[sel].mean() * 60) if sel.sum() > 50 else None
        out[f"speed_{name}_cm_per_frame"] = (
            float(np.linalg.norm(y[sel, 0:2], axis=-1).mean()) if sel.sum() > 50 else None
        )
    return out


def sidesteps(root_vel, moving=0.3):
    """The rows' sidesteps: ``sidestep_share`` of the moving rows (speed > ``moving``
    cm/frame) whose root velocity (x sideways, z forward, the root's frame) has
    |x| > 2 |z|, and those rows' speed median / 90th percentile (cm/frame; None without
    sidesteps)."""
    v = np.asarray(root_vel, np.float64)
    speed = np.hypot(v[:, 0], v[:, 1])
    on = speed > moving
    side = on & (np.abs(v[:, 0]) > 2.0 * np.abs(v[:, 1]))
    p50, p90 = np.percentile(speed[side], [50, 90]) if side.any() else (None, None)
    return {"sidestep_share": float(side.sum() / max(on.sum(), 1)),
            "sidestep_speed_p50": None if p50 is None else float(p50),
            "sidestep_speed_p90": None if p90 is None else float(p90)}


def data_floor(name, weights: Path, rig):
    """The floor of a model's training data, or None with a reason."""
    db = database_of(weights.parent)
    if db is not None:
        if (db / "X.npy").exists():
            X = np.load(db / "X.npy", mmap_mode="r")
            Y = np.load(db / "Y.npy", mmap_mode="r")
            return {"source": shown(db), **floor_from_rows(X, Y, rig)}, None
    if rig.name == "cmu31":
        clips = sorted(
            p for p in (shared_dir() / "mocap" / "pfnn").glob("*.bvh") if p.with_suffix(".phase").exists()
        )
        if clips:
            from data_tools import database

            rs = [database.build_clip(p, mirror=m, extend="off") for p in clips for m in (False, True)]
            X = np.concatenate([r.X for r in rs])
            Y = np.concatenate([r.Y for r in rs])
            return {
                "source": f"{len(clips)} Holden clips in ../shared/mocap/pfnn (and mirrors)",
                **floor_from_rows(X, Y, rig),
            }, None
    return None, f"no training data found for {name} (no config.json with a database beside {weights})"


# --- report ----------------------------------------------------------------------------


def _f(v, d=2):
    return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{d}f}"


def _lock(row):
    b = row.get("skating_by_lock")
    if not b:
        return "n/a"
    return f"{100 * b['locked_share']:.0f}%, {_f(b['locked'], 3)} / {_f(b['unlocked'], 3)}"


def _stops(row):
    st = row["time_to_stop_s"]
    if not st["releases"]:
        return ""
    each = [x for x in st["each"] if x is not None]
    never = st["never_stopped"]
    return f"{_f(max(each)) if each else 'n/a'} s" + (f" ({never}/{st['releases']} never)" if never else "")


def _starts(row):
    s = row["time_to_start_s"]  # presses after a release (the first walk starts at frame 0)
    if not s:
        return ""
    ok = [x for x in s if x is not None]
    return f"{_f(max(ok)) if ok else 'n/a'} s" + (f" ({len(s) - len(ok)} never)" if len(ok) < len(s) else "")


def targets(results):
    """The real-data issue's targets for the bandai model: (text, met) pairs."""
    if "bandai" not in results:
        return []
    b = {(r["control"], r["terrain"]): r for r in results["bandai"]["rows"]}
    h = {(r["control"], r["terrain"]): r for r in results.get("holden", {}).get("rows", [])}
    floor = (results["bandai"].get("floor") or {}).get("skating_cm_per_frame")
    out = []
    for c in ("walk_forward", "circle", "jog_forward"):
        r = b[(c, "flat")]
        out.append(
            (
                f"speed within 15% of the target on {c}: {r['speed']:.2f} / {r['target']:.2f} "
                f"({100 * (r['speed_ratio'] - 1):+.0f}%)",
                abs(r["speed_ratio"] - 1) <= 0.15,
            )
        )
    for c in CONTROLS:
        r = b[(c, "flat")]
        if floor is not None:
            out.append(
                (
                    f"{c}: skating before IK {r['skating_before_ik']:.3f} <= 1.5 x data's {floor:.3f}",
                    r["skating_before_ik"] <= 1.5 * floor,
                )
            )
        if (c, "flat") in h:
            hr = h[(c, "flat")]
            out.append(
                (
                    f"{c}: skating before IK {r['skating_before_ik']:.3f} <= Holden's "
                    f"{hr['skating_before_ik']:.3f}",
                    r["skating_before_ik"] <= hr["skating_before_ik"],
                )
            )
    sg = b[("stop_and_go", "flat")]
    st = sg["time_to_stop_s"]
    each = [x for x in st["each"] if x is not None]
    out.append(
        (
            "comes to rest (< 0.2 cm/frame) within 1 s of each release: slowest "
            f"{_f(max(each)) if each else 'n/a'} s, "
            f"{st['never_stopped']}/{st['releases']} never",
            st["releases"] > 0 and st["never_stopped"] == 0 and max(each) <= 1.0,
        )
    )
    starts = sg["time_to_start_s"]
    out.append(
        (
            f"starts again after each stop: {sum(x is not None for x in starts)}/{len(starts)}",
            bool(starts) and all(x is not None for x in starts),
        )
    )
    bad = {
        t: sum(r["non_finite_frames"] for r in results["bandai"]["rows"] if r["terrain"] == t)
        for t in ("flat", "noise")
    }
    out.append(
        (
            f"0 non-finite frames on flat ({bad['flat']}) and noise ({bad['noise']})",
            bad["flat"] == 0 and bad["noise"] == 0,
        )
    )
    return out


def markdown(results, frames):
    lines = [
        f"Each control {frames} frames (60 fps), cubic phase function, foot IK on. Speeds in cm per "
        "frame after 1 s; skating = mean horizontal speed of the heel / toe joints while their "
        "contact >= 0.5 (before -> after foot IK); time to stop: slowest of the releases in "
        "`stop_and_go` until the root moves < 0.2 cm/frame; time to start: slowest press until half the "
        "target speed.",
        "",
        "| model | control | terrain | speed / target (its magnitude) | cadence (Hz) "
        "| skating before -> after IK "
        "| after IK: share of the contact frames locked, skating locked / not "
        "| contact height p95 (cm) | bone length (cm) | jitter (cm/frame^2) | time to stop | time to start "
        "| non-finite |",
        "|" + "---|" * 13,
    ]
    for name, res in results.items():
        for r in res["rows"]:
            lines.append(
                f"| {name} | {r['control']} | {r['terrain']} | {r['speed']:.2f} / {r['target']:.2f} "
                f"({r['speed_norm']:.2f}) "
                f"| {_f(r['cadence_hz'])} | {_f(r['skating_before_ik'], 3)} -> "
                f"{_f(r['skating_after_ik'], 3)} | {_lock(r)} "
                f"| {_f(r['contact_height_p95_cm'], 1)} | {_f(r['bone_length_error_cm'], 2)} "
                f"| {_f(r['jitter_cm_per_frame2'], 3)} | {_stops(r)} | {_starts(r)} "
                f"| {r['non_finite_frames']} |"
            )
    lines += [
        "",
        "The data's own floor (the same metrics on the training rows):",
        "",
        "| model | data | rows | skating (cm/frame) | walk cadence (Hz) | jog cadence (Hz) "
        "| walk speed | jog speed | sidesteps: share of moving rows, speed p50 / p90 "
        "| rig: stick walk / jog speed |",
        "|" + "---|" * 10,
    ]
    for name, res in results.items():
        f = res.get("floor")
        rig = res["rig"]
        if f is None:
            lines.append(f"| {name} | {res.get('floor_missing')} | | | | | | | | |")
            continue
        lines.append(
            f"| {name} | {f['source']} | {f['rows']:,} | {f['skating_cm_per_frame']:.3f} "
            f"| {_f(f['cadence_walk_hz'])} | {_f(f['cadence_jog_hz'])} | {_f(f['speed_walk_cm_per_frame'])} "
            f"| {_f(f['speed_jog_cm_per_frame'])} | {100 * f['sidestep_share']:.2f}%, "
            f"{_f(f['sidestep_speed_p50'])} / {_f(f['sidestep_speed_p90'])} "
            f"| {rig['walk_speed']:.2f} / {rig['jog_speed']:.2f} |"
        )
    t = targets(results)
    if t:
        lines += ["", "Targets of the real-data issue for the bandai model:", ""]
        lines += [f"- [{'x' if ok else ' '}] {text}" for text, ok in t]
    return "\n".join(lines) + "\n"


def plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    x = np.arange(len(CONTROLS))
    w = 0.8 / max(len(names), 1)
    for k, name in enumerate(names):
        rows = {r["control"]: r for r in results[name]["rows"] if r["terrain"] == "flat"}
        axes[0].bar(x + k * w, [rows[c]["speed_ratio"] for c in CONTROLS], w, label=name)
        axes[1].bar(x + k * w, [rows[c]["skating_before_ik"] for c in CONTROLS], w, label=f"{name} before IK")
        axes[1].bar(
            x + k * w, [rows[c]["skating_after_ik"] for c in CONTROLS], w * 0.5, color="k", alpha=0.35
        )
        f = results[name].get("floor")
        if f:
            axes[1].axhline(f["skating_cm_per_frame"], ls="--", lw=1, color=f"C{k}")
        axes[2].bar(x + k * w, [rows[c]["cadence_hz"] for c in CONTROLS], w, label=name)
    axes[0].axhspan(0.85, 1.15, color="g", alpha=0.1)
    axes[0].axhline(1.0, color="k", lw=0.8)
    axes[0].set_title("speed achieved / target (green: within 15%)")
    axes[1].set_title("foot skating cm/frame (bars before IK, dark after; dashed: the data's)")
    axes[2].set_title("cadence (Hz)")
    for ax in axes:
        ax.set_xticks(x + 0.4 - w / 2, CONTROLS, rotation=30, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(".quality.tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)


def run(models: dict, frames=3000, out=Path("runs/quality"), progress=True, ik=None):
    """Every model of ``models`` (name -> export folder) on the plan; ``ik``: the foot IK's
    constants that differ from :class:`~pfnn_jax.solvers.foot_ik.FootIKConfig`'s defaults
    ({field: value}, :func:`ik_overrides`)."""
    out = Path(out)
    ik = dict(ik or {})
    outputs.claim(out, "quality", list(models.values()), recognise=lambda p: (p / "quality.md").is_file(),
                  create=False)
    results = {}
    for name, weights in models.items():
        weights = Path(weights)
        if not weights.exists():
            print(
                f"quality: skipping {name}: {weights} does not exist"
                + (
                    " (train it: python -m experiments.train_pfnn --preset bandai)"
                    if name == "bandai"
                    else ""
                ),
                file=sys.stderr,
            )
            continue
        if progress:
            print(f"{name}: {weights}", flush=True)
        rig, rows = run_model(weights, frames, progress, ik=FootIKConfig(**ik))
        floor, why = data_floor(name, weights, rig)
        results[name] = {
            "weights": str(weights),
            "rig": {
                "name": rig.name,
                "joints": rig.n_joints,
                "walk_speed": rig.walk_speed,
                "jog_speed": rig.jog_speed,
            },
            "rows": rows,
            "floor": floor,
            "floor_missing": why,
        }
    if not results:
        raise MissingInput("quality: none of the models exists: " + ", ".join(map(str, models.values())))
    md = markdown(results, frames)
    with outputs.staged(out, "quality", recognise=lambda p: (p / "quality.md").is_file()) as tmp:
        _write(tmp, results, frames, md, ik)
    return results, md


def _write(out, results, frames, md, ik):
    write_text(out / "quality.md", md)
    write_text(
        out / "quality.json",
        json.dumps(
            {
                "frames": frames,
                "foot_ik": ik,  # the constants that differ from FootIKConfig's defaults
                "results": results,
                "targets": [{"target": t, "met": ok} for t, ok in targets(results)],
                "run": runinfo.collect(),
            },
            indent=1,
            default=float,
        ),
    )
    plot(results, out / "quality.png")


def ik_overrides(items) -> dict:
    """``["toe_pivot=0", "fade=0.1"]`` -> {field: value} of
    :class:`~pfnn_jax.solvers.foot_ik.FootIKConfig`'s switches and constants (not the rig's
    joints, stance heights and foot length, which come from the rig); ValueError naming
    the item otherwise."""
    rigs_own = ("heel_stance", "toe_stance", "foot_length")  # config_for sets them from the rig
    fields = {f.name: f for f in dataclasses.fields(FootIKConfig)
              if f.type in ("bool", "float", bool, float) and f.name not in rigs_own}
    out = {}
    for item in items:
        name, eq, value = item.partition("=")
        if not eq or name not in fields:
            raise ValueError(f"--ik {item!r}: expected FIELD=VALUE with FIELD one of {', '.join(fields)}")
        if fields[name].type in ("bool", bool):
            if value not in ("0", "1", "true", "false"):
                raise ValueError(f"--ik {item!r}: {name} is 0 or 1")
            out[name] = value in ("1", "true")
        else:
            try:
                out[name] = float(value)
            except ValueError:
                raise ValueError(f"--ik {item!r}: {name} is a number") from None
            top = 1.0 if name in ("fade", "threshold", "smoothness") else math.inf
            if not (math.isfinite(out[name]) and 0.0 <= out[name] <= top):  # none is negative
                raise ValueError(f"--ik {item!r}: {name} must be finite, in [0, {top:g}]")
    return out


def _main(argv=None):
    compile_cache.enable()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--model",
        action="append",
        default=[],
        metavar="NAME=DIR",
        help="a network folder to measure (repeatable; default holden and bandai)",
    )
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--out", default="runs/quality")
    ap.add_argument("--ik", action="append", default=[], metavar="FIELD=VALUE",
                    help="a foot IK constant (FootIKConfig), repeatable: lock_now=0 "
                         "toe_pivot=0 drop_at_once=0 gives the IK of the figures before "
                         "2026-12-25, pin_to_ground=0 too the demo's")
    args = ap.parse_args(argv)
    try:
        ik = ik_overrides(args.ik)
    except ValueError as e:
        ap.error(str(e))
    if args.frames < 200:
        ap.error(f"--frames must be at least 200, got {args.frames}")
    models = {}
    for m in args.model:
        if "=" not in m:
            ap.error(f"--model {m!r}: expected NAME=DIR")
        k, v = m.split("=", 1)
        models[k] = v
    _, md = run(models or default_models(), args.frames, Path(args.out), ik=ik)
    print(md)
    print(f"wrote {args.out}/quality.md, quality.json, quality.png")
    return 0


def main(argv=None) -> int:
    """The command: bad input is one line on stderr and exit code 2 (:func:`guard`)."""
    return guard("quality", lambda: _main(argv))


if __name__ == "__main__":
    sys.exit(main())
