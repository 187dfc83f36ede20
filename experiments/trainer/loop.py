"""The training loop: ``train_and_evaluate(cfg, out)`` (see :mod:`experiments.trainer`)."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from experiments.configs.base import Config, to_dict
from experiments.paths import REPO
from experiments.trainer.data import (
    batch_rows,
    database_rig,
    default_database,
    load_database,
    pose_noise_scale,
    rig_of_database,
    split_by_clip,
    style_balance,
    training_subset,
    window_starts,
)
from experiments.trainer.evaluation import evaluate, valid_mse_in
from experiments.trainer.optim import make_optimizer, optimizer_description, run_steps
from experiments.trainer.runlog import config_differences, plot_loss, read_metrics
from experiments.trainer.steps import make_functions
from pfnn_jax.base import atomic, outputs
from pfnn_jax.base.errors import InputError
from pfnn_jax.io import checkpoint, export
from pfnn_jax.models import baselines
from pfnn_jax.runtime import runinfo


def train_and_evaluate(cfg: Config, out, *, cache=None, progress=None):
    """Train (or resume) into ``out``; returns a summary dict."""
    out = Path(out)
    t_start = time.perf_counter()
    cache = Path(cache) if cache else REPO / ".cache"
    if cfg.data.path:
        db = Path(cfg.data.path)
    elif cfg.preset.startswith("bandai") or cfg.data.source:
        from experiments.data import bandai

        db = bandai.database(cache, cfg.data.source, extend=cfg.data.extend,
                             extend_style=cfg.data.extend_style, styles=cfg.data.styles,
                             gait_from_name=cfg.data.gait_from_name)
    else:
        db = default_database(cache, cfg.data.synth_minutes, cfg.data.synth_seed)
    X, Y, Pr, norm, ranges, digest, groups = load_database(db)
    norm_db = dict(norm)  # the database's own (Holden) normalisation: the common yardstick
    tcfg = cfg.train
    split_seed = tcfg.seed if cfg.data.split_seed < 0 else cfg.data.split_seed
    train_idx, valid_idx = split_by_clip(ranges, cfg.data.valid_fraction, split_seed, groups)
    train_idx = training_subset(db, train_idx, ranges, groups, cfg.data, split_seed)
    if cfg.data.normalisation == "plain":  # AI4Animation: per-dimension mean/std, 0 -> 1
        from data_tools.database import mean_std

        xm_, xs_ = mean_std(X)
        ym_, ys_ = mean_std(Y)
        xs_[~(xs_ > 1e-8)] = 1.0
        ys_[~(ys_ > 1e-8)] = 1.0
        norm = {"Xmean": xm_.astype(np.float32), "Xstd": xs_.astype(np.float32),
                "Ymean": ym_.astype(np.float32), "Ystd": ys_.astype(np.float32)}
    elif cfg.data.normalisation != "holden":
        raise InputError(f"data.normalisation {cfg.data.normalisation!r}: holden or plain")
    n_batches = len(train_idx) // tcfg.batch_size
    if n_batches == 0:
        raise InputError(f"{len(train_idx)} training rows: fewer than one batch of {tcfg.batch_size}")
    total_steps = run_steps(tcfg, n_batches)
    devices = jax.devices()
    n_dev = len(devices)
    if tcfg.batch_size % n_dev:
        raise InputError(f"train.batch_size {tcfg.batch_size} must divide over {n_dev} devices")

    if cfg.model.kind != "matching":
        try:  # the columns the kind reads: a FiLM network needs a styled database
            baselines.condition_indices(cfg.model.kind, rig_of_database(db))
        except ValueError as e:
            raise InputError(f"--model.kind {cfg.model.kind} on {db}: {e}") from None
    data = TrainingData(db, X, Y, Pr, norm, norm_db, digest, train_idx, valid_idx, n_batches,
                        total_steps, ranges)
    if not is_writer():  # several processes: process 0 writes the run folder, the others read it
        return _train_locked(cfg, out, data, t_start, progress)
    outputs.claim(out, "train_pfnn", [db], recognise=lambda p: (p / "config.json").is_file())
    with outputs.FolderLock(out, "train_pfnn"):
        return _train_locked(cfg, out, data, t_start, progress)


@dataclasses.dataclass(frozen=True)
class TrainingData:
    """What a run trains on: the database folder, its rows (X, Y, phase P, memory-mapped),
    the normalisation trained with and the database's own, the data's digest, the
    training and held-out rows, batches per epoch, the run's steps and the clips' row
    ranges."""

    db: Path
    X: np.ndarray
    Y: np.ndarray
    P: np.ndarray
    norm: dict
    norm_db: dict
    digest: str
    train_idx: np.ndarray
    valid_idx: np.ndarray
    n_batches: int
    total_steps: int
    ranges: list


class Diverged(InputError, FloatingPointError):
    """A non-finite loss: the run's settings (most often the learning rate) diverge on
    this data. One line naming the step and the last good checkpoint."""


def _train_locked(cfg, out, data: TrainingData, t_start, progress):
    db, X, Y, Pr, norm, norm_db = data.db, data.X, data.Y, data.P, data.norm, data.norm_db
    digest, train_idx, valid_idx = data.digest, data.train_idx, data.valid_idx
    n_batches, total_steps = data.n_batches, data.total_steps
    tcfg = cfg.train
    devices = jax.devices()
    n_dev = len(devices)
    mesh = jax.make_mesh((n_dev,), ("data",), axis_types=(jax.sharding.AxisType.Auto,))
    rep = NamedSharding(mesh, P())
    shard = NamedSharding(mesh, P(None, "data"))
    ckdir = out / "checkpoints"
    config_path = out / "config.json"
    cfg_dict = {**to_dict(cfg), "resolved_data": str(db)}
    if config_path.exists() and checkpoint.list_steps(ckdir):
        old = json.loads(config_path.read_text())
        diffs = config_differences(old, cfg_dict, defaults=to_dict(Config()))
        if diffs:
            diff = "; ".join(diffs)
            raise InputError(f"{out} holds a run with a different config ({diff}); use another "
                             f"--out (or delete it) to start a new run")
    writer = is_writer()
    say = print if writer else (lambda *a, **k: None)  # one process speaks for all
    if writer:
        atomic.write_json(config_path, cfg_dict)

    sizes = (X.shape[1], cfg.model.hidden, cfg.model.hidden, Y.shape[1])
    rig = database_rig(db)
    if rig is not None:
        rig.check_dims(X.shape[1], Y.shape[1], f"--data {db}")
    if cfg.model.kind == "matching":
        from experiments.trainer.matching_run import build_matching

        return build_matching(cfg, out, data, t_start, say)
    gating_idx = (baselines.condition_indices(cfg.model.kind, rig_of_database(db))
                  or baselines.gating_indices(rig_of_database(db)))  # (the other kinds ignore it)
    params = baselines.init(cfg.model.kind, jax.random.PRNGKey(tcfg.seed), sizes,
                            cfg.model.n_control, cfg.model.n_experts, n_gating_in=len(gating_idx))
    optimizer = make_optimizer(cfg, n_batches)
    if not 0.0 <= tcfg.ema < 1.0:
        raise InputError(f"train.ema {tcfg.ema:g}: a decay in [0, 1) (0: no moving average)")
    opt_state = optimizer.init(params)
    ema = jax.tree_util.tree_map(np.array, params) if tcfg.ema else ()  # the average starts at the init
    step = 0
    metrics = []
    restored_step, state = checkpoint.restore_latest(ckdir, (params, opt_state, ema) if tcfg.ema
                                                     else (params, opt_state))
    if restored_step is not None:
        params, opt_state, *rest = state
        ema = rest[0] if tcfg.ema else ()
        step = restored_step
        if (out / "metrics.jsonl").exists():
            metrics = read_metrics(out, up_to_step=step)
        say(f"resuming from checkpoint at step {step}", flush=True)
    params = jax.device_put(params, rep)
    opt_state = jax.device_put(opt_state, rep)
    ema = jax.device_put(ema, rep)
    shown = (lambda: ema) if tcfg.ema else (lambda: params)  # what validation and the export see
    data_rig = rig_of_database(db)
    layout = data_rig.layout
    noise_scale = pose_noise_scale(X, train_idx, norm, layout, tcfg.pose_noise)
    balance = style_balance(X, train_idx, layout) if tcfg.balance_styles else None
    chunk_fn, eval_fn = make_functions(cfg, optimizer, norm, gating_idx, noise_scale, layout,
                                       data_rig.contact_joints)
    starts = train_idx
    if tcfg.unroll > 1:  # windows of unroll consecutive frames: their first rows
        starts = window_starts(db, train_idx, data.ranges, tcfg.unroll)
        if balance is not None:
            balance = style_balance(X, starts, layout)
    base_key = jax.random.PRNGKey(tcfg.seed + 1)
    info = runinfo.collect()
    base_key = jax.device_put(base_key, rep)
    if writer:
        atomic.write_json(out / "run.json", {**info, "seed": tcfg.seed, "data": str(db),
                                   "data_sha256": digest, "rows": int(len(X)),
                                   "train_rows": int(len(train_idx)),
                                   "valid_rows": int(len(valid_idx)), "total_steps": total_steps,
                                   "steps_per_epoch": n_batches, "devices_used": n_dev,
                                   "optimizer": optimizer_description(cfg, optimizer)})

    def write_metrics():
        if writer:
            atomic.write_text(out / "metrics.jsonl", "".join(json.dumps(m) + "\n" for m in metrics))

    if not metrics:
        metrics.append({"step": 0, "epoch": 0.0,
                        "valid_mse": evaluate(eval_fn, local(shown()), X, Y, Pr, valid_idx,
                                                      tcfg.eval_batch)})
        write_metrics()
    v_first = metrics[0]["valid_mse"]
    tty = sys.stderr.isatty() if progress is None else progress
    bar = None
    if tty and writer:
        from tqdm import tqdm

        bar = tqdm(total=total_steps, initial=step, unit="step", file=sys.stderr)
    say(f"{cfg.preset}: {len(train_idx):,} train / {len(valid_idx):,} valid rows, "
          f"{total_steps:,} steps of batch {tcfg.batch_size} on {n_dev} device(s)", flush=True)
    t_loop, steps_done, last_ckpt = time.perf_counter(), 0, restored_step
    t_before = next((m["train_s"] for m in reversed(metrics) if "train_s" in m), 0.0)  # resumed
    S = tcfg.steps_per_call
    while step < total_steps:
        n = min(S, total_steps - step)
        steps = np.arange(step, step + n)
        rows = batch_rows(starts, tcfg.batch_size, tcfg.seed, steps, balance)
        if tcfg.unroll > 1:
            rows = rows[..., None] + np.arange(tcfg.unroll)
        xb, yb, pb = (global_batch(A, rows, shard) for A in (X, Y, Pr))
        params, opt_state, ema, loss, mse = chunk_fn(params, opt_state, ema, xb, yb, pb,
                                                jax.device_put(steps.astype(np.uint32), rep),
                                                base_key)
        loss = np.asarray(loss)
        if not np.all(np.isfinite(loss)):
            bad = int(np.argmax(~np.isfinite(loss)))
            where = f"checkpoint at step {last_ckpt}" if last_ckpt is not None else "no checkpoint yet"
            raise Diverged(
                f"training diverged: non-finite loss {loss[bad]} at step {step + bad} (batch rows "
                f"{rows[bad][:8].tolist()}...; optim.learning_rate {cfg.optim.learning_rate:g}: try "
                f"a smaller one); last good: {where} in {ckdir}")
        mse = np.asarray(mse)
        step += n
        steps_done += n
        if bar is not None:
            bar.update(n)
            bar.set_postfix(loss=f"{loss[-1]:.4f}")
        log_now = step % tcfg.log_every < n or step == total_steps
        eval_now = step % tcfg.eval_every < n or step == total_steps
        if log_now or eval_now:
            elapsed = time.perf_counter() - t_loop
            sps = steps_done * tcfg.batch_size * tcfg.unroll / elapsed  # rows, since this process began
            rec = {"step": step, "epoch": step / n_batches, "train_loss": float(loss.mean()),
                   "train_mse": float(mse.mean()), "samples_s": sps,
                   "train_s": t_before + elapsed}  # the loop's wall time over every process of the run
            if eval_now:
                rec["valid_mse"] = evaluate(eval_fn, local(shown()), X, Y, Pr, valid_idx,
                                            tcfg.eval_batch)
            metrics.append(rec)
            write_metrics()
            if bar is None:
                eta = (total_steps - step) * tcfg.batch_size * tcfg.unroll / max(sps, 1e-9)
                say(f"step {step:8,d}  loss {rec['train_loss']:.4f}"
                      + (f"  valid {rec['valid_mse']:.4f}" if "valid_mse" in rec else "")
                      + f"  {sps:,.0f} samples/s  eta {eta:,.0f} s", flush=True)
        if step % tcfg.checkpoint_every < n or step == total_steps:
            host_state = jax.device_get((params, opt_state, ema) if tcfg.ema else (params, opt_state))
            # (on every process: may be collective)
            if writer:
                checkpoint.save(ckdir, step, host_state, keep=tcfg.keep_checkpoints)
            last_ckpt = step
    if bar is not None:
        bar.close()
    params_np = {k: np.asarray(v) for k, v in jax.device_get(shown()).items()}
    if writer and cfg.model.kind in ("pfnn", "pfnn_film"):
        export.export_network(out / "export", params_np, norm, interpolation=cfg.model.interpolation,
                              extra={"config": to_dict(cfg), "git": info["git"]["hash"], "step": step},
                              rig=rig)
    elif writer:  # baselines: their parameters and normalisation, no phase table
        with atomic.replacing(out / "export" / "params.npz") as tmp:
            np.savez(tmp, **params_np, **{f"norm_{k}": v for k, v in norm.items()})
    if writer:
        plot_loss(metrics, out / "loss.png")
    v_last = next((m["valid_mse"] for m in reversed(metrics) if "valid_mse" in m), v_first)
    total = time.perf_counter() - t_start
    say(f"done: valid MSE {v_first:.4f} -> {v_last:.4f} after {step:,} steps; {total:.0f} s; "
          f"wrote {out}/ (config.json, run.json, metrics.jsonl, loss.png, checkpoints/, export/)",
          flush=True)
    samples_s = next((m["samples_s"] for m in reversed(metrics) if "samples_s" in m), None)
    v_ref = valid_mse_in(norm_db, cfg, local(shown()), norm, X, Y, Pr, valid_idx, tcfg.eval_batch,
                         gating_idx=gating_idx)
    return {"valid_start": v_first, "valid_end": v_last, "steps": step, "seconds": total,
            "params": params_np, "n_params": baselines.count(params_np), "samples_s": samples_s,
            "valid_mse_holden_norm": v_ref,
            "export_bytes": (sum(f.stat().st_size for f in (out / "export").iterdir())
                             if writer else None)}


def is_writer() -> bool:
    """Whether this process writes the run folder: the only one, or process 0 of several."""
    return jax.process_index() == 0


def local(params):
    """Parameters this process can feed to its own devices: with several processes the
    replicated global arrays become host copies (evaluation runs whole on every process)."""
    return jax.device_get(params) if jax.process_count() > 1 else params


def global_batch(A, rows, sharding):
    """``A[rows]`` (rows (n, batch)) as one array sharded over the batch axis of every
    process's devices; each process reads only the rows of its own shards."""
    shape = (*rows.shape, *A.shape[1:])

    def shard_rows(index):
        r = rows[index[:2]]
        return np.asarray(A[r.reshape(-1)]).reshape(*r.shape, *A.shape[1:])

    if jax.process_count() == 1:
        return jax.device_put(shard_rows((slice(None), slice(None))), sharding)
    return jax.make_array_from_callback(shape, sharding, shard_rows)


def replace(cfg, **sections):
    """``dataclasses.replace`` on nested sections: replace(cfg, train={"max_steps": 10})."""
    kw = {k: dataclasses.replace(getattr(cfg, k), **v) for k, v in sections.items()}
    return dataclasses.replace(cfg, **kw)
