"""Run metrics (pfnn_jax.controller.metrics) on constructed traces."""


import numpy as np
import pytest

from pfnn_jax.body.rig import CMU31
from pfnn_jax.controller import metrics
from pfnn_jax.geometry import terrain


def test_metrics_on_a_constructed_trace():
    t = 121
    g = np.zeros((t, 31, 3))
    g[:, :, 1] = 50.0
    for j, h in zip(CMU31.contact_joints, CMU31.contact_stance, strict=True):
        g[:, j, 1] = h
    g[:, :, 2] = np.arange(t)[:, None] * 2.0  # everything moves 2 cm/frame along +Z
    c = np.zeros((t, 4))
    c[:, 1] = 1.0  # left toe in contact throughout; it slides 2 cm/frame
    g[:, 5, 1] = 3.0  # and is 1 cm too low: 1 cm error, 1 cm penetration
    root = g[:, 0].copy()
    tv = np.tile([0.0, 0.0, 2.5], (t, 1))
    trace = {"gpos": g, "contacts": c, "root_pos": root, "target_vel": tv,
             "phase": np.linspace(0, 4 * np.pi, t)}
    m = metrics.summarize(trace, terrain.Heightmap.flat(), CMU31)
    assert m["foot_skating_cm_per_frame"]["l_toe"] == pytest.approx(2.0)
    assert np.isnan(m["foot_skating_cm_per_frame"]["l_heel"])
    assert m["contact_height_error_cm"]["mean"] == pytest.approx(1.0)
    assert m["penetration_cm"]["max"] == pytest.approx(1.0)
    assert m["speed_tracking"]["achieved_cm_per_frame"] == pytest.approx(2.0)
    assert m["speed_tracking"]["mean_abs_error_cm_per_frame"] == pytest.approx(0.5)
    assert m["bone_length_error_cm"]["max"] == pytest.approx(0.0, abs=1e-9)
    assert m["cadence_hz"] == pytest.approx(2 / 2.0)  # two cycles in 2 s
    g2 = g.copy()
    g2[7, 3, 0] = np.nan
    assert metrics.summarize({**trace, "gpos": g2}, terrain.Heightmap.flat(),
                             CMU31)["non_finite_frames"] == 1


def test_speed_along_the_target_catches_walking_backwards():
    """A root moving at the target's speed but backwards: the plain speed says 100%, the
    signed speed along the target says -100%."""
    t = 200
    target = np.tile([0.0, 0.0, 2.0], (t, 1))
    back = np.zeros((t, 3))
    back[:, 2] = -2.0 * np.arange(t)
    st = metrics.speed_tracking(back, target)
    assert st["achieved_cm_per_frame"] == pytest.approx(2.0)
    assert st["along_target_cm_per_frame"] == pytest.approx(-2.0) and st["backwards_fraction"] == 1.0
    side = np.zeros((t, 3))
    side[:, 0] = 2.0 * np.arange(t)  # sideways: no progress along the target
    assert metrics.speed_tracking(side, target)["along_target_cm_per_frame"] == pytest.approx(0.0)


def test_time_to_stop_and_start_on_a_known_trace():
    """A root that walks at 2 cm/frame, decelerates linearly over 30 frames after the
    release, stands, and reaches half speed 12 frames after the next press."""
    from pfnn_jax.controller.metrics import time_to_start

    target = np.zeros((300, 3))
    target[:100, 2] = 2.0
    target[200:, 2] = 2.0
    speed = np.zeros(299)
    speed[:100] = 2.0
    speed[100:130] = np.linspace(2.0, 0.0, 30)
    speed[200:] = np.minimum(2.0, np.arange(99) / 12.0)
    root = np.zeros((300, 3))
    root[1:, 2] = np.cumsum(speed)
    stops = metrics.time_to_stop(root, target)
    assert len(stops) == 1 and stops[0] == pytest.approx(28 / 60, abs=1 / 60)
    starts = time_to_start(root, target)
    # one press (frame 200; the walk from frame 0 is no press); displacement 212 -> 213 is
    # the first at half speed, counted from the step 199 -> 200 into the press
    assert len(starts) == 1 and starts[0] == pytest.approx(13 / 60, abs=1 / 60)
    never = root.copy()
    never[1:, 2] = np.cumsum(np.full(299, 2.0))  # never slows down
    assert metrics.time_to_stop(never, target) == [None] or np.isnan(metrics.time_to_stop(never, target)[0])


