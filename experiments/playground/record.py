"""What a driven character did, kept frame by frame and written as ``play`` writes a run:
``motion.bvh`` (importable in Blender, replayable), ``trace.npz`` (``root_pos``,
``facing``, ``phase``, ``contacts``, ``gpos``, ``target_vel``) and ``metrics.json`` (the
same metrics as ``play``'s, :func:`pfnn_jax.metrics.summarize`), into a folder that
appears whole or not at all (:func:`pfnn_jax.io.outputs.staged`)."""

from __future__ import annotations

import collections
import json
import time
from pathlib import Path

import numpy as np

from pfnn_jax import metrics
from pfnn_jax.io import atomic, bvh, outputs, runinfo

MAX_FRAMES = 36_000  # ten minutes at 60 fps a character (about 60 MB)
KEYS = ("gpos", "grot", "root_pos", "facing", "phase", "contacts", "target_vel")


class Recording:
    """The frames of one slot since it was (re)started."""

    def __init__(self):
        self.frames = collections.deque(maxlen=MAX_FRAMES)
        self.started = time.time()

    def add(self, out: dict, slot: int) -> None:
        self.frames.append({k: np.array(out[k][slot], np.float32) for k in KEYS})

    def arrays(self) -> dict:
        return {k: np.stack([f[k] for f in self.frames]) for k in KEYS}


def write(folder, rec: Recording, rig, terrain, info: dict) -> Path:
    """Write ``rec`` into the new folder ``folder`` (refused if it holds anything else)."""
    if not rec.frames:
        raise ValueError("nothing recorded yet")
    a = rec.arrays()
    with outputs.staged(Path(folder), "playground") as tmp:
        np.savez_compressed(tmp / "trace.npz", **{k: v for k, v in a.items() if k != "grot"})
        n = len(a["gpos"])
        finite = np.isfinite(a["gpos"].reshape(n, -1)).all(1) & np.isfinite(a["grot"].reshape(n, -1)).all(1)
        if finite.any():
            clip = bvh.clip_from_global(rig.names, rig.parents, a["gpos"][finite], a["grot"][finite])
            bvh.write_bvh(tmp / "motion.bvh", clip)
        trace = {k: a[k] for k in ("gpos", "root_pos", "facing", "phase", "contacts", "target_vel")}
        m = metrics.summarize(trace, terrain, rig)
        m["run"] = {**info, "seconds": len(rec.frames) / 60.0, "rig": rig.name, **runinfo.collect()}
        atomic.write_text(tmp / "metrics.json", json.dumps(m, indent=2, default=float) + "\n")
    return Path(folder)
