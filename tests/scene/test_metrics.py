"""pfnn_jax.scene.metrics on hand-made rollout outputs with known answers: the events of
each interaction, a frame that is not finite, a box sunk into the ground, an IK target
missed by a known distance, the box's displacement."""

from __future__ import annotations

import types

import numpy as np
import pytest

from pfnn_jax import scene
from pfnn_jax.body.rig import EFFECTORS
from pfnn_jax.geometry.terrain import Heightmap
from pfnn_jax.scene.metrics import interaction_events, scene_metrics
from pfnn_jax.scene.spec import limb_chains


def test_interaction_events_give_first_and_last_frames_and_the_result():
    pairs = (("open", "door"), ("sit", "chair"), ("push", "box"))
    its = [types.SimpleNamespace(name=n, obj=o) for n, o in pairs]
    active = np.array([-1, 0, 0, -1, 1, 1, 1, -1])
    ev = interaction_events(active, np.array([True, False, False]), its)
    assert ev[0] == {"interaction": "open", "object": "door", "start_frame": 1, "end_frame": 2,
                     "result": "completed"}
    assert (ev[1]["start_frame"], ev[1]["end_frame"], ev[1]["result"]) == (4, 6, "started")
    assert ev[2]["start_frame"] is None and ev[2]["result"] == "not reached"


def test_scene_metrics_on_a_constructed_rollout(standing):
    objs = [scene.Box("box", (0.0, 20.0, 100.0), (20.0, 20.0, 20.0), mass=10.0)]
    spec, _ = scene.make_scene(standing, Heightmap.flat(64), objs)
    rig = spec.ctrl.rig
    T, J, E = 10, rig.n_joints, len(EFFECTORS)
    g = np.zeros((T, 1, J, 3), np.float32)
    g[..., 1] = np.linspace(100.0, 0.0, J)  # a standing column of joints
    g[7, 0, 3, 0] = np.nan  # one frame not finite
    box = np.tile(np.array([0.0, 20.0, 100.0], np.float32), (T, 1, 1))
    box[4, 0, 1] = 18.0  # sunk 2 cm into the ground on one frame
    tw, tg = np.zeros((T, 1, E), np.float32), np.zeros((T, 1, E, 3), np.float32)
    hand = EFFECTORS.index("left_hand")
    wrist = limb_chains(rig)["left_hand"][-1]
    tw[2:5, 0, hand] = 1.0
    tg[2:5, 0, hand] = g[2:5, 0, wrist] + np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    outs = {"gpos": g, "penetration": np.array([0.0, 0.5, 1.5] + [0.0] * 7, np.float32), "box_pos": box,
            "box_yaw": np.zeros((T, 1), np.float32), "ik_weights": tw, "ik_targets": tg,
            "contacts": np.zeros((T, 1, 4), np.float32)}
    box0, box1 = np.array([0.0, 20.0, 100.0]), np.array([3.0, 20.0, 104.0])
    m = scene_metrics(spec, outs, box0, box1, Heightmap.flat(64))
    assert m["frames"] == T and m["non_finite_frames"] == 1
    assert m["deepest_character_object_penetration_cm"] == pytest.approx(1.5)
    assert m["deepest_object_terrain_penetration_cm"] == pytest.approx(2.0, abs=1e-4)
    err = m["ik_target_error_cm"]["left_hand"]
    assert err["frames"] == 3 and err["mean"] == pytest.approx(7.0 / 3, abs=1e-4)
    assert err["max"] == pytest.approx(4.0, abs=1e-4)
    assert set(m["ik_target_error_cm"]) == {"left_hand"}  # no other target had its weight at 1
    assert m["box_displacement_cm"] == pytest.approx(5.0)
