"""The rollout harness of the quality report, the run evaluation and the benchmarks: a
network on the scripted controls (``walk_forward``, ``jog_forward``, ``circle``, ``zigzag``,
``stop_and_go``, ``strafe`` on flat ground; ``walk_forward`` and ``stop_and_go`` on the
``noise`` terrain), through the controller with foot IK, one row of
:mod:`pfnn_jax.controller.metrics` per (control, terrain)."""

from __future__ import annotations

import time

import jax

from pfnn_jax import controller
from pfnn_jax.base.compile_options import runtime_jit
from pfnn_jax.controller import metrics, stick
from pfnn_jax.controller.metrics import diverged, time_to_start, time_to_turn
from pfnn_jax.geometry.terrain import Heightmap, procedural
from pfnn_jax.io import export

CONTROLS = ("walk_forward", "jog_forward", "circle", "zigzag", "stop_and_go", "strafe")
ROUGH = ("walk_forward", "stop_and_go")


def run_model(weights, frames, progress=True, ik=None):
    """Every (control, terrain) of the plan for the network in ``weights``; ``ik``: the
    foot IK's constants (a :class:`~pfnn_jax.solvers.foot_ik.FootIKConfig`, its defaults
    when None)."""
    params, norm, info = export.load_network(weights)
    rig = info["rig"]
    spec = controller.make_spec(params, norm, rig=rig, kind=info["kind"], ik=ik)
    plan = [(c, "flat") for c in CONTROLS] + [(c, "noise") for c in ROUGH]
    return rig, run_spec(spec, rig, frames, plan, progress)


def run_spec(spec, rig, frames, plan, progress=True):
    """One row of metrics per (control, terrain) of ``plan``, rolled out with ``spec``."""
    roll = runtime_jit(controller.rollout)
    rows = []
    terrains = {"flat": Heightmap.flat(), "noise": procedural("noise", size=1024)}
    for control, tname in plan:
        terr = terrains[tname]
        t0 = time.perf_counter()
        _, poses = roll(spec, controller.initial_state(spec, terrain=terr), stick.get(control, frames), terr)
        poses = jax.device_get(poses)
        trace = {
            "root_pos": poses["root_pos"],
            "phase": poses["phase"],
            "contacts": poses["contacts"],
            "gpos": poses["gpos"],
            "gpos_raw": poses["gpos_raw"],
            "target_vel": poses["target_vel"],
            "lock": poses["lock"],
        }
        m = metrics.summarize(trace, terr, rig)
        st = m["speed_tracking"]
        starts = time_to_start(poses["root_pos"], poses["target_vel"])
        row = {
            "control": control,
            "terrain": tname,
            "frames": frames,
            "speed": st["along_target_cm_per_frame"],
            "target": st["target_moving_cm_per_frame"],
            "speed_ratio": st["along_target_cm_per_frame"] / max(st["target_moving_cm_per_frame"], 1e-9),
            "speed_norm": st["achieved_cm_per_frame"],
            "backwards_fraction": st["backwards_fraction"],
            "cadence_hz": m["cadence_hz"],
            "skating_before_ik": m["foot_skating_before_ik_cm_per_frame"],
            "skating_after_ik": m["foot_skating_cm_per_frame"]["mean"],
            "skating_by_lock": m["foot_skating_by_lock"],
            "contact_height_p95_cm": m["contact_height_error_cm"]["p95"],
            "bone_length_error_cm": m["bone_length_error_cm"]["mean"],
            "jitter_cm_per_frame2": m["jitter_cm_per_frame2"],
            "time_to_stop_s": m["time_to_stop_s"],
            "time_to_start_s": starts,
            "time_to_turn_s": time_to_turn(poses["root_pos"], poses["target_vel"]),
            "non_finite_frames": m["non_finite_frames"],
            "diverged": bool(m["non_finite_frames"] > 0
                             or diverged(poses["root_pos"], poses["target_vel"])),
            "seconds": time.perf_counter() - t0,
        }
        rows.append(row)
        if progress:
            print(
                f"  {control:13s} {tname:5s} speed {row['speed']:.2f}/{row['target']:.2f}  cadence "
                f"{row['cadence_hz']:.2f} Hz  skating {row['skating_before_ik']:.3f} -> "
                f"{row['skating_after_ik']:.3f}  non-finite {row['non_finite_frames']}",
                flush=True,
            )
    return rows
