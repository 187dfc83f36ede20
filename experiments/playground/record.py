"""What a driven character did, kept frame by frame and written as ``play`` writes a run:
``motion.bvh`` (importable in Blender, replayable), ``trace.npz`` (``root_pos``,
``facing``, ``phase``, ``contacts``, ``gpos``, ``target_vel``), ``metrics.json`` (the
same metrics as ``play``'s, :func:`pfnn_jax.controller.metrics.summarize`) and ``viewer.html`` (the
recorded viewer of ``play``, drawn with the playground's stage, the objects moving as
they did), into a folder that appears whole or not at all
(:func:`pfnn_jax.base.outputs.staged`)."""

from __future__ import annotations

import collections
import json
import time
from pathlib import Path

import numpy as np

from pfnn_jax.base import atomic, outputs
from pfnn_jax.controller import metrics
from pfnn_jax.io import bvh
from pfnn_jax.runtime import runinfo

MAX_FRAMES = 36_000  # ten minutes at 60 fps a character (about 60 MB)
KEYS = ("gpos", "grot", "root_pos", "facing", "phase", "contacts", "target_vel")
SCENE_KEYS = ("box_pos", "box_yaw")  # the objects, shared by every slot


class Recording:
    """The frames of one slot since it was (re)started."""

    def __init__(self):
        self.frames = collections.deque(maxlen=MAX_FRAMES)
        self.started = time.time()

    def add(self, out: dict, slot: int) -> None:
        self.frames.append({**{k: np.array(out[k][slot], np.float32) for k in KEYS},
                            **{k: np.array(out[k], np.float32) for k in SCENE_KEYS if k in out}})

    def arrays(self) -> dict:
        keys = [k for k in KEYS + SCENE_KEYS if k in self.frames[0]]
        return {k: np.stack([f[k] for f in self.frames]) for k in keys}


def write(folder, rec: Recording, rig, terrain, info: dict, boxes: dict | None = None) -> Path:
    """Write ``rec`` into the new folder ``folder`` (refused if it holds anything else).
    ``boxes``: {"half": (B, 3), "names": [B]} of the scene's boxes, drawn in the viewer."""
    from experiments.viewer import write_viewer

    if not rec.frames:
        raise ValueError("nothing recorded yet")
    a = rec.arrays()
    with outputs.staged(Path(folder), "playground") as tmp:
        np.savez_compressed(tmp / "trace.npz", **{k: v for k, v in a.items() if k in KEYS and k != "grot"})
        n = len(a["gpos"])
        finite = np.isfinite(a["gpos"].reshape(n, -1)).all(1) & np.isfinite(a["grot"].reshape(n, -1)).all(1)
        if finite.any():
            clip = bvh.clip_from_global(rig.names, rig.parents, a["gpos"][finite], a["grot"][finite])
            bvh.write_bvh(tmp / "motion.bvh", clip)
        trace = {k: a[k] for k in ("gpos", "root_pos", "facing", "phase", "contacts", "target_vel")}
        m = metrics.summarize(trace, terrain, rig)
        m["run"] = {**info, "seconds": len(rec.frames) / 60.0, "rig": rig.name, **runinfo.collect()}
        atomic.write_text(tmp / "metrics.json", json.dumps(m, indent=2, default=float) + "\n")
        ok = finite if finite.any() else np.ones(n, bool)
        shown = None
        if boxes is not None and len(boxes["half"]) and "box_pos" in a:
            shown = {"centre": a["box_pos"][ok], "yaw": a["box_yaw"][ok], "half": boxes["half"],
                     "names": boxes["names"]}
        lock = (a["contacts"][ok][:, [0, 2]] > 0.5).astype(np.float32)
        write_viewer(tmp / "viewer.html", gpos=a["gpos"][ok], rig=rig, root_pos=a["root_pos"][ok],
                     contacts=a["contacts"][ok], lock=lock, phase=a["phase"][ok], terrain=terrain,
                     title=f"{info.get('model', 'playground')}: recorded in the playground", boxes=shown)
    return Path(folder)
