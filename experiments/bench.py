"""Benchmarks, measured side by side in one run: ``python -m experiments.bench --suite kernels``.

Every figure of a suite is measured in the same process, interleaved where it is
compared (these 2-core machines are noisy: ratios are the figures to trust). Results
are printed as a table and saved as JSON (with machine, versions and git hash) under
``--out`` (default ``bench_results/``).

Suites ``controller`` (issue 5) and ``scene`` (issue 6): see :func:`suite_controller`
and :func:`suite_scene`.

Suite ``kernels`` (issue 2):
  * float32 GEMM rate, numpy and XLA, for the network's wide-GEMM shapes;
  * PFNN forward samples/s at batch 1, 32, 1024 for each formulation, the kept one's
    ratio over the per-sample blended-weights reference and its share of the GEMM rate;
  * two-bone and 5-joint FABRIK solves/s for 1, 1,024 and 65,536 chains and the ratio
    over a plain numpy loop (pfnn_jax.reference).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax import ik, network, reference
from pfnn_jax.io import atomic, runinfo
from pfnn_jax.reference import fabrik_numpy, two_bone_ik_numpy
from pfnn_jax.rig import CMU31

LAYERS = network.HOLDEN_LAYER_SIZES


def timeit(fn, *, min_time=0.3, min_reps=3, max_reps=1000):
    """Median seconds per call of ``fn()`` (which must block), after one warm-up call."""
    fn()
    times = []
    start = time.perf_counter()
    while len(times) < min_reps or (time.perf_counter() - start < min_time and len(times) < max_reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def pfnn_flops(batch, n_control=4, sizes=LAYERS):
    """Multiply-add FLOPs of the wide formulation (all K control points) per batch."""
    return 2 * batch * n_control * sum(i * o for i, o in zip(sizes[:-1], sizes[1:], strict=True))


def bench_gemm(batches, quick):
    """GEMM GFLOP/s of the three wide-GEMM shapes (B, in) x (in, K*out), numpy and XLA."""
    rows = []
    rng = np.random.default_rng(0)
    shapes = [(i, 4 * o) for i, o in zip(LAYERS[:-1], LAYERS[1:], strict=True)]
    mats = [rng.standard_normal(s, dtype=np.float32) for s in shapes]
    mats_j = [jnp.asarray(m) for m in mats]
    for b in batches:
        xs = [rng.standard_normal((b, s[0]), dtype=np.float32) for s in shapes]
        xs_j = [jnp.asarray(x) for x in xs]
        flops = 2 * b * sum(s[0] * s[1] for s in shapes)

        def np_fn(xs=xs):
            for x, m in zip(xs, mats, strict=True):
                x @ m

        jfn = jax.jit(lambda xs, ms: [x @ m for x, m in zip(xs, ms, strict=True)])

        def jax_fn(xs_j=xs_j, jfn=jfn):
            jax.block_until_ready(jfn(xs_j, mats_j))

        t_np = timeit(np_fn, min_time=0.1 if quick else 0.4)
        t_jax = timeit(jax_fn, min_time=0.1 if quick else 0.4)
        rows.append({"batch": b, "numpy_gflops": flops / t_np / 1e9,
                     "jax_gflops": flops / t_jax / 1e9})
    return rows


def bench_forward(batches, quick):
    params = network.init_pfnn(jax.random.PRNGKey(0))
    fwd = {name: jax.jit(lambda p, x, ph, name=name: network.pfnn_forward(p, x, ph, formulation=name))
           for name in network.FORMULATIONS if name != "holden_theano"}
    rows = []
    for b in batches:
        x = jax.random.normal(jax.random.PRNGKey(1), (b, LAYERS[0]))
        ph = jax.random.uniform(jax.random.PRNGKey(2), (b,), maxval=2 * np.pi)
        row = {"batch": b}
        for name, f in fwd.items():
            if name == "blend_weights" and b > 256 and quick:
                continue
            t = timeit(lambda f=f, x=x, ph=ph: jax.block_until_ready(f(params, x, ph)),
                       min_time=0.1 if quick else 0.5)
            row[f"{name}_samples_s"] = b / t
            row[f"{name}_gflops"] = pfnn_flops(b) / t / 1e9
        if b <= 32:
            n_ref = min(b, 4)
            t = timeit(lambda x=x[:n_ref], ph=ph[:n_ref]: reference.pfnn_forward_reference(params, x, ph),
                       min_reps=1, min_time=0.0)
            row["numpy_reference_samples_s"] = n_ref / t
        rows.append(row)
    return rows


def _two_bone_inputs(n, rng):
    a = rng.normal(size=(n, 3)).astype(np.float32)
    b = a + rng.normal(size=(n, 3)).astype(np.float32) * 20
    c = b + rng.normal(size=(n, 3)).astype(np.float32) * 20
    t = a + rng.normal(size=(n, 3)).astype(np.float32) * 15
    pole = b + rng.normal(size=(n, 3)).astype(np.float32) * 30
    return a, b, c, t, pole


def _chain_inputs(n, rng, joints=5):
    lengths = rng.uniform(1, 10, size=(n, joints - 1, 1))
    dirs = rng.normal(size=(n, joints - 1, 3))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    root = rng.normal(size=(n, 1, 3))
    chain = np.concatenate([root, root + np.cumsum(lengths * dirs, axis=1)], axis=1)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    target = root[:, 0] + u * lengths.sum(axis=(1, 2))[:, None] * rng.uniform(0.3, 0.9, (n, 1))
    return chain.astype(np.float32), target.astype(np.float32)


def bench_ik(sizes, quick):
    rng = np.random.default_rng(0)
    two_bone = jax.jit(ik.two_bone_ik)
    fab = jax.jit(lambda c, t: ik.fabrik(c, t, iterations=20, tolerance=1e-3))
    rows = []
    # numpy loop references, timed on a few chains (per-solve cost does not depend on n)
    a, b, c, t, pole = _two_bone_inputs(200, rng)
    t_np2 = timeit(lambda: [two_bone_ik_numpy(a[i], b[i], c[i], t[i], pole[i]) for i in range(200)],
                   min_reps=1, min_time=0.0) / 200
    chain, target = _chain_inputs(50, rng)
    t_npf = timeit(lambda: [fabrik_numpy(chain[i], target[i], 20, 1e-3) for i in range(50)],
                   min_reps=1, min_time=0.0) / 50
    for n in sizes:
        args = [jnp.asarray(v) for v in _two_bone_inputs(n, rng)]
        tt = timeit(lambda args=args: jax.block_until_ready(two_bone(*args)),
                    min_time=0.1 if quick else 0.5)
        ch, tg = (jnp.asarray(v) for v in _chain_inputs(n, rng))
        tf = timeit(lambda ch=ch, tg=tg: jax.block_until_ready(fab(ch, tg)),
                    min_time=0.1 if quick else 0.5)
        rows.append({"chains": n, "two_bone_solves_s": n / tt,
                     "two_bone_vs_numpy_loop": (n / tt) * t_np2,
                     "fabrik5_solves_s": n / tf, "fabrik5_vs_numpy_loop": (n / tf) * t_npf})
    return rows, {"two_bone_numpy_loop_solves_s": 1 / t_np2, "fabrik5_numpy_loop_solves_s": 1 / t_npf}


def unit_normalisation(layout):
    """Zero means, unit stds for a layout (a benchmark's stand-in normalisation)."""
    return {"Xmean": np.zeros(layout.x_dim, np.float32), "Xstd": np.ones(layout.x_dim, np.float32),
            "Ymean": np.zeros(layout.y_dim, np.float32), "Ystd": np.ones(layout.y_dim, np.float32)}


def suite_kernels(quick=False):
    batches = (1, 32, 1024)
    gemm = bench_gemm(batches, quick)
    fwd = bench_forward(batches, quick)
    ik_rows, ik_ref = bench_ik((1, 1024, 65536) if not quick else (1, 1024), quick)
    summary = {}
    for g, f in zip(gemm, fwd, strict=True):
        b = g["batch"]
        bound = max(g["jax_gflops"], g["numpy_gflops"])
        summary[f"wide_share_of_gemm_rate_b{b}"] = f["wide_gflops"] / bound
        if "blend_weights_samples_s" in f:
            summary[f"wide_over_blend_weights_b{b}"] = f["wide_samples_s"] / f["blend_weights_samples_s"]
    last = ik_rows[-1]
    summary["two_bone_solves_s_max_chains"] = last["two_bone_solves_s"]
    summary["fabrik5_solves_s_max_chains"] = last["fabrik5_solves_s"]
    return {"gemm": gemm, "forward": fwd, "ik": ik_rows, "ik_numpy_reference": ik_ref,
            "summary": summary,
            "targets": {"wide_share_of_gemm_rate_b1024": ">= 0.5",
                        "two_bone_solves_s_max_chains": ">= 1e6 at 65,536 chains",
                        "fabrik5_solves_s_max_chains": ">= 1e5 at 65,536 chains"}}


def _fmt(v):
    if isinstance(v, float):
        return f"{v:,.3g}" if abs(v) < 1000 else f"{v:,.0f}"
    return str(v)


def print_table(title, rows):
    if not rows:
        return
    keys = list(dict.fromkeys(k for r in rows for k in r))
    widths = [max(len(k), *(len(_fmt(r.get(k, ""))) for r in rows)) for k in keys]
    print(f"\n{title}")
    print("  ".join(k.rjust(w) for k, w in zip(keys, widths, strict=True)))
    for r in rows:
        print("  ".join(_fmt(r.get(k, "-")).rjust(w) for k, w in zip(keys, widths, strict=True)))


def suite_data(quick=False):
    """BVH parse frames/s, database build rows/s (flat terrain) and the build's peak RSS,
    on Holden's clips in ../shared/mocap/pfnn (or, without them, the synthetic dataset)."""
    import resource

    from data_tools import build_database, bvh, synth

    repo = Path(__file__).resolve().parents[1]
    src = repo.parent / "shared" / "mocap" / "pfnn"
    tmpdir = Path(tempfile.mkdtemp(prefix="pfnn-bench-data-"))
    if src.exists():
        clips = sorted(str(p) for p in src.glob("*.bvh") if p.name != "rest.bvh")
        source = str(src)
    else:
        synth.write_dataset(tmpdir / "synth", minutes=1.0 if quick else 4.0, seed=0)
        clips = sorted(str(p) for p in (tmpdir / "synth").glob("*.bvh"))
        source = "data_tools.synth (../shared absent)"
    if quick:
        clips = clips[:2]
    for c in clips:  # warm up: compile the per-layout kernels once
        bvh.read_bvh(c)
    frames = 0
    t0 = time.perf_counter()
    for c in clips:
        frames += bvh.read_bvh(c).num_frames
    t_parse = time.perf_counter() - t0
    build_database.build(clips, tmpdir / "warm", progress=False)
    t0 = time.perf_counter()
    man = build_database.build(clips, tmpdir / "db", progress=False)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    man_fit = build_database.build(clips, tmpdir / "fit", terrain="fit", progress=False)
    t_fit = time.perf_counter() - t0
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    subprocess.run([sys.executable, "-m", "data_tools.build_database", "--bvh", *clips, "--out",
                    str(tmpdir / "db2")], check=True, capture_output=True, cwd=repo)
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    rows = [{"clips": len(clips), "frames": frames, "parse_frames_s": frames / t_parse,
             "db_rows": man["rows"], "build_flat_rows_s": man["rows"] / t_build,
             "build_fit_rows_s": man_fit["rows"] / t_fit, "build_fit_cycles_s":
                 sum(c["cycles"] for c in man_fit["clips"]) / t_fit,
             "build_peak_rss_mb": max(peak, before) / 1024.0}]
    import shutil

    shutil.rmtree(tmpdir, ignore_errors=True)
    return {"data": rows, "summary": {"source": source, **{k: v for k, v in rows[0].items()}}}


def suite_train(quick=False):
    """Train samples/s (fwd + bwd + Adam, Holden's loss, dropout) of our jitted scan step vs
    the same step with per-sample weights (``holden_theano``: Holden's gather-and-cubic
    graph; ``blend_weights``: one einsum), against the GEMM-rate bound for the same FLOPs,
    all in one run."""
    import optax

    from experiments import trainer
    from experiments.configs.base import Config

    cfg = Config()
    norm = unit_normalisation(CMU31.layout)
    gemm = {r["batch"]: r for r in bench_gemm((32, 1024), quick)}
    rows = []
    for b in (32, 1024):
        s_steps = 10 if b == 32 else 3
        rng = np.random.default_rng(0)
        xb = jnp.asarray(rng.standard_normal((s_steps, b, CMU31.layout.x_dim), dtype=np.float32))
        yb = jnp.asarray(rng.standard_normal((s_steps, b, CMU31.layout.y_dim), dtype=np.float32))
        pb = jnp.asarray(rng.uniform(0, 2 * np.pi, (s_steps, b)).astype(np.float32))
        steps = jnp.arange(s_steps, dtype=jnp.uint32)
        row = {"batch": b}
        for name in ("wide", "blend_weights", "holden_theano"):
            if name != "wide" and (quick or b > 32):
                continue
            opt = optax.adam(1e-4)
            fn, _ = trainer.make_functions(trainer.replace(cfg, model={"formulation": name}),
                                           opt, norm)
            params = network.init_pfnn(jax.random.PRNGKey(0))
            state = [params, opt.init(params)]

            def call(fn=fn, state=state, batch=(xb, yb, pb, steps)):
                p, o, loss, _ = fn(state[0], state[1], *batch, jax.random.PRNGKey(1))
                loss.block_until_ready()
                state[0], state[1] = p, o

            t = timeit(call, min_reps=2, min_time=0.2 if quick else 1.0) / s_steps
            row[f"{name}_samples_s"] = b / t
            row[f"{name}_ms_per_step"] = t * 1e3
        # fwd + grads of all weights + input grads of layers 1, 2 (none for the input)
        f_first = 2 * b * 4 * LAYERS[0] * LAYERS[1]
        rate = max(gemm[b]["jax_gflops"], gemm[b]["numpy_gflops"]) * 1e9
        row["gemm_bound_samples_s"] = b / ((3 * pfnn_flops(b) - f_first) / rate)
        row["share_of_gemm_bound"] = row["wide_samples_s"] / row["gemm_bound_samples_s"]
        for ref in ("blend_weights", "holden_theano"):
            if f"{ref}_samples_s" in row:
                row[f"wide_over_{ref}"] = row["wide_samples_s"] / row[f"{ref}_samples_s"]
        rows.append(row)
    b32 = rows[0]
    summary = {"ms_per_step_b32": b32["wide_ms_per_step"],
               "paper_epoch_hours_4.35M": 4.35e6 / b32["wide_samples_s"] / 3600,
               "paper_20_epochs_hours": 20 * 4.35e6 / b32["wide_samples_s"] / 3600,
               "share_of_gemm_bound_b32": b32["share_of_gemm_bound"],
               "share_of_gemm_bound_b1024": rows[1]["share_of_gemm_bound"]}
    for ref in ("blend_weights", "holden_theano"):
        if f"wide_over_{ref}" in b32:
            summary[f"wide_over_{ref}_b32"] = b32[f"wide_over_{ref}"]
    return {"train": rows, "summary": summary,
            "targets": {"wide_over_holden_theano_b32": ">= 15 (per-sample formulation)",
                        "share_of_gemm_bound_b32": ">= 0.4", "share_of_gemm_bound_b1024": ">= 0.6",
                        "reference": "fastest public PyTorch port: 11 ms per batch-32 step here"}}


def _controller_network():
    """Holden's released weights when ../shared is there, else a freshly initialised
    network (the timings do not depend on the weights' values)."""
    from pfnn_jax.io import export

    rel = Path(__file__).resolve().parents[2] / "shared" / "pfnn-release" / "network"
    if rel.exists():
        params, norm, _ = export.load_network(rel)
        return params, norm, str(rel)
    params = jax.tree_util.tree_map(np.asarray, network.init_pfnn(jax.random.PRNGKey(0)))
    norm = unit_normalisation(CMU31.layout)
    norm["Ymean"][32 + 1:32 + 93:3] = 90.0  # a standing height, so the pose is plausible
    return params, norm, "init_pfnn (../shared absent)"


def _run_command(module, args, params, norm, source, out_name):
    """Run ``python -m module --weights W args --out TMP/out_name`` as a user would (a
    separate process) and return its metrics.json; W is Holden's folder when ``source``
    is one, else the network exported to a temporary folder."""
    with tempfile.TemporaryDirectory() as tmp:
        weights = source
        if not Path(source).exists():
            from pfnn_jax.io import export

            export.export_network(Path(tmp) / "net", params, norm)
            weights = str(Path(tmp) / "net")
        subprocess.run([sys.executable, "-m", module, "--weights", weights, *args, "--out",
                        str(Path(tmp) / out_name)], check=True, capture_output=True,
                       cwd=Path(__file__).resolve().parents[1])
        return json.loads((Path(tmp) / out_name / "metrics.json").read_text())


def suite_controller(quick=False):
    """One character's full ``controller.step`` (jitted; cubic, Holden's table modes, with
    and without foot IK), called once per frame from Python (``controller.Stepper``, and
    the plain jitted ``step`` with its 29 output arrays) and inside a jitted scan
    (``rollout``, the per-frame cost without Python in the loop);
    Holden's demo step in numpy (``reference.controller_step_numpy``: per-frame weight
    blending as in his C++ cubic mode, float32) in the same run; characters x frames per
    second vmapped over 1, 64, 1,024 and 16,384 characters; and the peak RSS of
    ``experiments.play``."""
    from pfnn_jax import controller, reference
    from pfnn_jax.terrain import Heightmap

    params, norm, source = _controller_network()
    terr = Heightmap.flat()
    ctrl = controller.Control.make(move=(0.0, 1.0))
    rows, t_frames = [], 60 if quick else 240
    modes = [("cubic", True), ("cubic", False), ("constant", True)]
    if not quick:
        modes += [("holden_cubic", True), ("linear", True)]
    per_call = {}
    for mode, use_ik in modes:
        spec = controller.make_spec(params, norm, mode=mode, use_foot_ik=use_ik)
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
        roll = jax.jit(controller.rollout)
        t_scan = timeit(lambda roll=roll, spec=spec, st=st, controls=controls: jax.block_until_ready(
            roll(spec, st[0], controls, terr)[1]["gpos"]), min_reps=2, min_time=0.3 if quick else 1.0)
        per_call[(mode, use_ik)] = t_call
        rows.append({"mode": mode, "foot_ik": use_ik, "ms_per_frame_call": t_call * 1e3,
                     "ms_per_frame_jit_step_call": t_plain * 1e3,
                     "ms_per_frame_scan": t_scan / t_frames * 1e3})
    net = {**{k: np.asarray(v, np.float32) for k, v in params.items()},
           **{k: np.asarray(v, np.float32) for k, v in norm.items()}}
    spec = controller.make_spec(params, norm, use_foot_ik=False)
    ns = reference.controller_state_numpy(controller.initial_state(spec))
    t_np = timeit(lambda: reference.controller_step_numpy(net, ns, (0.0, 1.0)), min_reps=5,
                  min_time=0.3 if quick else 1.5)
    rows.append({"mode": "numpy reference (Holden's cubic mode, weights built per frame)",
                 "foot_ik": False, "ms_per_frame_call": t_np * 1e3,
                 "ms_per_frame_jit_step_call": float("nan"), "ms_per_frame_scan": float("nan")})

    # many characters, vmapped, each with its own position and stick
    scale = []
    counts = (1, 64, 1024) if quick else (1, 64, 1024, 16384)
    spec = controller.make_spec(params, norm)
    roll = jax.jit(jax.vmap(controller.rollout, in_axes=(None, 0, 0, None)))
    for n in counts:
        frames = 30 if n <= 1024 else 8
        rng = np.random.default_rng(n)
        starts = jnp.asarray(np.c_[rng.uniform(-500, 500, n), np.zeros(n), rng.uniform(-500, 500, n)],
                             jnp.float32)
        states = jax.vmap(lambda p: controller.initial_state(spec, p))(starts)
        ang = jnp.asarray(rng.uniform(0, 2 * np.pi, n), jnp.float32)
        moves = jnp.stack([jnp.sin(ang), jnp.cos(ang)], -1)
        def script(m, frames=frames):
            return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (frames,) + a.shape),
                                          controller.Control.make(move=m))

        cs = jax.vmap(script)(moves)
        t = timeit(lambda states=states, cs=cs: jax.block_until_ready(
            roll(spec, states, cs, terr)[1]["gpos"]), min_reps=2, min_time=0.2 if quick else 1.0)
        scale.append({"characters": n, "frames": frames, "char_frames_s": n * frames / t,
                      "ms_per_frame": t / frames * 1e3})

    # peak memory of the play command (a separate process, as a user runs it)
    frames = 300 if quick else 1200
    play = _run_command("experiments.play", ["--control", "circle", "--frames", str(frames), "--quiet"],
                        params, norm, source, "play")
    ref = per_call[("cubic", False)]
    summary = {"network": source,
               "cubic_ms_per_frame_call": per_call[("cubic", True)] * 1e3,
               "cubic_ms_per_frame_scan": rows[0]["ms_per_frame_scan"],
               "constant_ms_per_frame_call": per_call[("constant", True)] * 1e3,
               "numpy_reference_ms_per_frame": t_np * 1e3,
               "cubic_no_ik_over_numpy_reference": t_np / ref,
               "cubic_no_ik_scan_over_numpy_reference": t_np / (rows[1]["ms_per_frame_scan"] / 1e3),
               "cubic_with_ik_over_numpy_reference": t_np / per_call[("cubic", True)],
               "char_frames_s_1024": next(r["char_frames_s"] for r in scale if r["characters"] == 1024),
               "play_peak_rss_mb": play["peak_rss_mb"], "play_frames": frames,
               "seed_paper_unity_rss_mb": 1237}
    return {"controller": rows, "characters": scale, "summary": summary,
            "targets": {"cubic_ms_per_frame_call": "<= 0.3", "cubic_over_numpy_reference": ">= 5",
                        "char_frames_s_1024": ">= 30000", "play_peak_rss_mb": "vs 1,237 MB (Unity runtime)"}}


