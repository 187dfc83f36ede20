"""Holden's per-frame features for any skeleton against a slow per-frame loop with
rotation matrices, and the yaw helpers they use (numpy stays float64)."""

import jax.numpy as jnp
import numpy as np
import pytest

from data_tools import features, synth
from data_tools.profile import CMU_HOLDEN
from pfnn_jax import vec
from pfnn_jax.io import bvh


def _rot_y(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def test_rotate_yaw_matches_the_matrix_and_keeps_numpy_float64():
    rng = np.random.default_rng(0)
    v, yaw = rng.normal(size=(5, 4, 3)), rng.uniform(-3, 3, (5, 1))
    got = vec.rotate_yaw(yaw, v)
    assert isinstance(got, np.ndarray) and got.dtype == np.float64
    want = np.einsum("bij,bkj->bki", np.stack([_rot_y(y) for y in yaw[:, 0]]), v)
    np.testing.assert_allclose(got, want, atol=1e-12)
    jgot = vec.rotate_yaw(jnp.asarray(yaw, jnp.float32), jnp.asarray(v, jnp.float32))
    np.testing.assert_allclose(np.asarray(jgot), want, atol=1e-5)
    assert np.allclose(vec.yaw_of(vec.rotate_yaw(0.7, np.array([0.0, 0.0, 1.0]))), 0.7)


def test_rotate_on_components_matches_the_matrix_and_unit_matches_numpy():
    rng = np.random.default_rng(1)
    v, yaw = rng.normal(size=(5, 4, 3)), rng.uniform(-3, 3, (5, 1))
    want = np.einsum("bij,bkj->bki", np.stack([_rot_y(y) for y in yaw[:, 0]]), v)
    x, z = vec.rotate_yaw_xz(yaw, v[..., 0], v[..., 2])
    np.testing.assert_allclose(np.stack([x, z], -1), want[..., ::2], atol=1e-12)
    x, z = vec.rotate_cs_xz(np.cos(yaw), np.sin(yaw), v[..., 0], v[..., 2])
    np.testing.assert_allclose(np.stack([x, z], -1), want[..., ::2], atol=1e-12)
    jx, jz = vec.rotate_yaw_xz(jnp.asarray(yaw, jnp.float32), jnp.asarray(v[..., 0], jnp.float32),
                               jnp.asarray(v[..., 2], jnp.float32))
    np.testing.assert_allclose(np.stack([jx, jz], -1), want[..., ::2], atol=1e-5)
    want_unit = v / np.linalg.norm(v, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.asarray(vec.unit(jnp.asarray(v, jnp.float32))), want_unit, atol=1e-6)
    assert np.all(np.asarray(vec.unit(jnp.zeros((2, 3)))) == 0.0)  # a zero vector stays zero


def test_yaw_difference_is_the_short_arc_turn():
    """Against the angle of the complex ratio (an independent formula), across the
    +-pi seam and several turns away from it, in numpy and in jax."""
    rng = np.random.default_rng(2)
    to, frm = rng.uniform(-10, 10, 1000), rng.uniform(-10, 10, 1000)
    want = np.angle(np.exp(1j * to) / np.exp(1j * frm))
    d = vec.yaw_difference(to, frm)
    assert np.all((d >= -np.pi) & (d < np.pi))
    np.testing.assert_allclose(np.exp(1j * d), np.exp(1j * want), atol=1e-9)  # same turn
    np.testing.assert_allclose(d[np.abs(want) < 3.1], want[np.abs(want) < 3.1], atol=1e-9)
    assert vec.yaw_difference(np.pi - 0.1, -np.pi + 0.1) == pytest.approx(-0.2)  # across the seam
    jd = vec.yaw_difference(jnp.asarray(to, jnp.float32), jnp.asarray(frm, jnp.float32))
    np.testing.assert_allclose(np.asarray(jd)[np.abs(want) < 3.1], want[np.abs(want) < 3.1], atol=1e-5)


def test_clip_frames_match_a_per_frame_loop(tmp_path):
    synth.write_dataset(tmp_path, minutes=0.1, seed=4, clip_seconds=6.0)
    clip = bvh.read_bvh(sorted(tmp_path.glob("*.bvh"))[0], scale=CMU_HOLDEN.scale)
    idx = CMU_HOLDEN.indices(clip.names)
    cf = features.clip_frames(clip.lrot, clip.lpos, clip.parents, idx)
    hips, feet = idx["hips"], idx["feet"]
    T = cf.gpos.shape[0]
    for t in (0, T // 3, T - 2):
        R = _rot_y(cf.yaw[t])
        rel = cf.gpos[t] - cf.gpos[t, hips] * np.array([1.0, 0.0, 1.0])
        np.testing.assert_allclose(cf.local_pos[t], rel @ R.T, atol=1e-6)
        np.testing.assert_allclose(cf.local_vel[t], (cf.gpos[t + 1] - cf.gpos[t]) @ R.T, atol=1e-6)
        np.testing.assert_allclose(cf.root_vel[t], R @ (cf.gpos[t + 1, hips] - cf.gpos[t, hips]), atol=1e-6)
        # the yaw turns the smoothed facing onto +Z
        np.testing.assert_allclose(R @ cf.forward[t], [0.0, 0.0, 1.0], atol=1e-6)
        d = cf.yaw[t + 1] - cf.yaw[t]
        assert np.isclose(cf.root_rvel[t], np.arctan2(np.sin(d), np.cos(d)))
        speed2 = np.sum((cf.gpos[t + 1, feet] - cf.gpos[t, feet]) ** 2, -1)
        np.testing.assert_array_equal(cf.contacts[t], (speed2 < features.VELFACTOR).astype(float))
    assert 0.1 < cf.contacts.mean() < 0.9  # the feet both rest and move
