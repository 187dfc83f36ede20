"""Judge one trained run two ways, for the ablation sweeps (``experiments.sweep``).

1. One-step error on the held-out clips (the run's fixed split), overall and per output
   block (root motion, phase change, contacts, future trajectory, joint positions,
   velocities, rotations), in the database's own normalisation, plus centimetres for the
   joint and future positions.
2. Rollouts through Holden's controller on the network's Rig with the quality metrics
   (:mod:`experiments.rollouts`): foot skating before IK, speed tracking error, cadence,
   time to stop, jitter, and how many rollouts diverge (a non-finite frame, or the root
   moving more than 90 degrees away from the target's direction for more than 2 s).

Any model of :mod:`pfnn_jax.models.baselines` is driven (the controller evaluates it exactly,
with its own phase interpolation).
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments import rollouts, trainer
from pfnn_jax import controller
from pfnn_jax.body.layout import N_FUT
from pfnn_jax.io import export
from pfnn_jax.models import baselines

PLAN = [(c, t) for t in ("flat", "noise") for c in ("walk_forward", "circle", "stop_and_go", "jog_forward")]
TRACKED = ("walk_forward", "circle", "jog_forward")  # controls whose speed is judged
RESPONSE = ("zigzag", "flat")  # the stick turns 90 degrees every 2 s: the time to turn


def load_run(run_dir: Path):
    """(config dict, params, normalisation, rig, database path) of a finished run."""
    run_dir = Path(run_dir)
    cfg = trainer.read_config(run_dir)
    db = Path(cfg["resolved_data"])
    rig = trainer.rig_of_database(db)
    if cfg["model"]["kind"] in ("pfnn", "matching"):  # an export load_network reads
        params, norm, _ = export.load_network(run_dir / "export")
    else:
        with np.load(run_dir / "export" / "params.npz", allow_pickle=False) as d:
            params = {k: d[k] for k in d.files if not k.startswith("norm_")}
            norm = {k[5:]: d[k] for k in d.files if k.startswith("norm_")}
    return cfg, params, norm, rig, db


def one_step_errors(cfg, params, norm, rig, data, batch=4096):
    """Per-block mean squared error of the held-out rows in the database's normalisation
    (``mse_<block>``, ``mse``), and the mean joint / future position errors in cm. Motion
    matching: the nearest row's Y, on every 8th held-out row."""
    X, Y, Pr, norm_db, valid_idx = data
    m = cfg["model"]
    gi = None if m["kind"] == "matching" else baselines.condition_indices(m["kind"], rig)
    xm, xs, ym, ys = (jnp.asarray(norm[k]) for k in ("Xmean", "Xstd", "Ymean", "Ystd"))
    rs = jnp.asarray(norm_db["Ystd"])
    p = jax.tree_util.tree_map(jnp.asarray, params)
    if m["kind"] == "matching":  # the nearest row's Y, on every 8th held-out row
        from experiments.trainer.matching_run import valid_rows
        from pfnn_jax.models import matching

        valid_idx = valid_rows(valid_idx)
        batch = min(batch, 2048)
        forward = lambda p, x, ph: matching.predict(p, x, rig)  # noqa: E731
    else:
        forward = lambda p, x, ph: baselines.forward(  # noqa: E731
            m["kind"], p, (x - xm) / xs, ph, interpolation=m["interpolation"], gating_idx=gi) * ys + ym

    @jax.jit
    def f(p, x, ph, y):  # the parameters an argument, not constants of the executable
        pred = forward(p, x, ph)
        return jnp.sum(((pred - y) / rs) ** 2, 0), pred - y

    lay = rig.layout
    sq = np.zeros(Y.shape[1])
    jp_cm = fut_cm = 0.0
    a, b = lay.y_joint_pos, lay.y_joint_vel
    for i in range(0, len(valid_idx), batch):
        j = valid_idx[i:i + batch]
        s, d = f(p, jnp.asarray(X[j]), jnp.asarray(Pr[j]), jnp.asarray(Y[j]))
        sq += np.asarray(s, np.float64)
        d = np.asarray(d, np.float64)
        jp_cm += np.linalg.norm(d[:, a:b].reshape(len(j), -1, 3), axis=-1).mean(-1).sum()
        f0 = lay.y_future  # positions x (N_FUT), then z (N_FUT)
        fut = np.stack([d[:, f0:f0 + N_FUT], d[:, f0 + N_FUT:f0 + 2 * N_FUT]], -1)
        fut_cm += np.linalg.norm(fut, axis=-1).mean(-1).sum()
    n = max(len(valid_idx), 1)
    out = {"mse": float(sq.sum() / n / Y.shape[1])}
    for name, (lo, hi) in lay.y_blocks().items():
        if hi > lo:  # (the layout's optional blocks may be empty)
            out[f"mse_{name}"] = float(sq[lo:hi].sum() / n / (hi - lo))
    out["joint_pos_cm"] = float(jp_cm / n)
    out["future_pos_cm"] = float(fut_cm / n)
    return out


