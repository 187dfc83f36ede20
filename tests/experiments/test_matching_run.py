"""``train_pfnn --model.kind matching``: the training rows become a motion-matching
database (no training), exported, judged by ``evaluate_run`` like a network, and listed
in the ``baselines`` sweep."""

from __future__ import annotations

import json

import numpy as np
import pytest

from experiments import evaluate_run, train_pfnn, trainer
from experiments.configs.sweeps import SWEEPS


@pytest.fixture(scope="module")
def mm_run(smoke_cache, tmp_path_factory):
    """A motion-matching run of the embedded dataset (search every 4 frames): (folder, summary)."""
    out = tmp_path_factory.mktemp("mm") / "run"
    res = train_pfnn.main(["--preset", "smoke", "--model.kind", "matching", "--model.search_every", "4",
                           "--cache", str(smoke_cache), "--out", str(out)])
    return out, res


def test_a_matching_run_exports_the_training_rows_and_is_driven(mm_run, tmp_path):
    out, res = mm_run
    run = json.loads((out / "run.json").read_text())
    man = json.loads((out / "export" / "manifest.json").read_text())
    assert man["rows"] == run["train_rows"] and man["search_every"] == 4 and res["steps"] == 0
    assert man["memory_bytes"] > man["rows"] * 4 * (man["features"] + 200)
    assert 0 < res["valid_end"] < 5 and res["valid_mse_holden_norm"] > 0
    cfg, params, norm, rig, db = evaluate_run.load_run(out)
    assert int(params["search_every"]) == 4 and params["Y"].shape == (run["train_rows"], rig.layout.y_dim)
    # the database's rows are the training rows: every exported pose is one of the data's
    X, Y, *_ = trainer.load_database(db)
    some = np.random.default_rng(0).integers(0, len(params["Y"]), 20)
    for i in some:
        assert np.isclose(Y, params["Y"][i]).all(-1).any()
    m = evaluate_run.rollout_metrics(cfg, params, norm, rig, frames=400,
                                     plan=[("walk_forward", "flat"), ("stop_and_go", "flat")])
    assert m["diverged"] == 0 and all(r["non_finite_frames"] == 0 for r in m["rows"])
    walk = m["rows"][0]
    assert walk["speed"] > 0.5  # it walks forwards, cm/frame
    assert np.isfinite(m["time_to_turn_s"]) and m["never_turned"] == 0  # the zigzag's turns
    # the export is a model any command loads: play drives it on the stick
    from experiments import play
    from pfnn_jax.io import export

    p2, n2, info = export.load_network(out / "export")
    assert info["kind"] == "matching" and info["rig"] == rig and p2["Y"].shape == params["Y"].shape
    assert play.main(["--weights", str(out / "export"), "--control", "walk_forward", "--frames", "240",
                      "--out", str(tmp_path / "play"), "--quiet"]) == 0
    trace = np.load(tmp_path / "play" / "trace.npz")
    assert np.isfinite(trace["gpos"]).all() and trace["root_pos"][-1, 2] - trace["root_pos"][0, 2] > 100


def test_motion_matching_is_a_baseline_of_the_sweep():
    assert ("motion matching, search every 6 frames", {"model.kind": "matching"}) in SWEEPS["baselines"]


def test_the_sweeps_per_frame_cost_times_every_kind(smoke_cache, tmp_path):
    """``inference_ms`` for every model kind the sweeps train (MANN reads its gating
    columns from the rig; matching times a search and a played frame)."""
    import jax

    from experiments import sweep
    from pfnn_jax.models import baselines, matching

    db = trainer.default_database(smoke_cache, 3.0, 0)
    rig = trainer.rig_of_database(db)
    X, Y, *_ = trainer.load_database(db)
    sizes = (X.shape[1], 16, 16, Y.shape[1])
    gi = baselines.gating_indices(rig)
    for kind in baselines.KINDS:
        r, n_gating, kind_sizes = rig, len(gi), sizes
        if kind == "pfnn_film":  # the FiLM variant needs styles: the same rig with two
            r = rig.replace(styles=("a", "b"), style_speeds=((1.0, 3.0), (1.5, 4.0)))
            n_gating, kind_sizes = 2, (r.layout.x_dim, *sizes[1:])
        if kind == "mann_manifold":  # gated by a learned manifold: the same rig with 2 channels
            r = rig.replace(phase_channels=2)
            n_gating, kind_sizes = 4, (r.layout.x_dim, *sizes[1:3], r.layout.y_dim)
        p = baselines.init(kind, jax.random.PRNGKey(0), kind_sizes, n_gating_in=n_gating)
        assert sweep.inference_ms(kind, p, kind_sizes[0], reps=3, rig=r) > 0, kind
    F = np.load(db / "F.npy")
    mm = matching.build(X, Y, np.arange(2000), F, [(0, 2000)], rig)
    assert sweep.inference_ms("matching", mm, X.shape[1], reps=3, rig=rig) > 0


@pytest.mark.slow  # (make test-all runs it)
def test_side_by_side_puts_each_models_viewer_in_one_picture(mm_run, tmp_path):
    """``experiments.side_by_side``: a shot of each model's recorded viewer, labelled, in one
    picture (here the motion-matching export twice)."""
    from PIL import Image

    from experiments import side_by_side
    from experiments.playground import server
    from experiments.playground.browser import chromium_path

    if chromium_path() is None:
        pytest.skip("needs Chromium for the viewer's screenshots (Debian: apt-get install chromium)")
    if not server.three_installed():
        pytest.skip("needs three.js in experiments/playground/web/node_modules (make setup, with npm)")
    out = mm_run[0]
    pic = tmp_path / "two.png"
    assert side_by_side.main(["--weights", str(out / "export"), "--weights", str(out / "export"),
                              "--label", "a", "--label", "b", "--frames", "90", "--out", str(pic)]) == 0
    img = np.asarray(Image.open(pic).convert("RGB")).astype(int)
    w, h = img.shape[1] // 2, img.shape[0] - 36  # two shots side by side, a label strip under them
    assert img.shape[1] == 2 * w and h > 100
    for half in (img[:h, :w], img[:h, w:]):  # each shot drew something: not blank
        assert len(np.unique(half.reshape(-1, 3), axis=0)) > 50
    assert side_by_side.main(["--weights", str(out / "export"), "--label", "a", "--label", "b",
                              "--out", str(pic)]) == 2


def test_a_playground_world_steps_motion_matching_characters(mm_run):
    """The playground's World (players and a crowd in one vmapped step) drives a
    motion-matching export: the driven character walks where the stick says."""
    from experiments.playground.world import World
    from pfnn_jax import controller
    from pfnn_jax.geometry.terrain import procedural
    from pfnn_jax.io import export

    params, norm, info = export.load_network(mm_run[0] / "export")
    spec = controller.make_spec(params, norm, rig=info["rig"], kind=info["kind"])
    w = World(spec, procedural("flat", size=128), [], [], players=2, crowd=2)
    start = w.root[0].copy()
    w.sticks[0].move, w.sticks[0].camera = (0.0, 1.0), (1.0, 0.0)  # forwards along the camera: +x
    for _ in range(180):
        frame = w.step()
    assert np.all(np.isfinite(frame["gpos"])) and w.resets == 0
    moved = w.root[0] - start
    assert moved[0] > 150 and abs(moved[2]) < 0.5 * moved[0], moved
