"""The scene stepper: contact resolution, movable objects, doors, interactions (triggers,
stages, clips, anchors, IK targets), extensibility (the blend helpers are tested in
test_blend.py, the clip files in test_interactions.py). Core
tests use a freshly initialised network standing in a T-pose (no ../shared); the demo
scene with Holden's weights is tested at the end (skipped without ../shared)."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from data_tools import synth
from pfnn_jax import controller, scene
from pfnn_jax.body.rig import CMU31
from pfnn_jax.body.skeleton import CMU31_PARENTS, fk
from pfnn_jax.geometry import quat
from pfnn_jax.geometry.terrain import procedural
from pfnn_jax.models import network
from pfnn_jax.scene.interactions import EFFECTORS, Interaction, Target, clip_from_keys
from tests.conftest import NETWORK, require_shared


@pytest.fixture(scope="module")
def standing():
    """A controller spec whose network outputs ~Ymean: a T-pose standing still."""
    params = jax.tree_util.tree_map(lambda a: np.asarray(a) * 1e-3, network.init_pfnn(jax.random.PRNGKey(0)))
    off = synth.rest_offsets()
    _, gpos = fk(quat.identity((31,)), jnp.asarray(off), CMU31_PARENTS)
    norm = {"Xmean": np.zeros(342, np.float32), "Xstd": np.full(342, 100.0, np.float32),
            "Ymean": np.zeros(311, np.float32), "Ystd": np.ones(311, np.float32)}
    norm["Ymean"][32:32 + 93] = np.asarray(gpos).ravel()
    return controller.make_spec(params, norm, use_foot_ik=False, rig=CMU31)


def still(c=1):
    return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (c,) + a.shape), controller.Control.make())


def run(spec, st, frames, c=1):
    ctrl = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (frames,) + a.shape), still(c))
    return jax.jit(scene.rollout)(spec, st, ctrl)


def test_objects_walls_crates_stacks_doors(standing):
    """One scene (one compile), four setups far apart on a 10% slope: a character inside a
    wall, one inside a movable crate, one against a door, and two stacked boxes."""
    terr = procedural("slope", size=512)
    objs = [scene.Box("wall", (0, 100, 20), (100, 100, 10)),
            scene.Box("crate", (400, 0, 25), (20, 60, 20), mass=10.0),
            scene.Box("door", (-400, 100, 12), (45, 100, 3), hinge=(-445.0, 12.0), limits=(-1.5, 0.0)),
            scene.Box("a", (0, 0, -400), (20, 10, 20), mass=5.0),
            scene.Box("b", (5, 80, -400), (10, 10, 10), mass=1.0)]
    spec, ost = scene.make_scene(standing, terr, objs)
    st = scene.initial_state(spec, ost, [[0.0, 0.0, 0.0], [400.0, 0.0, 0.0], [-380.0, 0.0, 0.0]])
    h = lambda z: 0.1 * z  # the slope's height
    # no sinking: movable boxes rest on the highest terrain under their corners, b on a
    assert float(st.box_pos[1, 1]) == pytest.approx(60.0 + h(45.0), abs=1e-3)
    assert float(st.box_pos[3, 1]) == pytest.approx(10.0 + h(-380.0), abs=1e-3)
    assert float(st.box_pos[4, 1]) == pytest.approx(float(st.box_pos[3, 1]) + 20.0, abs=1e-3)
    st2, out = run(spec, st, 120, c=3)
    # the wall pushed character 0 straight back (-Z) and did not move
    root = np.asarray(st2.chars.traj_pos[0, controller.NOW])
    assert root[2] < -4.0 and abs(root[0]) < 1e-3
    assert np.abs(np.asarray(out["box_pos"][:, 0]) - np.asarray(st.box_pos[0])).max() < 1e-5
    # the crate was pushed away, slid (friction) and came to rest, riding the slope
    z = np.asarray(out["box_pos"][:, 1, 2])
    assert z[-1] > 30.0 and np.all(np.diff(z[60:]) >= -1e-4) and abs(z[-1] - z[-20]) < 1e-3
    np.testing.assert_allclose(np.asarray(out["box_pos"][:, 1, 1]), 60.0 + h(z + 20.0), atol=1e-3)
    # the stack stays put, no sinking, no jitter
    np.testing.assert_allclose(np.asarray(out["box_pos"][:, 4, 1]), float(st.box_pos[4, 1]), atol=1e-4)
    # the door swung away from character 2, within its limits
    yaw = np.asarray(out["box_yaw"][:, 2])
    assert yaw[-1] < -0.05 and np.all(yaw >= -1.5 - 1e-6)
    assert float(jnp.max(out["penetration"][5:])) < 1.0


def sit_like(obj="seat", **kw):
    clip = clip_from_keys({"name": "dip", "duration": 2.0, "keys": [
        {"t": 0}, {"t": 0.5, "root": [0, -20, 0], "rotations": {"LeftLeg": [60, 0, 0]}}, {"t": 1}]},
        rig=CMU31)
    return Interaction("use_" + obj, obj, zone=(0.0, -60.0), radius=30.0, clip=clip, hold=True, **kw)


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


def test_vmapped_scenes_each_run_as_alone(standing):
    """Scenes vmapped skip the clip layer and IK in the frames where none of them runs an
    interaction, and run it on a gathered half of the batch when at most half do
    (pfnn_jax.base.cond): each scene's frames are still what it gives alone."""
    terr = procedural("flat", size=128)
    it = sit_like(targets=(Target("RightHand", (-25.0, 95.0, -30.0),
                                  ((0, 0), (0.2, 1), (0.8, 1), (1, 0))),))
    spec, ost = scene.make_scene(standing, terr, [scene.Box("seat", (0, 20, 60), (20, 20, 20))], [it])
    inside, outside = [0.0, 0.0, 0.0], [300.0, 0.0, 0.0]
    alone = {k: run(spec, scene.initial_state(spec, ost, [p]), 150)[1] for k, p in
             (("in", inside), ("out", outside))}
    ctrl = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (4, 150) + a.shape), still(1))
    roll = jax.jit(jax.vmap(scene.rollout, in_axes=(None, 0, 0)))
    for layout in (["in", "out", "out", "out"], ["in", "in", "in", "out"]):  # a quarter, three quarters
        states = [scene.initial_state(spec, ost, [inside if k == "in" else outside]) for k in layout]
        st = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *states)
        _, out = roll(spec, st, ctrl)
        for i, k in enumerate(layout):
            np.testing.assert_array_equal(out["active"][i], alone[k]["active"])
            for key in ("gpos", "ik_targets", "ik_weights", "root_pos"):
                np.testing.assert_allclose(out[key][i], alone[k][key], atol=1e-3,
                                           err_msg=f"{layout} {i} {key}")
    assert np.any(np.asarray(alone["in"]["active"]) == 0) and np.all(np.asarray(alone["out"]["active"]) == -1)


