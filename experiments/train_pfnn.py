"""Train a PFNN: ``python -m experiments.train_pfnn``.

With no ``--data`` the job generates the embedded default dataset
(``data_tools.synth``, 10 minutes of procedural locomotion on Holden's skeleton) into
``--cache`` if it is not there yet, builds its database with ``data_tools.build_database``
(Holden's layout: 342 inputs, 311 outputs, block-wise normalisation) and trains the
full-size PFNN (342-512-512-311, 4 control points) with Holden's loss (MSE on the
normalised outputs + 0.01 * sum mean|W| / 6), Adam and dropout keep 0.7, holding out
whole clips for validation. ``--data`` takes a folder written by
``data_tools.build_database`` or Holden's ``database.npz`` (normalised with the
statistics beside it, or computed from it).

State of this entry point: the train step, data and reproducibility records are real;
presets, checkpoints/resume, the Holden-format export, sweeps and multi-device training
arrive with issue #4. Every run writes ``config.json``, ``run.json`` (versions, devices,
git hash, seed, data manifest hash) and ``metrics.jsonl`` into ``--out``, atomically.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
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

REPO = Path(__file__).resolve().parents[1]


@dataclasses.dataclass(frozen=True)
class Config:
    """Training config; every field can be overridden from the command line."""

    seed: int = 0
    steps: int = 12000
    batch_size: int = 32
    learning_rate: float = 1e-3
    l1_gamma: float = 0.01
    keep_prob: float = 0.7
    hidden: int = 512
    n_control: int = 4
    valid_fraction: float = 0.1
    synth_minutes: float = 10.0
    log_every: int = 250


_TYPES = {"int": int, "float": float}


def _write_json(path: Path, obj):
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


def default_database(cache: Path, minutes: float, seed: int = 0) -> Path:
    """The embedded default dataset's database, generated and built on first use."""
    from data_tools import build_database, synth

    tag = f"synth-m{minutes:g}-s{seed}"
    db = cache / f"{tag}-db"
    if (db / "manifest.json").exists():
        return db
    clips = cache / tag
    if not (clips / "synth.json").exists():
        print(f"generating the default dataset ({minutes:g} min) into {clips} ...", flush=True)
        synth.write_dataset(clips, minutes=minutes, seed=seed)
    print(f"building its database into {db} ...", flush=True)
    build_database.build([str(clips)], db, progress=sys.stderr.isatty())
    return db


