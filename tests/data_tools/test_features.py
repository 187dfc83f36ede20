"""Holden's per-frame features for any skeleton against a slow per-frame loop with
rotation matrices (numpy stays float64); the yaw helpers they use: tests/geometry/test_vec.py."""

import numpy as np
import pytest

from data_tools import database, features, synth
from data_tools.profile import CMU_HOLDEN
from pfnn_jax.io import bvh


def _rot_y(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def test_clip_frames_match_a_per_frame_loop(tmp_path):
    synth.write_dataset(tmp_path, minutes=0.1, seed=4, clip_seconds=6.0)
    clip = bvh.read_bvh(sorted(tmp_path.glob("*.bvh"))[0], scale=CMU_HOLDEN.scale)
    idx = CMU_HOLDEN.indices(clip.names)
    cf = features.clip_frames(clip.lrot, clip.lpos, clip.parents, idx)
    hips, feet = idx["hips"], idx["feet"]
    T = cf.gpos.shape[0]
    for t in (0, T // 3, T - 2):
        R = _rot_y(cf.yaw[t])
        rel = cf.gpos[t] - cf.gpos[t, hips] * np.array([1.0, 0.0, 1.0])
        np.testing.assert_allclose(cf.local_pos[t], rel @ R.T, atol=1e-6)
        np.testing.assert_allclose(cf.local_vel[t], (cf.gpos[t + 1] - cf.gpos[t]) @ R.T, atol=1e-6)
        np.testing.assert_allclose(cf.root_vel[t], R @ (cf.gpos[t + 1, hips] - cf.gpos[t, hips]), atol=1e-6)
        # the yaw turns the smoothed facing onto +Z
        np.testing.assert_allclose(R @ cf.forward[t], [0.0, 0.0, 1.0], atol=1e-6)
        d = cf.yaw[t + 1] - cf.yaw[t]
        assert np.isclose(cf.root_rvel[t], np.arctan2(np.sin(d), np.cos(d)))
        speed2 = np.sum((cf.gpos[t + 1, feet] - cf.gpos[t, feet]) ** 2, -1)
        np.testing.assert_array_equal(cf.contacts[t], (speed2 < features.VELFACTOR).astype(float))
    assert 0.1 < cf.contacts.mean() < 0.9  # the feet both rest and move


# --- extended windows ------------------------------------------------------------------


def test_extended_windows_keep_holdens_rows_and_add_the_ends(lafan_data):
    clips, _ = lafan_data
    path = sorted(clips.glob("*.bvh"))[0]
    off = database.build_clip(path, extend="off")
    ext = database.build_clip(path, extend="all")
    assert off.report["rows_extended"] == 0 and ext.report["rows_extended"] > 0
    assert ext.report["rows"] > off.report["rows"] and ext.report["cycles"] > off.report["cycles"]
    # Holden's rows (whole cycles inside the clip) come out of the extended build unchanged
    n_off = {tuple(c): k for k, c in enumerate(off.report["cycle_frames"])}
    lens = [b - a + 1 for a, b in ext.report["cycle_frames"]]
    starts = np.cumsum([0] + lens)
    o_lens = [b - a + 1 for a, b in off.report["cycle_frames"]]
    o_starts = np.cumsum([0] + o_lens)
    for k, c in enumerate(ext.report["cycle_frames"]):
        if tuple(c) in n_off:
            i = n_off[tuple(c)]
            np.testing.assert_array_equal(
                ext.X[starts[k] : starts[k + 1]], off.X[o_starts[i] : o_starts[i + 1]]
            )
            np.testing.assert_array_equal(
                ext.Y[starts[k] : starts[k + 1]], off.Y[o_starts[i] : o_starts[i + 1]]
            )
    # "short" only extends a clip that would otherwise give nothing: here, Holden's rows
    short = database.build_clip(path, extend="short")
    np.testing.assert_array_equal(short.X, off.X)


def test_extended_trajectory_continues_at_the_end_velocity():
    t = 40
    gpos = np.zeros((t, 2, 3))
    gpos[:, 0, 2] = 2.0 * np.arange(t)  # hips walk +z at 2 cm/frame
    fwd = np.tile([0.0, 0.0, 1.0], (t, 1))
    cf = features.ClipFrames(gpos, fwd, np.zeros(t), *([None] * 6))
    hp, f, yaw = features.extended_trajectory(cf, 0, 10)
    np.testing.assert_allclose(hp[:, 2], 2.0 * np.arange(-10, t + 10))
    assert np.all(f == fwd[0]) and yaw.shape == (t + 20,)


def test_short_clip_gives_rows_only_with_extended_windows(tmp_path):
    synth.write_dataset(tmp_path / "c", minutes=0.05, seed=3, clip_seconds=2.5, skeleton="lafan1")
    path = sorted((tmp_path / "c").glob("*.bvh"))[0]
    with pytest.raises(database.ClipError, match="extend is off"):
        database.build_clip(path, extend="off")
    r = database.build_clip(path)  # default "short"
    assert r.report["extended_windows"] and r.report["rows"] > 0
