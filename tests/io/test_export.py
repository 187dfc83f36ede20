"""The export folder: control points, Holden's 50 phase files, normalisation, rig and
manifest written together, and read back exactly by ``load_network``."""

import json

import numpy as np
import pytest

from pfnn_jax.base.errors import InputError
from pfnn_jax.body.rig import CMU31
from pfnn_jax.io import export, holden_format
from pfnn_jax.models import network

NX, NY = CMU31.layout.x_dim, CMU31.layout.y_dim  # Holden's CMU rig (342 in, 311 out)


def _net(seed=0):
    import jax

    params = network.init_pfnn(jax.random.PRNGKey(seed), (NX, 16, 16, NY))
    norm = {"Xmean": np.full(NX, 0.5), "Xstd": np.full(NX, 2.0), "Ymean": np.zeros(NY),
            "Ystd": np.ones(NY)}
    return {k: np.asarray(v) for k, v in params.items()}, norm


def test_export_round_trip_is_exact(tmp_path):
    params, norm = _net()
    folder = export.export_network(tmp_path / "export", params, norm, rig=CMU31, extra={"step": 7})
    got, got_norm, info = export.load_network(folder)
    assert info["source"] == "control_points.npz" and info["rig"] == CMU31
    for k in params:
        np.testing.assert_array_equal(got[k], params[k].astype(np.float32))
    np.testing.assert_array_equal(got_norm["Xstd"], np.full(NX, 2.0, np.float32))
    man = json.loads((folder / "manifest.json").read_text())
    assert man["n_control"] == 4 and man["n_table"] == 50 and man["step"] == 7 and man["rig"] == CMU31.name
    # the phase files are the cubic at i / 50, and recover the same control points
    shapes = holden_format.network_shapes(NX, 16, NY)
    cp, resid = holden_format.recover_control_points(holden_format.load_phase_files(folder, shapes=shapes))
    assert resid < 1e-5
    np.testing.assert_allclose(cp["W0"], params["W0"], atol=1e-5)
    (folder / "control_points.npz").unlink()  # a Holden-format folder: from the phase files
    got2, _, info2 = export.load_network(folder)
    assert info2["source"] == "phase files"
    np.testing.assert_allclose(got2["W2"], params["W2"], atol=1e-5)


def test_bad_exports_name_the_file(tmp_path):
    params, norm = _net(1)
    folder = export.export_network(tmp_path / "export", params, norm)
    bad = dict(params, b1=np.full_like(params["b1"], np.nan))
    np.savez(folder / "control_points.npz", **bad)
    with pytest.raises(InputError, match=r"control_points\.npz: tensors \['b1'\] contain NaN"):
        export.load_network(folder)
    np.savez(folder / "control_points.npz", **{k: v for k, v in params.items() if k != "W2"})
    with pytest.raises(InputError, match=r"missing tensors \['W2'\]"):
        export.load_network(folder)
    with pytest.raises(FileNotFoundError, match="no such network folder"):
        export.load_network(tmp_path / "nothing")
