"""``python -m experiments.train_phase``: the database again with the PAE's learned phase
(P.npy, Y's phase change), the phase channels and manifold per row, and a PFNN trained on
it; the errors. The PAE itself: tests/models/test_pae.py."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from experiments import train_pfnn, train_phase, trainer
from pfnn_jax.body.layout import Layout
from tests.experiments.test_train import SMALL


@pytest.fixture(scope="module")
def learned(smoke_cache, tmp_path_factory):
    db = trainer.default_database(smoke_cache, 3.0, 0)
    out = tmp_path_factory.mktemp("phase") / "db"
    assert train_phase.main(["--data", str(db), "--out", str(out), "--steps", "200", "--window", "31",
                             "--phases", "3"]) == 0
    return db, out


def test_the_database_keeps_its_rows_but_the_phase(learned):
    db, out = learned
    X0, Y0, P0, norm0, ranges, _, _ = trainer.load_database(db)
    X1, Y1, P1, norm1, ranges1, _, _ = trainer.load_database(out)
    lay = trainer.rig_of_database(out).layout
    col = lay.y_blocks()["dphase"][0]
    assert ranges1 == ranges and np.array_equal(X1, X0)
    others = np.arange(Y0.shape[1]) != col
    assert np.array_equal(Y1[:, others], Y0[:, others])
    cycles = np.load(out / "P.npy")  # the file holds cycles [0, 1); load_database gives radians
    assert cycles.dtype == np.float32 and 0.0 <= cycles.min() and cycles.max() < 1.0
    np.testing.assert_allclose(P1, 2 * np.pi * cycles, rtol=1e-6)
    assert np.abs(np.load(db / "P.npy") - cycles).mean() > 0.05  # not the labelled phase
    assert np.array_equal(norm1["Xstd"], norm0["Xstd"]) and np.array_equal(norm1["Ymean"][others],
                                                                           norm0["Ymean"][others])
    assert norm1["Ymean"][col] == pytest.approx(float(Y1[:, col].mean()), abs=1e-6)
    # the phase change of a row is its phase's change to the next frame (wrapped)
    F = np.load(out / "F.npy")
    P1c = cycles
    a, b = ranges[0]
    nxt = np.flatnonzero(np.diff(F[a:b]) == 1) + a
    want = np.mod(P1c[nxt + 1] - P1c[nxt] + 0.5, 1.0) - 0.5
    np.testing.assert_allclose(np.asarray(Y1[nxt, col]), want, atol=1e-5)
    # the same frame has the same phase in every row made from it
    for f in np.unique(F[a:b])[:20]:
        rows = np.flatnonzero(F[a:b] == f) + a
        assert np.ptp(P1c[rows]) == 0.0


def test_the_phase_channels_manifold_and_record(learned):
    db, out = learned
    n = len(np.load(out / "P.npy"))
    ph = np.load(out / "phase.npz")
    assert ph["phase"].shape == ph["freq"].shape == ph["amp"].shape == (n, 3)
    assert ph["manifold"].shape == (n, 6)
    np.testing.assert_allclose(ph["manifold"][:, 0], ph["amp"][:, 0] * np.sin(2 * np.pi * ph["phase"][:, 0]),
                               atol=1e-5)
    man = json.loads((out / "manifest.json").read_text())
    src = man["phase_source"]
    assert src["kind"] == "pae" and src["phases"] == 3 and 0 <= src["channel"] < 3
    assert src["loss_last"] < src["loss_first"] and src["git"]["hash"] and src["versions"]["jax"]
    chosen = np.mod(ph["phase"][:, src["channel"]], 1.0)
    np.testing.assert_allclose(np.load(out / "P.npy"), chosen, atol=1e-6)
    assert (out / "loss.png").stat().st_size > 1000
    assert set(np.load(out / "pae.npz").files) >= {"enc1_w", "phase_w", "channel_mean", "channel_std"}


def test_a_pfnn_trains_on_the_learned_phase(learned, tmp_path):
    _, out = learned
    run = tmp_path / "run"
    res = train_pfnn.main([*SMALL, "--data", str(out), "--out", str(run), "--max-steps", "50"])
    assert res["steps"] == 50 and res["valid_end"] < res["valid_start"]
    assert (run / "export" / "manifest.json").is_file()


def test_errors_are_one_line_and_exit_2(learned, tmp_path, capsys):
    db, _ = learned
    old = tmp_path / "old-db"
    shutil.copytree(db, old)
    (old / "F.npy").unlink()  # a database built before F.npy existed
    assert train_phase.main(["--data", str(old), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "F.npy" in err[0] and "build the database again" in err[0], err
    assert train_phase.main(["--data", str(db), "--out", str(tmp_path / "o"), "--window", "30"]) == 2
    assert "--window 30" in capsys.readouterr().err
    assert train_phase.main(["--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()
    lay = Layout(31)
    assert lay.y_blocks()["dphase"] == (3, 4)  # the column the command rewrites, in Holden's layout
