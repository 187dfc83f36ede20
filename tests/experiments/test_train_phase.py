"""``python -m experiments.train_phase``: the database again with the PAE's learned phase
(P.npy, Y's phase change), the phase channels and manifold per row, and a PFNN trained on
it; the errors. The PAE itself: tests/models/test_pae.py."""

from __future__ import annotations

import dataclasses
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
    capsys.readouterr()
    out = str(tmp_path / "o")
    assert train_phase.main(["--data", str(db), "--out", out, "--pae", str(tmp_path / "no.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--pae" in err[0] and "no.npz" in err[0], err
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    assert train_phase.main(["--data", str(db), "--out", out, "--pae", str(tmp_path / "bad.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.npz: unreadable" in err[0], err
    assert not (tmp_path / "o").exists()
    lay = Layout(31)
    assert lay.y_blocks()["dphase"] == (3, 4)  # the column the command rewrites, in Holden's layout


@pytest.fixture(scope="module")
def with_manifold(learned, tmp_path_factory):
    """The same database written again with the phase manifold in X and Y, encoded with
    the first run's trained PAE (``--pae``: no second training)."""
    db, out = learned
    out2 = tmp_path_factory.mktemp("manifold") / "db"
    assert train_phase.main(["--data", str(db), "--out", str(out2), "--manifold",
                             "--pae", str(out / "pae.npz")]) == 0
    return db, out, out2


def test_the_manifold_database_appends_this_frame_and_the_next_frames_manifold(with_manifold):
    db, out, mdb = with_manifold
    X0, Y0, _, norm0, ranges, _, _ = trainer.load_database(out)
    X, Y, P, norm, ranges2, _, _ = trainer.load_database(mdb)
    rig = trainer.rig_of_database(mdb)
    lay, m = rig.layout, 3
    assert rig.phase_channels == m and ranges2 == ranges
    assert X.shape == (len(X0), X0.shape[1] + 2 * m) and Y.shape == (len(Y0), Y0.shape[1] + 3 * m)
    # the rows are the learned-phase database's, then the new blocks
    assert np.array_equal(X[:, :X0.shape[1]], X0) and np.array_equal(Y[:, :Y0.shape[1]], Y0)
    np.testing.assert_array_equal(np.load(mdb / "P.npy"), np.load(out / "P.npy"))
    ph = np.load(out / "phase.npz")
    np.testing.assert_allclose(X[:, lay.x_manifold:], ph["manifold"], atol=1e-6)
    # Y: the next frame's manifold and each channel's wrapped phase change to it
    F = np.load(mdb / "F.npy")
    a, b = ranges[0]
    r = np.flatnonzero(np.diff(F[a:b]) == 1) + a  # rows whose next row is the next frame
    np.testing.assert_allclose(Y[r, lay.y_manifold:lay.y_phase_change], X[r + 1, lay.x_manifold:], atol=1e-6)
    want = np.mod(ph["phase"][r + 1] - ph["phase"][r] + 0.5, 1.0) - 0.5
    np.testing.assert_allclose(Y[r, lay.y_phase_change:], want, atol=1e-5)
    # normalisation: the old columns as they were; the new blocks by Holden's rule
    np.testing.assert_array_equal(norm["Xmean"][:X0.shape[1]], norm0["Xmean"])
    np.testing.assert_array_equal(norm["Ystd"][:Y0.shape[1]], norm0["Ystd"])
    xs = norm["Xstd"][lay.x_manifold:]
    assert np.ptp(xs) == 0 and xs[0] == pytest.approx(float(X[:, lay.x_manifold:].std(0).mean()), rel=1e-4)
    np.testing.assert_allclose(norm["Xmean"][lay.x_manifold:], X[:, lay.x_manifold:].mean(0), atol=1e-5)
    assert np.ptp(norm["Ystd"][lay.y_manifold:lay.y_phase_change]) == 0
    assert np.ptp(norm["Ystd"][lay.y_phase_change:]) == 0
    man = json.loads((mdb / "manifest.json").read_text())
    assert man["phase_source"]["manifold"] and man["x_dim"] == X.shape[1] and man["y_dim"] == Y.shape[1]
    assert man["phase_source"]["pae"].endswith("pae.npz")
    # a database that already carries a manifold is not given a second one
    assert train_phase.main(["--data", str(mdb), "--out", str(mdb.parent / "twice"), "--manifold",
                             "--pae", str(out / "pae.npz")]) == 2
    assert not (mdb.parent / "twice").exists()


def test_mann_gated_by_the_manifold_trains_and_carries_it_at_run_time(with_manifold, tmp_path, capsys):
    import jax
    import jax.numpy as jnp

    from pfnn_jax import controller
    from pfnn_jax.geometry.terrain import Heightmap
    from pfnn_jax.models import baselines

    db, _, mdb = with_manifold
    run = tmp_path / "run"
    res = train_pfnn.main([*SMALL, "--data", str(mdb), "--out", str(run), "--max-steps", "50",
                           "--model.kind", "mann_manifold"])
    assert res["steps"] == 50 and res["valid_end"] < res["valid_start"]
    params = res["params"]
    assert params["G0"].shape[1] == 6  # the gating reads the 2 x 3 manifold values, nothing else
    # the sweeps' judge gives the trainer's own held-out error (the gating read alike)
    from experiments import evaluate_run, sweep

    cfg, p_run, norm_run, rig_run, _ = evaluate_run.load_run(run)
    split = cfg["data"]["split_seed"] if cfg["data"]["split_seed"] >= 0 else cfg["train"]["seed"]
    held = sweep._held_out(mdb, split, cfg["data"]["valid_fraction"])
    one = evaluate_run.one_step_errors(cfg, p_run, norm_run, rig_run, held)
    assert one["mse"] == pytest.approx(res["valid_end"], rel=1e-4)
    rig = trainer.rig_of_database(mdb)
    norm = trainer.load_database(mdb)[3]
    spec = controller.make_spec(params, norm, rig=rig, kind="mann_manifold")
    assert spec.gating_idx == baselines.manifold_indices(rig)
    terrain = Heightmap.flat()
    st = controller.initial_state(spec, terrain=terrain)
    lay = rig.layout
    np.testing.assert_array_equal(st.model["manifold"], norm["Xmean"][lay.x_manifold:])
    ctrl = controller.Control.make(move=(0.0, 1.0))
    controls = jax.tree_util.tree_map(lambda v: jnp.broadcast_to(v, (240, *jnp.shape(v))), ctrl)
    end, poses = jax.jit(controller.rollout)(spec, st, controls, terrain)
    assert np.all(np.isfinite(poses["gpos"])) and np.all(np.isfinite(end.model["manifold"]))
    assert not np.allclose(end.model["manifold"], st.model["manifold"])  # the network moved it on
    # the network reads the carried manifold: another one gives another pose
    other = dataclasses.replace(st, model={"manifold": -st.model["manifold"] + 1.0})
    one = jax.jit(controller.step)
    p1, p2 = (one(spec, s, ctrl, terrain)[1]["gpos"] for s in (st, other))
    assert not np.allclose(p1, p2)
    # the kind on a database without the manifold: one line naming the command, exit 2
    capsys.readouterr()
    assert train_pfnn.cli([*SMALL, "--data", str(db), "--out", str(tmp_path / "r2"), "--max-steps", "50",
                           "--model.kind", "mann_manifold"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "train_phase --manifold" in err[0], err
