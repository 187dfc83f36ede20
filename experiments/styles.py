"""Styles at run time, measured: recognisable, true to the data, switched without a pop,
and no worse elsewhere than the style-free character.

    python -m experiments.styles --weights runs/bandai-style/export \\
        [--baseline runs/bandai/export] [--frames 1800] [--out runs/styles] [--pictures]
        [--pose displayed|raw] [--style-blend inputs|outputs] [--window 2]

``--weights``: the export of a network trained with styles (``train_pfnn --preset
bandai-style``); its run folder names the database it trained on, whose rows and
held-out clips (the run's own split) the measurements use.

1. **Recognisable.** A style classifier (multinomial logistic regression, L2, on 2 s
   windows (``--window`` seconds) of character-space joint positions and velocities: each
   coordinate's mean and standard deviation over the window, every 0.5 s) is trained on the windows of the
   training clips; its accuracy on the held-out clips is the yardstick. Then each style
   is asked for in walk_forward and jog_forward rollouts (the controller with foot IK; the
   displayed pose, or with ``--pose raw`` the network's own before foot IK) and the
   classifier reads the rollout's windows (after the first 2 s).
   Target: per style and overall at least 80% of the held-out accuracy.
2. **True to the style.** Per style, the rollout's speed along the target and its
   cadence against that style's rows in the data at the same gait (walk, jog): within 15%.
3. **Transitions.** A walk and a jog that switch style every 5 s through every style:
   the classifier (on the 2 s window ending at each frame) reads the new style within
   1.5 s of the switch in at least 90% of switches; the largest per-frame joint
   displacement (character space) in the second after a switch is at most 1.5x the 99th
   percentile of the steady walks'; no non-finite frame.
4. **No loss elsewhere.** Per style, foot skating before and after IK (walk_forward),
   time to stop (stop_and_go) and divergences, against ``--baseline`` (the style-free
   ``bandai`` export) on the same controls: at most 1.2x.

Writes ``styles.md``, ``styles.json``, ``confusion.png`` (the rollouts' confusion
matrix beside the held-out clips') and, with ``--pictures`` (Chromium), ``styles4.png``:
the same walk in four styles side by side (the recorded viewer of ``play --style``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments import trainer
from experiments.paths import shown
from pfnn_jax import controller
from pfnn_jax.base import outputs
from pfnn_jax.base.atomic import write_text
from pfnn_jax.base.compile_options import runtime_jit
from pfnn_jax.base.errors import InputError, MissingInput, guard
from pfnn_jax.controller import metrics, stick
from pfnn_jax.geometry.terrain import Heightmap
from pfnn_jax.geometry.vec import rotate_yaw, yaw_of
from pfnn_jax.io import export
from pfnn_jax.runtime import compile_cache, runinfo

FPS = 60
WINDOW = 2 * FPS  # a classifier window: 2 s
STRIDE = FPS // 2  # windows every 0.5 s
SETTLE = 2 * FPS  # rollout frames before the first window
SWITCH_S = 5.0
READ_WITHIN_S = 1.5
GAITS = {"walk_forward": 1, "jog_forward": 2}  # the data's gait column at the same control


# --- features ------------------------------------------------------------------------

def char_space(gpos, root_pos, root_dir):
    """(T, J, 3) world joint positions -> character-space positions and per-frame
    velocities (cm, cm/frame), in the frame of each frame's root (Y's convention)."""
    yaw = yaw_of(np.asarray(root_dir, np.float64))
    rel = np.asarray(gpos, np.float64) - np.asarray(root_pos, np.float64)[:, None]
    rel[..., 1] = np.asarray(gpos, np.float64)[..., 1]  # heights above the ground (flat)
    pos = rotate_yaw(-yaw[:, None], rel)
    vel_w = np.diff(np.asarray(gpos, np.float64), axis=0, prepend=np.asarray(gpos[:1], np.float64))
    vel = rotate_yaw(-yaw[:, None], vel_w)
    return pos, vel


def window_features(pos, vel, stride=STRIDE, start=0, window=WINDOW):
    """(W, 12 J): each coordinate's mean and std over windows of ``window`` frames."""
    feats = []
    for a in range(start, len(pos) - window + 1, stride):
        p, v = pos[a:a + window].reshape(window, -1), vel[a:a + window].reshape(window, -1)
        feats.append(np.concatenate([p.mean(0), p.std(0), v.mean(0), v.std(0)]))
    return np.asarray(feats, np.float32).reshape(-1, 4 * pos.shape[1] * 3)


