"""Skeleton profiles: detection from joint names, indices of the roles, and profile files
(every bad field named; a profile written with to_json reads back equal)."""

import json
import re

import pytest

from data_tools import profile
from pfnn_jax.base.errors import InputError


def test_detect_each_builtin_from_its_own_joints():
    for p in profile.BUILTIN:
        names = ["Extra", *p.required_joints()]
        got = profile.detect_profile(names)
        assert set(got.required_joints()) <= set(names)
    assert profile.detect_profile(["Hips", "Spine", *profile.BANDAI.required_joints()]) == profile.BANDAI
    with pytest.raises(KeyError, match="no built-in profile matches"):
        profile.detect_profile(["Root", "Thing"])


def test_indices_name_the_missing_joints():
    p = profile.BANDAI
    names = ["Pelvis", *p.required_joints()]
    ix = p.indices(names)
    assert names[ix["hips"]] == "Hips" and [names[i] for i in ix["feet"]] == [*p.feet_left, *p.feet_right]
    with pytest.raises(KeyError, match=r"joints \['Head'\] not in the skeleton"):
        p.indices([n for n in names if n != "Head"])


def test_profile_file_round_trip_and_errors(tmp_path):
    f = tmp_path / "mine.json"
    f.write_text(json.dumps(profile.LAFAN1.to_json()))
    assert profile.load_profile(f) == profile.LAFAN1
    bad = {
        "scale": (-1, "'scale' must be a positive number"),
        "scale ": (float("inf"), "'scale' must be a positive number"),
        "up_axis": ("x", "'up_axis' must be 'y' or 'z'"),
        "shoulders": (["A"], "'shoulders' must be [left, right] joint names"),
        "feet": ({"left": ["A"]}, "'feet' must be"),
        "contact_speed": (0, "'contact_speed' must be a positive number"),
        "joint_weights": ({"Hips": -1}, "'joint_weights' must map joint names to non-negative"),
        "colour": ("red", "unknown profile key"),
    }
    for key, (value, needle) in bad.items():
        f.write_text(json.dumps({**profile.LAFAN1.to_json(), key.strip(): value}))
        with pytest.raises(InputError, match=re.escape(needle)) as e:
            profile.load_profile(f)
        assert str(e.value).startswith(str(f)), key
    f.write_text("{ not json")
    with pytest.raises(InputError, match="cannot read profile"):
        profile.load_profile(f)
    f.write_text("[1, 2]")
    with pytest.raises(InputError, match="a profile is a JSON object"):
        profile.load_profile(f)