def test_time_to_turn_on_a_known_trace():
    """The stick turns 90 degrees at frame 120 (the target's direction changes over 5
    frames); the root's heading follows linearly over 40 frames from frame 130, so it is
    90% of the way round 36 displacements later; a second turn back is never followed."""
    T = 480
    yaw_target = np.zeros(T)
    yaw_target[120:] = np.pi / 2
    yaw_target[120:125] = np.linspace(0.3, 1.0, 5) * np.pi / 2
    yaw_target[300:] = 0.0
    target = np.stack([np.sin(yaw_target), np.zeros(T), np.cos(yaw_target)], -1) * 2.0
    yaw_root = np.zeros(T - 1)
    yaw_root[130:170] = np.linspace(0.0, np.pi / 2, 40)
    yaw_root[170:] = np.pi / 2  # and stays there: the turn back at 300 is missed
    steps = np.stack([np.sin(yaw_root), np.zeros(T - 1), np.cos(yaw_root)], -1) * 2.0
    root = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, 0)])
    turns = metrics.time_to_turn(root, target)
    # displacement k (root k -> k + 1) is yaw_root[k]; frame 120's displacement is index 119,
    # the turn counts from there; 90% of 90 degrees is reached at index 130 + 35.1 -> 166
    assert len(turns) == 2
    assert turns[0] == pytest.approx((166 - 119) / 60, abs=1.5 / 60)
    assert turns[1] is None
    # a root that moves along the target itself: 90% of the way within the target's own
    # 5-frame ramp; a straight walk: no turn of the stick, no entries
    follow = np.concatenate([np.zeros((1, 3)), np.cumsum(target[1:], 0)])
    assert metrics.time_to_turn(follow, target)[0] <= 5 / 60
    assert metrics.time_to_turn(root[:100], target[:100]) == []
    # a trace that ends 20 frames after the turn back: too soon to judge, left out
    assert len(metrics.time_to_turn(root[:321], target[:321])) == 1


def test_skating_by_lock_splits_the_contact_frames_by_the_foot_lock():
    """Two feet of two joints each over 5 frames: the left foot locked from frame 2, the
    right never; motion written out so each share and mean is known."""
    from pfnn_jax.controller.metrics import skating_by_lock

    T = 5
    gpos = np.zeros((T, 4, 3))
    gpos[:, 0, 0] = np.arange(T) * 1.0  # l heel moves 1 cm a frame
    gpos[:, 1, 2] = np.arange(T) * 0.5  # l toe 0.5
    gpos[:, 2, 0] = np.arange(T) * 2.0  # r heel 2
    contacts = np.ones((T, 4))
    contacts[:, 3] = 0.0  # the right toe never in contact
    lock = np.zeros((T, 2))
    lock[2:, 0] = 1.0
    out = skating_by_lock(gpos, contacts, lock, [0, 1, 2, 3])
    # moves into frames 1..4: the left foot's 2 joints locked in frames 2, 3, 4 (6 of 12 on)
    assert out["locked_share"] == pytest.approx(6 / 12)
    assert out["locked"] == pytest.approx((3 * 1.0 + 3 * 0.5) / 6)
    assert out["unlocked"] == pytest.approx((1.0 + 0.5 + 4 * 2.0) / 6)
    none = skating_by_lock(gpos, np.zeros((T, 4)), lock, [0, 1, 2, 3])
    assert none["locked_share"] == 0.0 and np.isnan(none["locked"]) and np.isnan(none["unlocked"])
