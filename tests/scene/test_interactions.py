"""Interaction clips from keyframes: the samples against numpy interpolation of the keys,
rotations against axis-angle quaternions, and every bad field named."""

import json

import numpy as np
import pytest

from data_tools import synth
from pfnn_jax.base.errors import InputError
from pfnn_jax.body.rig import CMU31
from pfnn_jax.body.skeleton import CMU31_PARENTS
from pfnn_jax.scene import interactions
from pfnn_jax.scene.interactions import load_clip


def _spec(**kw):
    spec = {"name": "wave", "duration": 2.0, "interpolation": "linear",
            "keys": [{"t": 0, "root": [0, 0, 0]},
                     {"t": 0.5, "root": [10, 0, -4], "rotations": {"LeftArm": [0, 0, 90]}},
                     {"t": 1, "root": [0, 0, 0]}]}
    spec.update(kw)
    return spec


def test_linear_clip_samples_the_keys():
    clip = interactions.clip_from_keys(_spec(), rig=CMU31, frames=5)
    assert clip.rot.shape == (5, CMU31.n_joints, 4) and clip.duration == 2.0
    np.testing.assert_allclose(clip.root[:, 0], np.interp(np.linspace(0, 1, 5), [0, 0.5, 1], [0, 10, 0]),
                               atol=1e-6)
    arm = CMU31.names.index("LeftArm")
    half = np.deg2rad(90) / 2  # 90 degrees about z at the middle key, 45 a quarter in
    np.testing.assert_allclose(clip.rot[2, arm], [np.cos(half), 0, 0, np.sin(half)], atol=1e-6)
    np.testing.assert_allclose(clip.rot[1, arm], [np.cos(half / 2), 0, 0, np.sin(half / 2)], atol=1e-6)
    others = [j for j in range(CMU31.n_joints) if j != arm]
    np.testing.assert_allclose(clip.rot[:, others], np.broadcast_to([1, 0, 0, 0], (5, len(others), 4)),
                               atol=1e-7)
    assert clip.mask.tolist() == [1.0] * CMU31.n_joints


def test_cubic_clip_passes_through_the_keys_without_overshoot():
    clip = interactions.clip_from_keys(_spec(interpolation="cubic"), rig=CMU31, frames=9)
    assert clip.root[4, 0] == pytest.approx(10.0) and clip.root[0, 0] == 0.0
    assert clip.root[:, 0].max() <= 10.0 + 1e-5 and clip.root[:, 0].min() >= -1e-6  # monotone pieces


@pytest.mark.parametrize("change, needle", [
    ({"keys": [{"t": 0}]}, "'keys' must list at least 2 keys"),
    ({"duration": 0}, "'duration' must be > 0"),
    ({"duration": "long"}, "'duration' must be > 0"),
    ({"interpolation": "step"}, "'interpolation' must be 'linear' or 'cubic'"),
    ({"colour": 1}, "unknown field(s) ['colour']"),
    ({"keys": [{"t": 0}, {"t": "abc"}]}, "keys[1]: 't' must be a number"),
    ({"keys": [{"t": 0}, {"t": None}]}, "keys[1]: 't' must be a number"),
    ({"keys": [{"t": 0.2}, {"t": 1}]}, "keys[0]: normalised times must run 0 .. 1"),
    ({"keys": [{"t": 0, "root": [0, 0]}, {"t": 1}]}, "keys[0]: 'root' must be [x, y, z] cm"),
    ({"keys": [{"t": 0, "root": [0, "x", 0]}, {"t": 1}]}, "keys[0]: 'root' must be [x, y, z] cm"),
    ({"keys": [{"t": 0, "rotations": {"Tail": [0, 0, 1]}}, {"t": 1}]}, "keys[0]: unknown joint 'Tail'"),
    ({"keys": [{"t": 0, "rotations": {"Head": [0, None, 1]}}, {"t": 1}]}, "rotation of 'Head' must be"),
    ({"mask": ["Nope"]}, "mask: unknown joint 'Nope'"),
])
def test_bad_clip_fields_are_named(change, needle):
    with pytest.raises(InputError) as e:
        interactions.clip_from_keys(_spec(**change), rig=CMU31, where="wave.json")
    assert str(e.value).startswith("wave.json") and needle in str(e.value), str(e.value)