def rollout_metrics(cfg, params, norm, rig, frames=3000, plan=PLAN, progress=False):
    """The quality metrics over ``plan``, summarised: ``skating`` (mean over rollouts, before
    IK, cm/frame), ``speed_error`` (mean |speed / target - 1| over the tracked controls),
    ``cadence_hz`` (walk_forward, flat), ``time_to_stop_s`` (stop_and_go, flat: the slowest
    release; ``never_stopped`` the releases after which it did not stop), ``jitter``
    (mean), ``diverged`` (count of ``len(plan)``), ``skating_after_ik`` (mean); the
    responsiveness, from one more rollout (``zigzag``, flat: the stick turns 90 degrees
    every 2 s): ``time_to_turn_s`` the median time to turn 90% of the way, ``never_turned``
    the turns not made within 2 s; ``rows`` every rollout, the zigzag last."""
    m = cfg["model"]
    spec = controller.make_spec(params, norm, rig=rig, kind=m["kind"], interpolation=m["interpolation"],
                                gating_idx=baselines.condition_indices(m["kind"], rig))
    rows = rollouts.run_spec(spec, rig, frames, plan, progress)
    zig = rollouts.run_spec(spec, rig, frames, [RESPONSE], progress)[0]
    turns = zig["time_to_turn_s"]
    made = [x for x in turns if x is not None]

    def pick(control, terrain="flat"):
        return next(r for r in rows if r["control"] == control and r["terrain"] == terrain)

    tracked = [r for r in rows if r["control"] in TRACKED]
    finite = [r for r in rows if r["non_finite_frames"] == 0]
    mean = lambda k, rs: float(np.mean([r[k] for r in rs])) if rs else float("nan")  # noqa: E731
    stop = pick("stop_and_go")["time_to_stop_s"]  # the slowest of the releases, and the misses
    each = [x for x in stop["each"] if x is not None]
    return {
        "skating": mean("skating_before_ik", finite),
        "speed_error": float(np.mean([abs(r["speed_ratio"] - 1) for r in tracked])),
        "cadence_hz": pick("walk_forward")["cadence_hz"],
        "time_to_stop_s": float(max(each)) if each else float("nan"),
        "never_stopped": int(stop["never_stopped"]),
        "jitter": mean("jitter_cm_per_frame2", finite),
        "diverged": int(sum(r["diverged"] for r in rows)),
        "rollouts": len(rows),
        "skating_after_ik": mean("skating_after_ik", finite),
        "time_to_turn_s": float(np.median(made)) if made else float("nan"),
        "never_turned": len(turns) - len(made),
        "rows": rows + [zig],
    }


def evaluate(run_dir, data, frames=3000, progress=False):
    """Both evaluations of ``run_dir``; ``data`` = (X, Y, P radians, database
    normalisation, held-out row indices)."""
    cfg, params, norm, rig, _ = load_run(run_dir)
    out = one_step_errors(cfg, params, norm, rig, data)
    out.update(rollout_metrics(cfg, params, norm, rig, frames, progress=progress))
    return out
