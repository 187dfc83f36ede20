"""Holden's weight folders: write, read, and recover the control points from any
well-conditioned subset of phase files, against an independent numpy cubic."""

import numpy as np
import pytest

from pfnn_jax.base.errors import InputError
from pfnn_jax.body.rig import CMU31
from pfnn_jax.io import holden_format

NX, NY = CMU31.layout.x_dim, CMU31.layout.y_dim  # Holden's CMU rig (342 in, 311 out)
SHAPES = holden_format.network_shapes(NX, 8, NY)


def _control_points(seed=0, k=4):
    rng = np.random.default_rng(seed)
    return {n: rng.normal(size=(k, *s)).astype(np.float32) for n, s in SHAPES.items()}


def _cubic_at(cp, cycles):
    """Holden's cyclic Catmull-Rom at a phase in cycles, written out independently."""
    k = cp.shape[0]
    s = (cycles % 1.0) * k
    k1 = int(np.floor(s)) % k
    mu = s - np.floor(s)
    y0, y1, y2, y3 = (cp[(k1 + d) % k].astype(np.float64) for d in (-1, 0, 1, 2))
    return (y1 + mu * (0.5 * y2 - 0.5 * y0) + mu**2 * (y0 - 2.5 * y1 + 2.0 * y2 - 0.5 * y3)
            + mu**3 * (1.5 * y1 - 1.5 * y2 + 0.5 * y3 - 0.5 * y0))


def _norm():
    return {"Xmean": np.zeros(NX), "Xstd": np.ones(NX), "Ymean": np.zeros(NY), "Ystd": np.ones(NY)}


def _write(folder, cp):
    table = {n: np.stack([_cubic_at(a, i / 50) for i in range(50)]) for n, a in cp.items()}
    return holden_format.write_holden_network(folder, table, _norm())


def test_round_trip_recovers_the_control_points(tmp_path):
    cp = _control_points()
    folder = _write(tmp_path / "net", cp)
    assert len(list(folder.glob("W0_*.bin"))) == 50
    sets = holden_format.load_phase_files(folder, shapes=SHAPES)
    assert sorted(sets) == list(range(50))
    params, resid = holden_format.recover_control_points(sets)
    norm = holden_format.load_normalisation(folder)
    assert resid < 1e-5
    for n in cp:
        np.testing.assert_allclose(params[n], cp[n], atol=2e-5, err_msg=n)
    np.testing.assert_array_equal(norm["Xstd"], np.ones(NX, np.float32))


def test_four_phase_files_are_enough_and_two_are_not(tmp_path):
    cp = _control_points(1)
    folder = _write(tmp_path / "net", cp)
    keep = {0, 12, 25, 37}  # Holden's own subset: a square, well-conditioned system
    for p in folder.glob("*_0*.bin"):
        if int(p.stem.split("_")[1]) not in keep:
            p.unlink()
    sets = holden_format.load_phase_files(folder, shapes=SHAPES)
    assert sorted(sets) == sorted(keep)
    params, _ = holden_format.recover_control_points(sets)
    np.testing.assert_allclose(params["W1"], cp["W1"], atol=2e-5)
    with pytest.raises(InputError, match="do not determine 4 control points"):
        holden_format.recover_control_points({i: sets[i] for i in (0, 25)})


def test_bad_files_name_themselves(tmp_path):
    folder = _write(tmp_path / "net", _control_points(2))
    (folder / "Xstd.bin").write_bytes(b"\0" * 12)
    with pytest.raises(InputError, match=rf"Xstd\.bin: 12 bytes = 3 float32 values, expected {NX}"):
        holden_format.load_normalisation(folder)
    (folder / "W1_007.bin").unlink()  # an incomplete set is left out, or named when asked for
    assert 7 not in holden_format.load_phase_files(folder, shapes=SHAPES)
    with pytest.raises(FileNotFoundError, match=r"incomplete phase files for indices \[7\]"):
        holden_format.load_phase_files(folder, indices=[6, 7], shapes=SHAPES)


def test_rewriting_keeps_a_users_folder_beside_it(tmp_path):
    folder = _write(tmp_path / "net", _control_points(3))
    mine = tmp_path / "net.old"  # a user's folder with the name a naive swap would use
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    cp = _control_points(4)
    _write(folder, cp)
    assert (mine / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["net", "net.old"]  # nothing else left
    params, _ = holden_format.recover_control_points(holden_format.load_phase_files(folder, shapes=SHAPES))
    np.testing.assert_allclose(params["b2"], cp["b2"], atol=2e-5)