def test_pchip_equals_scipy_and_keeps_monotone_data_monotone():
    from scipy.interpolate import PchipInterpolator

    rng = np.random.default_rng(3)
    for _ in range(60):
        x = np.unique(rng.uniform(-1.0, 2.0, rng.integers(2, 9)))
        if len(x) < 2:
            continue
        y = rng.standard_normal((len(x), 4))
        y[rng.random(y.shape) < 0.3] = 0.0  # flat pieces and sign changes of the secants
        xq = np.linspace(x[0] - 0.3, x[-1] + 0.3, 57)  # the ends extrapolate
        np.testing.assert_allclose(interactions.pchip(x, y, xq),
                                   PchipInterpolator(x, y, axis=0)(xq), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(interactions.pchip(x, y[:, 0], xq),
                                   PchipInterpolator(x, y[:, 0])(xq), rtol=1e-9, atol=1e-9)
    # an analytic property: monotone keys give a monotone curve through the keys
    x = np.array([0.0, 0.1, 0.5, 0.55, 1.0])
    y = np.array([0.0, 3.0, 3.0, 10.0, 11.0])
    q = np.linspace(0.0, 1.0, 1001)
    f = interactions.pchip(x, y, q)
    assert np.all(np.diff(f) >= -1e-12) and f.max() <= 11.0 + 1e-12
    np.testing.assert_allclose(interactions.pchip(x, y, x), y, atol=1e-12)


def test_clip_files(tmp_path):
    root = __import__("pathlib").Path(__file__).resolve().parents[2] / "experiments" / "clips"
    for name in ("sit", "open_door", "push"):
        c = load_clip(root / f"{name}.json", rig=CMU31)
        assert c.rot.shape == (121, 31, 4) and np.all(np.isfinite(c.rot)) and c.duration > 0
        np.testing.assert_allclose(np.abs(c.rot[0, :, 0]), 1.0, atol=1e-6)  # starts and ends at rest
        np.testing.assert_allclose(np.abs(c.rot[-1, :, 0]), 1.0, atol=1e-6)
    sit = load_clip(root / "sit.json", rig=CMU31)
    assert sit.root[60, 1] == pytest.approx(-36.0, abs=0.5)
    bad = [({"duration": 1, "keys": [{"t": 0}]}, "at least 2 keys"),
           ({"duration": 0, "keys": [{"t": 0}, {"t": 1}]}, "'duration' must be > 0"),
           ({"duration": 1, "keys": [{"t": 0}, {"t": 0.5}]}, "keys[1]: normalised times must run 0 .. 1"),
           ({"duration": 1, "keys": [{"t": 0, "rotations": {"Tail": [0, 0, 0]}}, {"t": 1}]},
            "unknown joint 'Tail'"),
           ({"duration": 1, "speed": 2, "keys": [{"t": 0}, {"t": 1}]}, "unknown field(s) ['speed']")]
    for spec, msg in bad:
        p = tmp_path / "c.json"
        p.write_text(json.dumps(spec))
        with pytest.raises(ValueError) as e:
            load_clip(p, rig=CMU31)
        assert msg in str(e.value) and "c.json" in str(e.value)


def test_clip_from_bvh(tmp_path):
    from pfnn_jax.body.skeleton import CMU31_NAMES
    from pfnn_jax.io import bvh
    from pfnn_jax.scene.interactions import clip_from_bvh

    t = 31
    lrot = np.tile(np.float32([1, 0, 0, 0]), (t, 31, 1))
    ang = np.linspace(0, 1.0, t)
    lrot[:, 3] = np.stack([np.cos(ang / 2), np.sin(ang / 2), np.zeros(t), np.zeros(t)], -1)  # a knee bends
    lpos = np.tile(synth.rest_offsets(), (t, 1, 1))
    lpos[:, 0, 2] = np.linspace(0, 30, t)
    clip = bvh.BvhClip(CMU31_NAMES, CMU31_PARENTS, synth.rest_offsets(),
                       tuple(("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
                             if p < 0 else ("Zrotation", "Yrotation", "Xrotation") for p in CMU31_PARENTS),
                       {}, 1 / 30, lrot, lpos)
    bvh.write_bvh(tmp_path / "bend.bvh", clip)
    c = clip_from_bvh(tmp_path / "bend.bvh", rig=CMU31)
    assert c.duration == pytest.approx(1.0) and c.rot.shape == (121, 31, 4)
    np.testing.assert_allclose(np.abs(c.rot[0, :, 0]), 1.0, atol=1e-5)  # relative to its first frame
    assert 2 * np.arccos(abs(c.rot[-1, 3, 0])) == pytest.approx(1.0, abs=1e-3)
    assert c.root[-1, 2] == pytest.approx(30.0, abs=1e-3)
    with pytest.raises(ValueError, match="at least 2 frames"):
        clip1 = clip.replace(lrot=lrot[:1], lpos=lpos[:1])
        bvh.write_bvh(tmp_path / "one.bvh", clip1)
        clip_from_bvh(tmp_path / "one.bvh", rig=CMU31)
