"""Suite ``train``: training steps per second, side by side with eager PyTorch.

Figures (all in one run, interleaved in rounds so that machine noise hits every variant
alike): our jitted scan step with the paper's dropout drawn by threefry (the default)
and by the counter generator (``--model.dropout_rng counter``), the same step without
dropout (to cost the masks), the same step with XLA's default copy insertion (to cost
``compile_options.TRAIN``), the per-sample-weights formulations at batch 32, the GEMM
bound, and when torch is installed the same recipe in eager PyTorch and the peer port's
own formulation (``experiments.bench.torch_ref``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from experiments.bench import torch_ref
from experiments.bench.common import LAYERS, interleaved, pfnn_flops, timeit, unit_normalisation
from experiments.bench.kernels import bench_gemm
from pfnn_jax.base import compile_options
from pfnn_jax.body.rig import CMU31
from pfnn_jax.models import network

# XLA's defaults for the training chunk's options (compile_options.TRAIN: region analysis off)
XLA_DEFAULT_COPIES = {k: False for k in compile_options.TRAIN}


def _ours(cfg, norm, batch, overrides, compiler_options=None, optim=None):
    """Our training chunk on ``batch``, with the trainer's own optimiser (``optim``
    overrides its config: ``{"one_pass": "off"}`` is optax's Adam); ``compiler_options``
    overrides the chunk's own (``compile_options.TRAIN``)."""
    from experiments import trainer

    cfg = trainer.replace(cfg, model=overrides, optim=optim or {})
    opt = trainer.make_optimizer(cfg, 1)
    fn, _ = trainer.make_functions(cfg, opt, norm)
    params = network.init_pfnn(jax.random.PRNGKey(0))
    state = [params, opt.init(params), ()]  # no moving average (train.ema 0)
    xb, yb, pb, steps = batch
    if compiler_options is not None:
        fn = fn.lower(*state, xb, yb, pb, steps, jax.random.PRNGKey(1)).compile(
            compiler_options=compiler_options)

    def call():
        p, o, _, loss, _ = fn(state[0], state[1], (), xb, yb, pb, steps, jax.random.PRNGKey(1))
        loss.block_until_ready()
        state[0], state[1] = p, o

    return call, len(steps)


def _torch_calls(batch_np, b):
    import torch

    x, y, ph = (torch.tensor(v[0]) for v in batch_np)
    params = {k: np.asarray(v) for k, v in network.init_pfnn(jax.random.PRNGKey(0)).items()}
    # the recipe's forward equals ours on the same weights (no dropout)
    want = np.asarray(network.pfnn_forward(params, batch_np[0][0], batch_np[2][0]))
    got = torch_ref.recipe_forward(torch_ref.recipe_params(params), x, ph).detach().numpy()
    err = float(np.max(np.abs(got - want)) / max(np.max(np.abs(want)), 1e-6))
    if err > 1e-4:
        raise AssertionError(f"the eager PyTorch recipe differs from pfnn_forward: {err:.2e}")
    recipe = torch_ref.recipe_step(params)
    peer = torch_ref.peer_step(LAYERS[0], LAYERS[-1], LAYERS[1])
    return {"torch_recipe": (lambda: float(recipe(x, ph, y).detach()), 1),
            "torch_peer": (lambda: float(peer(x, ph, y).detach()), 1)}, err


