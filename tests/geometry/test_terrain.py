"""Terrains (pfnn_jax.geometry.terrain): the procedural ones, Holden's text heightmaps and
their errors, the mesh."""


import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax.geometry import terrain
from tests.conftest import assert_error_names_file


def test_procedural_terrains():
    s = terrain.procedural("slope", size=256)
    assert float(s.sample(30.0, 200.0)) == pytest.approx(20.0, abs=0.01)
    st = terrain.procedural("steps", size=512)
    z = np.linspace(0, 59, 5)  # within the first step (edges spread +-4 cm around 30 cm)
    h0 = np.asarray(st.sample(np.zeros(5), z))
    assert np.all(np.abs(h0[[0, 1]]) < 1e-3) and np.all(np.abs(h0[[3, 4]] - 15.0) < 1e-3)
    n = terrain.procedural("noise", size=256, seed=3)
    assert float(jnp.std(n.heights)) == pytest.approx(10.0, rel=1e-3)
    again = terrain.procedural("noise", size=256, seed=3)
    assert np.array_equal(np.asarray(n.heights), np.asarray(again.heights))
    with pytest.raises(ValueError, match="unknown procedural terrain 'lava'"):
        terrain.procedural("lava")
    with pytest.raises(FileNotFoundError, match="no such file"):
        terrain.load("nowhere.txt")


def test_holden_text_terrain_and_bad_file(tmp_path):
    p = tmp_path / "h.txt"
    p.write_text("0 1\n2 3\n")
    hm = terrain.load(p)
    assert np.allclose(np.asarray(hm.heights), (np.array([[0, 1], [2, 3]]) - 1.5) * 3.0)
    p.write_text("0 1\n2 x\n")
    with pytest.raises(ValueError, match="h.txt: not a text heightmap"):
        terrain.load(p)


def test_mesh_matches_heights_and_faces_up():
    hm = terrain.procedural("noise", size=64)
    m = terrain.to_trimesh(hm, step=2)
    x, z = terrain.grid_xz(hm)
    v = m.vertices
    np.testing.assert_allclose(v[:, 1], np.asarray(hm.sample(v[:, 0], v[:, 2])), atol=1e-3)
    assert np.all(m.face_normals[:, 1] > 0)
    assert m.vertices.shape[0] == 32 * 32 and len(m.faces) == 2 * 31 * 31
    sub = terrain.to_trimesh(hm, region=(-50, 50, -50, 50))
    assert sub.bounds[0][0] >= -50 and sub.bounds[1][2] <= 50


@pytest.mark.parametrize("text, msg", [
    ("", "at least 2 x 2"),
    ("1 2\n3 nan\n", "row 2, column 2: height nan"),
    ("1 2\n1e30 3\n", "row 2, column 1: height 1e+30"),
    ("1 2\nx 3\n", "not a text heightmap"),
])
def test_bad_heightmaps_name_the_file_and_row(tmp_path, text, msg):
    from pfnn_jax.geometry import terrain as terrain_lib

    assert_error_names_file(terrain_lib.load, tmp_path / "hm.txt", text, msg)
