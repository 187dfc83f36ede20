"""Scene files (pfnn_jax.scene.file): what a file declares becomes the same Box, Sphere,
Interaction and Target values as written in code, placed on the terrain; the demo's file;
a mistake is one InputError naming the file and field; the playground's ``--scene FILE``."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from experiments.demo_scene import DEMO_SCENE
from pfnn_jax import scene
from pfnn_jax.base.errors import InputError
from pfnn_jax.body.rig import CMU31
from pfnn_jax.geometry.terrain import Heightmap
from pfnn_jax.scene.file import load_scene
from pfnn_jax.scene.interactions import Target, load_clip

CLIPS = Path(DEMO_SCENE).parent.parent / "clips"


def _ramp():
    """Ground rising 0.1 cm per cm of x (and nothing along z), 0 at x = 0."""
    size, hs = 64, 10.0
    x = (np.arange(size) - size / 2 + 0.5) * hs
    return Heightmap(jnp.asarray(np.tile(0.1 * x, (size, 1)), jnp.float32), hs)


def _write(tmp_path, d, name="scene.json"):
    p = tmp_path / name
    p.write_text(json.dumps(d))
    return p


def _scene(tmp_path):
    (tmp_path / "clips").mkdir()
    (tmp_path / "clips" / "sit.json").write_text((CLIPS / "sit.json").read_text())
    return {
        "objects": [
            {"name": "crate", "box": {"centre": [50, 20, 100], "half": [20, 20, 20], "mass": 10,
                                      "friction": 0.4, "yaw": 0.5}},
            {"name": "stool", "box": {"centre": [-40, 15, 0], "half": [15, 15, 15],
                                      "ground": [-40, 0, 30, 5]}},
            {"name": "gate", "box": {"centre": [0, 100, 300], "half": [48, 100, 3], "hinge": [-50, 300],
                                     "limits": [-1.6, 0.0]}},
            {"name": "ball", "sphere": {"centre": [100, 10, -50], "radius": 10, "mass": 2}}],
        "interactions": [
            {"name": "perch", "object": "stool", "zone": [0, -40], "radius": 35, "clip": "clips/sit.json",
             "hold": True, "anchor": [0, -8, 180], "collide": False,
             "targets": [{"effector": "hips", "position": [0, 30, 2], "height_scale": 50,
                          "curve": [[0, 0], [0.5, 1], [1, 0]]}]},
            {"name": "knock", "object": "gate", "zone": [0, -60], "radius": 40, "duration": 1.5,
             "facing": [0, 1], "max_angle": 45, "drive": [[0, 0], [1, -0.3]]}],
        "waypoints": [[0, 0, 0], [0, 200, 1.5]],
    }


def test_a_scene_file_declares_the_values_code_would(tmp_path):
    terr = _ramp()
    rig = dataclasses.replace(CMU31, hip_height=93.0 * 1.2)
    objects, interactions, waypoints = load_scene(_write(tmp_path, _scene(tmp_path)), terr, rig)
    ground = lambda x: float(terr.sample(np.float32(x), np.float32(0.0)))
    assert ground(50.0) == pytest.approx(5.0, abs=0.05)  # the ramp itself
    assert objects[0] == scene.Box("crate", (50.0, ground(50.0) + 20.0, 100.0), (20.0, 20.0, 20.0), yaw=0.5,
                                   mass=10.0, friction=0.4)
    # the stool stands on the highest ground under its footprint: its +x corners
    assert objects[1].centre == (-40.0, ground(-10.0) + 15.0, 0.0)
    assert objects[2].hinge == (-50.0, 300.0) and objects[2].limits == (-1.6, 0.0) and objects[2].mass == 0.0
    assert objects[3] == scene.Sphere("ball", (100.0, ground(100.0) + 10.0, -50.0), 10.0, mass=2.0)
    perch, knock = interactions
    sit = load_clip(CLIPS / "sit.json", rig=rig)
    assert perch.clip.duration == sit.duration and np.array_equal(perch.clip.rot, sit.rot)
    assert np.array_equal(perch.clip.root, sit.root) and np.array_equal(perch.clip.mask, sit.mask)
    assert perch.anchor == (0.0, -8.0, pytest.approx(math.pi)) and perch.hold and not perch.collide
    assert perch.targets == (Target("hips", (0.0, pytest.approx(30.0 + 50.0 * 0.2), 2.0),
                                    ((0.0, 0.0), (0.5, 1.0), (1.0, 0.0))),)
    assert knock.clip is None and knock.length == 1.5 and knock.max_angle == 45.0
    assert knock.drive == ((0.0, 0.0), (1.0, -0.3)) and knock.fade == 0.4 and knock.collide
    assert waypoints == [(0.0, 0.0, 0.0), (0.0, 200.0, 1.5)]
    spec, _ = scene.make_scene(_controller_spec(rig), terr, objects, interactions)  # the stepper takes it
    assert len(spec.interactions) == 2


def _controller_spec(rig):
    """A freshly initialised network on ``rig`` standing at the rig's hips height."""
    import jax

    from pfnn_jax import controller
    from pfnn_jax.models import network

    lay = rig.layout
    params = jax.tree_util.tree_map(np.asarray, network.init_pfnn(
        jax.random.PRNGKey(0), (lay.x_dim, 512, 512, lay.y_dim)))
    norm = {"Xmean": np.zeros(lay.x_dim, np.float32), "Xstd": np.full(lay.x_dim, 20.0, np.float32),
            "Ymean": np.zeros(lay.y_dim, np.float32), "Ystd": np.ones(lay.y_dim, np.float32)}
    norm["Ymean"][lay.y_joint_pos + 1:lay.y_joint_vel:3] = rig.hip_height
    return controller.make_spec(params, norm, rig=rig)


