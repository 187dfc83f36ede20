"""Suite ``train``: training steps per second against the GEMM bound."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from experiments.bench.common import LAYERS, pfnn_flops, timeit, unit_normalisation
from experiments.bench.kernels import bench_gemm
from pfnn_jax import network
from pfnn_jax.rig import CMU31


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
