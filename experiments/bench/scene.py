"""Suite ``scene``: the scene stepper alone and vmapped (issue 6)."""

from __future__ import annotations

import jax
import numpy as np

from experiments.bench import stages as bench_stages
from experiments.bench.common import controller_network, run_command, startup_twice, timeit
from experiments.bench.workloads import scene_workload
from pfnn_jax.base.compile_options import wide_jit


def run_stages(n, frames):
    """:mod:`experiments.bench.stages` for n scenes, in its own process (XLA's kernel
    trace needs a flag set before jax starts): a row per stage, ms per frame under the
    tracer and its share of the scene's own stages (all but the controller), and the
    controller's kernel time in the scene and alone."""
    res = bench_stages.in_own_process("scene", n, frames)
    ms = res["scene_ms"]
    ctrl = sum(v for k, v in ms.items() if k.startswith("1_controller"))
    own = sum(ms.values()) - ctrl
    rows = bench_stages.stage_rows(ms, "share_of_scene_own", own, skip="1_controller")
    return {"rows": rows, "scene_own_ms": own, "controller_in_scene_ms": ctrl,
            "controller_alone_ms": res["controller_alone_ms"]}


def suite_scene(quick=False):
    """The scene stepper with the demo playground (door, two chairs, a box, rough ground):
    ms per scene step for one character (inside a jitted scan) against the controller
    alone on the same terrain, in the same run; scene steps per second for 256 vmapped
    scenes against 256 vmapped controllers, with the share of the workload that runs the
    interaction layer (the rest skips it, :mod:`pfnn_jax.base.cond`); where the 256 scenes'
    time goes, stage by stage (:mod:`experiments.bench.stages`, in its own process); the peak RSS of
    ``experiments.demo_scene``."""
    from pfnn_jax import controller, scene

    frames = 60 if quick else 240
    rows = []
    counts = (1, 16) if quick else (1, 256)
    params, norm, source = controller_network()
    for n in counts:
        s = scene_workload(n, frames, (params, norm, source))
        s_roll = wide_jit(jax.vmap(scene.rollout, in_axes=(None, 0, 0)))
        c_roll = wide_jit(jax.vmap(controller.rollout, in_axes=(None, 0, 0, None)))

        def run_scene(f=s_roll, s=s):
            jax.block_until_ready(f(s["spec"], s["scene_states"], s["scene_controls"])[1]["gpos"])

        def run_ctrl(f=c_roll, s=s):
            out = f(s["cspec"], s["ctrl_states"], s["ctrl_controls"], s["terrain"])
            jax.block_until_ready(out[1]["gpos"])

        # side by side: alternating blocks, so a slower minute of a shared machine slows
        # both; the ratio is the median of the blocks' ratios, with their range
        t_s, t_c = [], []
        for _ in range(2 if quick else 5):
            t_s.append(timeit(run_scene, min_reps=2, min_time=0.1 if quick else 0.4))
            t_c.append(timeit(run_ctrl, min_reps=2, min_time=0.1 if quick else 0.4))
        extra = np.array(t_s) / np.array(t_c) - 1.0
        extra_range = [round(float(v), 3) for v in (extra.min(), extra.max())]
        t_s, t_c = float(np.median(t_s)), float(np.median(t_c))
        # how much of the workload runs the interaction layer (the rest skips it: a batch
        # of scenes pays for it only in frames where some scene needs it, pfnn_jax.base.cond)
        out = s_roll(s["spec"], s["scene_states"], s["scene_controls"])[1]
        layer_on = (np.asarray(out["active"]) >= 0) | np.any(np.asarray(out["ik_weights"]) > 0, -1)
        rows.append({"scenes": n, "scene_ms_per_step": t_s / frames * 1e3,
                     "controller_ms_per_step": t_c / frames * 1e3,
                     "scene_steps_s": n * frames / t_s, "controller_steps_s": n * frames / t_c,
                     "interaction_layer_extra": float(np.median(extra)),
                     "interaction_layer_extra_range": extra_range,
                     "scene_frames_in_interaction": float(layer_on.mean()),
                     "frames_with_a_scene_in_interaction": float(layer_on.any(axis=(0, 2)).mean())})
    stages = run_stages(counts[-1], frames)  # the timed workload: the layer runs in part of it
    n_frames = 600 if quick else 3600
    demo = run_command("experiments.demo_scene", ["--frames", str(n_frames)], params, norm, source, "demo")
    cold, warm = startup_twice("experiments.demo_scene", ["--frames", "600"], params, norm, source,
                               "compiled_s")
    summary = {"network": source, "one_scene_ms_per_step": rows[0]["scene_ms_per_step"],
               "one_controller_ms_per_step": rows[0]["controller_ms_per_step"],
               "interaction_layer_extra_1": rows[0]["interaction_layer_extra"],
               f"scene_steps_s_{counts[-1]}": rows[-1]["scene_steps_s"],
               f"interaction_layer_extra_{counts[-1]}": rows[-1]["interaction_layer_extra"],
               f"interaction_layer_extra_{counts[-1]}_range": rows[-1]["interaction_layer_extra_range"],
               "demo_scene_peak_rss_mb": demo["peak_rss_mb"], "demo_frames": n_frames,
               "demo_ready_s_cold": cold["timing"]["compiled_s"],
               "demo_ready_s_cached": warm["timing"]["compiled_s"],
               "demo_wall_s_cold": cold["wall_s"], "demo_wall_s_cached": warm["wall_s"],
               "demo_peak_rss_mb_cached": warm["peak_rss_mb"],
               "demo_startup_speedup": cold["timing"]["compiled_s"] / warm["timing"]["compiled_s"],
               "seed_paper_unity_rss_mb": 1237}
    summary.update({f"stages_{counts[-1]}_scene_own_ms": stages["scene_own_ms"],
                    f"stages_{counts[-1]}_controller_in_scene_ms": stages["controller_in_scene_ms"],
                    f"stages_{counts[-1]}_controller_alone_ms": stages["controller_alone_ms"]})
    return {"scene": rows, "stages": stages["rows"], "summary": summary,
            "targets": {"interaction_layer_extra_256": "<= 0.2 over the controllers alone (issue 12)",
                        "demo_scene_peak_rss_mb": "<= 600 (issue 12; Unity runtime 1,237 MB)",
                        "demo_startup_speedup": ">= 3 (issue 12)"}}