def data_windows(db, rig, cfg, window=WINDOW):
    """Windows of the database's clips: (features, style, held out) per window; the
    run's own split of clips (``data.valid_fraction``, ``data.split_seed``)."""
    X, Y, _, _, ranges, _, groups = trainer.load_database(db)
    S_path = Path(db) / "S.npy"
    if not S_path.exists():
        raise MissingInput(f"{db}: no S.npy (a database built without style labels)")
    S = np.load(S_path)
    d = cfg["data"]
    seed = cfg["train"]["seed"] if d["split_seed"] < 0 else d["split_seed"]
    _, valid = trainer.split_by_clip(ranges, d["valid_fraction"], seed, groups)
    held = np.zeros(len(S), bool)
    held[valid] = True
    lay, J = rig.layout, rig.n_joints
    feats, styles, out = [], [], []
    for a, b in ranges:
        if b - a < window:
            continue
        y = np.asarray(Y[a:b], np.float64)
        pos = y[:, lay.y_joint_pos:lay.y_joint_pos + 3 * J].reshape(-1, J, 3)
        vel = y[:, lay.y_joint_vel:lay.y_joint_vel + 3 * J].reshape(-1, J, 3)
        f = window_features(pos, vel, window=window)
        feats.append(f)
        styles.append(np.full(len(f), int(S[a])))
        out.append(np.full(len(f), bool(held[a])))
    return np.concatenate(feats), np.concatenate(styles), np.concatenate(out), (X, Y, S)


# --- the classifier --------------------------------------------------------------------

class Classifier:
    """Multinomial logistic regression on standardised features (L2 ``l2``), full-batch
    Adam; ``predict`` gives style indices."""

    def __init__(self, feats, labels, n_classes, l2=1e-3, steps=1500, seed=0):
        import optax

        self.mean = feats.mean(0)
        self.std = feats.std(0) + 1e-6
        x = jnp.asarray((feats - self.mean) / self.std)
        y = jax.nn.one_hot(jnp.asarray(labels), n_classes)
        k = jax.random.PRNGKey(seed)
        params = {"W": 0.01 * jax.random.normal(k, (x.shape[1], n_classes)), "b": jnp.zeros(n_classes)}
        opt = optax.adam(1e-2)

        def loss(p):
            logits = x @ p["W"] + p["b"]
            return -jnp.mean(jnp.sum(y * jax.nn.log_softmax(logits), -1)) + l2 * jnp.sum(p["W"] ** 2)

        @jax.jit
        def step(p, s):
            g = jax.grad(loss)(p)
            u, s = opt.update(g, s, p)
            return optax.apply_updates(p, u), s

        state = opt.init(params)
        for _ in range(steps):
            params, state = step(params, state)
        self.params = jax.device_get(params)

    def predict(self, feats):
        x = (np.asarray(feats, np.float32) - self.mean) / self.std
        return np.argmax(x @ self.params["W"] + self.params["b"], -1)


# --- rollouts ---------------------------------------------------------------------------

def rollout(spec, control, frames, style=None, schedule=None):
    """Poses (numpy) of ``control`` for ``frames`` frames on flat ground in style index
    ``style``, or switching through ``schedule`` [(frame, style index)]."""
    rig = spec.rig
    ctl = stick.get(control, frames)
    first = (style or 0) if schedule is None else schedule[0][1]
    if rig.styles:
        which = np.full(frames, first)
        for f, s in schedule or []:
            which[f:] = s
        ctl = stick.with_style(ctl, np.eye(len(rig.styles), dtype=np.float32)[which])
    terr = Heightmap.flat()
    state = controller.initial_state(spec, terrain=terr, style=first)
    _, poses = _roll(spec, state, ctl, terr)
    return jax.device_get(poses)


_roll = runtime_jit(controller.rollout)