def test_the_demo_scene_file_holds_the_door_the_chairs_the_box_and_the_walk():
    terr = Heightmap.flat(64)
    objects, interactions, waypoints = load_scene(DEMO_SCENE, terr, CMU31)
    assert [o.name for o in objects] == ["wall_left", "wall_right", "door", "chair_a", "chair_a_back",
                                         "chair_b", "chair_b_back", "box"]
    assert [i.name for i in interactions] == ["open_door", "sit_chair_a", "sit_chair_b", "push_box"]
    assert len(waypoints) == 9 and objects[-1].mass == 25.0 and objects[2].hinge == (-50.0, 300.0)
    assert interactions[0].targets[0].position == (40.0, 10.0, -5.0)  # Holden's hips height: no scaling


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["objects"][0]["box"].update(size=3), "objects[0].box: unknown field 'size'"),
    (lambda d: d["objects"][0]["box"].pop("half"), "objects[0].box.half: missing"),
    (lambda d: d["objects"][0]["box"].update(half=[1, 2]), "objects[0].box.half: a list of 3"),
    (lambda d: d["objects"][0]["box"].update(mass=float("nan")), "objects[0].box.mass: a finite number"),
    (lambda d: d["objects"][0]["box"].update(mass=-1), "objects[0].box.mass: -1 is outside"),
    (lambda d: d["objects"][2]["box"].update(limits=[0.5, -0.5]), "objects[2].box.limits: the first"),
    (lambda d: d["objects"][3].update(box={"centre": [0, 0, 0], "half": [1, 1, 1]}), "give one of"),
    (lambda d: d["objects"][1].update(name="crate"), "the name 'crate' is used twice"),
    (lambda d: d["objects"][1].update(name=""), "objects[1].name: a name"),
    (lambda d: d["interactions"][0].update(object="sofa"), "interactions[0].object: 'sofa' is not an object"),
    (lambda d: d["interactions"][0].pop("radius"), "interactions[0].radius: missing"),
    (lambda d: d["interactions"][0].update(clip="clips/none.json"), "none.json"),
    (lambda d: d["interactions"][0].update(hold="yes"), "interactions[0].hold: true or false"),
    (lambda d: d["interactions"][0]["targets"][0].update(curve=[[0.5, 0], [0.2, 1]]), "times must rise"),
    (lambda d: d["interactions"][0]["targets"][0].update(curve=[[0, 0], [1, 2]]),
     "values outside [0.0, 1.0]"),
    (lambda d: d["interactions"][1].update(duration=0), "interactions[1]: an interaction without a clip"),
    (lambda d: d["interactions"][1].update(max_angle=270), "interactions[1].max_angle: 270 is outside"),
    (lambda d: d["waypoints"].append([1, 2]), "waypoints[2].w: a list of 3"),
    (lambda d: d.update(doors=[]), "unknown field 'doors'"),
    (lambda d: d.update(objects={}), "scene.json.objects: a list"),
])
def test_a_mistake_in_a_scene_file_is_one_error_naming_the_field(tmp_path, edit, message):
    d = _scene(tmp_path)
    edit(d)
    with pytest.raises(InputError, match=__import__("re").escape(message)) as e:
        load_scene(_write(tmp_path, d), _ramp(), CMU31)
    assert "scene.json" in str(e.value) and "\n" not in str(e.value)


def test_a_scene_file_that_is_not_json_names_its_line(tmp_path):
    p = tmp_path / "scene.json"
    p.write_text('{"objects": [\n  {"name": "a",}\n]}')
    with pytest.raises(InputError, match=r"scene.json: cannot read the scene file: not valid JSON.*line 2"):
        load_scene(p, _ramp(), CMU31)


def test_the_playground_shows_a_scene_files_objects_and_triggers_its_interaction(tmp_path):
    """``--scene FILE``: the world holds the file's objects, and a character standing in
    a declared zone is in reach of that interaction (no code names it)."""
    from experiments.playground.world import World, build_scene

    cspec = _controller_spec(CMU31)
    terr = Heightmap.flat(128)
    objects, interactions = build_scene(str(_write(tmp_path, _scene(tmp_path))), cspec, terr)
    w = World(cspec, terr, objects, interactions, players=1)
    assert list(w.spec.names[:w.spec.n_boxes]) == ["crate", "stool", "gate"]
    assert [i.name for i in w.spec.interactions] == ["perch", "knock"]
    root = np.array([[-40.0, 0.0, -40.0]])  # the stool's zone (0, -40) in its frame
    assert w.in_reach(root)[0].tolist() == [True, False]
    with pytest.raises(InputError, match="--scene nowhere.json: no such scene file"):
        build_scene("nowhere.json", cspec, terr)
