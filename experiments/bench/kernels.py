"""Suite ``kernels``: GEMM rates, PFNN forward per formulation, IK solves (issue 2), atan2 and
sin / cos (XLA's against :mod:`pfnn_jax.geometry.components`')."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from experiments.bench import torch_ref
from experiments.bench.common import LAYERS, pfnn_flops, timeit
from pfnn_jax.base.compile_options import wide_jit
from pfnn_jax.controller import reference
from pfnn_jax.controller.reference import fabrik_numpy, two_bone_ik_numpy
from pfnn_jax.geometry import components
from pfnn_jax.models import network
from pfnn_jax.solvers import ik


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
        row = {"batch": b, "numpy_gflops": flops / t_np / 1e9, "jax_gflops": flops / t_jax / 1e9}
        if torch_ref.available():  # MKL's rate on the same shapes
            import torch

            xs_t, ms_t = [torch.tensor(x) for x in xs], [torch.tensor(m) for m in mats]

            def torch_fn(xs_t=xs_t, ms_t=ms_t):
                for x, m in zip(xs_t, ms_t, strict=True):
                    x @ m

            row["torch_gflops"] = flops / timeit(torch_fn, min_time=0.1 if quick else 0.4) / 1e9
        rows.append(row)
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
    two_bone = wide_jit(ik.two_bone_ik)
    two_bone_default = jax.jit(ik.two_bone_ik)  # XLA's default options (256-bit vectors)
    fab = wide_jit(lambda c, t: ik.fabrik(c, t, iterations=20, tolerance=1e-3))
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
        tt_default = timeit(lambda args=args: jax.block_until_ready(two_bone_default(*args)),
                            min_time=0.1 if quick else 0.5)
        ch, tg = (jnp.asarray(v) for v in _chain_inputs(n, rng))
        tf = timeit(lambda ch=ch, tg=tg: jax.block_until_ready(fab(ch, tg)),
                    min_time=0.1 if quick else 0.5)
        rows.append({"chains": n, "two_bone_solves_s": n / tt,
                     "two_bone_solves_s_xla_default_options": n / tt_default,
                     "two_bone_vs_numpy_loop": (n / tt) * t_np2,
                     "fabrik5_solves_s": n / tf, "fabrik5_vs_numpy_loop": (n / tf) * t_npf})
    return rows, {"two_bone_numpy_loop_solves_s": 1 / t_np2, "fabrik5_numpy_loop_solves_s": 1 / t_npf}


def bench_angles(sizes, quick):
    """ns an element of XLA's atan2 and sin + cos against :mod:`pfnn_jax.geometry.components`'
    polynomials, each in a jitted elementwise call on random float32 arrays (the call's
    fixed cost included, so the smaller size shows it)."""
    rng = np.random.default_rng(0)
    rows = []
    for n in sizes:
        y, x = (jnp.asarray(rng.uniform(-1.0, 1.0, n), jnp.float32) for _ in range(2))
        fns = {"atan2_xla": lambda y, x: jnp.arctan2(y, x), "atan2_components": components.atan2,
               "sincos_xla": lambda y, x: (jnp.sin(4.0 * y), jnp.cos(4.0 * y)),
               "sincos_components": lambda y, x: components.sincos(4.0 * y)}
        row = {"elements": n}
        for name, fn in fns.items():
            f = wide_jit(fn)
            row[f"{name}_ns"] = 1e9 / n * timeit(lambda f=f, y=y, x=x: jax.block_until_ready(f(y, x)),
                                                min_time=0.1 if quick else 0.5)
        row["atan2_speedup"] = row["atan2_xla_ns"] / row["atan2_components_ns"]
        row["sincos_speedup"] = row["sincos_xla_ns"] / row["sincos_components_ns"]
        rows.append(row)
    return rows


def suite_kernels(quick=False):
    batches = (1, 32, 1024)
    gemm = bench_gemm(batches, quick)
    fwd = bench_forward(batches, quick)
    ik_rows, ik_ref = bench_ik((1, 1024, 65536) if not quick else (1, 1024), quick)
    angles = bench_angles((7936, 65536) if not quick else (7936,), quick)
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
    summary["atan2_speedup_max_elements"] = angles[-1]["atan2_speedup"]
    summary["sincos_speedup_max_elements"] = angles[-1]["sincos_speedup"]
    return {"gemm": gemm, "forward": fwd, "ik": ik_rows, "ik_numpy_reference": ik_ref,
            "angles": angles, "summary": summary,
            "targets": {"wide_share_of_gemm_rate_b1024": ">= 0.5",
                        "two_bone_solves_s_max_chains": ">= 1e6 at 65,536 chains",
                        "fabrik5_solves_s_max_chains": ">= 1e5 at 65,536 chains"}}