def row_metrics(poses, rig):
    trace = {k: poses[k] for k in ("root_pos", "phase", "contacts", "gpos", "gpos_raw", "target_vel")}
    m = metrics.summarize(trace, Heightmap.flat(), rig)
    st = m["speed_tracking"]
    return {"speed": st["along_target_cm_per_frame"], "target": st["target_moving_cm_per_frame"],
            "cadence_hz": m["cadence_hz"], "skating_before_ik": m["foot_skating_before_ik_cm_per_frame"],
            "skating_after_ik": m["foot_skating_cm_per_frame"]["mean"],
            "time_to_stop_s": m["time_to_stop_s"],
            "non_finite_frames": m["non_finite_frames"],
            "diverged": bool(m["non_finite_frames"] > 0
                             or metrics.diverged(poses["root_pos"], poses["target_vel"]))}


POSE = {"displayed": "gpos", "raw": "gpos_raw"}  # which pose the classifier reads


def pose_step(poses):
    """(T,) the largest per-frame joint displacement in character space, cm (the
    displayed pose)."""
    pos, _ = char_space(poses["gpos"], poses["root_pos"], poses["root_dir"])
    d = np.linalg.norm(np.diff(pos, axis=0), axis=-1).max(-1)
    return np.concatenate([[0.0], d])


def sliding_predictions(clf, poses, every=6, pose="displayed", window=WINDOW):
    """(frame, predicted style) for the window of ``window`` frames ending at every
    ``every``-th frame."""
    pos, vel = char_space(poses[POSE[pose]], poses["root_pos"], poses["root_dir"])
    f = window_features(pos, vel, stride=every, window=window)
    ends = np.arange(window - 1, len(pos), every)[:len(f)]
    return ends, clf.predict(f)


# --- the measurements ------------------------------------------------------------------

def data_speeds(X, Y, S, rig, gait, n_styles):
    """Per style: the median root speed (cm/frame) and the mean cadence (Hz) of the rows
    whose current gait is ``gait``."""
    lay = rig.layout
    out = []
    rows = np.random.default_rng(0).choice(len(S), min(len(S), 300_000), replace=False)
    rows.sort()
    x, y, s = np.asarray(X[rows]), np.asarray(Y[rows]), S[rows]
    on = x[:, lay.x_gait(gait)] > 0.5
    speed = np.linalg.norm(y[:, lay.y_root_vel:lay.y_root_vel + 2], axis=-1)
    for k in range(n_styles):
        m = on & (s == k)
        out.append({"rows": int(m.sum()),
                    "speed": float(np.median(speed[m])) if m.any() else None,
                    "cadence_hz": float(np.mean(y[m, lay.y_dphase]) * FPS) if m.any() else None})
    return out