def test_many_characters_in_one_scene_take_the_vmapped_layers_with_the_same_frames(standing):
    """Past ``SceneSettings.unroll_characters`` the layers are vmapped over the
    characters; the frames are those of the unrolled layers (two characters in the seats'
    zones, one outside). The vmapped path is forced here with the limit at 0, so the test
    compiles small."""
    terr = procedural("flat", size=128)
    it = sit_like(targets=(Target("RightHand", (-25.0, 95.0, -30.0), ((0, 0), (0.2, 1), (0.8, 1), (1, 0))),))
    spec, ost = scene.make_scene(standing, terr, [scene.Box("seat", (0, 20, 60), (20, 20, 20)),
                                                  scene.Box("seat2", (300, 20, 60), (20, 20, 20))],
                                 [it, sit_like("seat2")])
    st = scene.initial_state(spec, ost, [[0.0, 0.0, 0.0], [300.0, 0.0, 0.0], [-400.0, 0.0, 0.0]])
    ctrl = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (90,) + a.shape), still(3))
    assert spec.settings.unroll_characters >= 3
    un = jax.device_get(jax.jit(scene.rollout)(spec, st, ctrl)[1])
    vspec = dataclasses.replace(spec, settings=dataclasses.replace(spec.settings, unroll_characters=0))
    vm = jax.device_get(jax.jit(scene.rollout)(vspec, st, ctrl)[1])
    np.testing.assert_array_equal(vm["active"], un["active"])
    assert set(np.unique(un["active"][:, 0])) >= {0} and set(np.unique(un["active"][:, 1])) >= {1}
    assert np.all(un["active"][:, 2] == -1)
    for key in ("gpos", "ik_targets", "ik_weights", "root_pos"):
        np.testing.assert_allclose(vm[key], un[key], atol=1e-3, err_msg=key)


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


