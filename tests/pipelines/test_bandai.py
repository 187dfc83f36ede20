"""Bandai's 21-joint rig from its real clip (skipped without ../shared): the controller,
play, the viewer and demo_scene on it; the bandai preset's data source (missing: one
line; an archive: unpacked, built once, keyed)."""

import json

import jax
import numpy as np
import pytest

from data_tools import build_database, database, synth
from data_tools.profile import BANDAI
from data_tools.rig_measure import measure
from experiments import demo_scene, play
from pfnn_jax.io import export
from pfnn_jax.models import network
from tests.conftest import SHARED, require_shared, viewer_draws_in_chromium

# --- Bandai's rig from its real clip ----------------------------------------------------


@pytest.fixture(scope="module")
def bandai_net(tmp_path_factory):
    path = require_shared(SHARED / "mocap" / "bandai" / "dataset-2_walk_normal_001.bvh")
    clip, _, _, _ = database.load_clip(path, BANDAI)
    rig = BANDAI.to_rig(clip.names, clip.parents)
    r = database.build_clip(path, BANDAI)
    X, Y = r.X, r.Y
    rig = measure(rig, X, Y)
    norm = database.normalisation(X, Y, rig.joint_weights, rig.layout)
    lay = rig.layout
    params = jax.tree_util.tree_map(
        np.asarray, network.init_pfnn(jax.random.PRNGKey(0), (lay.x_dim, 64, 64, lay.y_dim))
    )
    params = {k: v * 0.05 for k, v in params.items()}  # near Ymean: the data's mean pose
    out = tmp_path_factory.mktemp("bandai") / "export"
    export.export_network(out, params, norm, rig=rig)
    return out, rig


def test_bandai_rig_runs_controller_play_viewer(bandai_net, tmp_path):
    out, rig = bandai_net
    assert rig.n_joints == 21 and "joint_Root" not in rig.names  # folded away
    assert rig.names[rig.chest] == "Chest" and rig.names[rig.legs[0][3]] == "Toes_L"
    _, _, info = export.load_network(out)
    assert info["rig"] == rig
    assert (
        play.main(
            [
                "--weights",
                str(out),
                "--control",
                "circle",
                "--frames",
                "200",
                "--out",
                str(tmp_path / "play"),
                "--quiet",
                "--terrain",
                "noise",
            ]
        )
        == 0
    )
    assert np.load(tmp_path / "play" / "trace.npz")["gpos"].shape == (200, 21, 3)
    viewer_draws_in_chromium(tmp_path / "play" / "viewer.html", tmp_path)


@pytest.mark.slow  # the LAFAN1-style rig runs demo_scene in the core suite (about 20 s here)
def test_bandai_rig_runs_demo_scene(bandai_net, tmp_path):
    out, _ = bandai_net
    assert demo_scene.main(["--weights", str(out), "--frames", "240", "--out", str(tmp_path / "scene")]) == 0



def test_bandai_source_missing_is_one_clear_line(tmp_path, monkeypatch, capsys):
    from experiments import train_pfnn

    monkeypatch.setenv("PFNN_SHARED", str(tmp_path / "nowhere"))
    monkeypatch.delenv("PFNN_BANDAI", raising=False)
    assert train_pfnn.cli(["--preset", "bandai", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset" in err
    assert "--data.source" in err and "PFNN_BANDAI" in err
    assert train_pfnn.cli(["--preset", "bandai", "--data.source", str(tmp_path / "x.tar.xz")]) == 2
    assert "x.tar.xz: no such file or folder" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_bandai_source_archive_is_unpacked_built_once_and_keyed(tmp_path, monkeypatch):
    """A .tar.xz source is unpacked and built into a cache folder keyed by its bytes; a
    second call reuses it, a changed archive builds anew."""
    import tarfile

    from experiments.data import bandai

    synth.write_dataset(tmp_path / "clips", minutes=0.25, seed=5, clip_seconds=7.5, skeleton="lafan1")
    for p in (tmp_path / "clips").glob("*"):
        if p.suffix != ".bvh":
            p.unlink()  # automatic labels, as Bandai's
    arc = tmp_path / "mine.tar.xz"
    with tarfile.open(arc, "w:xz") as tf:
        tf.add(tmp_path / "clips", arcname="mine")
    db = bandai.database(tmp_path / "cache", str(arc), workers=1)
    man = json.loads((db / "manifest.json").read_text())
    assert man["mirror"] and man["extend"] == "all" and len(man["clips"]) == 4
    monkeypatch.setattr(build_database, "build", lambda *a, **k: pytest.fail("rebuilt"))
    assert bandai.database(tmp_path / "cache", str(arc)) == db
    with tarfile.open(arc, "w:xz") as tf:
        tf.add(sorted((tmp_path / "clips").glob("*.bvh"))[0], arcname="mine/one.bvh")
    with pytest.raises(pytest.fail.Exception, match="rebuilt"):
        bandai.database(tmp_path / "cache", str(arc))
