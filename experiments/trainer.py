"""``train_and_evaluate(cfg, out)``: the PFNN training loop behind ``experiments.train_pfnn``.

* Data: a ``build_database`` folder (memory-mapped ``X.npy``/``Y.npy``) or Holden's
  ``database.npz``; whole clips are held out for validation. Each epoch is a seeded
  permutation of the training rows (``default_rng([seed, epoch])``) cut into fixed-size
  batches (the partial last batch is dropped, as Holden did); the batches of a step are a
  pure function of (seed, step), and so are the dropout keys (``fold_in(key, step)``), so
  a resumed run repeats an uninterrupted one bit for bit.
* Step: one jitted ``lax.scan`` over ``steps_per_call`` train steps (forward with the wide
  GEMM, Holden's loss, Adam), parameters and optimiser state donated; batches are gathered
  on the host from the memory-mapped arrays, normalised on the device, and sharded over a
  ``("data",)`` mesh of all devices (parameters replicated).
* Checkpoints every ``checkpoint_every`` steps (atomic, verified); a rerun of the same
  command resumes from the newest valid one. A non-finite loss stops the run naming the
  step, the batch rows and the last good checkpoint, leaving everything written intact.
* Outputs in ``out``: config.json, run.json, metrics.jsonl, loss.png, checkpoints/,
  export/ (Holden's 50-phase format + control_points.npz + manifest.json).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys
import time
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from experiments.configs.base import Config, to_dict
from pfnn_jax import baselines, network
from pfnn_jax.io import atomic, checkpoint, export, outputs, runinfo
from pfnn_jax.io.errors import InputError, MissingInput
from pfnn_jax.rig import CMU31

REPO = Path(__file__).resolve().parents[1]


# --- data ---------------------------------------------------------------------------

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


class DataError(InputError):
    """A training database that cannot be used (one line naming the file and the reason)."""


def _load_npy(path: Path):
    if not path.is_file():
        raise DataError(f"{path}: missing (a build_database folder holds X.npy, Y.npy, P.npy)")
    try:
        return np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise DataError(f"{path}: unreadable or truncated array ({e})") from None


def load_database(path: Path):
    """(X, Y, P radians, norm, clip row ranges, data hash, clip groups) from a database
    folder or Holden's ``database.npz``; X and Y are memory-mapped where possible. A missing
    or malformed file is a :class:`DataError` naming it; the rows are checked for NaN / inf
    and hashed in one pass (:func:`scan_rows`)."""
    path = Path(path)
    if not path.exists():
        raise MissingInput(f"--data {path}: no such file or folder")
    if path.is_dir():
        man_path = path / "manifest.json"
        if not man_path.exists():
            raise MissingInput(f"--data {path}: no manifest.json (not a build_database folder)")
        try:
            man = json.loads(man_path.read_text())
            ranges = [tuple(int(v) for v in c["row_range"]) for c in man["clips"]]
            groups = [c.get("path", k) for k, c in enumerate(man["clips"])]
        except (ValueError, KeyError, TypeError) as e:
            raise DataError(f"{man_path}: malformed manifest ({type(e).__name__}: {e})") from None
        X, Y = _load_npy(path / "X.npy"), _load_npy(path / "Y.npy")
        Pc = np.asarray(_load_npy(path / "P.npy"))
        norm = {}
        for k, ref in (("Xmean", X), ("Xstd", X), ("Ymean", Y), ("Ystd", Y)):
            f = path / f"{k}.bin"
            if not f.is_file():
                raise DataError(f"{f}: missing (the database's normalisation)")
            norm[k] = np.fromfile(f, "<f4")
            if ref.ndim != 2 or norm[k].shape != (ref.shape[1],):
                raise DataError(f"{f}: {norm[k].size} values, but the rows have {ref.shape[1:]} columns")
        if ranges and (min(a for a, _ in ranges) < 0 or max(b for _, b in ranges) > len(X)):
            raise DataError(f"{man_path}: clip row ranges reach past the {len(X)} rows of X.npy")
    elif path.suffix == ".npz":
        try:
            d = np.load(path, mmap_mode="r", allow_pickle=False)
            for k in ("Xun", "Yun", "Pun"):
                if k not in d.files:
                    raise DataError(f"--data {path}: missing array {k!r} "
                                   "(Holden's database.npz has Xun, Yun, Pun)")
            X, Y, Pc = d["Xun"], d["Yun"], d["Pun"]
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
            raise DataError(f"{path}: unreadable ({type(e).__name__}: {e})") from None
        side = {k: path.with_name(f"{k}.bin") for k in ("Xmean", "Xstd", "Ymean", "Ystd")}
        if all(p.exists() for p in side.values()):
            norm = {k: np.fromfile(p, "<f4") for k, p in side.items()}
        else:
            from data_tools.database import normalisation

            norm = normalisation(X, Y, CMU31.joint_weights, CMU31.layout)
        n = len(X)  # no clip boundaries in Holden's file: 10 contiguous blocks stand in
        ranges = [(i * n // 10, (i + 1) * n // 10) for i in range(10)]
        groups = None
    else:
        raise MissingInput(f"--data {path}: expected a build_database folder or database.npz")
    if not (X.shape[0] == Y.shape[0] == Pc.shape[0]):
        raise DataError(f"--data {path}: X {X.shape}, Y {Y.shape}, P {Pc.shape} row counts differ")
    digest = scan_rows(path, X, Y, Pc)
    return X, Y, np.asarray(Pc, np.float32) * np.float32(2 * np.pi), norm, ranges, digest, groups


def scan_rows(path, X, Y, P, chunk: int = 65_536) -> str:
    """SHA-256 of the rows actually read (X, Y, P bytes), checking on the way that every
    value is finite: a NaN / inf is a :class:`DataError` naming the array, row and column."""
    h = hashlib.sha256(f"{X.shape}{Y.shape}{P.shape}".encode())
    for i in range(0, len(X), chunk):
        for name, a in (("X", X), ("Y", Y), ("P", P)):
            block = np.asarray(a[i:i + chunk])
            ok = np.isfinite(block)
            if not ok.all():
                r, *c = np.argwhere(~ok)[0]
                col = f", column {c[0]}" if c else ""
                raise DataError(f"--data {path}: {name} row {i + r}{col} is {block[(r, *c)]} "
                                "(not finite); rebuild the database or drop that clip")
            h.update(np.ascontiguousarray(block).tobytes())
    return h.hexdigest()


def database_rig(db: Path):
    """The database's Rig (``rig.json``), or None (Holden's database.npz: the CMU rig)."""
    from pfnn_jax.rig import Rig

    p = Path(db) / "rig.json"
    return Rig.load(p) if Path(db).is_dir() and p.exists() else None


def split_by_clip(ranges, fraction, seed, groups=None):
    """Row indices (train, valid), whole clips held out for validation. ``groups`` (one
    key per range, e.g. the clip's file) keeps a clip and its mirror on one side."""
    groups = list(range(len(ranges))) if groups is None else list(groups)
    keys = sorted(set(groups), key=str)
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(keys))
    n_valid = max(1, round(fraction * len(keys))) if len(keys) > 1 else 0
    held = {keys[i] for i in order[:n_valid].tolist()}
    valid = {k for k, g in enumerate(groups) if g in held}
    tr = [np.arange(a, b) for k, (a, b) in enumerate(ranges) if k not in valid]
    va = [np.arange(a, b) for k, (a, b) in enumerate(ranges) if k in valid]
    tr = np.concatenate(tr) if tr else np.zeros(0, np.int64)
    va = np.concatenate(va) if va else tr[-max(1, len(tr) // 10):]
    return tr, va


def training_subset(db, train_idx, ranges, groups, dcfg, seed):
    """The training rows kept by ``data.mirrored`` / ``data.extended`` /
    ``data.clip_fraction`` (the ``data`` sweep); validation rows are never touched, so every
    variant is judged on the same held-out clips. ``clip_fraction`` keeps that share of the
    training clip groups (a clip and its mirror together) in one fixed order per ``seed``,
    so a smaller share is a subset of a larger one."""
    if dcfg.mirrored and dcfg.extended and dcfg.clip_fraction >= 1.0:
        return train_idx
    db = Path(db)
    man_path = db / "manifest.json"
    if not man_path.is_file():
        raise DataError(f"--data {db}: data.mirrored / data.extended / data.clip_fraction need a "
                        "build_database folder (its manifest says which rows are which)")
    clips = json.loads(man_path.read_text())["clips"]
    n = max((b for _, b in ranges), default=0)
    keep = np.ones(n, bool)
    if not dcfg.mirrored:
        for c in clips:
            if c.get("mirror"):
                keep[c["row_range"][0]:c["row_range"][1]] = False
    if not dcfg.extended:
        e_path = db / "E.npy"
        if not e_path.is_file():
            raise DataError(f"{e_path}: missing (a database built before per-row extended flags); "
                            "rebuild it with python -m data_tools.build_database")
        ext = np.load(e_path, allow_pickle=False)
        if ext.shape != (n,):
            raise DataError(f"{e_path}: {ext.shape} flags for {n} rows")
        keep &= ~ext.astype(bool)
    if dcfg.clip_fraction < 1.0:
        groups = list(range(len(ranges))) if groups is None else list(groups)
        in_train = np.zeros(n, bool)
        in_train[train_idx] = True
        keys = sorted({g for g, (a, b) in zip(groups, ranges, strict=True) if b > a and in_train[a]}, key=str)
        order = np.random.default_rng([seed, 1]).permutation(len(keys))
        chosen = {keys[i] for i in order[:max(1, round(dcfg.clip_fraction * len(keys)))].tolist()}
        for g, (a, b) in zip(groups, ranges, strict=True):
            if g not in chosen:
                keep[a:b] = False
    return train_idx[keep[train_idx]]


def batch_rows(train_idx, batch_size, seed, steps):
    """(len(steps), batch) row indices of the given global steps (pure in seed, step)."""
    n_batches = len(train_idx) // batch_size
    out = np.empty((len(steps), batch_size), np.int64)
    cache = {}
    for k, s in enumerate(steps):
        epoch, b = divmod(int(s), n_batches)
        if epoch not in cache:
            cache = {epoch: np.random.default_rng([seed, epoch]).permutation(train_idx)}
        out[k] = np.sort(cache[epoch][b * batch_size:(b + 1) * batch_size])
    return out


# --- model and optimiser ------------------------------------------------------------

def make_optimizer(cfg: Config, steps_per_epoch: int):
    o = cfg.optim
    if o.name == "adam":
        return optax.adam(o.learning_rate, b1=o.b1, b2=o.b2, eps=o.eps)
    if o.name == "adamw_restarts":
        # AI4Animation's AdamWR: cosine warm restarts every Te epochs (x Tmult), weight decay
        # normalised by sqrt(batches * Te)
        periods, t, te = [], 0, o.restart_period
        while t < 10_000:
            periods.append(te * steps_per_epoch)
            t += te
            te *= o.restart_mult
        sched = optax.join_schedules(
            [optax.cosine_decay_schedule(o.learning_rate, p, alpha=0.024) for p in periods],
            list(np.cumsum(periods)[:-1]))
        wd = o.weight_decay / math.sqrt(steps_per_epoch * o.restart_period)
        return optax.adamw(sched, b1=o.b1, b2=o.b2, eps=o.eps, weight_decay=wd)
    raise InputError(f"optim.name: unknown optimiser {o.name!r} (adam or adamw_restarts)")


def pose_noise_scale(X, train_idx, norm, layout, sigma, max_rows=100_000, seed=0):
    """Per-input std of ``train.pose_noise`` in normalised units: ``sigma`` x each joint
    position / velocity feature's std over (a sample of) the training rows, 0 elsewhere."""
    scale = np.zeros(X.shape[1], np.float32)
    if sigma <= 0:
        return scale
    rows = np.sort(np.random.default_rng(seed).choice(
        train_idx, min(max_rows, len(train_idx)), replace=False))
    lo, hi = layout.x_joint_pos, layout.x_terrain
    feat_std = np.asarray(X[rows][:, lo:hi], np.float64).std(0)
    scale[lo:hi] = sigma * feat_std / np.asarray(norm["Xstd"][lo:hi], np.float64)
    return scale


def make_functions(cfg: Config, optimizer, norm, gating_idx=None, noise_scale=None):
    """The jitted training chunk and evaluation. ``noise_scale`` (x_dim,): std of the
    Gaussian noise added to the normalised inputs in training (``pose_noise_scale``)."""
    xm, xs, ym, ys = (jnp.asarray(norm[k]) for k in ("Xmean", "Xstd", "Ymean", "Ystd"))
    m = cfg.model
    noisy = noise_scale is not None and bool(np.any(np.asarray(noise_scale) > 0))
    nscale = jnp.asarray(noise_scale, jnp.float32) if noisy else None

    def loss_fn(params, x, ph, y, key):
        pred = baselines.forward(m.kind, params, x, ph, dropout_key=key, keep_prob=m.keep_prob,
                                 interpolation=m.interpolation, formulation=m.formulation,
                                 gating_idx=gating_idx)
        mse = jnp.mean((pred - y) ** 2)
        return mse + network.l1_regulariser(params, cfg.loss.l1_gamma), mse

    def chunk(params, opt_state, xs_, ys_, ps_, steps, base_key):
        def body(carry, inp):
            params, opt_state = carry
            x, y, ph, step = inp
            x = (x - xm) / xs
            y = (y - ym) / ys
            key = jax.random.fold_in(base_key, step)
            if noisy:  # its own stream: the dropout keys stay those of a run without noise
                nkey = jax.random.fold_in(jax.random.fold_in(base_key, 0x6E6F6973), step)
                x = x + nscale * jax.random.normal(nkey, x.shape, x.dtype)
            (loss, mse), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, x, ph, y, key)
            updates, opt_state = optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), (loss, mse)

        (params, opt_state), (loss, mse) = jax.lax.scan(body, (params, opt_state),
                                                        (xs_, ys_, ps_, steps))
        return params, opt_state, loss, mse

    chunk_fn = jax.jit(chunk, donate_argnums=(0, 1))

    @jax.jit
    def eval_fn(params, x, ph, y):
        pred = baselines.forward(m.kind, params, (x - xm) / xs, ph, interpolation=m.interpolation,
                                 gating_idx=gating_idx)
        return jnp.sum(jnp.mean(((pred - (y - ym) / ys)) ** 2, axis=-1))

    return chunk_fn, eval_fn


