"""pfnn_jax.io.gltf: the scene as a binary glTF, read back with trimesh."""

from __future__ import annotations

import numpy as np
import trimesh

from pfnn_jax.geometry.terrain import procedural
from pfnn_jax.io.gltf import write_scene_glb


def test_the_glb_holds_the_terrain_around_the_walk_and_each_box_where_it_stands(tmp_path):
    terr = procedural("flat", size=256)
    half = np.array([[50.0, 100.0, 10.0], [20.0, 20.0, 20.0]])
    yaw = np.array([0.0, np.pi / 2])
    pos = np.array([[0.0, 100.0, 300.0], [-200.0, 20.0, 0.0]])
    root = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 200.0]])
    path = write_scene_glb(tmp_path / "scene.glb", terr, half, yaw, pos, root, margin=150.0)
    assert path is None or path == tmp_path / "scene.glb"
    assert [p.name for p in tmp_path.iterdir()] == ["scene.glb"]  # written whole, no temporary
    sc = trimesh.load(tmp_path / "scene.glb", force="scene")
    meshes = list(sc.dump())
    assert len(meshes) == 3
    boxes = sorted(meshes, key=lambda m: len(m.vertices))[:2]  # 8-vertex boxes, then the terrain
    centres = sorted(tuple(np.round(m.bounds.mean(0), 3)) for m in boxes)
    assert np.allclose(centres, sorted(map(tuple, pos)), atol=1e-3)
    by_centre = {tuple(np.round(m.bounds.mean(0), 3)): m.extents for m in boxes}
    assert np.allclose(by_centre[tuple(pos[0])], 2 * half[0], atol=1e-3)
    assert np.allclose(by_centre[tuple(pos[1])], 2 * half[1][[2, 1, 0]], atol=1e-3)  # turned 90 deg
    ground = max(meshes, key=lambda m: len(m.vertices))
    lo, hi = ground.bounds  # the region of the walk and its margin, to a sample (2 grid steps)
    want_lo, want_hi = root.min(0) - 150.0, root.max(0) + 150.0
    step = 2 * terr.hscale
    for axis in (0, 2):
        assert want_lo[axis] <= lo[axis] <= want_lo[axis] + step, (axis, lo, want_lo)
        assert want_hi[axis] - step <= hi[axis] <= want_hi[axis], (axis, hi, want_hi)
    assert np.allclose(ground.vertices[:, 1], 0.0)  # flat
