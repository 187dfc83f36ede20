"""Training data: the database (a ``build_database`` folder or Holden's ``database.npz``),
its checks and hash, the fixed split of whole clips, the ``data`` sweep's training
subsets, the batches of each step and the pose-noise scale."""

from __future__ import annotations

import hashlib
import json
import sys
import zipfile
from pathlib import Path

import numpy as np

from pfnn_jax.base.errors import InputError, MissingInput
from pfnn_jax.body.rig import CMU31


def default_database(cache: Path, minutes: float, seed: int = 0) -> Path:
    """The embedded default dataset's database, generated and built on first use (and
    again when the cached one is from a build before ``F.npy``, the rows' clip frames)."""
    from data_tools import build_database, synth

    tag = f"synth-m{minutes:g}-s{seed}"
    db = cache / f"{tag}-db"
    if (db / "manifest.json").exists() and (db / "F.npy").exists():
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
        rig = database_rig(path)
        if rig is None:
            check_holden_widths(path, X.shape[1], Y.shape[1])
        if all(p.exists() for p in side.values()):
            norm = {k: np.fromfile(p, "<f4") for k, p in side.items()}
        else:
            from data_tools.database import normalisation

            rig = rig_of_database(path)
            norm = normalisation(X, Y, rig.joint_weights, rig.layout)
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
    """The database's Rig: the folder's ``rig.json``, or for a ``database.npz`` the
    ``rig.json`` beside it (a build_database folder's file); None for Holden's own
    ``database.npz`` (the CMU rig), whose widths must then be the CMU layout's."""
    from pfnn_jax.io.export import load_rig

    db = Path(db)
    return load_rig(db if db.is_dir() else db.parent, default=None)


def rig_of_database(db: Path):
    """The Rig the database's rows were built on: its ``rig.json`` (:func:`database_rig`),
    or Holden's CMU rig for his own ``database.npz``, whose format carries none (the one
    place the trainer says so, as :func:`pfnn_jax.io.export.load_rig` does for his
    network folders)."""
    return database_rig(db) or CMU31


def check_holden_widths(db: Path, x_dim: int, y_dim: int) -> None:
    """A ``database.npz`` with no ``rig.json`` beside it is read as Holden's CMU layout."""
    lay = CMU31.layout
    if (x_dim, y_dim) != (lay.x_dim, lay.y_dim):
        raise DataError(f"--data {db}: no rig.json beside it, so it is read as Holden's CMU database "
                        f"({lay.x_dim} / {lay.y_dim} columns), but it has {x_dim} / {y_dim}; give "
                        "its build_database folder instead")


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


def window_starts(db, train_idx, ranges, length: int) -> np.ndarray:
    """The training rows that start ``length`` consecutive frames of one clip, all of them
    training rows (row r + k is frame F[r] + k of the clip), for ``train.unroll``;
    ``ranges``: the clips' row ranges (:func:`load_database`)."""
    from pfnn_jax.models.matching import next_rows

    db = Path(db)
    if not (db / "F.npy").is_file():
        raise DataError(f"--data {db}: train.unroll needs the rows' clip frames (F.npy); build the "
                        "database again with python -m data_tools.build_database")
    rows = np.sort(np.asarray(train_idx))
    nxt = next_rows(np.load(db / "F.npy", mmap_mode="r"), ranges, rows)
    ok = np.ones(len(rows), bool)
    run = np.arange(len(rows))
    for _ in range(length - 1):  # follow the chain length - 1 times
        ok &= run >= 0
        run = np.where(run >= 0, nxt[np.maximum(run, 0)], -1)
    ok &= run >= 0
    starts = rows[ok]
    if len(starts) == 0:
        raise DataError(f"--data {db}: no {length} consecutive frames of a clip among the training rows "
                        "(train.unroll too long for these clips)")
    return starts


def batch_rows(train_idx, batch_size, seed, steps, p=None):
    """(len(steps), batch) row indices of the given global steps (pure in seed, step).
    An epoch is a permutation of ``train_idx``; with ``p`` (a probability per row of
    ``train_idx``) it is as many rows drawn with replacement by ``p`` instead."""
    n_batches = len(train_idx) // batch_size
    out = np.empty((len(steps), batch_size), np.int64)
    cache = {}
    for k, s in enumerate(steps):
        epoch, b = divmod(int(s), n_batches)
        if epoch not in cache:
            rng = np.random.default_rng([seed, epoch])
            rows = (rng.permutation(train_idx) if p is None
                    else rng.choice(train_idx, size=len(train_idx), replace=True, p=p))
            cache = {epoch: rows}
        out[k] = np.sort(cache[epoch][b * batch_size:(b + 1) * batch_size])
    return out


def style_of_rows(X, rows, layout, chunk: int = 65_536) -> np.ndarray:
    """(len(rows),) the style index of each row (the largest of its style inputs), -1
    where the row has none (all zero); read in chunks from a memory-mapped X."""
    lo, hi = layout.x_style, layout.x_dim
    out = np.full(len(rows), -1, np.int64)
    for a in range(0, len(rows), chunk):
        s = np.asarray(X[np.asarray(rows[a:a + chunk]), lo:hi], np.float32)
        out[a:a + chunk] = np.where(s.max(1) > 0, s.argmax(1), -1)
    return out


def style_balance(X, train_idx, layout) -> np.ndarray:
    """The probability of each row of ``train_idx`` for ``train.balance_styles``: every
    style (and the rows without one, as one more group) drawn equally often, the rows of
    a style uniformly. A layout without styles is a :class:`DataError`."""
    if not layout.n_styles:
        raise DataError("train.balance_styles: the database has no styles (build it with data.styles)")
    style = style_of_rows(X, train_idx, layout)
    _, inverse, counts = np.unique(style, return_inverse=True, return_counts=True)
    p = 1.0 / counts[inverse]
    return p / p.sum()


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
