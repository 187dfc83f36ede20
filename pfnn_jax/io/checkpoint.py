"""Atomic, verified training checkpoints (one small module, plain ``.npz``).

``save(dir, step, tree)`` writes ``ckpt_{step:09d}.npz`` (every leaf of the pytree, in
flatten order) and a ``.json`` sidecar with the step and the file's SHA-256, each through
a temporary file and a rename, so a kill at any moment leaves either the previous set or
the new one. ``restore_latest(dir, template)`` returns the newest checkpoint whose hash and
leaf shapes verify, warning about (and skipping) corrupted or partial ones.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import warnings
from pathlib import Path

import jax
import numpy as np

_NAME = re.compile(r"^ckpt_(\d{9})\.npz$")


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def save(directory, step: int, tree, keep: int = 3, extra: dict | None = None):
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    leaves = jax.tree_util.tree_leaves(tree)
    path = d / f"ckpt_{step:09d}.npz"
    tmp = d / f".ckpt_{step:09d}.tmp.npz"
    np.savez(tmp, **{f"leaf{i:05d}": np.asarray(x) for i, x in enumerate(leaves)})
    digest = _sha256(tmp)
    os.replace(tmp, path)
    meta = {"step": step, "sha256": digest, "leaves": len(leaves), **(extra or {})}
    side = d / f"ckpt_{step:09d}.json"
    tmpj = d / f".ckpt_{step:09d}.tmp.json"
    tmpj.write_text(json.dumps(meta))
    os.replace(tmpj, side)
    for old in list_steps(d)[:-keep] if keep > 0 else []:
        for suffix in (".npz", ".json"):
            (d / f"ckpt_{old:09d}{suffix}").unlink(missing_ok=True)
    return path


def list_steps(directory):
    d = Path(directory)
    if not d.exists():
        return []
    return sorted(int(m.group(1)) for p in d.iterdir() if (m := _NAME.match(p.name)))


def restore_latest(directory, template):
    """(step, tree) of the newest valid checkpoint, or (None, None) when there is none."""
    d = Path(directory)
    treedef = jax.tree_util.tree_structure(template)
    shapes = [np.shape(x) for x in jax.tree_util.tree_leaves(template)]
    for step in reversed(list_steps(d)):
        path, side = d / f"ckpt_{step:09d}.npz", d / f"ckpt_{step:09d}.json"
        try:
            meta = json.loads(side.read_text())
            if meta.get("sha256") != _sha256(path):
                raise ValueError("checksum mismatch (corrupted or partial file)")
            with np.load(path) as z:
                leaves = [z[f"leaf{i:05d}"] for i in range(len(shapes))]
            bad = [i for i, (a, s) in enumerate(zip(leaves, shapes, strict=True)) if a.shape != s]
            if bad:
                raise ValueError(f"leaf shapes differ from the model at {bad[:5]}")
        except (OSError, ValueError, KeyError, json.JSONDecodeError) as e:
            warnings.warn(f"checkpoint {path} is unusable ({e}); trying the previous one",
                          stacklevel=2)
            continue
        return step, jax.tree_util.tree_unflatten(treedef, leaves)
    return None, None
