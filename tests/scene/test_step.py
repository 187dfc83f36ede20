"""The scene stepper (pfnn_jax.scene.step): the hinge drive, vmapped scenes and characters,
extensibility (the interactions' triggers, anchors and IK targets are tested in
test_layers.py, the
objects are tested in test_objects.py, the IK rigs in test_rigs.py, the clip files in
test_interactions.py, the blend helpers in tests/solvers/test_blend.py, the spec's
checks in test_spec.py). Core tests use a
freshly initialised network standing in a T-pose (no ../shared); the demo scene with
Holden's weights is tested at the end (skipped without ../shared)."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax import scene
from pfnn_jax.body.rig import CMU31
from pfnn_jax.geometry.terrain import procedural
from pfnn_jax.scene.interactions import EFFECTORS, Interaction, Target
from tests.conftest import NETWORK, require_shared
from tests.scene.conftest import run, sit_like, still


@pytest.mark.slow  # (make test-all runs it)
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


@pytest.mark.slow  # (make test-all runs it)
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


def test_only_the_first_characters_interact(standing):
    """``SceneSettings.interacting=1`` with ``layer_tiers=()`` (the playground's): the
    first character takes its interaction with the frames it has when every character
    may interact; the second, standing in the other seat's zone, walks past (never
    active, its pose that of a scene without interactions, no IK targets)."""
    terr = procedural("flat", size=128)
    it = sit_like(targets=(Target("RightHand", (-25.0, 95.0, -30.0), ((0, 0), (0.2, 1), (0.8, 1), (1, 0))),))
    boxes = [scene.Box("seat", (0, 20, 60), (20, 20, 20)), scene.Box("seat2", (300, 20, 60), (20, 20, 20))]
    starts = [[0.0, 0.0, 0.0], [300.0, 0.0, 0.0], [-400.0, 0.0, 0.0]]
    ctrl = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (90,) + a.shape), still(3))

    def frames(interactions, **settings):
        spec, ost = scene.make_scene(standing, terr, boxes, interactions,
                                     settings=scene.SceneSettings(unroll_characters=0, layer_tiers=(),
                                                                  **settings))
        return jax.device_get(jax.jit(scene.rollout)(spec, scene.initial_state(spec, ost, starts), ctrl)[1])

    both = [it, sit_like("seat2")]
    every, first, none = frames(both), frames(both, interacting=1), frames([])
    assert set(np.unique(every["active"][:, 0])) >= {0} and set(np.unique(every["active"][:, 1])) >= {1}
    np.testing.assert_array_equal(first["active"][:, 0], every["active"][:, 0])
    for key in ("gpos", "ik_targets", "ik_weights", "root_pos"):
        np.testing.assert_allclose(first[key][:, 0], every[key][:, 0], atol=1e-3, err_msg=key)
    assert np.all(first["active"][:, 1:] == -1)
    assert not np.any(first["ik_weights"][:, 1:]) and not np.any(first["ik_targets"][:, 1:])
    np.testing.assert_allclose(first["gpos"][:, 1:], none["gpos"][:, 1:], atol=1e-3)
    assert np.abs(every["gpos"][:, 1] - none["gpos"][:, 1]).max() > 5.0  # seat2's clip moved it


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


@pytest.mark.slow  # (make test-all runs it)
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

    from tests.conftest import chromium_flags

    flags = chromium_flags(tmp_path) + ["--dump-dom", (out / "viewer.html").as_uri() + "#f=700"]
    dom = subprocess.run(flags, capture_output=True, text=True, timeout=120).stdout
    assert 'data-frames-drawn="' in dom and 'data-frames-drawn="0"' not in dom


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