def evaluate(eval_fn, params, X, Y, Pr, idx, batch=4096):
    total = 0.0
    for i in range(0, len(idx), batch):
        j = idx[i:i + batch]
        total += float(eval_fn(params, jnp.asarray(X[j]), jnp.asarray(Pr[j]), jnp.asarray(Y[j])))
    return total / max(len(idx), 1)


def valid_mse_in(ref, cfg, params, norm, X, Y, Pr, idx, batch=4096, gating_idx=None):
    """Validation MSE measured with the normalisation ``ref`` (so runs trained with
    different normalisations compare on one scale)."""
    xm, xs, ym, ys = (jnp.asarray(norm[k]) for k in ("Xmean", "Xstd", "Ymean", "Ystd"))
    rm, rs = jnp.asarray(ref["Ymean"]), jnp.asarray(ref["Ystd"])
    m = cfg.model

    @jax.jit
    def f(params, x, ph, y):
        pred = baselines.forward(m.kind, params, (x - xm) / xs, ph, interpolation=m.interpolation,
                                 gating_idx=gating_idx)
        return jnp.sum(jnp.mean(((pred * ys + ym - rm) / rs - (y - rm) / rs) ** 2, -1))

    total = 0.0
    for i in range(0, len(idx), batch):
        j = idx[i:i + batch]
        total += float(f(params, jnp.asarray(X[j]), jnp.asarray(Pr[j]), jnp.asarray(Y[j])))
    return total / max(len(idx), 1)


