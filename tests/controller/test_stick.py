"""Scripted stick input (pfnn_jax.controller.stick): the named scripts, stick files' keys and
their errors."""

import json

import numpy as np
import pytest

from pfnn_jax.controller import stick
from tests.conftest import assert_error_names_file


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


def test_unknown_control_name():
    with pytest.raises(ValueError, match="unknown control 'moonwalk'"):
        stick.get("moonwalk", 10)