def suite_train(quick=False):
    """Train samples/s (fwd + bwd + Adam, Holden's loss, dropout) of our jitted scan step,
    side by side with eager PyTorch, against the GEMM-rate bound for the same FLOPs."""
    from experiments import trainer
    from experiments.configs.base import Config

    cfg = Config()
    norm = unit_normalisation(CMU31.layout)
    gemm = {r["batch"]: r for r in bench_gemm((32, 1024), quick)}
    have_torch = torch_ref.available()
    rows = []
    for b in (32, 1024):
        s_steps = (10 if b == 32 else 3) if not quick else (2 if b == 32 else 1)
        rng = np.random.default_rng(0)
        batch_np = (rng.standard_normal((s_steps, b, CMU31.layout.x_dim), dtype=np.float32),
                    rng.standard_normal((s_steps, b, CMU31.layout.y_dim), dtype=np.float32),
                    rng.uniform(0, 2 * np.pi, (s_steps, b)).astype(np.float32))
        batch = (*(jnp.asarray(v) for v in batch_np), jnp.arange(s_steps, dtype=jnp.uint32))
        calls = {"ours": _ours(cfg, norm, batch, {}),
                 "ours_counter": _ours(cfg, norm, batch, {"dropout_rng": "counter"}),
                 "ours_no_dropout": _ours(cfg, norm, batch, {"keep_prob": 1.0}),
                 # optax's Adam (three passes a weight array) instead of the one-pass kernel
                 "ours_optax_adam": _ours(cfg, norm, batch, {}, optim={"one_pass": "off"}),
                 # the same step with XLA's default copy insertion, to cost compile_options.TRAIN
                 "ours_xla_default_copies": _ours(cfg, norm, batch, {}, XLA_DEFAULT_COPIES)}
        row = {"batch": b}
        if have_torch:
            tcalls, row["torch_recipe_max_rel_err"] = _torch_calls(batch_np, b)
            calls.update(tcalls)
        per_round = {}
        sec = interleaved(calls, rounds=2 if quick else 5, block_s=0.1 if quick else 2.0, by_round=per_round)
        ms = {k: v * 1e3 for k, v in sec.items()}
        for k, v in ms.items():
            row[f"{k}_ms"] = v
        row["ours_samples_s"] = b / (ms["ours"] * 1e-3)
        # dropout's share: the step without it over the step with it, paired within each
        # round (adjacent blocks), the median and range over the rounds
        for rng_name, key in (("threefry", "ours"), ("counter", "ours_counter")):
            shares = 1 - np.asarray(per_round["ours_no_dropout"]) / np.asarray(per_round[key])
            row[f"dropout_share_{rng_name}"] = float(np.median(shares))
            row[f"dropout_share_{rng_name}_rounds"] = [float(shares.min()), float(shares.max())]
        row["train_options_speedup"] = ms["ours_xla_default_copies"] / ms["ours"]
        row["one_pass_adam_speedup"] = ms["ours_optax_adam"] / ms["ours"]
        if have_torch:
            for ours in ("ours", "ours_counter"):
                row[f"{ours}_over_peer"] = ms[ours] / ms["torch_peer"]
                row[f"{ours}_over_torch_recipe"] = ms[ours] / ms["torch_recipe"]
        if b == 32 and not quick:  # the per-sample-weights formulations, for the record
            for name in ("blend_weights", "holden_theano"):
                fn, steps = _ours(cfg, norm, batch, {"formulation": name})
                row[f"{name}_ms"] = timeit(fn, min_reps=2, min_time=1.0) / steps * 1e3
                row[f"ours_over_{name}"] = row[f"{name}_ms"] / ms["ours"]
        # fwd + grads of all weights + input grads of layers 1, 2 (none for the input)
        f_first = 2 * b * 4 * LAYERS[0] * LAYERS[1]
        rate = max(gemm[b]["jax_gflops"], gemm[b]["numpy_gflops"],
                   gemm[b].get("torch_gflops", 0.0)) * 1e9
        row["gemm_bound_samples_s"] = b / ((3 * pfnn_flops(b) - f_first) / rate)
        row["share_of_gemm_bound"] = row["ours_samples_s"] / row["gemm_bound_samples_s"]
        rows.append(row)
    b32, b1024 = rows
    summary = {"ms_per_step_b32": b32["ours_ms"], "ms_per_step_b1024": b1024["ours_ms"],
               "paper_epoch_hours_4.35M": 4.35e6 / b32["ours_samples_s"] / 3600,
               "dropout_share_b1024_threefry": b1024["dropout_share_threefry"],
               "dropout_share_b1024_threefry_rounds": b1024["dropout_share_threefry_rounds"],
               "dropout_share_b1024_counter": b1024["dropout_share_counter"],
               "share_of_gemm_bound_b32": b32["share_of_gemm_bound"],
               "share_of_gemm_bound_b1024": b1024["share_of_gemm_bound"],
               "train_options_speedup_b32": b32["train_options_speedup"],
               "train_options_speedup_b1024": b1024["train_options_speedup"],
               "one_pass_adam_speedup_b32": b32["one_pass_adam_speedup"],
               "one_pass_adam_speedup_b1024": b1024["one_pass_adam_speedup"],
               "adam": trainer.optimizer_description(cfg, trainer.make_optimizer(cfg, 1))}
    if have_torch:
        for r in rows:
            for ours in ("ours", "ours_counter"):
                summary[f"{ours}_over_peer_b{r['batch']}"] = r[f"{ours}_over_peer"]
                summary[f"{ours}_over_torch_recipe_b{r['batch']}"] = r[f"{ours}_over_torch_recipe"]
    else:
        summary["torch"] = f"not installed: {torch_ref.INSTALL}"
        print(f"bench train: torch rows skipped (not installed; {torch_ref.INSTALL})")
    return {"gemm": list(gemm.values()), "train": rows, "summary": summary,
            "targets": {"ours_over_peer_b1024": "<= 0.75 (issue 12)",
                        "ours_over_peer_b32": "<= 0.5 (issue 12)",
                        "dropout_share_b1024": "<= 0.10 (issue 12)",
                        "share_of_gemm_bound_b32": ">= 0.4", "share_of_gemm_bound_b1024": ">= 0.6"}}