def suite_scene(quick=False):
    """The scene stepper with the demo playground (door, two chairs, a box, rough ground):
    ms per scene step for one character (inside a jitted scan) against the controller
    alone on the same terrain, in the same run; scene steps per second for 256 vmapped
    scenes against 256 vmapped controllers; the peak RSS of ``experiments.demo_scene``."""
    from experiments import demo_scene
    from pfnn_jax import controller, scene

    params, norm, source = _controller_network()
    terrain = demo_scene.rugged_terrain()
    objects, interactions, _ = demo_scene.playground(terrain)
    cspec = controller.make_spec(params, norm)
    spec, ost = scene.make_scene(cspec, terrain, objects, interactions)
    frames = 60 if quick else 240
    walk = controller.Control.make(move=(0.0, 1.0))
    rows = []
    counts = (1, 16) if quick else (1, 256)
    for n in counts:
        starts = jnp.asarray(np.c_[np.linspace(-40, 40, n), np.zeros(n), np.zeros(n)], jnp.float32)
        sstates = jax.vmap(lambda p: scene.initial_state(spec, ost, p[None]))(starts)
        cstates = jax.vmap(lambda p: controller.initial_state(cspec, p, terrain))(starts)
        sc = jax.tree_util.tree_map(lambda a, n=n: jnp.broadcast_to(a, (n, frames, 1) + a.shape), walk)
        cc = jax.tree_util.tree_map(lambda a, n=n: jnp.broadcast_to(a, (n, frames) + a.shape), walk)
        s_roll = jax.jit(jax.vmap(scene.rollout, in_axes=(None, 0, 0)))
        c_roll = jax.jit(jax.vmap(controller.rollout, in_axes=(None, 0, 0, None)))

        def run_scene(f=s_roll, st=sstates, c=sc):
            jax.block_until_ready(f(spec, st, c)[1]["gpos"])

        def run_ctrl(f=c_roll, st=cstates, c=cc):
            jax.block_until_ready(f(cspec, st, c, terrain)[1]["gpos"])

        t_s = timeit(run_scene, min_reps=2, min_time=0.3 if quick else 1.5)
        t_c = timeit(run_ctrl, min_reps=2, min_time=0.3 if quick else 1.5)
        rows.append({"scenes": n, "scene_ms_per_step": t_s / frames * 1e3,
                     "controller_ms_per_step": t_c / frames * 1e3,
                     "scene_steps_s": n * frames / t_s, "controller_steps_s": n * frames / t_c,
                     "interaction_layer_extra": t_s / t_c - 1.0})
    n_frames = 600 if quick else 3600
    demo = _run_command("experiments.demo_scene", ["--frames", str(n_frames)], params, norm, source, "demo")
    summary = {"network": source, "one_scene_ms_per_step": rows[0]["scene_ms_per_step"],
               "one_controller_ms_per_step": rows[0]["controller_ms_per_step"],
               "interaction_layer_extra_1": rows[0]["interaction_layer_extra"],
               f"scene_steps_s_{counts[-1]}": rows[-1]["scene_steps_s"],
               f"interaction_layer_extra_{counts[-1]}": rows[-1]["interaction_layer_extra"],
               "demo_scene_peak_rss_mb": demo["peak_rss_mb"], "demo_frames": n_frames,
               "seed_paper_unity_rss_mb": 1237}
    return {"scene": rows, "summary": summary,
            "targets": {"interaction_layer_extra": "< 0.5 (50% over the controller alone)",
                        "demo_scene_peak_rss_mb": "vs 1,237 MB (Unity runtime)"}}