def measure(weights: Path, baseline: Path | None, frames: int, progress=True, pose="displayed",
            style_blend=None, window=WINDOW):
    """Every measurement of the module docstring; ``window``: the classifier's window in
    frames."""
    params, norm, info = export.load_network(weights)
    rig = info["rig"]
    if not rig.styles:
        raise InputError(f"--weights {weights}: a network trained without styles (its rig.json lists none)")
    db = trainer.database_of(Path(weights).parent)
    if db is None or not (db / "manifest.json").exists():
        raise MissingInput(f"--weights {weights}: not inside a train_pfnn run folder whose database "
                           "still exists (the run's config.json names it)")
    cfg = trainer.read_config(Path(weights).parent)
    spec = controller.make_spec(params, norm, rig=rig, kind=info["kind"], style_blend=style_blend)
    n = len(rig.styles)
    say = print if progress else (lambda *a, **k: None)
    t0 = time.perf_counter()
    feats, labels, held, (X, Y, S) = data_windows(db, rig, cfg, window)
    clf = Classifier(feats[~held], labels[~held], n)
    pred_held = clf.predict(feats[held])
    held_acc = float(np.mean(pred_held == labels[held]))
    confusion_data = _confusion(labels[held], pred_held, n)
    per_style_held = [float(np.mean(pred_held[labels[held] == k] == k)) if np.any(labels[held] == k)
                      else None for k in range(n)]
    say(f"classifier: {int((~held).sum())} training windows, {int(held.sum())} held out; "
        f"held-out accuracy {held_acc:.3f} ({time.perf_counter() - t0:.0f} s)", flush=True)

    rows, steps_steady, confusion_roll = {}, [], np.zeros((n, n), int)
    for k, name in enumerate(rig.styles):
        for control in ("walk_forward", "jog_forward", "stop_and_go"):
            poses = rollout(spec, control, frames, style=k)
            r = row_metrics(poses, rig)
            if control in GAITS:
                pos, vel = char_space(poses[POSE[pose]], poses["root_pos"], poses["root_dir"])
                p = clf.predict(window_features(pos, vel, start=SETTLE, window=window))
                r["accuracy"] = float(np.mean(p == k))
                np.add.at(confusion_roll, (k, p), 1)
                if control == "walk_forward":
                    steps_steady.append(pose_step(poses)[SETTLE:])
            rows[(name, control)] = r
        say(f"  {name:12s} walk {rows[(name, 'walk_forward')]['speed']:.2f} cm/frame, read as itself "
            f"{rows[(name, 'walk_forward')]['accuracy']:.2f} (walk) / "
            f"{rows[(name, 'jog_forward')]['accuracy']:.2f} (jog)", flush=True)
    p99_steady = float(np.percentile(np.concatenate(steps_steady), 99))

    transitions = []
    order = list(range(n)) + [0]
    every = int(SWITCH_S * FPS)
    for control in GAITS:
        schedule = [(i * every, s) for i, s in enumerate(order)]
        t_frames = every * len(order)
        poses = rollout(spec, control, t_frames, schedule=schedule)
        ends, pred = sliding_predictions(clf, poses, pose=pose, window=window)
        steps = pose_step(poses)
        for (_, was), (f, s) in zip(schedule[:-1], schedule[1:], strict=True):
            win = (ends >= f) & (ends <= f + READ_WITHIN_S * FPS)
            hit = ends[win][pred[win] == s]
            transitions.append({
                "control": control, "frame": f, "from": rig.styles[was], "to": rig.styles[s],
                "read_after_s": float((hit[0] - f) / FPS) if hit.size else None,
                "max_step_cm": float(steps[f:f + FPS].max()),
                "non_finite_frames": int((~np.isfinite(poses["gpos"]).all(axis=(1, 2)))[f:f + every].sum())})
    say(f"transitions: {sum(t['read_after_s'] is not None for t in transitions)} of {len(transitions)} "
        f"read within {READ_WITHIN_S} s", flush=True)

    base_rows = {}
    if baseline is not None:
        bp, bn, binfo = export.load_network(baseline)
        bspec = controller.make_spec(bp, bn, rig=binfo["rig"], kind=binfo["kind"])
        for control in ("walk_forward", "jog_forward", "stop_and_go"):
            base_rows[control] = row_metrics(rollout(bspec, control, frames), binfo["rig"])

    walk_data = data_speeds(X, Y, S, rig, 1, n)
    jog_data = data_speeds(X, Y, S, rig, 2, n)
    return {"weights": str(weights), "baseline": str(baseline) if baseline else None, "frames": frames,
            "styles": list(rig.styles), "database": shown(db), "pose": pose,
            "kind": info["kind"], "style_blend": spec.style_blend, "window_s": window / FPS,
            "classifier": {"held_out_accuracy": held_acc, "held_out_per_style": per_style_held,
                           "windows_train": int((~held).sum()), "windows_held_out": int(held.sum()),
                           "confusion_held_out": confusion_data.tolist(),
                           "confusion_rollouts": confusion_roll.tolist()},
            "rows": {f"{s}/{c}": r for (s, c), r in rows.items()},
            "data": {"walk_forward": walk_data, "jog_forward": jog_data},
            "steady_walk_step_p99_cm": p99_steady, "transitions": transitions,
            "baseline_rows": base_rows, "seconds": time.perf_counter() - t0, "run": runinfo.collect()}


def _confusion(truth, pred, n):
    c = np.zeros((n, n), int)
    np.add.at(c, (truth, pred), 1)
    return c


# --- the report -----------------------------------------------------------------------

def _ratio(a, b):
    return None if a is None or b is None or not b else a / b


