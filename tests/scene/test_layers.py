"""The interactions at run time (pfnn_jax.scene.layers), through the scene step: a trigger
starts its interaction only in its zone and facing, the clip runs and completes, the
anchor places the pose at the object, a head target bends the spine (FABRIK). Core tests
use a freshly initialised network standing in a T-pose (no ../shared)."""


import numpy as np

from pfnn_jax import scene
from pfnn_jax.body.rig import CMU31
from pfnn_jax.geometry.terrain import procedural
from pfnn_jax.scene.interactions import EFFECTORS, Interaction, Target
from tests.scene.conftest import run, sit_like


def test_interaction_triggers_runs_and_completes(standing):
    terr = procedural("flat", size=128)
    it = sit_like(targets=(Target("RightHand", (-25.0, 95.0, -30.0),
                                  ((0, 0), (0.2, 1), (0.8, 1), (1, 0))),))
    spec, ost = scene.make_scene(standing, terr, [scene.Box("seat", (0, 20, 60), (20, 20, 20))], [it])
    st = scene.initial_state(spec, ost, [[0.0, 0.0, 0.0]])  # inside the zone (60 cm in front)
    st2, out = run(spec, st, 150)
    active = np.asarray(out["active"][:, 0])
    assert active[0] == 0 and np.all(active[:110] == 0) and np.all(active[130:] == -1)
    assert bool(st2.done[0, 0])
    hips = np.asarray(out["gpos"][:, 0, CMU31.hips, 1])
    assert hips[60] < hips[0] - 15 and abs(hips[-1] - hips[0]) < 1.0  # dips with the clip, returns
    # the hand reaches its target while the weight is 1 (the target is within reach)
    right = EFFECTORS.index("right_hand")
    w = np.asarray(out["ik_weights"][:, 0, right])
    on = w > 0.99
    assert on.sum() > 30
    hand = np.asarray(out["gpos"][on, 0, CMU31.joint("RightHand")])
    target = np.asarray(out["ik_targets"][on, 0, right])
    err = np.linalg.norm(hand - target, axis=-1)
    assert err.max() < 1.0
    # a completed interaction does not trigger again
    _, out2 = run(spec, st2, 150)  # same length: the compiled rollout is reused
    assert np.all(np.asarray(out2["active"]) == -1)


def test_trigger_needs_the_facing(standing):
    terr = procedural("flat", size=128)
    it = sit_like(facing=(0.0, -1.0), max_angle=45.0)  # must face away from the seat
    spec, ost = scene.make_scene(standing, terr, [scene.Box("seat", (0, 20, 60), (20, 20, 20))], [it])
    st = scene.initial_state(spec, ost, [[0.0, 0.0, 0.0]])  # faces +Z, towards the seat
    _, out = run(spec, st, 20)
    assert np.all(np.asarray(out["active"]) == -1)


def test_anchor_places_the_pose_at_the_object(standing):
    terr = procedural("flat", size=128)
    it = sit_like(anchor=(0.0, -30.0, np.pi))
    spec, ost = scene.make_scene(standing, terr, [scene.Box("seat", (0, 20, 60), (20, 20, 20))], [it])
    st = scene.initial_state(spec, ost, [[10.0, 0.0, 5.0]])
    _, out = run(spec, st, 70)
    hips = np.asarray(out["gpos"][60, 0, CMU31.hips])
    np.testing.assert_allclose(hips[[0, 2]], [0.0, 30.0], atol=1.0)  # at the anchor...
    left = np.asarray(out["gpos"][60, 0, CMU31.joint("LeftUpLeg")] - out["gpos"][60, 0, CMU31.hips])
    assert left[0] < 0  # ...turned to face -Z (its left is now -X)


def test_head_target_bends_the_spine_with_fabrik(standing):
    """A "Head" target (FABRIK on LowerBack .. Head): the head reaches it, the spine's bone
    lengths are kept and the arms move with the chest."""
    look = Interaction("look", "shelf", zone=(0.0, -50.0), radius=30.0, duration=1.5, hold=True,
                       targets=(Target("Head", (0.0, 20.0, -25.0)),))  # lower and forwards
    terr = procedural("flat", size=128)
    spec, ost = scene.make_scene(standing, terr, [scene.Box("shelf", (0, 120, 50), (30, 10, 10))], [look])
    st = scene.initial_state(spec, ost, [[0.0, 0.0, 0.0]])
    _, out = run(spec, st, 80)
    e = EFFECTORS.index("head")
    w = np.asarray(out["ik_weights"][:, 0, e])
    g = np.asarray(out["gpos"][:, 0])
    on = w > 0.999
    assert on.sum() > 10
    head, chest, shoulder = CMU31.head, CMU31.joint("Spine1"), CMU31.joint("LeftShoulder")
    err = np.linalg.norm(g[on, head] - np.asarray(out["ik_targets"][on, 0, e]), axis=-1)
    assert err.max() < 1.0
    spine = np.array(CMU31.spine)
    lengths = np.linalg.norm(np.diff(g[:, spine], axis=1), axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(lengths[0], lengths.shape), atol=1e-3)
    # the shoulders stay attached to the chest (Spine1), whatever the bend
    d = np.linalg.norm(g[:, shoulder] - g[:, chest], axis=-1)
    np.testing.assert_allclose(d, d[0], atol=1e-3)
    assert g[on, head, 2].mean() > g[0, head, 2] + 10  # the head went forwards
