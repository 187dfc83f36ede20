import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

from pfnn_jax.geometry import quat

ORDERS = ["".join(p) for p in itertools.permutations("xyz")]
floats = st.floats(-1.0, 1.0, allow_nan=False, width=32)


def rand_quats(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4)).astype(np.float32)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def to_scipy(q):
    q = np.asarray(q)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def same_rotation(a, b, atol=1e-5):
    d = np.abs(np.sum(np.asarray(a) * np.asarray(b), axis=-1))
    np.testing.assert_allclose(d, 1.0, atol=atol)


def test_mul_matches_matrices():
    a, b = rand_quats(64, 1), rand_quats(64, 2)
    ab = quat.quat_mul(a, b)
    ref = (to_scipy(a) * to_scipy(b)).as_matrix()
    np.testing.assert_allclose(quat.quat_to_matrix(ab), ref, atol=1e-5)


def test_rotate_vector_matches_scipy():
    q = rand_quats(64, 3)
    v = np.random.default_rng(4).normal(size=(64, 3)).astype(np.float32)
    np.testing.assert_allclose(quat.quat_mul_vec(q, v), to_scipy(q).apply(v), atol=1e-5)
    np.testing.assert_allclose(quat.quat_inv_mul_vec(q, quat.quat_mul_vec(q, v)), v, atol=1e-5)


def test_inverse_and_broadcast():
    q = rand_quats(5)
    np.testing.assert_allclose(quat.quat_mul(q, quat.quat_inv(q)), quat.identity((5,)), atol=1e-6)
    # broadcasting: (5, 1, 4) x (1, 3, 4)
    out = quat.quat_mul(q[:, None], rand_quats(3)[None])
    assert out.shape == (5, 3, 4)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_matches_scipy_intrinsic(order):
    ang = np.random.default_rng(5).uniform(-np.pi, np.pi, size=(100, 3)).astype(np.float32)
    q = quat.quat_from_euler(jnp.asarray(ang), order)
    ref = Rotation.from_euler(order.upper(), ang).as_quat()[:, [3, 0, 1, 2]]
    same_rotation(q, ref)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_round_trip(order):
    ang = np.random.default_rng(6).uniform(-np.pi, np.pi, size=(500, 3)).astype(np.float32)
    ang[:, 1] *= 0.49  # middle angle in (-pi/2, pi/2) so the angles are unique
    q = quat.quat_from_euler(jnp.asarray(ang), order)
    back = quat.quat_to_euler(q, order)
    np.testing.assert_allclose(back, ang, atol=2e-4)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_gimbal_lock_reproduces_rotation(order):
    ang = np.array([[0.3, np.pi / 2, -0.4], [1.0, -np.pi / 2, 0.2]], np.float32)
    q = quat.quat_from_euler(jnp.asarray(ang), order)
    back = quat.quat_to_euler(q, order)
    same_rotation(quat.quat_from_euler(back, order), q, atol=1e-4)


def test_euler_bad_order():
    with pytest.raises(ValueError, match="order"):
        quat.quat_from_euler(jnp.zeros(3), "xxq")


def test_matrix_round_trip():
    q = quat.quat_abs(rand_quats(200, 7))
    np.testing.assert_allclose(quat.quat_from_matrix(quat.quat_to_matrix(q)), q, atol=1e-5)
    # near-180-degree rotations take the other branches
    q180 = jnp.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [1e-4, 0.0, 1.0, 0.0]])
    q180 = quat.quat_normalize(q180)
    same_rotation(quat.quat_from_matrix(quat.quat_to_matrix(q180)), q180)


@given(arrays(np.float32, (3,), elements=st.floats(-1.5, 1.5, width=32)))
def test_exp_log_round_trip(l):
    # Holden's half-angle log: |l| = angle / 2 <= pi / 2 (beyond that w < 0 is flipped)
    assume(np.linalg.norm(l) < 1.55)
    q = quat.quat_exp(jnp.asarray(l))
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-5)
    np.testing.assert_allclose(quat.quat_log(q), l, atol=2e-5)


def test_log_is_half_angle_holden():
    q = quat.quat_from_axis_angle(jnp.array([0.0, 1.0, 0.0]), 1.2)
    np.testing.assert_allclose(quat.quat_log(q), [0.0, 0.6, 0.0], atol=1e-6)
    # w < 0 is flipped first (Holden's abs): same rotation, same log
    np.testing.assert_allclose(quat.quat_log(-q), [0.0, 0.6, 0.0], atol=1e-6)
    np.testing.assert_allclose(quat.quat_to_scaled_angle_axis(q), [0.0, 1.2, 0.0], atol=1e-6)
    same_rotation(quat.quat_from_scaled_angle_axis(jnp.array([0.0, 1.2, 0.0])), q)