def report(res) -> tuple[str, dict]:
    """The markdown and the targets met (a dict of booleans)."""
    styles, clf = res["styles"], res["classifier"]
    held = clf["held_out_accuracy"]
    lines = [f"Network `{Path(res['weights']).parent.name}`, {len(styles)} styles, {res['frames']} frames "
             f"a rollout; database `{res['database']}`; the classifier reads the {res['pose']} pose; "
             f"a {res.get('kind', 'pfnn')} network, style switches blended in its "
             f"{res.get('style_blend', 'inputs')}; classifier windows of {res.get('window_s', 2.0):g} s.", "",
             f"**Classifier.** Held-out clips: accuracy **{held:.3f}** over {clf['windows_held_out']} "
             f"windows ({clf['windows_train']} training windows); chance {1 / len(styles):.3f}.", "",
             "| style | held-out clips | walk rollouts | jog rollouts | walk speed / data | walk cadence / "
             "data | jog speed / data | skating before IK (walk) | after IK | time to stop |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    met = {"recognisable": True, "true_to_style": True, "no_loss": True}
    roll_correct = roll_total = 0
    f = lambda v, d=2: "-" if v is None else f"{v:.{d}f}"
    for k, s in enumerate(styles):
        w, j, sg = (res["rows"][f"{s}/{c}"] for c in ("walk_forward", "jog_forward", "stop_and_go"))
        wd, jd = res["data"]["walk_forward"][k], res["data"]["jog_forward"][k]
        hs = clf["held_out_per_style"][k]
        ok_rec = hs is not None and min(w["accuracy"], j["accuracy"]) >= 0.8 * hs
        met["recognisable"] &= ok_rec
        roll_correct += clf["confusion_rollouts"][k][k]
        roll_total += sum(clf["confusion_rollouts"][k])
        rs, rc, rj = _ratio(w["speed"], wd["speed"]), _ratio(w["cadence_hz"], wd["cadence_hz"]), \
            _ratio(j["speed"], jd["speed"])
        ok_true = all(r is not None and abs(r - 1) <= 0.15 for r in (rs, rc, rj))
        met["true_to_style"] &= ok_true
        stop = _stop(sg)
        if res["baseline_rows"]:
            b = res["baseline_rows"]
            bw, bstop = b["walk_forward"], _stop(b["stop_and_go"])
            ok_loss = (w["skating_before_ik"] <= 1.2 * bw["skating_before_ik"]
                       and w["skating_after_ik"] <= 1.2 * bw["skating_after_ik"]
                       and not (w["diverged"] or j["diverged"] or sg["diverged"])
                       and (stop is not None and bstop is not None and stop <= 1.2 * bstop))
            met["no_loss"] &= ok_loss
        lines.append(f"| {s} | {f(hs)} | {f(w['accuracy'])} | {f(j['accuracy'])} | {f(w['speed'])} / "
                     f"{f(wd['speed'])} | {f(w['cadence_hz'])} / {f(wd['cadence_hz'])} | {f(j['speed'])} / "
                     f"{f(jd['speed'])} | {f(w['skating_before_ik'], 3)} | {f(w['skating_after_ik'], 3)} | "
                     f"{f(stop)} s |")
    overall = roll_correct / max(roll_total, 1)
    met["recognisable"] &= overall >= 0.8 * held
    if res["baseline_rows"]:
        b = res["baseline_rows"]
        lines.append(f"| *style-free baseline* | | | | {b['walk_forward']['speed']:.2f} | "
                     f"{b['walk_forward']['cadence_hz']:.2f} | {b['jog_forward']['speed']:.2f} | "
                     f"{b['walk_forward']['skating_before_ik']:.3f} | "
                     f"{b['walk_forward']['skating_after_ik']:.3f} | "
                     f"{f(_stop(b['stop_and_go']))} s |")
    tr = res["transitions"]
    read = [t for t in tr if t["read_after_s"] is not None]
    pops = [t["max_step_cm"] / res["steady_walk_step_p99_cm"] for t in tr]
    nonfinite = sum(t["non_finite_frames"] for t in tr)
    met["transitions"] = (len(read) >= 0.9 * len(tr) and max(pops) <= 1.5 and nonfinite == 0)
    lines += ["", f"Rollouts read as their own style: **{overall:.3f}** overall "
              f"(target: at least 0.8 x {held:.3f} = {0.8 * held:.3f}).", "",
              f"**Transitions** (a switch every {SWITCH_S:g} s through every style, walking and jogging): "
              f"{len(read)} of {len(tr)} switches read as the new style within {READ_WITHIN_S} s "
              f"(median {np.median([t['read_after_s'] for t in read]) if read else float('nan'):.2f} s); "
              f"the largest per-frame joint step in the second after a switch "
              f"{max(t['max_step_cm'] for t in tr):.2f} cm, {max(pops):.2f}x the steady walks' 99th "
              f"percentile ({res['steady_walk_step_p99_cm']:.2f} cm); {nonfinite} non-finite frames.", "",
              "Targets: " + ", ".join(f"{k} {'met' if v else 'missed'}" for k, v in met.items()) + "."]
    return "\n".join(lines) + "\n", met


def _stop(row):
    """The median time to stop (s) over the releases; None if it once never stopped."""
    t = row["time_to_stop_s"]
    each = [x for x in t["each"] if x is not None]
    return float(np.median(each)) if each and not t["never_stopped"] else None


def plot_confusion(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = res["styles"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8))
    for ax, key, title in ((axes[0], "confusion_held_out", "held-out clips"),
                           (axes[1], "confusion_rollouts", "controller rollouts (walk, jog)")):
        c = np.asarray(res["classifier"][key], np.float64)
        c = c / np.maximum(c.sum(1, keepdims=True), 1)
        ax.imshow(c, vmin=0, vmax=1, cmap="viridis")
        ax.set_xticks(range(len(styles)), styles, rotation=45, ha="right", fontsize=8)
        ax.set_yticks(range(len(styles)), styles, fontsize=8)
        ax.set_xlabel("classified as")
        ax.set_ylabel("asked for" if "roll" in key else "true style")
        ax.set_title(title)
        for i in range(len(styles)):
            for j in range(len(styles)):
                ax.text(j, i, f"{c[i, j]:.2f}", ha="center", va="center", fontsize=7,
                        color="w" if c[i, j] < 0.6 else "k")
    fig.tight_layout()
    tmp = Path(str(path) + ".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)


def four_styles_picture(weights, styles, path, frames=240):
    """The same walk in four styles side by side: ``play --style`` for each, its recorded
    viewer screenshotted in headless Chromium at the same frame."""
    from experiments.side_by_side import side_by_side

    side_by_side([(s, weights, ["--style", s]) for s in styles], path, frames)


def _main(argv=None):
    compile_cache.enable()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", required=True, help="export folder of a network trained with styles")
    ap.add_argument("--baseline", default=None, help="export folder of the style-free network")
    ap.add_argument("--frames", type=int, default=1800)
    ap.add_argument("--out", default="runs/styles")
    ap.add_argument("--pictures", action="store_true", help="also the four-styles picture (Chromium)")
    ap.add_argument("--pose", default="displayed", choices=sorted(POSE),
                    help="the pose the classifier reads: displayed (after foot IK) or raw")
    ap.add_argument("--style-blend", default=None, choices=("inputs", "outputs"),
                    help="how a switch blends the styles: in the network's inputs or its outputs "
                         "(default: outputs for a FiLM network, else inputs)")
    ap.add_argument("--window", type=float, default=WINDOW / FPS,
                    help="the classifier's window, seconds (0.5 to 4; default 2)")
    args = ap.parse_args(argv)
    if not 0.5 <= args.window <= 4.0:  # (a NaN fails too)
        raise InputError(f"must be 0.5 to 4 seconds, got {args.window}", where="--window")
    window = int(round(args.window * FPS))
    if args.frames < SETTLE + window:
        raise InputError(f"must be at least {SETTLE + window}, got {args.frames}", where="--frames")
    for p in (args.weights, args.baseline):
        if p is not None and not Path(p).is_dir():
            raise MissingInput(f"{p}: no such export folder")
    res = measure(Path(args.weights), Path(args.baseline) if args.baseline else None, args.frames,
                  pose=args.pose, style_blend=args.style_blend, window=window)
    md, met = report(res)
    res["targets"] = met
    out = Path(args.out)
    recognise = lambda p: (p / "styles.json").is_file()
    with outputs.staged(out, "styles", [args.weights], recognise=recognise) as tmp:
        write_text(tmp / "styles.md", md)
        write_text(tmp / "styles.json", json.dumps(res, indent=1, default=float))
        plot_confusion(res, tmp / "confusion.png")
        if args.pictures:
            picked = res["styles"][:: max(1, len(res["styles"]) // 4)][:4]
            four_styles_picture(args.weights, picked, tmp / "styles4.png")
    print(md)
    print(f"wrote {out}/styles.md, styles.json, confusion.png" + (", styles4.png" if args.pictures else ""))
    return 0


def main(argv=None) -> int:
    """The command: bad input is one line on stderr and exit code 2 (:func:`guard`)."""
    return guard("styles", lambda: _main(argv))


if __name__ == "__main__":
    sys.exit(main())
