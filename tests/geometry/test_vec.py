"""pfnn_jax.geometry.vec against rotation matrices and independent formulas, in numpy
(which stays float64) and in jax.numpy."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax.geometry import quat, vec

RNG = np.random.default_rng(0)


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


def test_yaw_zero_faces_plus_z_and_plus_x_is_a_quarter_turn():
    assert vec.yaw_of(np.array([0.0, 0.0, 1.0])) == 0.0
    assert vec.yaw_of(np.array([1.0, 0.0, 0.0])) == np.pi / 2
    assert np.allclose(vec.rotate_yaw(np.pi / 2, np.array([0.0, 0.0, 1.0])), [1.0, 0.0, 0.0], atol=1e-12)
    assert vec.yaw_difference(np.pi, 0.0) == -np.pi  # the seam belongs to -pi: [-pi, pi)


def test_yaw_quat_rotates_as_rotate_yaw():
    yaw, v = RNG.uniform(-4, 4, 6).astype(np.float32), RNG.normal(size=(6, 3)).astype(np.float32)
    q = vec.yaw_quat(jnp.asarray(yaw))
    assert q.shape == (6, 4)
    assert np.allclose(quat.quat_mul_vec(q, v), vec.rotate_yaw(yaw, v), atol=1e-5)


def test_unit_and_unit_or_at_zero_and_their_gradient():
    v = RNG.normal(size=(4, 3))
    assert np.allclose(np.linalg.norm(vec.unit(v), axis=-1), 1.0)
    assert np.array_equal(vec.unit(np.zeros(3)), np.zeros(3))  # a zero vector stays zero
    fb = jnp.array([0.0, 1.0, 0.0])
    assert np.array_equal(vec.unit_or(jnp.zeros(3), fb), fb)
    assert np.allclose(vec.unit_or(jnp.asarray(v), fb), vec.unit(v), atol=1e-6)
    g = jax.grad(lambda x: vec.unit_or(x, fb)[0])(jnp.zeros(3))
    assert np.all(np.isfinite(g))
    g1 = jax.grad(lambda x: vec.unit_or(x, fb)[0])(jnp.array([3.0, 4.0, 0.0]))
    assert np.allclose(g1, [16 / 125, -12 / 125, 0.0], atol=1e-6)  # d(x/|v|)/dv at (3, 4, 0)


def test_with_y_replaces_only_the_height():
    v = RNG.normal(size=(2, 5, 3))
    out = vec.with_y(v, 7.0)
    assert np.array_equal(out[..., [0, 2]], v[..., [0, 2]]) and np.all(out[..., 1] == 7.0)
    out = vec.with_y(jnp.asarray(v), jnp.arange(5.0))
    assert np.allclose(out[..., 1], np.broadcast_to(np.arange(5.0), (2, 5)))