def suite_quality(quick=False):
    """How the character moves: :mod:`experiments.quality` on its default models (Holden's
    released network and ``runs/bandai/export``); also writes runs/quality/quality.md."""
    from experiments import quality

    results, md = quality.run(quality.DEFAULT_MODELS, frames=600 if quick else 3000)
    print(md)
    rows = [{"model": name, **{k: v for k, v in r.items() if not isinstance(v, (dict, list))}}
            for name, res in results.items() for r in res["rows"]]
    met = quality.targets(results)
    return {"quality": rows, "summary": {"models": len(results),
                                         "bandai_targets_met": f"{sum(ok for _, ok in met)}/{len(met)}"},
            "floors": {name: res["floor"] for name, res in results.items()}}


SUITES = {"kernels": suite_kernels, "data": suite_data, "train": suite_train,
          "controller": suite_controller, "scene": suite_scene, "quality": suite_quality}
LATER = {}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="kernels", choices=sorted([*SUITES, *LATER]))
    ap.add_argument("--out", default="bench_results", help="folder for the JSON results")
    ap.add_argument("--quick", action="store_true", help="short timings, small sizes (for tests)")
    args = ap.parse_args(argv)
    if args.suite in LATER:
        ap.error(f"suite {args.suite!r} arrives with issue #{LATER[args.suite]}; available: {sorted(SUITES)}")
    info = runinfo.collect()
    print(f"pfnn-jax bench --suite {args.suite}: {info['devices']} | jax {info['versions']['jax']} | "
          f"git {info['git']['hash'][:10]}{' (dirty)' if info['git']['dirty'] else ''}")
    result = SUITES[args.suite](quick=args.quick)
    for name, rows in result.items():
        if isinstance(rows, list):
            print_table(name, rows)
    print_table("summary", [result["summary"]])
    if "targets" in result:
        print("\ntargets:", json.dumps(result["targets"]))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{args.suite}-{time.strftime('%Y%m%d-%H%M%S')}.json"
    atomic.write_json(path, {"suite": args.suite, "quick": args.quick, "run": info, **result})
    print(f"\nsaved {path}")
    return result


if __name__ == "__main__":
    from pfnn_jax.io.errors import guard

    raise SystemExit(guard("bench", main))