def plot_loss(metrics, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    tr = [(m["step"], m["train_mse"]) for m in metrics if "train_mse" in m]
    va = [(m["step"], m["valid_mse"]) for m in metrics if "valid_mse" in m]
    fig, ax = plt.subplots(figsize=(7, 4))
    if tr:
        ax.plot(*zip(*tr, strict=True), label="train MSE (with dropout)", alpha=0.7)
    if va:
        ax.plot(*zip(*va, strict=True), "o-", label="validation MSE")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("MSE on normalised outputs")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic.replacing(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
    return path


# --- the loop -------------------------------------------------------------------------

def train_and_evaluate(cfg: Config, out, *, cache=None, progress=None):
    """Train (or resume) into ``out``; returns a summary dict."""
    out = Path(out)
    t_start = time.perf_counter()
    cache = Path(cache) if cache else REPO / ".cache"
    if cfg.data.path:
        db = Path(cfg.data.path)
    elif cfg.preset == "bandai" or cfg.data.source:
        from experiments.data import bandai

        db = bandai.database(cache, cfg.data.source, extend=cfg.data.extend,
                             extend_style=cfg.data.extend_style)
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
    total_steps = int(tcfg.epochs * n_batches)
    if tcfg.max_steps > 0:
        total_steps = min(total_steps, tcfg.max_steps)
    devices = jax.devices()
    n_dev = len(devices)
    if tcfg.batch_size % n_dev:
        raise InputError(f"train.batch_size {tcfg.batch_size} must divide over {n_dev} devices")

    outputs.claim(out, "train_pfnn", [db], recognise=lambda p: (p / "config.json").is_file())
    with outputs.FolderLock(out, "train_pfnn"):
        return _train_locked(cfg, out, db, X, Y, Pr, norm, norm_db, ranges, digest, train_idx,
                             valid_idx, n_batches, total_steps, t_start, progress)


def config_differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    """The dotted keys whose values differ between two config dicts."""
    diffs = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "<absent>"), new.get(k, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += config_differences(a, b, f"{prefix}{k}.")
        elif a != b:
            diffs.append(f"{prefix}{k} {a!r} -> {b!r}")
    return diffs


def _train_locked(cfg, out, db, X, Y, Pr, norm, norm_db, ranges, digest, train_idx, valid_idx,
                  n_batches, total_steps, t_start, progress):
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
        if old != cfg_dict:
            diff = "; ".join(config_differences(old, cfg_dict))
            raise InputError(f"{out} holds a run with a different config ({diff}); use another "
                             f"--out (or delete it) to start a new run")
    atomic.write_json(config_path, cfg_dict)

    sizes = (X.shape[1], cfg.model.hidden, cfg.model.hidden, Y.shape[1])
    rig = database_rig(db)
    if rig is not None:
        rig.check_dims(X.shape[1], Y.shape[1], f"--data {db}")
    gating_idx = baselines.gating_indices(rig)
    params = baselines.init(cfg.model.kind, jax.random.PRNGKey(tcfg.seed), sizes,
                            cfg.model.n_control, cfg.model.n_experts, n_gating_in=len(gating_idx))
    optimizer = make_optimizer(cfg, n_batches)
    opt_state = optimizer.init(params)
    step = 0
    metrics = []
    restored_step, state = checkpoint.restore_latest(ckdir, (params, opt_state))
    if restored_step is not None:
        params, opt_state = state
        step = restored_step
        mpath = out / "metrics.jsonl"
        if mpath.exists():
            metrics = [json.loads(x) for x in mpath.read_text().splitlines() if x.strip()]
            metrics = [m for m in metrics if m["step"] <= step]
        print(f"resuming from checkpoint at step {step}", flush=True)
    params = jax.device_put(params, rep)
    opt_state = jax.device_put(opt_state, rep)
    layout = rig.layout if rig is not None else CMU31.layout
    noise_scale = pose_noise_scale(X, train_idx, norm, layout, tcfg.pose_noise)
    chunk_fn, eval_fn = make_functions(cfg, optimizer, norm, gating_idx, noise_scale)
    base_key = jax.random.PRNGKey(tcfg.seed + 1)
    info = runinfo.collect()
    atomic.write_json(out / "run.json", {**info, "seed": tcfg.seed, "data": str(db),
                                   "data_sha256": digest, "rows": int(len(X)),
                                   "train_rows": int(len(train_idx)),
                                   "valid_rows": int(len(valid_idx)), "total_steps": total_steps,
                                   "steps_per_epoch": n_batches, "devices_used": n_dev})

    def write_metrics():
        atomic.write_text(out / "metrics.jsonl", "".join(json.dumps(m) + "\n" for m in metrics))

    if not metrics:
        metrics.append({"step": 0, "epoch": 0.0,
                        "valid_mse": evaluate(eval_fn, params, X, Y, Pr, valid_idx)})
        write_metrics()
    v_first = metrics[0]["valid_mse"]
    tty = sys.stderr.isatty() if progress is None else progress
    bar = None
    if tty:
        from tqdm import tqdm

        bar = tqdm(total=total_steps, initial=step, unit="step", file=sys.stderr)
    print(f"{cfg.preset}: {len(train_idx):,} train / {len(valid_idx):,} valid rows, "
          f"{total_steps:,} steps of batch {tcfg.batch_size} on {n_dev} device(s)", flush=True)
    t_loop, steps_done, last_ckpt = time.perf_counter(), 0, restored_step
    S = tcfg.steps_per_call
    while step < total_steps:
        n = min(S, total_steps - step)
        steps = np.arange(step, step + n)
        rows = batch_rows(train_idx, tcfg.batch_size, tcfg.seed, steps)
        flat = rows.reshape(-1)
        xb = jax.device_put(np.asarray(X[flat]).reshape(n, tcfg.batch_size, -1), shard)
        yb = jax.device_put(np.asarray(Y[flat]).reshape(n, tcfg.batch_size, -1), shard)
        pb = jax.device_put(Pr[flat].reshape(n, tcfg.batch_size), shard)
        params, opt_state, loss, mse = chunk_fn(params, opt_state, xb, yb, pb,
                                                jnp.asarray(steps, jnp.uint32), base_key)
        loss = np.asarray(loss)
        if not np.all(np.isfinite(loss)):
            bad = int(np.argmax(~np.isfinite(loss)))
            where = f"checkpoint at step {last_ckpt}" if last_ckpt is not None else "no checkpoint yet"
            raise FloatingPointError(
                f"non-finite loss {loss[bad]} at step {step + bad} (batch rows "
                f"{rows[bad][:8].tolist()}...); last good: {where} in {ckdir}")
        mse = np.asarray(mse)
        step += n
        steps_done += n
        if bar is not None:
            bar.update(n)
            bar.set_postfix(loss=f"{loss[-1]:.4f}")
        log_now = step % tcfg.log_every < n or step == total_steps
        eval_now = step % tcfg.eval_every < n or step == total_steps
        if log_now or eval_now:
            sps = steps_done * tcfg.batch_size / (time.perf_counter() - t_loop)
            rec = {"step": step, "epoch": step / n_batches, "train_loss": float(loss.mean()),
                   "train_mse": float(mse.mean()), "samples_s": sps}
            if eval_now:
                rec["valid_mse"] = evaluate(eval_fn, params, X, Y, Pr, valid_idx)
            metrics.append(rec)
            write_metrics()
            if bar is None:
                eta = (total_steps - step) * tcfg.batch_size / max(sps, 1e-9)
                print(f"step {step:8,d}  loss {rec['train_loss']:.4f}"
                      + (f"  valid {rec['valid_mse']:.4f}" if "valid_mse" in rec else "")
                      + f"  {sps:,.0f} samples/s  eta {eta:,.0f} s", flush=True)
        if step % tcfg.checkpoint_every < n or step == total_steps:
            checkpoint.save(ckdir, step, jax.device_get((params, opt_state)),
                            keep=tcfg.keep_checkpoints)
            last_ckpt = step
    if bar is not None:
        bar.close()
    params_np = {k: np.asarray(v) for k, v in jax.device_get(params).items()}
    if cfg.model.kind == "pfnn":
        export.export_network(out / "export", params_np, norm, interpolation=cfg.model.interpolation,
                              extra={"config": to_dict(cfg), "git": info["git"]["hash"], "step": step},
                              rig=rig)
    else:  # baselines: their parameters and normalisation, no phase table
        with atomic.replacing(out / "export" / "params.npz") as tmp:
            np.savez(tmp, **params_np, **{f"norm_{k}": v for k, v in norm.items()})
    plot_loss(metrics, out / "loss.png")
    v_last = next((m["valid_mse"] for m in reversed(metrics) if "valid_mse" in m), v_first)
    total = time.perf_counter() - t_start
    print(f"done: valid MSE {v_first:.4f} -> {v_last:.4f} after {step:,} steps; {total:.0f} s; "
          f"wrote {out}/ (config.json, run.json, metrics.jsonl, loss.png, checkpoints/, export/)",
          flush=True)
    samples_s = next((m["samples_s"] for m in reversed(metrics) if "samples_s" in m), None)
    v_ref = valid_mse_in(norm_db, cfg, params, norm, X, Y, Pr, valid_idx, gating_idx=gating_idx)
    return {"valid_start": v_first, "valid_end": v_last, "steps": step, "seconds": total,
            "params": params_np, "n_params": baselines.count(params_np), "samples_s": samples_s,
            "valid_mse_holden_norm": v_ref,
            "export_bytes": sum(f.stat().st_size for f in (out / "export").iterdir())}


def replace(cfg, **sections):
    """``dataclasses.replace`` on nested sections: replace(cfg, train={"max_steps": 10})."""
    kw = {k: dataclasses.replace(getattr(cfg, k), **v) for k, v in sections.items()}
    return dataclasses.replace(cfg, **kw)