def load_database(path: Path):
    """(X, Y, P radians, norm, clip row ranges, manifest hash) from a database folder or
    Holden's ``database.npz``. X/Y are memory-mapped where possible."""
    path = Path(path)
    if path.is_dir():
        man_path = path / "manifest.json"
        if not man_path.exists():
            raise FileNotFoundError(f"--data {path}: no manifest.json (not a build_database folder)")
        man = json.loads(man_path.read_text())
        X = np.load(path / "X.npy", mmap_mode="r")
        Y = np.load(path / "Y.npy", mmap_mode="r")
        P = np.load(path / "P.npy")
        norm = {k: np.fromfile(path / f"{k}.bin", "<f4") for k in ("Xmean", "Xstd", "Ymean", "Ystd")}
        ranges = [tuple(c["row_range"]) for c in man["clips"]]
        digest = hashlib.sha256(man_path.read_bytes()).hexdigest()
    elif path.suffix == ".npz":
        d = np.load(path)
        for k in ("Xun", "Yun", "Pun"):
            if k not in d.files:
                raise KeyError(f"--data {path}: missing array {k!r} "
                               "(Holden's database.npz has Xun, Yun, Pun)")
        X, Y, P = d["Xun"], d["Yun"], d["Pun"]
        from data_tools.database import normalisation
        from data_tools.profile import CMU_HOLDEN
        from pfnn_jax.skeleton import CMU31_NAMES

        side = {k: path.with_name(f"{k}.bin") for k in ("Xmean", "Xstd", "Ymean", "Ystd")}
        if all(p.exists() for p in side.values()):
            norm = {k: np.fromfile(p, "<f4") for k, p in side.items()}
        else:
            norm = normalisation(X, Y, CMU_HOLDEN.weights_for(CMU31_NAMES), 31)
        # no clip boundaries in Holden's file: contiguous blocks of 10% stand in for clips
        n = len(X)
        ranges = [(i * n // 10, (i + 1) * n // 10) for i in range(10)]
        digest = hashlib.sha256(path.read_bytes()[:1 << 20]).hexdigest()
    else:
        raise FileNotFoundError(f"--data {path}: expected a build_database folder or database.npz")
    if X.shape[0] != Y.shape[0] or X.shape[0] != P.shape[0]:
        raise ValueError(f"--data {path}: X {X.shape}, Y {Y.shape}, P {P.shape} row counts differ")
    return X, Y, np.asarray(P, np.float32) * np.float32(2 * np.pi), norm, ranges, digest


def split_by_clip(ranges, fraction, seed):
    """Row indices (train, valid): whole clips held out for validation."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(ranges))
    n_valid = max(1, round(fraction * len(ranges))) if len(ranges) > 1 else 0
    valid_clips = set(order[:n_valid].tolist())
    tr = [np.arange(a, b) for k, (a, b) in enumerate(ranges) if k not in valid_clips]
    va = [np.arange(a, b) for k, (a, b) in enumerate(ranges) if k in valid_clips]
    tr = np.concatenate(tr) if tr else np.zeros(0, int)
    va = np.concatenate(va) if va else tr[-max(1, len(tr) // 10):]
    return tr, va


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


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/default", help="output folder")
    ap.add_argument("--data", default=None, help="build_database folder or Holden's database.npz")
    ap.add_argument("--cache", default=str(REPO / ".cache"), help="where the default dataset lives")
    for f in dataclasses.fields(Config):
        ap.add_argument(f"--{f.name.replace('_', '-')}", type=_TYPES[f.type], default=None,
                        help=f"{f.name} ({f.type}, default {f.default})")
    args = ap.parse_args(argv)
    overrides = {f.name: getattr(args, f.name) for f in dataclasses.fields(Config)
                 if getattr(args, f.name) is not None}
    cfg = Config(**overrides)
    if cfg.steps < 1 or cfg.batch_size < 1 or not (0.0 < cfg.keep_prob <= 1.0) or cfg.hidden < 1:
        ap.error(f"invalid config: steps {cfg.steps}, batch_size {cfg.batch_size}, keep_prob "
                 f"{cfg.keep_prob}, hidden {cfg.hidden} (need >= 1, >= 1, 0 < keep <= 1, >= 1)")
    if not (0.0 < cfg.valid_fraction < 1.0) or cfg.synth_minutes <= 0:
        ap.error(f"invalid config: valid_fraction {cfg.valid_fraction} must be in (0, 1) and "
                 f"synth_minutes {cfg.synth_minutes} > 0")
    return cfg, Path(args.out), args.data, Path(args.cache)


def main(argv=None):
    cfg, out, data, cache = parse_args(sys.argv[1:] if argv is None else argv)
    t_start = time.perf_counter()
    db = Path(data) if data else default_database(cache, cfg.synth_minutes)
    X, Y, P, norm, ranges, digest = load_database(db)
    train_idx, valid_idx = split_by_clip(ranges, cfg.valid_fraction, cfg.seed)
    xm, xs, ym, ys = (jnp.asarray(norm[k]) for k in ("Xmean", "Xstd", "Ymean", "Ystd"))
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / "config.json", {**dataclasses.asdict(cfg), "data": str(db)})
    _write_json(out / "run.json", {**runinfo.collect(), "seed": cfg.seed, "data": str(db),
                                   "data_manifest_sha256": digest, "rows": int(len(X)),
                                   "train_rows": int(len(train_idx)), "valid_rows": int(len(valid_idx))})
    vx = (jnp.asarray(X[valid_idx]) - xm) / xs
    vy = (jnp.asarray(Y[valid_idx]) - ym) / ys
    vp = jnp.asarray(P[valid_idx])
    params = network.init_pfnn(jax.random.PRNGKey(cfg.seed), (X.shape[1], cfg.hidden, cfg.hidden,
                                                               Y.shape[1]), cfg.n_control)
    optimizer = optax.adam(cfg.learning_rate, b1=0.9, b2=0.999, eps=1e-8)
    opt_state = optimizer.init(params)
    train_step, eval_mse = make_train_step(optimizer, cfg)
    rng = np.random.default_rng(cfg.seed)
    key = jax.random.PRNGKey(cfg.seed + 1)
    n_batches = len(train_idx) // cfg.batch_size
    if n_batches == 0:
        raise SystemExit(f"train_pfnn: {len(train_idx)} training rows, fewer than one batch")
    perm = rng.permutation(train_idx)
    metrics_path = out / "metrics.jsonl"
    tmp_metrics = metrics_path.with_name(metrics_path.name + ".tmp")
    v0 = float(eval_mse(params, vx, vp, vy))
    print(f"data {db}: {len(train_idx)} train / {len(valid_idx)} valid rows (held out by clip); "
          f"{cfg.steps} steps of batch {cfg.batch_size}; initial valid MSE {v0:.4f}", flush=True)
    t_train = time.perf_counter()
    v = v0
    with open(tmp_metrics, "w") as mf:
        mf.write(json.dumps({"step": 0, "epoch": 0.0, "valid_mse": v0}) + "\n")
        for step in range(1, cfg.steps + 1):
            b = (step - 1) % n_batches
            if b == 0 and step > 1:
                perm = rng.permutation(train_idx)
            idx = np.sort(perm[b * cfg.batch_size:(b + 1) * cfg.batch_size])
            x = (jnp.asarray(X[idx]) - xm) / xs
            y = (jnp.asarray(Y[idx]) - ym) / ys
            key, sub = jax.random.split(key)
            params, opt_state, loss, mse = train_step(params, opt_state, x, jnp.asarray(P[idx]), y, sub)
            if step % cfg.log_every == 0 or step == cfg.steps:
                loss = float(loss)
                if not np.isfinite(loss):
                    raise FloatingPointError(f"non-finite loss {loss} at step {step} (batch rows "
                                             f"{idx[:8].tolist()}...)")
                v = float(eval_mse(params, vx, vp, vy))
                sps = step * cfg.batch_size / (time.perf_counter() - t_train)
                rec = {"step": step, "epoch": step * cfg.batch_size / len(train_idx),
                       "train_loss": loss, "train_mse": float(mse), "valid_mse": v, "samples_s": sps}
                mf.write(json.dumps(rec) + "\n")
                print(f"step {step:6d}  loss {loss:.4f}  valid {v:.4f}  {sps:,.0f} samples/s",
                      flush=True)
    os.replace(tmp_metrics, metrics_path)
    tmp_cp = out / "control_points.tmp.npz"
    np.savez(tmp_cp, **{k: np.asarray(a) for k, a in params.items()})
    os.replace(tmp_cp, out / "control_points.npz")
    total = time.perf_counter() - t_start
    print(f"done: valid MSE {v0:.4f} -> {v:.4f}; {total:.0f} s in all; wrote {out}/config.json, "
          f"run.json, metrics.jsonl, control_points.npz")
    return {"valid_start": v0, "valid_end": v, "seconds": total}


if __name__ == "__main__":
    main()