def test_a_new_interaction_is_one_declaration(standing):
    """Leaning on a wall: a box, a hand target, no clip, no retraining; input still 342."""
    lean = Interaction("lean", "wall", zone=(0.0, -40.0), radius=30.0, duration=1.5, hold=True,
                       targets=(Target("LeftHand", (15.0, 20.0, -10.0)),))
    terr = procedural("flat", size=128)
    spec, ost = scene.make_scene(standing, terr, [scene.Box("wall", (0, 100, 50), (100, 100, 10))], [lean])
    st = scene.initial_state(spec, ost, [[0.0, 0.0, 0.0]])
    st2, out = run(spec, st, 100)
    assert bool(st2.done[0, 0]) and spec.ctrl.xmean.shape == (342,)
    left = EFFECTORS.index("left_hand")
    w = np.asarray(out["ik_weights"][:, 0, left])
    hand = np.asarray(out["gpos"][:, 0, CMU31.joint("LeftHand")])
    err = np.linalg.norm(hand - np.asarray(out["ik_targets"][:, 0, left]), axis=-1)
    assert w.max() > 0.99 and err[w > 0.99].max() < 1.0


def test_scene_validation_errors(standing):
    terr = procedural("flat", size=64)
    with pytest.raises(ValueError, match="no box named 'sofa'"):
        scene.make_scene(standing, terr, [scene.Box("a", (0, 0, 0), (1, 1, 1))], [sit_like("sofa")])
    with pytest.raises(ValueError, match="unique"):
        box = scene.Box("a", (0, 0, 0), (1, 1, 1))
        scene.make_scene(standing, terr, [box, box])
    with pytest.raises(ValueError, match="needs a duration or a clip"):
        scene.make_scene(standing, terr, [scene.Box("a", (0, 0, 0), (1, 1, 1))],
                         [Interaction("x", "a", zone=(0, 0), radius=1.0)])
    with pytest.raises(ValueError, match="target effector 'Nose': rig 'cmu31' has no effector"):
        scene.make_scene(standing, terr, [scene.Box("a", (0, 0, 0), (1, 1, 1))],
                         [sit_like("a", targets=(Target("Nose", (0, 0, 0)),))])
    with pytest.raises(ValueError, match="target effector"):
        Target("", (0, 0, 0))


