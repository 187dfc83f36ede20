"""Suite ``controller``: the runtime loop per call, in a scan, batched (issue 5)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from experiments.bench import dispatch as bench_dispatch
from experiments.bench import stages as bench_stages
from experiments.bench.common import (
    controller_network,
    interleaved,
    paced,
    pfnn_flops,
    run_command,
    startup_twice,
    timeit,
)
from experiments.bench.kernels import bench_gemm
from experiments.bench.workloads import batch_workload
from pfnn_jax.base.compile_options import runtime_jit, wide_jit
from pfnn_jax.body.rig import CMU31
from pfnn_jax.controller import reference


def suite_controller(quick=False):
    """One character's full ``controller.step`` (jitted; cubic, Holden's table modes, with
    and without foot IK), called once per frame from Python (``controller.Stepper``, and
    the plain jitted ``step`` with its 29 output arrays) and inside a jitted scan
    (``rollout``, the per-frame cost without Python in the loop); the same per-frame calls
    paced at 60 fps (``common.paced``: sleeping between calls, as a frame-capped game loop
    does); the ``Stepper`` calls again with JAX's CPU dispatch async and inline
    (:mod:`experiments.bench.dispatch`, alternating processes);
    Holden's demo step in numpy (``reference.controller_step_numpy``: per-frame weight
    blending as in his C++ cubic mode, float32) in the same run; characters x frames per
    second vmapped over 1, 64, 1,024 and 16,384 characters (and in constant mode at 64 and
    1,024, alternating blocks with the cubic at the same count); and the peak RSS of
    ``experiments.play``."""
    from pfnn_jax import controller
    from pfnn_jax.geometry.terrain import Heightmap

    params, norm, source = controller_network()
    terr = Heightmap.flat()
    ctrl = controller.Control.make(move=(0.0, 1.0))
    rows, t_frames = [], 60 if quick else 240
    modes = [("cubic", True), ("cubic", False), ("constant", True)]
    if not quick:
        modes += [("holden_cubic", True), ("linear", True)]
    per_call, per_paced = {}, {}
    paced_frames = 60 if quick else 180
    for mode, use_ik in modes:
        spec = controller.make_spec(params, norm, mode=mode, use_foot_ik=use_ik, rig=CMU31)
        st = [controller.initial_state(spec)]
        step = jax.jit(controller.step)
        for _ in range(30):  # settle into walking
            st[0], _ = step(spec, st[0], ctrl, terr)

        def call(step=step, spec=spec, st=st):
            st[0], pose = step(spec, st[0], ctrl, terr)
            jax.block_until_ready(pose["gpos"])

        stepper = controller.Stepper(spec, st[0], terr)
        t_plain = timeit(call, min_time=0.3 if quick else 1.5)
        t_call = timeit(lambda stepper=stepper: stepper(ctrl), min_time=0.3 if quick else 1.5)
        controls = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (t_frames,) + a.shape), ctrl)
        roll = runtime_jit(controller.rollout)  # as play compiles it
        t_scan = timeit(lambda roll=roll, spec=spec, st=st, controls=controls: jax.block_until_ready(
            roll(spec, st[0], controls, terr)[1]["gpos"]), min_reps=2, min_time=0.3 if quick else 1.0)
        per_call[(mode, use_ik)] = t_call
        if use_ik and mode in ("cubic", "constant"):
            per_paced[(mode, use_ik)] = paced(lambda stepper=stepper: stepper(ctrl), frames=paced_frames)
        rows.append({"mode": mode, "foot_ik": use_ik, "ms_per_frame_call": t_call * 1e3,
                     "ms_per_frame_call_paced_60fps": per_paced.get((mode, use_ik), float("nan")) * 1e3,
                     "ms_per_frame_jit_step_call": t_plain * 1e3,
                     "ms_per_frame_scan": t_scan / t_frames * 1e3})
    entry_cost = _constant_entry_cost(params, norm, terr, ctrl, quick)
    # the same Stepper calls with JAX's CPU dispatch async and inline, alternating processes
    disp = bench_dispatch.alternating(quick)
    d_async, d_inline = disp
    net = {**{k: np.asarray(v, np.float32) for k, v in params.items()},
           **{k: np.asarray(v, np.float32) for k, v in norm.items()}}
    spec = controller.make_spec(params, norm, use_foot_ik=False, rig=CMU31)
    ns = reference.controller_state_numpy(controller.initial_state(spec))
    t_np = timeit(lambda: reference.controller_step_numpy(net, ns, (0.0, 1.0), rig=CMU31), min_reps=5,
                  min_time=0.3 if quick else 1.5)
    t_np_paced = paced(lambda: reference.controller_step_numpy(net, ns, (0.0, 1.0), rig=CMU31),
                       frames=paced_frames)
    rows.append({"mode": "numpy reference (Holden's cubic mode, weights built per frame)",
                 "foot_ik": False, "ms_per_frame_call": t_np * 1e3,
                 "ms_per_frame_call_paced_60fps": t_np_paced * 1e3,
                 "ms_per_frame_jit_step_call": float("nan"), "ms_per_frame_scan": float("nan")})

    # many characters, vmapped, each with its own position and stick
    scale = []
    counts = (1, 64, 1024) if quick else (1, 64, 1024, 16384)
    # (cubic at every count; Holden's constant mode at 64 and 1,024: a batch multiplies
    # through the table entries' coefficients, network.table_forward)
    roll = wide_jit(jax.vmap(controller.rollout, in_axes=(None, 0, 0, None)))
    specs = {m: controller.make_spec(params, norm, mode=m, rig=CMU31) for m in ("cubic", "constant")}
    # the two modes at the same count are timed side by side (alternating blocks)
    for n in counts:
        frames = 30 if n <= 1024 else 8
        calls = {}
        for mode in ("cubic", "constant") if n in (64, 1024) else ("cubic",):
            spec = specs[mode]
            states, cs = batch_workload(spec, n, frames)
            calls[mode] = (lambda spec=spec, states=states, cs=cs: jax.block_until_ready(
                roll(spec, states, cs, terr)[1]["gpos"]), frames)
        per_frame = interleaved(calls, rounds=2 if quick else 3, block_s=0.1 if quick else 1.0)
        scale += [{"mode": mode, "characters": n, "frames": frames, "char_frames_s": n / t,
                   "ms_per_frame": t * 1e3} for mode, t in per_frame.items()]
    scale.sort(key=lambda r: r["mode"] != "cubic")  # the cubic's rows first, as before

    rate = {(r["mode"], r["characters"]): r["char_frames_s"] for r in scale}

    # the network alone bounds the batched controller: every character-frame is one
    # sample of the wide forward pass (pfnn_flops(1) FLOPs), at the measured GEMM rate
    g = bench_gemm((1024,), quick)[0]
    gemm_rate = max(v for k, v in g.items() if k.endswith("_gflops")) * 1e9
    gemm_bound = gemm_rate / pfnn_flops(1)

    # where 1,024 characters' frame goes, stage by stage (XLA's kernel trace)
    n_st = 64 if quick else 1024
    st_ms = bench_stages.in_own_process("controller", n_st, 5 if quick else 20)["controller_ms"]
    stages = bench_stages.stage_rows(st_ms, "share", sum(st_ms.values()))

    # peak memory of the play command (a separate process, as a user runs it)
    frames = 300 if quick else 1200
    play = run_command("experiments.play", ["--control", "circle", "--frames", str(frames), "--quiet"],
                        params, norm, source, "play")
    # start-up: time to the first frames, cold and with the persistent compilation cache
    cold, warm = startup_twice("experiments.play", ["--control", "circle", "--frames", "300", "--quiet"],
                               params, norm, source, "first_chunk_ready_s")
    ref = per_call[("cubic", False)]
    summary = {"network": source,
               "cubic_ms_per_frame_call": per_call[("cubic", True)] * 1e3,
               "cubic_ms_per_frame_scan": rows[0]["ms_per_frame_scan"],
               "constant_ms_per_frame_call": per_call[("constant", True)] * 1e3,
               "numpy_reference_ms_per_frame": t_np * 1e3,
               # own processes, alternating: inline dispatch (pfnn_jax.base.dispatch) against JAX's async
               "cubic_ms_per_frame_call_inline_dispatch": d_inline["cubic_ms_per_frame_call"],
               "constant_ms_per_frame_call_inline_dispatch": d_inline["constant_ms_per_frame_call"],
               "cubic_inline_over_async_dispatch": d_inline["cubic_ms_per_frame_call"]
               / d_async["cubic_ms_per_frame_call"],
               "constant_inline_over_async_dispatch": d_inline["constant_ms_per_frame_call"]
               / d_async["constant_ms_per_frame_call"],
               # the same calls once per 1/60 s, sleeping in between (a frame-capped game loop)
               "cubic_ms_per_frame_call_paced_60fps": per_paced[("cubic", True)] * 1e3,
               "constant_ms_per_frame_call_paced_60fps": per_paced[("constant", True)] * 1e3,
               "numpy_reference_ms_per_frame_paced_60fps": t_np_paced * 1e3,
               "cubic_no_ik_over_numpy_reference": t_np / ref,
               "cubic_no_ik_scan_over_numpy_reference": t_np / (rows[1]["ms_per_frame_scan"] / 1e3),
               "cubic_with_ik_over_numpy_reference": t_np / per_call[("cubic", True)],
               **entry_cost,
               "char_frames_s_1024": rate[("cubic", 1024)],
               "char_frames_s_1024_constant": rate[("constant", 1024)],
               "network_gemm_bound_char_frames_s": gemm_bound,
               f"stages_{n_st}_network_share": sum(r["share"] for r in stages if r["stage"] == "6_network"),
               "play_peak_rss_mb": play["peak_rss_mb"], "play_frames": frames,
               # the start-up pair: the first run fills a fresh cache, the second loads it
               "play_peak_rss_mb_filling_cache": cold["peak_rss_mb"],
               "play_peak_rss_mb_cached": warm["peak_rss_mb"],
               "play_first_frames_s_cold": cold["timing"]["first_chunk_ready_s"],
               "play_first_frames_s_cached": warm["timing"]["first_chunk_ready_s"],
               "play_wall_s_cold": cold["wall_s"], "play_wall_s_cached": warm["wall_s"],
               "play_startup_speedup": cold["timing"]["first_chunk_ready_s"]
               / warm["timing"]["first_chunk_ready_s"],
               "seed_paper_unity_rss_mb": 1237}
    return {"controller": rows, "dispatch": disp, "characters": scale, "stages": stages, "summary": summary,
            "targets": {"cubic_ms_per_frame_call": "<= 0.3", "constant_ms_per_frame_call": "<= 0.2",
                        "cubic_over_numpy_reference": ">= 5", "char_frames_s_1024": ">= 50000 (issue 12)",
                        "play_peak_rss_mb": "<= 400 (issue 12; Unity runtime 1,237 MB)",
                        "play_startup_speedup": ">= 3 (second run, persistent compilation cache)"}}


def _constant_entry_cost(params, norm, terr, ctrl, quick):
    """What reading the phase's table entry costs in constant mode. Each frame uses the
    entry of its phase, 2.4 MB of weights, and the 50 entries (120 MB) do not stay in the
    caches, so a frame reads its entry from main memory. Timed two ways, each with the same
    work per call: the ``Stepper``'s jitted frame given the same entry every call (it stays
    cached) against the entries in turn; and, as a floor for any implementation, numpy's
    three matrix-vector products alone (``x W0 -> W1 -> W2``, no activations) on one entry
    against the entries in turn."""
    from pfnn_jax import controller

    spec = controller.make_spec(params, norm, mode="constant", rig=CMU31)
    stepper = controller.Stepper(spec, controller.initial_state(spec), terr)
    for _ in range(30):
        stepper(ctrl)
    n = stepper.n_entries
    turn = [0]

    def frame(entry):
        stepper.step_with_entry(ctrl, entry)

    def next_index():
        turn[0] = (turn[0] + 1) % n
        return turn[0]

    min_time = 0.3 if quick else 1.5
    t_same = timeit(lambda: frame(0), min_time=min_time)
    t_turn = timeit(lambda: frame(next_index()), min_time=min_time)
    W = [np.ascontiguousarray(np.swapaxes(np.asarray(spec.table[f"W{i}"]), -1, -2)) for i in range(3)]
    x = np.ones((1, W[0].shape[1]), np.float32)

    def products(i):
        return x @ W[0][i] @ W[1][i] @ W[2][i]

    t_np_same = timeit(lambda: products(0), min_time=min_time)
    t_np_turn = timeit(lambda: products(next_index()), min_time=min_time)
    return {"constant_call_ms_same_entry": t_same * 1e3, "constant_call_ms_entries_in_turn": t_turn * 1e3,
            "constant_entry_read_ms": (t_turn - t_same) * 1e3,
            "numpy_three_products_ms_same_entry": t_np_same * 1e3,
            "numpy_three_products_ms_entries_in_turn": t_np_turn * 1e3,
            "table_entry_mb": sum(w[0].nbytes for w in W) / 2**20}

