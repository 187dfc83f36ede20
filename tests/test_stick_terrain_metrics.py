"""Scripted stick input, procedural terrain and its mesh, run metrics, and the BVH of a
global pose sequence."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax.body import skeleton
from pfnn_jax.body.rig import CMU31
from pfnn_jax.controller import metrics, stick
from pfnn_jax.geometry import quat, terrain
from pfnn_jax.io import bvh


@pytest.mark.parametrize("name", sorted(stick.SCRIPTS))
def test_named_scripts_shapes_and_ranges(name):
    c = stick.get(name, 700)
    assert c.move.shape == (700, 2) and c.camera_dir.shape == (700, 3) and c.run.shape == (700,)
    assert np.all(np.abs(np.asarray(c.move)) <= 1.0 + 1e-6)
    for f in (c.run, c.strafe, c.crouch, c.responsive):
        assert np.all((np.asarray(f) >= 0) & (np.asarray(f) <= 1))


def test_scripts_do_what_they_say():
    assert np.all(np.asarray(stick.jog_forward(10).run) == 1)
    assert np.all(np.asarray(stick.crouch_walk(10).crouch) == 1)
    sg = np.asarray(stick.stop_and_go(1200).move)
    assert sg[:300, 1].min() == 1 and sg[300:600, 1].max() == 0 and sg[600:900, 1].min() == 1
    circ = np.asarray(stick.circle(720).move)  # one turn in 12 s
    ang = np.unwrap(np.arctan2(circ[:, 0], circ[:, 1]))
    assert ang[-1] - ang[0] == pytest.approx(2 * np.pi * 719 / 720, rel=1e-4)
    zz = np.asarray(stick.zigzag(480).move)
    assert np.sign(zz[0, 0]) != np.sign(zz[130, 0])
    st = stick.strafe(400)
    assert np.all(np.asarray(st.strafe) == 1) and np.all(np.asarray(st.move)[:, 1] == 0)


def test_json_keys_step_and_linear(tmp_path):
    p = tmp_path / "c.json"
    p.write_text(json.dumps({"keys": [{"t": 0, "move": [0, 1]}, {"t": 1.0, "move": [1, 0], "run": 1},
                                      {"t": 2.0, "crouch": 1}]}))
    c = stick.from_json(p, 180)
    mv = np.asarray(c.move)
    assert np.allclose(mv[59], [0, 1]) and np.allclose(mv[60], [1, 0]) and np.allclose(mv[150], [1, 0])
    assert np.asarray(c.run)[59] == 0 and np.asarray(c.run)[60] == 1 and np.asarray(c.crouch)[130] == 1
    p.write_text(json.dumps({"interpolate": "linear", "keys": [{"t": 0, "move": [0, 0]},
                                                               {"t": 1, "move": [1, 0]}]}))
    assert np.asarray(stick.from_json(p, 61).move)[30, 0] == pytest.approx(0.5)


@pytest.mark.parametrize("text, msg", [
    ("{", "not valid JSON"),
    ('{"keys": []}', "non-empty list"),
    ('{"keys": [{"t": 0, "mvoe": [0, 1]}]}', "keys[0]: unknown field(s) ['mvoe']"),
    ('{"keys": [{"t": 0}, {"t": 0}]}', "keys[1]: times must start at 0 and increase"),
    ('{"keys": [{"t": 0, "move": [0]}]}', "keys[0]: field 'move' must be a list of 2"),
    ('{"keys": [{"t": 0, "run": NaN}]}', "keys[0]: field 'run' must be a number"),
    ('{"fps": 60, "speed": 2, "keys": [{"t": 0}]}', "unknown top-level field(s) ['speed']"),
    ('{"keys": [{"t": 0, "run": 1e9}]}', "keys[0]: field 'run' must be a number in [0, 1]"),
    ('{"keys": [{"t": 0, "responsive": 1e9}]}', "field 'responsive' must be a number in [0, 1]"),
    ('{"keys": [{"t": 0, "move": [0, 3]}]}', "field 'move' must be a list of 2 numbers in [-1, 1]"),
    ('{"keys": [{"t": 0, "move": "ab"}]}', "field 'move' must be a list of 2"),
    ('{"keys": [{"t": 0, "camera": [0, 0]}]}', "field 'camera' must be a non-zero"),
    ('{"fps": -60, "keys": [{"t": 0}]}', "'fps' must be a number in (0, 10000]"),
    ('{"fps": 0, "keys": [{"t": 0}]}', "'fps' must be a number in (0, 10000]"),
    ('{"keys": [{"t": null}]}', "keys[0]: 't' must be a finite number"),
    ('{"keys": [{"t": "abc"}]}', "keys[0]: 't' must be a finite number"),
])
def test_json_errors_name_the_key_and_field(tmp_path, text, msg):
    assert_error_names_file(lambda p: stick.from_json(p, 10), tmp_path / "bad.json", text, msg)


def assert_error_names_file(read, path, text, msg):
    """``read(path)`` of a file holding ``text`` raises a ValueError naming the file and ``msg``."""
    path.write_text(text)
    with pytest.raises(ValueError) as e:
        read(path)
    assert msg in str(e.value) and path.name in str(e.value), str(e.value)


def test_unknown_control_name():
    with pytest.raises(ValueError, match="unknown control 'moonwalk'"):
        stick.get("moonwalk", 10)


def test_procedural_terrains():
    s = terrain.procedural("slope", size=256)
    assert float(s.sample(30.0, 200.0)) == pytest.approx(20.0, abs=0.01)
    st = terrain.procedural("steps", size=512)
    z = np.linspace(0, 59, 5)  # within the first step (edges spread +-4 cm around 30 cm)
    h0 = np.asarray(st.sample(np.zeros(5), z))
    assert np.all(np.abs(h0[[0, 1]]) < 1e-3) and np.all(np.abs(h0[[3, 4]] - 15.0) < 1e-3)
    n = terrain.procedural("noise", size=256, seed=3)
    assert float(jnp.std(n.heights)) == pytest.approx(10.0, rel=1e-3)
    again = terrain.procedural("noise", size=256, seed=3)
    assert np.array_equal(np.asarray(n.heights), np.asarray(again.heights))
    with pytest.raises(ValueError, match="unknown procedural terrain 'lava'"):
        terrain.procedural("lava")
    with pytest.raises(FileNotFoundError, match="no such file"):
        terrain.load("nowhere.txt")


def test_holden_text_terrain_and_bad_file(tmp_path):
    p = tmp_path / "h.txt"
    p.write_text("0 1\n2 3\n")
    hm = terrain.load(p)
    assert np.allclose(np.asarray(hm.heights), (np.array([[0, 1], [2, 3]]) - 1.5) * 3.0)
    p.write_text("0 1\n2 x\n")
    with pytest.raises(ValueError, match="h.txt: not a text heightmap"):
        terrain.load(p)


def test_mesh_matches_heights_and_faces_up():
    hm = terrain.procedural("noise", size=64)
    m = terrain.to_trimesh(hm, step=2)
    x, z = terrain.grid_xz(hm)
    v = m.vertices
    np.testing.assert_allclose(v[:, 1], np.asarray(hm.sample(v[:, 0], v[:, 2])), atol=1e-3)
    assert np.all(m.face_normals[:, 1] > 0)
    assert m.vertices.shape[0] == 32 * 32 and len(m.faces) == 2 * 31 * 31
    sub = terrain.to_trimesh(hm, region=(-50, 50, -50, 50))
    assert sub.bounds[0][0] >= -50 and sub.bounds[1][2] <= 50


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


def test_bvh_of_a_global_pose_sequence_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    parents = skeleton.CMU31_PARENTS
    offsets = rng.normal(size=(31, 3)).astype(np.float32) * 10
    t = 40
    lrot = quat.quat_normalize(jnp.asarray(rng.normal(size=(t, 31, 4)).astype(np.float32) * [1, .3, .3, .3]
                                           + [3, 0, 0, 0]))
    lpos = jnp.broadcast_to(jnp.asarray(offsets), (t, 31, 3)).at[:, 0].set(
        jnp.asarray(rng.normal(size=(t, 3)).astype(np.float32) * 50))
    grot, gpos = skeleton.fk(lrot, lpos, parents)
    clip = bvh.clip_from_global(skeleton.CMU31_NAMES, parents, gpos, grot)
    bvh.write_bvh(tmp_path / "m.bvh", clip)
    back = bvh.read_bvh(tmp_path / "m.bvh")
    assert back.names == skeleton.CMU31_NAMES and back.fps == pytest.approx(60.0)
    _, gp2 = skeleton.fk(jnp.asarray(back.lrot), jnp.asarray(back.lpos), back.parents)
    np.testing.assert_allclose(np.asarray(gp2), np.asarray(gpos), atol=1e-3)
    with pytest.raises(ValueError, match="non-finite"):
        bvh.clip_from_global(skeleton.CMU31_NAMES, parents, np.asarray(gpos) * np.nan, grot)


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


@pytest.mark.parametrize("text, msg", [
    ("", "at least 2 x 2"),
    ("1 2\n3 nan\n", "row 2, column 2: height nan"),
    ("1 2\n1e30 3\n", "row 2, column 1: height 1e+30"),
    ("1 2\nx 3\n", "not a text heightmap"),
])
def test_bad_heightmaps_name_the_file_and_row(tmp_path, text, msg):
    from pfnn_jax.geometry import terrain as terrain_lib

    assert_error_names_file(terrain_lib.load, tmp_path / "hm.txt", text, msg)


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
