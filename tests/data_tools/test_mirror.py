import numpy as np

from data_tools import features, labels, mirror
from pfnn_jax.io import bvh
from tests.conftest import SHARED, require_shared

PFNN = SHARED / "mocap" / "pfnn"


def test_mirror_files_reproduce_holden_mirror_labels(tmp_path):
    require_shared(PFNN)
    for c in ("NewCaptures10_000", "LocomotionFlat09_000"):
        out = tmp_path / f"{c}_mirror.bvh"
        mirror.mirror_files(PFNN / f"{c}.bvh", out)
        ours = labels.read_footsteps(tmp_path / f"{c}_mirror_footsteps.txt")
        his = labels.read_footsteps(PFNN / f"{c}_mirror_footsteps.txt")
        assert [(a, b) for a, b, _ in ours] == [(a, b) for a, b, _ in his]
        assert (tmp_path / f"{c}_mirror.gait").read_bytes() == (PFNN / f"{c}_mirror.gait").read_bytes()
        n = bvh.read_bvh(out).num_frames
        p_ours = labels.read_phase(tmp_path / f"{c}_mirror.phase", n)
        p_his = labels.read_phase(PFNN / f"{c}_mirror.phase", n)
        lo, hi = his[0][0], his[-1][0] - 2
        np.testing.assert_allclose(p_ours[lo:hi], p_his[lo:hi], atol=0.02)


def test_mirrored_motion_matches_holden_mirror_clip(tmp_path):
    require_shared(PFNN)
    out = tmp_path / "m.bvh"
    mirror.mirror_files(PFNN / "NewCaptures10_000.bvh", out)
    ours = bvh.read_bvh(out)
    his = bvh.read_bvh(PFNN / "NewCaptures10_000_mirror.bvh")
    _, go = features.global_pose(ours.lrot, ours.lpos, ours.parents)
    _, gh = features.global_pose(his.lrot, his.lpos, his.parents)
    # CMU units: hips are ~17 units high; the two mirrors agree to a fraction of a unit
    assert np.median(np.abs(go - gh)) < 0.2
    twice = mirror.mirror_clip(mirror.mirror_clip(ours))
    np.testing.assert_allclose(twice.lrot, ours.lrot, atol=1e-6)
    assert mirror.main([str(PFNN / "NewCaptures10_000.bvh"), str(tmp_path / "x.bvh"), "--check"]) in (0, 2)
