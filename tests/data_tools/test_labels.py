import glob

import numpy as np
import pytest

from data_tools import build_database, database, features, labels
from pfnn_jax.body.layout import Layout
from pfnn_jax.io import bvh
from tests.conftest import SHARED, require_shared

MOCAP = SHARED / "mocap"


def test_phase_from_footsteps():
    steps = [(10, 30), (50, 70), (90, None)]
    p = labels.phase_from_footsteps(steps, 200)
    assert np.isnan(p[:10]).all() and p[10] == 0.0 and p[30] == 0.5 and p[50] == 0.0
    np.testing.assert_allclose(p[20], 0.25)
    np.testing.assert_allclose(p[89], 0.5 + 0.5 * 19 / 20)
    assert p[90] == 0.0 and np.isfinite(p[90:130]).all() and np.isnan(p[130:]).all()


def synthetic_contacts(events, n):
    c = np.zeros((n, 4))
    for f, foot in events:
        cols = (0, 1) if foot == "L" else (2, 3)
        c[f:f + 20, cols] = 1.0
    return c


def test_auto_footsteps_alternate_start_right_and_fill_standing():
    ev = [(5, "L"), (20, "R"), (50, "L"), (52, "L"), (80, "R"), (110, "L"), (400, "R"), (430, "L"),
          (460, "R")]
    steps = labels.auto_footsteps(synthetic_contacts(ev, 600))
    assert steps[0][0] == 20  # the first right-foot touch-down starts the first cycle
    flat = [f for a, b in steps for f in (a, b) if f is not None]
    assert flat == sorted(flat) and 52 not in flat  # repeated left touch-down dropped
    # the 290-frame standing gap gets virtual footsteps about 1 s apart
    gaps = np.diff(flat)
    assert gaps.max() <= 90 and len(flat) > 9


def test_auto_footsteps_follow_holden_hand_labels():
    """On Holden's clips the automatic cycles start within a few frames of his labels."""
    require_shared(MOCAP / "pfnn")
    for c in ("LocomotionFlat04_000", "NewCaptures10_000"):
        clip, prof, stride, _ = database.load_clip(MOCAP / "pfnn" / f"{c}.bvh")
        cf = features.clip_frames(clip.lrot, clip.lpos, clip.parents, prof.indices(clip.names))
        auto = labels.auto_footsteps(np.concatenate([cf.contacts, cf.contacts[-1:]]))
        his = [a // stride for a, b, _ in labels.read_footsteps(MOCAP / "pfnn" / f"{c}_footsteps.txt")]
        starts = np.array([a for a, _ in auto])
        d = np.array([np.min(np.abs(starts - h)) for h in his])
        assert np.median(d) <= 5, (c, d)


def test_auto_gait():
    n = 600
    speed = np.concatenate([np.zeros(150), np.full(150, 2.0), np.full(150, 5.0), np.full(150, 2.0)])
    head = np.full(n, 160.0)
    head[500:] = 80.0  # crouching at the end (half the standing head height)
    foot = np.zeros(n)
    g = labels.auto_gait(speed, head, foot)
    np.testing.assert_allclose(g.sum(1), 1.0, atol=1e-6)
    assert g[75, 0] > 0.99 and g[225, 1] > 0.99 and g[375, 2] > 0.99 and g[560, 3] > 0.9
    foot[200:230] = 30.0  # both feet in the air for 30 frames
    g = labels.auto_gait(speed, head, foot)
    assert g[215, 4] > 0.99
    assert 0 < g[150, 0] < 1  # crossfade at the stand -> walk transition


def test_other_skeleton_dims_auto_labels():
    require_shared(MOCAP / "bandai")
    r = database.build_clip(MOCAP / "bandai" / "dataset-2_walk_normal_001.bvh")
    # 22 joints in the file; the static joint_Root above the hips is folded away: 21 in the rig
    assert r.X.shape[1] == Layout(21).x_dim == 282 and r.Y.shape[1] == Layout(21).y_dim
    assert r.report["labels"]["source"] == "auto" and r.report["profile"] == "bandai"
    assert 0.010 < r.Y[:, 3].mean() < 0.025  # walking cadence, cycles per 60 fps frame
    gaits = r.X[:, 48:120].reshape(-1, 6, 12).mean((0, 2))
    assert gaits[1] > 0.9  # walk


@pytest.mark.slow  # a sweep over every file of ../shared/mocap (about 45 s); make test-all runs it
def test_every_shared_file_builds_or_fails_documented():
    files = sorted(glob.glob(str(MOCAP / "*" / "*.bvh")))
    if not files:
        require_shared(MOCAP)
    built = 0
    for f in files:
        try:
            r = database.build_clip(f)
            database.check_finite(r)
            built += 1
        except database.ClipError as e:
            msg = str(e)
            assert f in msg, msg
            assert any(k in msg for k in ("implausible", "no built-in profile", "PFNN window",
                                          "no complete locomotion cycle", "PFNN windows need")), msg
    assert built >= 15  # the 120-frame windows rule out the shortest clips


def test_parallel_workers_match_serial(tmp_path):
    require_shared(MOCAP / "bandai")
    paths = [str(MOCAP / "bandai" / f"dataset-2_walk_normal_00{i}.bvh") for i in (1, 2)]
    build_database.build(paths, tmp_path / "a", workers=1, progress=False)
    build_database.build(paths, tmp_path / "b", workers=2, progress=False)
    for name in ("X.npy", "Y.npy", "P.npy", "Xstd.bin"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_truncated_label_file_is_an_error(tmp_path):
    require_shared(MOCAP / "pfnn")
    src = MOCAP / "pfnn"
    for ext in (".bvh", ".gait", "_footsteps.txt"):
        (tmp_path / f"clip{ext}").write_bytes((src / f"NewCaptures10_000{ext}").read_bytes())
    lines = (src / "NewCaptures10_000.phase").read_text().splitlines()
    (tmp_path / "clip.phase").write_text("\n".join(lines[:-5]))
    with pytest.raises(ValueError, match="clip.phase"):
        database.build_clip(tmp_path / "clip.bvh")
    assert bvh.read_bvh(tmp_path / "clip.bvh").num_frames == len(lines)


def test_standing_only_clip_gets_virtual_footsteps():
    """Both feet down throughout (Bandai's standing clips): alternating virtual footsteps
    every STANDING_CYCLE frames from the start, so the phase cycles slowly over the clip."""
    n = 400
    steps = labels.auto_footsteps(np.ones((n, 4)))
    frames = sorted([a for a, _ in steps] + [b for _, b in steps if b is not None])
    # from the first touch-down (the contact cleaning may move it a frame or two off 0)
    assert frames[0] <= labels.MIN_CONTACT and frames == list(range(frames[0], n, labels.STANDING_CYCLE))
    assert all(b - a == labels.STANDING_CYCLE for a, b in steps if b is not None)
    phase = labels.phase_from_footsteps(steps, n)
    ok = ~np.isnan(phase)
    assert ok.sum() >= 300 and np.all(np.diff(phase[ok][:100]) > 0)
    # a walk with a long stand at its end: the stand is stepped through, the walk unchanged
    c = np.zeros((n, 4))
    for k, f in enumerate(range(0, 120, 30)):
        c[f:f + 15, [0, 1] if k % 2 else [2, 3]] = 1
    c[150:] = 1
    walk = labels.auto_footsteps(c[:150])
    both = labels.auto_footsteps(c)
    assert both[:len(walk) - 1] == walk[:-1] and len(both) > len(walk)