def test_demo_scene_with_holdens_weights(tmp_path):
    require_shared(NETWORK)
    from experiments import demo_scene

    out = tmp_path / "demo"
    assert demo_scene.main(["--weights", str(NETWORK), "--out", str(out), "--frames", "3000"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["interactions_completed"] == m["interactions_scripted"] == 4
    assert m["non_finite_frames"] == 0 and m["deepest_character_object_penetration_cm"] < 1.0
    assert m["deepest_object_terrain_penetration_cm"] < 1.0 and m["box_displacement_cm"] > 50
    for name in ("left_hand", "right_hand"):
        assert m["ik_target_error_cm"][name]["max_reachable"] < 1.0
    assert m["ik_target_error_cm"]["hips"]["max"] < 1.0
    ev = json.loads((out / "events.json").read_text())
    assert [e["result"] for e in ev] == ["completed"] * 4
    for f in ("motion.bvh", "scene.glb", "viewer.html"):
        assert (out / f).stat().st_size > 1000
    import trimesh

    sc = trimesh.load(out / "scene.glb")
    assert len(sc.geometry) >= 9  # terrain + 8 boxes
    # the viewer plays the scene (objects drawn) in headless Chromium
    import subprocess

    from tests.controller.test_step import chromium_flags

    flags = chromium_flags(tmp_path) + ["--dump-dom", (out / "viewer.html").as_uri() + "#f=700"]
    dom = subprocess.run(flags, capture_output=True, text=True, timeout=120).stdout
    assert 'data-frames-drawn="' in dom and 'data-frames-drawn="0"' not in dom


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


def test_movable_sphere_is_pushed_and_rolls_to_rest_on_the_ground(standing):
    terr = procedural("slope", size=512)
    ball = scene.Sphere("ball", (0.0, 0.0, 35.0), 40.0, mass=5.0)  # the knees overlap it
    spec, ost = scene.make_scene(standing, terr, [ball])
    st = scene.initial_state(spec, ost, [[0.0, 0.0, 0.0]])
    assert float(st.sph_pos[0, 1]) == pytest.approx(40.0 + 0.1 * 35.0, abs=1e-3)  # on the ground
    _, out = run(spec, st, 180)  # a 9 cm shove sends it ~5 m (friction 0.3): it stops in ~2 s
    p = np.asarray(out["sph_pos"][:, 0])
    assert p[-1, 2] > 40.0 and abs(p[-1, 2] - p[-10, 2]) < 1e-3  # pushed, then at rest
    np.testing.assert_allclose(p[:, 1], 40.0 + 0.1 * p[:, 2], atol=1e-3)
    assert float(jnp.max(out["penetration"][5:])) < 1.0


def _random_pose(rig, offsets, seed):
    """A random pose of ``rig`` (world positions and rotations) from random local turns."""
    rng = np.random.default_rng(seed)
    lrot = quat.quat_normalize(jnp.asarray(rng.normal(size=(rig.n_joints, 4)) * [4, 1, 1, 1], jnp.float32))
    grot, gpos = fk(lrot, jnp.asarray(offsets, jnp.float32), rig.parents)
    return gpos, grot, rng


def _limb_ik_a_scatter_per_part(rig, gpos, grot, targets, w, facing):
    """The IK rigs' limbs as first written: per limb, a scatter turning the root's subtree
    by qa about the root, then one turning the middle joint's subtree by qa qb qa^-1
    about the middle joint's new position (the reference for ``rigs.limb_ik``)."""
    from pfnn_jax.scene.spec import limb_chains
    from pfnn_jax.solvers import ik

    chains = limb_chains(rig)
    names = list(chains)
    ch = np.array([chains[n] for n in names])
    e = np.array([EFFECTORS.index(n) for n in names])
    sign = np.array([25.0 if "foot" in n else -25.0 for n in names], np.float32)[:, None]
    down = np.array([[0.0, -20.0 if "hand" in n else 0.0, 0.0] for n in names], np.float32)
    a, b, c = gpos[ch[:, 0]], gpos[ch[:, 1]], gpos[ch[:, 2]]
    qa, qb, _ = ik.two_bone_ik_rotations(a, b, c, targets[e], b + sign * facing + down, weight=w[e])
    qb_w = quat.quat_mul(qa, quat.quat_mul(qb, quat.quat_inv(qa)))
    for k in range(len(names)):
        ja, jb = int(ch[k, 0]), int(ch[k, 1])
        below_a = np.array((jb,) + rig.descendants(jb))
        below_b = np.array(rig.descendants(jb))
        gpos = gpos.at[below_a].set(gpos[ja] + quat.quat_mul_vec(qa[k], gpos[below_a] - gpos[ja]))
        rot_a = np.array((ja,) + tuple(below_a))
        grot = grot.at[rot_a].set(quat.quat_mul(qa[k], grot[rot_a]))
        gpos = gpos.at[below_b].set(gpos[jb] + quat.quat_mul_vec(qb_w[k], gpos[below_b] - gpos[jb]))
        rot_b = np.array((jb,) + tuple(below_b))
        grot = grot.at[rot_b].set(quat.quat_mul(qb_w[k], grot[rot_b]))
    return gpos, grot


def test_limb_ik_moves_each_limb_as_a_scatter_per_part_would():
    """``rigs.limb_ik`` (one pass of rigid parts over the joints) against the per-limb
    scatters it replaced, on random poses, targets and weights: same positions and
    rotations, joints off the limbs untouched, and the hands and feet on reachable
    targets at weight 1."""
    from pfnn_jax.scene.rigs import limb_ik, limb_parts
    from pfnn_jax.scene.spec import limb_chains

    off = synth.rest_offsets()
    chains = limb_chains(CMU31)  # the effectors' order: EFFECTORS starts with the four limbs
    assert list(chains) == list(EFFECTORS[:4])
    roots = np.array([ch[0] for ch in chains.values()] + [CMU31.hips, CMU31.head])
    ends = np.array([ch[2] for ch in chains.values()] + [CMU31.hips, CMU31.head])
    for seed in range(4):
        gpos, grot, rng = _random_pose(CMU31, off, seed)
        # 85% of the way from each limb's root to its end, plus a few cm: within reach
        targets = (gpos[roots] + 0.85 * (gpos[ends] - gpos[roots])
                   + jnp.asarray(rng.normal(size=(6, 3)) * 2, jnp.float32))
        w = jnp.asarray(rng.uniform(0, 1, 6) if seed else np.ones(6), jnp.float32)
        facing = jnp.asarray([np.sin(seed), 0.0, np.cos(seed)], jnp.float32)
        got = limb_ik(CMU31, gpos, grot, targets, w, facing)
        ref = _limb_ik_a_scatter_per_part(CMU31, gpos, grot, targets, w, facing)
        np.testing.assert_allclose(got[0], ref[0], atol=2e-4)
        np.testing.assert_allclose(got[1], ref[1], atol=2e-6)
        off_limbs = limb_parts(CMU31) < 0
        np.testing.assert_array_equal(got[0][off_limbs], gpos[off_limbs])
        np.testing.assert_array_equal(got[1][off_limbs], grot[off_limbs])
        if seed == 0:  # weight 1: the hands and feet on their targets
            assert float(jnp.abs(got[0][ends[:4]] - targets[:4]).max()) < 1e-3
    # every limb's root, middle joint and what hangs below it, nothing else
    assert (limb_parts(CMU31) >= 0).sum() == sum(2 + len(CMU31.descendants(ch[1])) for ch in chains.values())


def test_spine_ik_carries_what_hangs_off_the_spine_and_the_head():
    """``rigs.spine_ik``: every joint hanging off a spine joint (the arms on the chest, a
    head-top joint added to Holden's rig) keeps its offset in that joint's frame, the
    hips and legs stay, and the head reaches a reachable target at weight 1."""
    from pfnn_jax.body.rig import from_roles
    from pfnn_jax.scene.rigs import spine_ik, spine_parts

    names = CMU31.names + ("HeadTop",)
    parents = CMU31.parents + (CMU31.head,)
    rig = from_roles("cmu31+top", names, parents, hips="Hips", shoulders=("LeftArm", "RightArm"),
                     up_legs=("LeftUpLeg", "RightUpLeg"),
                     feet=(("LeftFoot", "LeftToeBase"), ("RightFoot", "RightToeBase")), head="Head")
    off = np.concatenate([synth.rest_offsets(), [[0.0, 10.0, 0.0]]]).astype(np.float32)
    gpos, grot, rng = _random_pose(rig, off, 7)
    target = gpos[rig.head] + jnp.asarray([0.0, -5.0, 6.0], jnp.float32)
    new_pos, new_rot = spine_ik(rig, gpos, grot, target, jnp.float32(1.0))
    assert float(jnp.linalg.norm(new_pos[rig.head] - target)) < 0.05
    part = spine_parts(rig)
    spine = np.array(rig.spine)
    for j in range(rig.n_joints):
        if part[j] < 0:
            np.testing.assert_array_equal(new_pos[j], gpos[j])
            np.testing.assert_array_equal(new_rot[j], grot[j])
            continue
        s = spine[part[j]]  # the spine joint it hangs off (itself for spine joints)
        turn_new = quat.quat_mul(new_rot[s], quat.quat_inv(grot[s]))
        turn_old = quat.quat_mul(new_rot[j], quat.quat_inv(grot[j]))
        assert float(jnp.abs(quat.quat_abs(turn_new) - quat.quat_abs(turn_old)).max()) < 1e-5, names[j]
        want = new_pos[s] + quat.quat_mul_vec(turn_new, gpos[j] - gpos[s])
        np.testing.assert_allclose(new_pos[j], want, atol=1e-3, err_msg=names[j])
    assert part[names.index("HeadTop")] == len(spine) - 1
    assert spine[part[rig.arms[0][2]]] == rig.chest  # a wrist hangs off the chest
    assert float(jnp.linalg.norm(new_pos[-1] - gpos[-1])) > 1.0  # the head-top moved with the head


def test_driven_hinges_take_the_last_driving_characters_angle(standing):
    """The hinge drive (one program for any number of characters) against a loop over the
    characters in order, each overriding the last: random running interactions, some on
    the same door, some without a drive, some characters idle."""
    from pfnn_jax.scene.spec import CURVE_SAMPLES
    from pfnn_jax.scene.step import _drive_hinges

    terr = procedural("flat", size=128)
    boxes = [scene.Box(n, (120.0 * i, 20, 60), (20, 20, 20)) for i, n in enumerate(("a", "b", "c"))]
    its = [sit_like("a", drive=((0, 0), (1, -1.2))), sit_like("b", drive=((0, 0.3), (0.5, 1.0), (1, 0))),
           sit_like("c"), sit_like("a", drive=((0, 0), (1, 0.7)))]
    its[3] = dataclasses.replace(its[3], name="knock_a")
    spec, ost = scene.make_scene(standing, terr, boxes, its)
    rng = np.random.default_rng(0)
    tb = {k: np.asarray(v) for k, v in spec.table.items()}
    for trial in range(20):
        n = int(rng.integers(1, 9))
        st = scene.initial_state(spec, ost, [[0.0, 0.0, 300.0 * c] for c in range(n)])
        active = rng.integers(-1, len(its), n).astype(np.int32)
        t = rng.uniform(0.0, 2.5, n).astype(np.float32)
        st = dataclasses.replace(st, active=jnp.asarray(active), t=jnp.asarray(t),
                                 box_yaw=jnp.asarray(rng.uniform(-1, 1, spec.n_boxes).astype(np.float32)),
                                 door_vel=jnp.asarray(rng.uniform(-1, 1, spec.n_boxes).astype(np.float32)))
        yaw, vel = np.array(st.box_yaw), np.array(st.door_vel)
        for c in range(n):  # the reference: in character order, the later overrides
            a = max(active[c], 0)
            if active[c] < 0 or not tb["has_drive"][a]:
                continue
            u = np.clip(t[c] / tb["length"][a], 0.0, 1.0)
            k = int(np.clip(np.round(u * (CURVE_SAMPLES - 1)), 0, CURVE_SAMPLES - 1))
            yaw[tb["obj"][a]], vel[tb["obj"][a]] = tb["drive"][a, k], 0.0
        got = _drive_hinges(spec, st)
        np.testing.assert_array_equal(np.asarray(got.box_yaw), yaw, err_msg=f"trial {trial}")
        np.testing.assert_array_equal(np.asarray(got.door_vel), vel, err_msg=f"trial {trial}")
