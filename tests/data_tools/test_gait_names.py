"""The moving gait of a clip from its file name (``build_database --gait-pattern``)."""

import json
import shutil

import numpy as np
import pytest

from data_tools import build_database, gait_names, labels, synth
from data_tools.gait_names import GaitNames
from pfnn_jax.base.errors import InputError
from pfnn_jax.body.rig import Rig

WALK, JOG = labels.GAIT_NAMES6.index("walk"), labels.GAIT_NAMES6.index("jog")


def test_the_bandai_names_give_each_takes_gait():
    g = GaitNames(gait_names.BANDAI_PATTERN)
    assert g.gait_of("dataset-2_run_elderly_001.bvh") == JOG
    assert g.gait_of("x/dataset-1_dash_normal_001.bvh") == JOG
    assert g.gait_of("dataset-2_walk-turn-left_active_003.bvh") == WALK
    assert g.gait_of("dataset-1_walk-back_normal_001.bvh") == WALK
    assert g.gait_of("dataset-2_wave-both-hands_normal_001.bvh") is None  # a gesture: by speed
    assert g.gait_of("clip000.bvh") is None  # no match: by speed
    with pytest.raises(InputError, match=r"needs a named group \(\?P<gait>"):
        GaitNames(r"^dataset-\d+_(\w+)")
    with pytest.raises(InputError, match="not a regular expression"):
        GaitNames(r"(?P<gait>[a-z")


def test_auto_gait_gives_every_moving_frame_the_named_gait():
    speed = np.concatenate([np.zeros(150), np.full(150, 2.0), np.full(150, 5.0)])
    head, foot = np.full(450, 160.0), np.zeros(450)
    by_speed = labels.auto_gait(speed, head, foot)
    named = labels.auto_gait(speed, head, foot, moving=JOG)
    assert by_speed[225, WALK] > 0.99 and named[225, JOG] > 0.99  # a slow run is a jog
    assert named[75, 0] > 0.99 and named[375, JOG] > 0.99  # standing stays standing
    np.testing.assert_array_equal(labels.auto_gait(speed, head, foot, moving=WALK)[:, JOG] > 0, False)


def test_build_database_reads_each_takes_gait_from_its_name(tmp_path):
    src = tmp_path / "synth"
    synth.write_dataset(src, minutes=0.5, seed=4, clip_seconds=30)
    clips = tmp_path / "clips"
    clips.mkdir()
    shutil.copy(src / "clip000.bvh", clips / "dataset-2_run_slow_001.bvh")  # no label files beside it
    a, b = tmp_path / "by-speed", tmp_path / "named"
    assert build_database.main(["--bvh", str(clips), "--out", str(a)]) == 0
    assert build_database.main(["--bvh", str(clips), "--out", str(b), "--gait-pattern", "bandai"]) == 0
    lay = Rig.load(b / "rig.json").layout
    Xa, Xb = np.load(a / "X.npy"), np.load(b / "X.npy")
    assert Xa.shape == Xb.shape
    walk_a, walk_b = Xa[:, lay.x_gait(WALK)], Xb[:, lay.x_gait(WALK)]
    assert walk_a.mean() > 0.2 and walk_b.max() < 1e-6  # every moving frame of a run is a jog
    np.testing.assert_array_equal(Xa[:, :lay.x_gait(0)], Xb[:, :lay.x_gait(0)])  # the trajectory is the same
    man = json.loads((b / "manifest.json").read_text())
    assert "moving gait jog from the file name" in man["clips"][0]["labels"]["source"]
    rc = build_database.main(["--bvh", str(clips), "--out", str(tmp_path / "c"), "--gait-pattern", "(run"])
    assert rc == 2 and not (tmp_path / "c").exists()