def test_log_exp_identity_and_180_gradients_finite():
    for q0 in (jnp.array([1.0, 0.0, 0.0, 0.0]), jnp.array([0.0, 0.0, 1.0, 0.0])):
        g = jax.jit(jax.grad(lambda q: jnp.sum(quat.quat_log(q) ** 2 + quat.quat_log(q))))(q0)
        assert np.all(np.isfinite(g)), g
    g = jax.jit(jax.grad(lambda l: jnp.sum(quat.quat_exp(l))))(jnp.zeros(3))
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g, [1.0, 1.0, 1.0], atol=1e-6)  # d(sin|l| l/|l|)/dl = 1 at 0
    check_grads(jax.jit(quat.quat_log), (jnp.array([0.9, 0.1, -0.3, 0.2]) / 1.0,), order=1, modes=["rev"],
                atol=1e-2, rtol=1e-2)
    check_grads(jax.jit(quat.quat_exp), (jnp.array([0.2, -0.4, 0.1]),), order=2, atol=1e-2, rtol=1e-2)
    check_grads(jax.jit(quat.quat_exp), (jnp.array([1e-6, 0.0, 0.0]),), order=1, atol=1e-2, rtol=1e-2)


def test_axis_angle():
    q = quat.quat_from_axis_angle(jnp.array([0.0, 0.0, 2.0]), jnp.pi / 3)
    axis, angle = quat.quat_to_axis_angle(q)
    np.testing.assert_allclose(axis, [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(angle, np.pi / 3, atol=1e-6)
    axis, angle = quat.quat_to_axis_angle(quat.identity())
    assert np.isfinite(axis).all() and float(angle) == 0.0


@given(arrays(np.float32, (3,), elements=floats), arrays(np.float32, (3,), elements=floats))
def test_between(u, v):
    if np.linalg.norm(u) < 1e-2 or np.linalg.norm(v) < 1e-2:
        return
    q = quat.quat_between(jnp.asarray(u), jnp.asarray(v))
    got = quat.quat_mul_vec(q, jnp.asarray(u / np.linalg.norm(u)))
    np.testing.assert_allclose(got, v / np.linalg.norm(v), atol=2e-4)


def test_between_degenerate():
    u = jnp.array([0.0, 1.0, 0.0])
    q = quat.quat_between(u, -u)  # antiparallel
    np.testing.assert_allclose(quat.quat_mul_vec(q, u), -u, atol=1e-6)
    q = quat.quat_between(jnp.zeros(3), u)
    np.testing.assert_allclose(q, [1, 0, 0, 0])
    g = jax.grad(lambda v: jnp.sum(quat.quat_between(u, v)))(jnp.array([0.0, 1.0, 0.0]))
    assert np.all(np.isfinite(g))


def test_slerp_nlerp():
    a = quat.identity()
    b = quat.quat_from_axis_angle(jnp.array([1.0, 0.0, 0.0]), 2.0)
    for t in (0.0, 0.25, 0.5, 1.0):
        s = quat.quat_slerp(a, b, t)
        same_rotation(s, quat.quat_from_axis_angle(jnp.array([1.0, 0.0, 0.0]), 2.0 * t))
    # shortest arc: -b is the same rotation, so the midpoint is the same
    same_rotation(quat.quat_slerp(a, -b, 0.5), quat.quat_slerp(a, b, 0.5))
    same_rotation(quat.quat_nlerp(a, b, 0.0), a)
    same_rotation(quat.quat_nlerp(a, b, 1.0), b)
    same_rotation(quat.quat_slerp(b, b, 0.3), b)  # equal inputs: no NaN
    assert np.isfinite(jax.grad(lambda t: jnp.sum(quat.quat_slerp(b, b, t)))(0.3))


def _slerp_numpy(a, b, t, flip=True):
    """Textbook slerp in float64: shortest arc (unless not ``flip``), (sin((1-t) theta) a +
    sin(t theta) b) / sin theta."""
    a, b, t = np.asarray(a, np.float64), np.asarray(b, np.float64), np.asarray(t, np.float64)[..., None]
    d = np.sum(a * b, -1, keepdims=True)
    b = np.where((d < 0) & flip, -b, b)
    theta = np.arccos(np.clip(np.abs(d), -1.0, 1.0))
    st = np.sin(theta)
    small = st < 1e-9
    safe = np.where(small, 1.0, st)
    q = np.where(small, (1 - t) * a + t * b, (np.sin((1 - t) * theta) * a + np.sin(t * theta) * b) / safe)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_slerp_matches_a_float64_reference():
    """Random pairs, pairs a few degrees apart, nearly equal, on opposite hemispheres and
    90 degrees apart (d = 0), each at t in [0, 1]; t broadcasts against (..., 4)."""
    rng = np.random.default_rng(3)
    a = rng.normal(size=(400, 4))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    near = a + rng.normal(size=a.shape) * np.array([0.3, 0.03, 1e-4, 1e-7])[np.arange(400) % 4, None]
    b = np.concatenate([rng.normal(size=(200, 4)), near[200:]])
    b[::7] *= -1.0  # the other hemisphere: the same rotations
    b[5::11] = np.stack([-a[5::11, 1], a[5::11, 0], -a[5::11, 3], a[5::11, 2]], -1)  # a . b = 0
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    t = rng.uniform(0.0, 1.0, 400)
    t[:5] = (0.0, 1.0, 0.5, 0.0, 1.0)
    got = np.asarray(quat.quat_slerp(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32),
                                     jnp.asarray(t, jnp.float32)))
    want = _slerp_numpy(a, b, t)
    # at a . b = 0 both arcs are the shortest (float32 and float64 may round d to either
    # sign): there the slerp towards the other of b and -b is as right
    tie = np.abs(np.sum(a * b, -1)) < 1e-6
    assert tie.sum() >= 30
    other = np.where(np.sum(a * b, -1, keepdims=True) < 0, b, -b)
    want = np.where(tie[:, None] & (np.abs(got - want).max(-1, keepdims=True) > 1e-3),
                    _slerp_numpy(a, other, t, flip=False), want)
    np.testing.assert_allclose(got, want, atol=2e-6)
    # one t for every pair, and a batch of pairs against one quaternion
    np.testing.assert_allclose(np.asarray(quat.quat_slerp(jnp.asarray(a[:3], jnp.float32),
                                                          jnp.asarray(b[:3], jnp.float32), 0.25)),
                               _slerp_numpy(a[:3], b[:3], np.full(3, 0.25)), atol=2e-6)
    np.testing.assert_allclose(np.asarray(quat.quat_slerp(jnp.asarray(a[:3], jnp.float32),
                                                          jnp.asarray(b[7], jnp.float32), t[:3])),
                               _slerp_numpy(a[:3], np.broadcast_to(b[7], (3, 4)), t[:3]), atol=2e-6)
    # d/dt against central differences, away from the nlerp fallback and the ties
    f = jax.jit(jax.vmap(jax.grad(lambda a, b, t: jnp.sum(quat.quat_slerp(a, b, t) * jnp.arange(1.0, 5.0)),
                                  argnums=2)))
    g = np.asarray(f(jnp.asarray(a[:200], jnp.float32), jnp.asarray(b[:200], jnp.float32),
                     jnp.asarray(t[:200], jnp.float32)))
    h = 1e-5
    fd = (np.sum((_slerp_numpy(a[:200], b[:200], t[:200] + h) - _slerp_numpy(a[:200], b[:200], t[:200] - h))
                 * np.arange(1.0, 5.0), -1) / (2 * h))
    np.testing.assert_allclose(g[~tie[:200]], fd[~tie[:200]], atol=2e-4, rtol=1e-4)  # one arc at ties


def test_unroll():
    t = np.linspace(0, 4 * np.pi, 50, dtype=np.float32)
    q = np.asarray(quat.quat_from_axis_angle(jnp.array([0.0, 1.0, 0.0]), jnp.asarray(t)))
    flipped = q * np.where(np.random.default_rng(0).random((50, 1)) < 0.5, -1, 1)
    un = np.asarray(quat.quat_unroll(jnp.asarray(flipped)))
    assert np.all(np.sum(un[1:] * un[:-1], -1) > 0)
    same_rotation(un, q)
    # time on axis 1 of (J, T, 4)
    un2 = np.asarray(quat.quat_unroll(jnp.asarray(flipped[None]), axis=1))
    np.testing.assert_allclose(un2[0], un)


def test_normalize_zero():
    np.testing.assert_allclose(quat.quat_normalize(jnp.zeros(4)), [1, 0, 0, 0])


@given(st.sampled_from(ORDERS), arrays(np.float32, (3,), elements=st.floats(-3.0, 3.0, width=32)))
def test_euler_round_trip_property(order, ang):
    ang = ang.copy()
    ang[1] *= 0.49
    q = quat.quat_from_euler(jnp.asarray(ang), order)
    same_rotation(quat.quat_from_euler(quat.quat_to_euler(q, order), order), q, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-6)
