"""The scene as a binary glTF (``.glb``, through trimesh): terrain and boxes, cm, Y up."""

from __future__ import annotations

import numpy as np

from pfnn_jax.base import atomic
from pfnn_jax.geometry.terrain import to_trimesh


def write_scene_glb(path, terrain, box_half, box_yaw, box_pos, root_pos, margin=300.0):
    """A binary glTF of the terrain around ``root_pos`` (T, 3) (``margin`` cm beyond it) and
    the boxes (half extents (B, 3), yaw (B,), centres (B, 3), cm), written atomically."""
    import trimesh

    lo, hi = np.min(root_pos, 0) - margin, np.max(root_pos, 0) + margin
    parts = [to_trimesh(terrain, step=2, region=(lo[0], hi[0], lo[2], hi[2]))]
    half, box_yaw, box_pos = (np.asarray(a) for a in (box_half, box_yaw, box_pos))
    for b in range(len(half)):
        m = trimesh.creation.box(extents=2 * half[b])
        t = np.eye(4)
        yaw = float(box_yaw[b])
        t[:3, :3] = [[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]]
        t[:3, 3] = box_pos[b]
        m.apply_transform(t)
        parts.append(m)
    atomic.write_bytes(path, trimesh.Scene(parts).export(file_type="glb"))
