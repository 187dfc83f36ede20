"""Train a PFNN: ``python -m experiments.train_pfnn``.

Current state (foundation milestone): with no ``--data`` the job trains on a small
synthetic regression task (random inputs, targets from a fixed random "teacher" PFNN
at random phases, plus noise) so the whole train step -- Holden's loss (MSE + L1 on the
weight control points / 6), Adam, dropout keep 0.7, the wide-GEMM forward -- runs end
to end and the validation loss visibly falls. The mocap database, presets, checkpoints
and the Holden-format export arrive with the data and training issues (#3, #4).

Every run writes ``config.json``, ``run.json`` (versions, devices, git hash, seed) and
``metrics.jsonl`` into ``--out``, each written atomically (temp file, then rename).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pfnn_jax import network
from pfnn_jax.io import runinfo


@dataclasses.dataclass(frozen=True)
class Config:
    """Toy-task training config (all fields can be overridden from the command line)."""

    seed: int = 0
    steps: int = 1500
    batch_size: int = 32
    learning_rate: float = 1e-3
    l1_gamma: float = 0.01
    keep_prob: float = 0.7
    hidden: int = 512
    n_control: int = 4
    n_train: int = 16384
    n_valid: int = 2048
    noise: float = 0.05
    log_every: int = 100


def make_toy_data(cfg: Config):
    """Inputs x ~ N(0, 1) (342), phases U[0, 2 pi), targets from a random teacher PFNN."""
    key = jax.random.PRNGKey(cfg.seed + 1000)
    k_teacher, k_x, k_p, k_n = jax.random.split(key, 4)
    sizes = (342, 64, 64, 311)
    teacher = network.init_pfnn(k_teacher, sizes, cfg.n_control)
    teacher = jax.tree_util.tree_map(lambda w: w * 8.0, teacher)  # a stronger signal
    n = cfg.n_train + cfg.n_valid
    x = jax.random.normal(k_x, (n, 342))
    ph = jax.random.uniform(k_p, (n,), maxval=2 * np.pi)
    y = network.pfnn_forward(teacher, x, ph)
    y = (y - y.mean(0)) / (y.std(0) + 1e-6)
    y = y + cfg.noise * jax.random.normal(k_n, y.shape)
    split = cfg.n_train
    return (np.asarray(x[:split]), np.asarray(ph[:split]), np.asarray(y[:split])), (
        np.asarray(x[split:]), np.asarray(ph[split:]), np.asarray(y[split:]))


def make_train_step(optimizer, cfg: Config):
    def loss_fn(params, x, ph, y, key):
        pred = network.pfnn_forward(params, x, ph, dropout_key=key, keep_prob=cfg.keep_prob)
        mse = jnp.mean((pred - y) ** 2)
        return mse + network.l1_regulariser(params, cfg.l1_gamma), mse

    @jax.jit
    def train_step(params, opt_state, x, ph, y, key):
        (loss, mse), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, x, ph, y, key)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss, mse

    @jax.jit
    def eval_mse(params, x, ph, y):
        return jnp.mean((network.pfnn_forward(params, x, ph) - y) ** 2)

    return train_step, eval_mse


def _write_json(path: Path, obj):
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


_TYPES = {"int": int, "float": float}


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/toy", help="output folder")
    ap.add_argument("--data", default=None, help="(arrives with issue #4) database folder")
    for f in dataclasses.fields(Config):
        ap.add_argument(f"--{f.name.replace('_', '-')}", type=_TYPES[f.type], default=None,
                        help=f"{f.name} ({f.type}, default {f.default})")
    args = ap.parse_args(argv)
    if args.data is not None:
        ap.error("--data: training on a mocap database arrives with issue #4 (not yet on main)")
    overrides = {}
    for f in dataclasses.fields(Config):
        v = getattr(args, f.name)
        if v is not None:
            overrides[f.name] = v
    cfg = Config(**overrides)
    if cfg.steps < 1 or cfg.batch_size < 1 or not (0.0 < cfg.keep_prob <= 1.0):
        ap.error(f"invalid config: steps {cfg.steps}, batch_size {cfg.batch_size}, "
                 f"keep_prob {cfg.keep_prob} (need steps >= 1, batch >= 1, 0 < keep <= 1)")
    return cfg, Path(args.out)


def main(argv=None):
    cfg, out = parse_args(sys.argv[1:] if argv is None else argv)
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / "config.json", dataclasses.asdict(cfg))
    _write_json(out / "run.json", {**runinfo.collect(), "seed": cfg.seed, "task": "toy"})
    (tx, tp, ty), (vx, vp, vy) = make_toy_data(cfg)
    params = network.init_pfnn(jax.random.PRNGKey(cfg.seed), (342, cfg.hidden, cfg.hidden, 311),
                               cfg.n_control)
    optimizer = optax.adam(cfg.learning_rate, b1=0.9, b2=0.999, eps=1e-8)
    opt_state = optimizer.init(params)
    train_step, eval_mse = make_train_step(optimizer, cfg)
    rng = np.random.default_rng(cfg.seed)
    key = jax.random.PRNGKey(cfg.seed + 1)
    n_batches = len(tx) // cfg.batch_size
    perm = rng.permutation(len(tx))
    metrics_path = out / "metrics.jsonl"
    tmp_metrics = metrics_path.with_name(metrics_path.name + ".tmp")
    v0 = float(eval_mse(params, vx, vp, vy))
    print(f"toy PFNN task: {len(tx)} train / {len(vx)} valid samples, {cfg.steps} steps of "
          f"batch {cfg.batch_size}; initial valid MSE {v0:.4f}", flush=True)
    t_start = time.perf_counter()
    with open(tmp_metrics, "w") as mf:
        mf.write(json.dumps({"step": 0, "valid_mse": v0}) + "\n")
        for step in range(1, cfg.steps + 1):
            b = (step - 1) % n_batches
            if b == 0 and step > 1:
                perm = rng.permutation(len(tx))
            idx = perm[b * cfg.batch_size:(b + 1) * cfg.batch_size]
            key, sub = jax.random.split(key)
            params, opt_state, loss, mse = train_step(params, opt_state, tx[idx], tp[idx], ty[idx], sub)
            if step % cfg.log_every == 0 or step == cfg.steps:
                loss = float(loss)
                if not np.isfinite(loss):
                    raise FloatingPointError(f"non-finite loss {loss} at step {step}")
                v = float(eval_mse(params, vx, vp, vy))
                sps = step * cfg.batch_size / (time.perf_counter() - t_start)
                rec = {"step": step, "epoch": (step * cfg.batch_size) / len(tx),
                       "train_loss": loss, "train_mse": float(mse), "valid_mse": v,
                       "samples_s": sps}
                mf.write(json.dumps(rec) + "\n")
                print(f"step {step:6d}  loss {loss:.4f}  valid {v:.4f}  {sps:,.0f} samples/s",
                      flush=True)
    os.replace(tmp_metrics, metrics_path)
    print(f"done: valid MSE {v0:.4f} -> {v:.4f} in {time.perf_counter() - t_start:.1f} s; "
          f"wrote {out}/config.json, run.json, metrics.jsonl")
    return {"valid_start": v0, "valid_end": v}


if __name__ == "__main__":
    main()
