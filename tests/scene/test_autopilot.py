"""pfnn_jax.scene.autopilot.follow: the stick it gives from a root position, leg and wait,
on a hand-made trajectory (no network). ``walk_waypoints`` runs end to end in
tests/scene/test_step.py's demo scene."""

from __future__ import annotations

import types

import numpy as np

from pfnn_jax.controller import NOW
from pfnn_jax.scene.autopilot import follow
from pfnn_jax.scene.spec import DT

WAYPOINTS = [(300.0, 400.0, 0.0), (300.0, 0.0, 0.5)]  # x, z (cm), wait (s): pass through, stand


def _at(x, z):
    """A scene state whose first character's trajectory now-point is at (x, 0, z)."""
    traj = np.zeros((1, NOW + 1, 3), np.float32)
    traj[0, NOW] = (x, 0.0, z)
    return types.SimpleNamespace(chars=types.SimpleNamespace(traj_pos=traj))


def _move(ctrl):
    assert ctrl.move.shape == (1, 2)  # one character's stick
    return np.asarray(ctrl.move[0])


def test_walks_towards_the_waypoint_at_a_speed_that_slows_near_it():
    ctrl, leg, wait = follow(_at(0.0, 0.0), 0, -1.0, WAYPOINTS)
    m = _move(ctrl)
    assert int(leg) == 0 and float(wait) == -1.0
    assert np.allclose(m, np.array([300.0, 400.0]) / 500.0)  # full speed, straight at it
    m = _move(follow(_at(300.0, 370.0), 0, -1.0, WAYPOINTS)[0])  # 30 cm short of it: half speed
    assert np.allclose(m, [0.0, 0.5], atol=1e-6)


def test_a_pass_through_waypoint_moves_on_and_a_waypoint_with_a_wait_stands_for_it():
    _, leg, wait = follow(_at(290.0, 390.0), 0, -1.0, WAYPOINTS)  # within 25 cm, wait 0
    assert int(leg) == 1 and float(wait) == -1.0
    ctrl, leg, wait = follow(_at(300.0, 10.0), 1, -1.0, WAYPOINTS)  # arrives at the last
    assert int(leg) == 1 and float(wait) == 0.5 and np.all(_move(ctrl) == 0.0)  # stands from now
    frames = 0
    while int(leg) == 1:  # stands for 0.5 s, then the leg ends
        ctrl, leg, wait = follow(_at(300.0, 10.0), leg, wait, WAYPOINTS)
        assert np.all(_move(ctrl) == 0.0)
        frames += 1
    assert abs(frames - 0.5 / DT) <= 1 and float(wait) == -1.0
    ctrl, leg, _ = follow(_at(0.0, 0.0), leg, wait, WAYPOINTS)  # past the last: it stands
    assert int(leg) == 2 and np.all(_move(ctrl) == 0.0)
