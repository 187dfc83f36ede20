"""Generated malformed inputs, one parser at a time: whatever bytes a file holds, the
parser gives a result or an InputError naming the file, never another exception (which
the commands' guard would let through as a traceback). Hypothesis makes the inputs, by
mutating a valid file of each format (lines deleted, duplicated, cut, swapped, tokens
replaced by odd values, bytes re-encoded) and by generating free text."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from data_tools import labels
from data_tools.profile import CMU_HOLDEN, load_profile
from pfnn_jax.base.errors import InputError
from pfnn_jax.body.rig import CMU31
from pfnn_jax.controller import stick
from pfnn_jax.geometry import terrain
from pfnn_jax.io import bvh, export
from pfnn_jax.scene import interactions
from tests.io.test_bvh import SIMPLE

ODD = ["nan", "inf", "-inf", "1e400", "-1", "0", "x", "{", "}", "[", "]", '"', ",", ":", "*", "",
       "99999999999999999999", "-0", "1e-400", "\x00", "é", "Zrotation", "JOINT", "End", "MOTION"]

SMALL_BVH = SIMPLE  # a two-joint clip (tests/io/test_bvh.py)

CONTROL = json.dumps({"fps": 60, "interpolate": "linear", "keys": [
    {"t": 0, "move": [0, 1], "run": 0}, {"t": 1.5, "move": [0.5, 0.5], "strafe": 1, "camera": [0, 1]},
    {"t": 3, "crouch": 0.5, "responsive": 1}]}, indent=1)

CLIP = json.dumps({"name": "wave", "duration": 1.0, "keys": [
    {"t": 0, "root": [0, 0, 0]}, {"t": 0.5, "rotations": {"RightArm": [0, 0, 90]}},
    {"t": 1, "rotations": {"RightArm": [0, 0, 0]}}]}, indent=1)

PROFILE = json.dumps(CMU_HOLDEN.to_json(), indent=1)


@st.composite
def mutated(draw, text: str):
    """``text`` with a few line- and token-level mutations, as bytes in one of a few encodings."""
    lines = text.splitlines()
    for _ in range(draw(st.integers(1, 4))):
        if not lines:
            break
        k = draw(st.integers(0, len(lines) - 1))
        op = draw(st.integers(0, 6))
        if op == 0:
            del lines[k]
        elif op == 1:
            lines.insert(k, lines[draw(st.integers(0, len(lines) - 1))])
        elif op == 2:
            toks = lines[k].split()
            if toks:
                toks[draw(st.integers(0, len(toks) - 1))] = draw(st.sampled_from(ODD))
                lines[k] = " ".join(toks)
        elif op == 3:
            lines = lines[:k]
        elif op == 4:
            lines[k] = lines[k][:draw(st.integers(0, len(lines[k])))]
        elif op == 5:
            j = draw(st.integers(0, len(lines) - 1))
            lines[k], lines[j] = lines[j], lines[k]
        else:
            lines[k] = lines[k] + " " + draw(st.sampled_from(ODD))
    out = "\n".join(lines) + draw(st.sampled_from(["\n", "", "\r\n"]))
    enc = draw(st.sampled_from(["utf-8", "utf-8", "utf-8-sig", "utf-16", "latin-1"]))
    try:
        return out.encode(enc)
    except UnicodeEncodeError:
        return out.encode("utf-8")


def any_bytes():
    return st.one_of(st.binary(max_size=300), st.text(max_size=300).map(lambda t: t.encode("utf-8")))


def parses_or_refuses(path: Path, data: bytes, parse):
    path.write_bytes(data)
    try:
        parse(path)
    except InputError as e:
        assert str(e).strip() and "\n" not in str(e).strip(), repr(str(e))


FORMATS = {
    "bvh": (SMALL_BVH, ".bvh", lambda p: bvh.read_bvh(p)),
    "bvh hierarchy": (SMALL_BVH, ".bvh", lambda p: bvh.read_hierarchy(p)),
    "control": (CONTROL, ".json", lambda p: stick.from_json(p, 120)),
    "clip": (CLIP, ".json", lambda p: interactions.load_clip(p, rig=CMU31)),
    "profile": (PROFILE, ".json", load_profile),
    "phase": ("0.0\n0.25\n0.5\n0.75\n", ".phase", lambda p: labels.read_phase(p, 4)),
    "gait": ("1 0 0 0 0 0 0 0\n" * 4, ".gait", lambda p: labels.read_gait8(p, 4)),
    "footsteps": ("1 10\n20 30 *\n40 50\n", ".txt", labels.read_footsteps),
    "gait keys": ("1 walk\n30 jog\n", ".txt", labels.read_gait_keys),
    "heightmap": ("0 1 2 3\n1 2 3 4\n2 3 4 5\n3 4 5 6\n", ".txt", terrain.load),
}

CASES = settings(max_examples=30, deadline=None, derandomize=True,
                 suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_a_valid_file_of_each_format_parses(fmt, tmp_path):
    text, suffix, parse = FORMATS[fmt]
    p = tmp_path / f"f{suffix}"
    p.write_text(text)
    parse(p)  # the seed of the mutations is itself valid


@pytest.mark.parametrize("fmt", list(FORMATS))
@CASES
@given(data=st.data())
def test_mutated_files_parse_or_give_one_input_error(fmt, tmp_path, data):
    text, suffix, parse = FORMATS[fmt]
    parses_or_refuses(tmp_path / f"f{suffix}", data.draw(mutated(text)), parse)


@pytest.mark.parametrize("fmt", list(FORMATS))
@CASES
@given(raw=any_bytes())
def test_arbitrary_bytes_parse_or_give_one_input_error(fmt, tmp_path, raw):
    _, suffix, parse = FORMATS[fmt]
    parses_or_refuses(tmp_path / f"f{suffix}", raw, parse)


def test_a_control_file_saved_as_utf16_reads_and_one_nested_deep_is_refused(tmp_path):
    p = tmp_path / "c.json"
    p.write_bytes(CONTROL.encode("utf-16"))  # as PowerShell's Out-File writes it
    want = stick.from_json(tmp_path / "c8.json" if (tmp_path / "c8.json").write_text(CONTROL) else p, 120)
    got = stick.from_json(p, 120)
    np.testing.assert_array_equal(np.asarray(got.move), np.asarray(want.move))
    p.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InputError, match="nested too deeply"):
        stick.from_json(p, 120)


def small_params(rng, shapes):
    return {k: rng.normal(size=s).astype(np.float32) for k, s in shapes.items()}


@CASES
@given(data=st.data())
def test_exports_with_mismatched_tensors_are_refused(tmp_path_factory, data):
    rng = np.random.default_rng(0)
    good = export.export_network(tmp_path_factory.mktemp("net") / "e", *(
        {k: np.asarray(v) for k, v in small_params(rng, {
            "W0": (4, 512, 342), "b0": (4, 512), "W1": (4, 512, 512), "b1": (4, 512), "W2": (4, 311, 512),
            "b2": (4, 311)}).items()},
        {"Xmean": np.zeros(342), "Xstd": np.ones(342), "Ymean": np.zeros(311), "Ystd": np.ones(311)}))
    with np.load(good / "control_points.npz") as d:
        params = {k: d[k] for k in d.files}
    name = data.draw(st.sampled_from(sorted(params)))
    a = params[name]
    change = data.draw(st.sampled_from(["drop", "axis", "dtype", "rank"]))
    if change == "drop":
        del params[name]
    elif change == "axis":
        ax = data.draw(st.integers(0, a.ndim - 1))
        shape = list(a.shape)
        shape[ax] += data.draw(st.sampled_from([-1, 1, 7]))
        params[name] = np.zeros(shape, np.float32)
    elif change == "dtype":
        params[name] = a.astype(data.draw(st.sampled_from([np.int32, np.bool_, np.complex64])))
    else:
        params[name] = a.reshape(-1)
    np.savez(good / "control_points.npz", **params)
    with pytest.raises(InputError, match="control_points.npz"):
        export.load_network(good)
