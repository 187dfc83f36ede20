"""The real-data issue's figures against training time: each kept checkpoint of one run
on ``quality``'s controls, beside a reference network.

    python -m experiments.quality_curve --run runs/long/cos480k-s0 --out runs/long/curve \\
        [--reference holden=../shared/pfnn-release/network] [--steps 80000,160000] \\
        [--frames 3000] [--budget 45]

Every checkpoint in ``RUN/checkpoints`` (or those ``--steps`` names) is exported into
``OUT/exports/STEP`` with the run's normalisation and rig (from ``RUN/export``, which
the run writes at its end). Each export and the reference (Holden's released network by
default) are then rolled out with ``quality``'s plan (:func:`experiments.rollouts.run_model`)
and measured as ``quality`` measures them: foot skating before and after foot IK, speed
along the stick against its target, and stop_and_go's slowest stop and start. The
training time at a step is the loop's wall time
(:func:`experiments.trainer.runlog.training_minutes`).

A checkpoint in the middle of a run is not the end of a shorter run. A cosine schedule
has not decayed its rate there yet, so the curve of one long run shows what that run
had reached by then, not what a run of that length would reach.

Writes ``curve.md`` (per figure: its target, the reference's value, the value at each
checkpoint, the last value within ``--budget`` minutes and the first training time from
which the target holds at every later checkpoint), ``curve.json`` (every row of every
step), ``curve.png`` and the exports.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from experiments.paths import shared_dir
from experiments.rollouts import CONTROLS, run_model
from experiments.trainer.runlog import read_config, training_minutes
from pfnn_jax.base import outputs
from pfnn_jax.base.atomic import write_text
from pfnn_jax.base.errors import InputError, MissingInput, guard
from pfnn_jax.io import checkpoint, export
from pfnn_jax.runtime import compile_cache, runinfo

COMMAND = "quality_curve"
SPEED_TOLERANCE = {"walk_forward": 0.10, "jog_forward": 0.10, "circle": 0.10, "zigzag": 0.10,
                   "strafe": 0.20}
AT_REST_S, MOVING_S = 0.7, 1.0


def _flat(rows):
    return {r["control"]: r for r in rows if r["terrain"] == "flat"}


def _slowest(values):
    ok = [x for x in values if x is not None]
    return max(ok) if ok and len(ok) == len(values) else float("inf")


def figures(rows, ref_rows):
    """[(figure, target, value, reference value, met)] of issue 40's targets for one set
    of rows."""
    b, h = _flat(rows), _flat(ref_rows)
    out = []
    for c in CONTROLS:
        for key, when in (("skating_before_ik", "before IK"), ("skating_after_ik", "after IK")):
            v, r = b[c][key], h[c][key] if c in h else float("nan")
            out.append((f"{c}: skating {when}", "<= reference", v, r, bool(np.isfinite(v) and v <= r)))
    for c, tol in SPEED_TOLERANCE.items():
        v = b[c]["speed_ratio"] - 1.0
        out.append((f"{c}: speed error", f"within {100 * tol:.0f}%", v,
                    h[c]["speed_ratio"] - 1.0 if c in h else float("nan"), bool(abs(v) <= tol)))
    sg, hs = b["stop_and_go"], h.get("stop_and_go")
    rest = _slowest(sg["time_to_stop_s"]["each"]) if sg["time_to_stop_s"]["releases"] else float("inf")
    out.append(("stop_and_go: slowest to rest (s)", f"<= {AT_REST_S}", rest,
                _slowest(hs["time_to_stop_s"]["each"]) if hs else float("nan"), rest <= AT_REST_S))
    start = _slowest(sg["time_to_start_s"]) if sg["time_to_start_s"] else float("inf")
    out.append(("stop_and_go: slowest to move again (s)", f"<= {MOVING_S}", start,
                _slowest(hs["time_to_start_s"]) if hs else float("nan"), start <= MOVING_S))
    bad = sum(int(r["diverged"]) for r in rows)
    out.append(("rollouts diverged or non-finite", "0", float(bad), float("nan"), bad == 0))
    return out


def first_held(at, met):
    """The entry of ``at`` (checkpoints in order) from which the target holds at every later
    checkpoint (``met`` per checkpoint); None when it does not hold at the last."""
    for i in range(len(met)):
        if all(met[i:]):
            return at[i]
    return None


def _params_at(run, step, ema):
    tree = checkpoint.restore_step(Path(run) / "checkpoints", step)
    params = tree[2] if ema else tree[0]  # (params, opt_state[, ema]): the export shows the average
    return {k: np.asarray(v, np.float32) for k, v in params.items()}


def measure(run, out_tmp, steps, reference, frames, progress=True):
    """{"reference": rows, "steps": {step: {"minutes", "rows"}}}; writes the exports."""
    run = Path(run)
    cfg = read_config(run)
    kind = cfg.get("model", {}).get("kind", "pfnn")
    if kind not in ("pfnn", "pfnn_film"):
        raise InputError(f"{run}: model.kind {kind!r} has no phase-function export to roll out")
    _, norm, info = export.load_network(run / "export")
    logged = sorted(training_minutes(run).items())  # a checkpoint's step need not be a logged one
    minutes = {s: float(np.interp(s, [k for k, _ in logged], [m for _, m in logged])) for s in steps}
    ema = bool(cfg.get("train", {}).get("ema", 0.0))
    result = {"reference": None, "steps": {}}
    if reference is not None:
        name, folder = reference
        if progress:
            print(f"{name}: {folder}", flush=True)
        _, rows = run_model(folder, frames, progress)
        result["reference"] = {"name": name, "weights": str(folder), "rows": rows}
    for step in steps:
        folder = out_tmp / "exports" / str(step)
        try:
            params = _params_at(run, step, ema)
        except ValueError as e:
            raise InputError(str(e)) from None
        export.export_network(folder, params, norm, rig=info["rig"],
                              interpolation=cfg.get("model", {}).get("interpolation", "cubic"),
                              extra={"config": cfg, "step": step, "from": str(run)})
        if progress:
            print(f"step {step:,} ({minutes[step]:.1f} min): {folder.name}", flush=True)
        _, rows = run_model(folder, frames, progress)
        result["steps"][step] = {"minutes": minutes[step], "rows": rows}
    return result


def _num(v):
    """A JSON number, or null for NaN and infinity (never reached)."""
    return float(v) if v is not None and np.isfinite(v) else None


def _fmt(v):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "n/a" if v is None or np.isnan(v) else "never"
    return f"{v:.3f}" if abs(v) < 10 else f"{v:.0f}"


def _label(step, minutes):
    return (f"{step // 1000:,}k" if step % 1000 == 0 else f"{step:,}") + f" ({minutes:.0f} min)"


def figures_by_step(result):
    """{step: :func:`figures` of that checkpoint against the reference}."""
    ref_rows = result["reference"]["rows"] if result["reference"] else []
    return {s: figures(v["rows"], ref_rows) for s, v in result["steps"].items()}


def markdown(result, by_step, budget):
    steps = sorted(result["steps"])
    ref = result["reference"]
    mins = [result["steps"][s]["minutes"] for s in steps]
    table = [by_step[s] for s in steps]
    within = [i for i, m in enumerate(mins) if m <= budget]
    head = (["figure", "target", ref["name"] if ref else "reference"]
            + [_label(s, m) for s, m in zip(steps, mins, strict=True)]
            + [f"last within {budget:g} min", "holds from"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k, (name, target, _, r, _) in enumerate(table[0]):
        vals = [t[k][2] for t in table]
        met = [t[k][4] for t in table]
        cells = [f"**{_fmt(v)}**" if ok else _fmt(v) for v, ok in zip(vals, met, strict=True)]
        last = f"{_fmt(vals[within[-1]])} ({'met' if met[within[-1]] else 'missed'})" if within else "n/a"
        held = first_held(list(range(len(steps))), met)
        lines.append("| " + " | ".join([name, target, _fmt(r), *cells, last,
                                         _label(steps[held], mins[held]) if held is not None else
                                         f"not by {_label(steps[-1], mins[-1])}"]) + " |")
    return ("Steps (training minutes). Bold: the target holds at that checkpoint. Skating in cm "
            "per frame; speed error: the speed along the stick over its target, minus 1.\n\n"
            + "\n".join(lines) + "\n")


def plot(result, path, budget):
    """One panel per control (skating before and after foot IK against training time,
    the reference's as dashed lines), one of the speeds, one of stop_and_go's times."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = sorted(result["steps"])
    mins = [result["steps"][s]["minutes"] for s in steps]
    ref = _flat(result["reference"]["rows"]) if result["reference"] else {}
    name = result["reference"]["name"] if result["reference"] else "reference"
    fig, axes = plt.subplots(2, 4, figsize=(18, 7.5))
    flat = [_flat(result["steps"][s]["rows"]) for s in steps]
    for ax, c in zip(axes.flat[:len(CONTROLS)], CONTROLS, strict=True):
        for key, colour, when in (("skating_before_ik", "C0", "before IK"),
                                  ("skating_after_ik", "C3", "after IK")):
            ax.plot(mins, [f[c][key] for f in flat], marker="o", ms=3, color=colour, label=when)
            if c in ref:
                ax.axhline(ref[c][key], ls="--", lw=1, color=colour, label=f"{name}, {when}")
        ax.set_title(f"{c}: foot skating (cm/frame)", fontsize=10)
        ax.set_ylim(bottom=0)
    axes.flat[0].legend(fontsize=8)
    sp = axes.flat[len(CONTROLS)]
    for k, c in enumerate(SPEED_TOLERANCE):
        sp.plot(mins, [f[c]["speed_ratio"] - 1 for f in flat], marker="o", ms=3, color=f"C{k}", label=c)
    sp.axhspan(-0.1, 0.1, color="g", alpha=0.1)
    sp.set_title("speed along the stick / target - 1 (green: 10%)", fontsize=10)
    sp.legend(fontsize=7)
    tt = axes.flat[len(CONTROLS) + 1]
    rest = [_slowest(f["stop_and_go"]["time_to_stop_s"]["each"]) for f in flat]
    start = [_slowest(f["stop_and_go"]["time_to_start_s"]) for f in flat]
    tt.plot(mins, rest, marker="o", ms=3, color="C0", label="slowest to rest")
    tt.plot(mins, start, marker="o", ms=3, color="C1", label="slowest to move again")
    tt.axhline(AT_REST_S, ls=":", color="C0", lw=1)
    tt.axhline(MOVING_S, ls=":", color="C1", lw=1)
    tt.set_title("stop_and_go (s; dotted: the targets)", fontsize=10)
    tt.set_ylim(bottom=0)
    tt.legend(fontsize=8)
    for ax in axes.flat:
        ax.axvline(budget, color="k", lw=0.8, ls=":")
        ax.set_xlabel("training time (min; dotted: the budget)", fontsize=9)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    tmp = path.with_name(".curve.tmp.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    tmp.replace(path)


def _steps(run, spec):
    have = checkpoint.list_steps(Path(run) / "checkpoints")
    if not have:
        raise MissingInput(f"{run}/checkpoints: no checkpoints (is it a train_pfnn run folder?)")
    if not spec:
        return have
    try:
        want = [int(x) for x in spec.split(",") if x.strip()]
    except ValueError:
        raise InputError(f"--steps {spec!r}: comma-separated step numbers") from None
    missing = [s for s in want if s not in have]
    if missing:
        raise InputError(f"--steps: {run}/checkpoints has no step {missing[0]} (it has {have})")
    return want


def _main(argv=None):
    compile_cache.enable()
    ap = argparse.ArgumentParser(prog=f"python -m experiments.{COMMAND}", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True, help="a train_pfnn run folder (checkpoints/, export/)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--reference", default=None, metavar="NAME=DIR",
                    help="the network to compare with (default holden=../shared/pfnn-release/network; "
                         "'none' for no reference)")
    ap.add_argument("--steps", default="", help="checkpoint steps to measure (default: every kept one)")
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--budget", type=float, default=45.0, help="minutes (the dotted line)")
    a = ap.parse_args(argv)
    if a.frames < 200:
        ap.error(f"--frames must be at least 200, got {a.frames}")
    run = Path(a.run)
    if not (run / "export").is_dir():
        raise MissingInput(f"{run}/export: no export (a run writes it at its end: finish or resume it)")
    steps = _steps(run, a.steps)
    if a.reference == "none":
        reference = None
    elif a.reference is None:
        reference = ("holden", shared_dir() / "pfnn-release" / "network")
    elif "=" in a.reference:
        reference = tuple(a.reference.split("=", 1))
    else:
        raise InputError(f"--reference {a.reference!r}: NAME=DIR or none")
    if reference is not None and not Path(reference[1]).is_dir():
        raise MissingInput(f"--reference {reference[1]}: no such network folder")
    recognise = lambda p: (p / "curve.md").is_file()  # noqa: E731
    with outputs.staged(a.out, COMMAND, [run], recognise=recognise) as tmp:
        result = measure(run, tmp, steps, reference, a.frames)
        by_step = figures_by_step(result)
        md = markdown(result, by_step, a.budget)
        write_text(tmp / "curve.md", md)
        write_text(tmp / "curve.json", json.dumps(
            {"run": str(run), "frames": a.frames, "budget_minutes": a.budget,
             "reference": result["reference"],
             "steps": {str(s): v for s, v in result["steps"].items()},
             "figures": {str(s): [{"figure": n, "target": t, "value": _num(v), "reference": _num(r),
                                   "met": ok} for n, t, v, r, ok in f]
                         for s, f in by_step.items()},
             "runinfo": runinfo.collect()}, indent=1, default=float))
        plot(result, tmp / "curve.png", a.budget)
    print(md)
    print(f"wrote {a.out}/curve.md, curve.json, curve.png, exports/")
    return 0


def main(argv=None) -> int:
    """The command: bad input is one line on stderr and exit code 2 (:func:`guard`)."""
    return guard(COMMAND, lambda: _main(argv))


if __name__ == "__main__":
    sys.exit(main())
