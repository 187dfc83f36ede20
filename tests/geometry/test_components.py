"""The component-form (structure of arrays) kernels against numpy and pfnn_jax.geometry.quat."""

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax.geometry import components as C
from pfnn_jax.geometry import quat


def _vec(rng, n, scale=1.0):
    return jnp.asarray(rng.normal(size=(n, 3)) * scale, jnp.float32)


def test_half_angle_matches_numpy_over_the_circle_and_near_0_and_pi():
    t = np.concatenate([np.linspace(-np.pi, np.pi, 20001),
                        np.pi - np.logspace(-7, -1, 200), -np.pi + np.logspace(-7, -1, 200),
                        np.logspace(-7, -1, 200), -np.logspace(-7, -1, 200)])
    for r in (1e-3, 1.0, 1600.0):  # any positive common scale
        s, c = jnp.asarray(r * np.sin(t), jnp.float32), jnp.asarray(r * np.cos(t), jnp.float32)
        ch, sh = C.half_angle(s, c)
        # the float32 inputs define the angle: compare with float64 maths on them
        t32 = np.arctan2(np.asarray(s, np.float64), np.asarray(c, np.float64))
        np.testing.assert_allclose(np.asarray(ch), np.cos(t32 / 2), atol=3e-7)
        np.testing.assert_allclose(np.asarray(sh), np.sin(t32 / 2), atol=3e-7)
    ch, sh = C.half_angle(jnp.zeros(3), jnp.array([0.0, 2.0, -2.0]))
    np.testing.assert_allclose(np.asarray(ch), [1.0, 1.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(np.asarray(sh), [0.0, 0.0, 1.0], atol=1e-7)
    g = jax.grad(lambda x: sum(C.half_angle(x, x)))(0.0)  # s = c = 0: finite gradient
    assert np.isfinite(g)


def test_quat_between_matches_quat_module():
    rng = np.random.default_rng(0)
    u, v = _vec(rng, 4096, 10.0), _vec(rng, 4096, 0.1)
    special = jnp.asarray([[1, 0, 0], [0, 2, 0], [0, 0, 3], [1e-9, 0, 0], [1, 1, 1]], jnp.float32)
    special_v = jnp.asarray([[-1, 0, 0], [0, -1, 0], [0, 0, 1], [1, 0, 0], [0, 0, 0]],
                            jnp.float32)
    u, v = jnp.concatenate([u, special]), jnp.concatenate([v, special_v])
    got = np.asarray(C.stack(C.quat_between(C.split(u), C.split(v))))
    # float64 truth on the float32 inputs (the shortest arc; w >= 0)
    u64, v64 = np.asarray(u, np.float64), np.asarray(v, np.float64)
    nuv = np.linalg.norm(u64, axis=-1) * np.linalg.norm(v64, axis=-1)
    q64 = np.concatenate([(nuv + np.sum(u64 * v64, -1))[:, None], np.cross(u64, v64)], -1)
    q64 /= np.maximum(np.linalg.norm(q64, axis=-1, keepdims=True), 1e-300)
    generic = slice(0, 4096)
    err = np.abs(got - q64)[generic].max(-1)
    err_quat = np.abs(np.asarray(quat.quat_between(u, v)) - q64)[generic].max(-1)
    # as precise as the (..., 3) version: both lose digits only next to antiparallel
    assert err.max() < 1e-5 and np.quantile(err, 0.99) < 1e-6, (err.max(), err_quat.max())
    assert err.max() <= 2.0 * err_quat.max() + 1e-6, (err.max(), err_quat.max())
    np.testing.assert_allclose(got[4096:], np.asarray(quat.quat_between(special, special_v)),
                               atol=1e-6)  # antiparallel, tiny, equal and zero vectors
    np.testing.assert_allclose(np.linalg.norm(got, axis=-1), 1.0, atol=1e-6)
    rotated = quat.quat_mul_vec(got, u / jnp.linalg.norm(u, axis=-1, keepdims=True))
    ok = (jnp.linalg.norm(u, axis=-1) > 1e-6) & (jnp.linalg.norm(v, axis=-1) > 1e-6)
    vn = v / jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), 1e-12)
    np.testing.assert_allclose(np.asarray(rotated)[ok], np.asarray(vn)[ok], atol=1e-5)


def test_first_direction_takes_the_first_long_enough_candidate():
    def vecs(*rows):  # rows of (x, y, z) -> components over the rows
        return tuple(jnp.asarray(col, jnp.float32) for col in zip(*rows, strict=True))
    a = vecs((2, 0, 0), (3e-7, 0, 0), (0, 0, 0))
    b = vecs((0, 0, 5), (0, 0, 4), (0, 0, 0))
    last = vecs((0, 1, 0), (0, 1, 0), (0, 3, 4))
    got = np.asarray(C.stack(C.first_direction((a, 1e-6), (b, 1e-6), last)))
    np.testing.assert_allclose(got, [[1, 0, 0], [0, 0, 1], [0, 0.6, 0.8]], atol=1e-7)
    # per-element thresholds
    got = np.asarray(C.stack(C.first_direction((b, jnp.array([6.0, 0.5, 0.5])), last)))
    np.testing.assert_allclose(got, [[0, 1, 0], [0, 0, 1], [0, 0.6, 0.8]], atol=1e-7)


def test_perpendicular_and_quaternion_products():
    rng = np.random.default_rng(1)
    u = _vec(rng, 2048)
    u = jnp.concatenate([u, jnp.asarray([[1, 0, 0], [-3, 0, 0], [0.95, 0.1, 0]], jnp.float32)])
    p = np.asarray(C.stack(C.perpendicular(C.split(u))))
    un = np.asarray(u)
    np.testing.assert_allclose(np.sum(p * un, -1), 0.0, atol=1e-5)
    assert np.all(np.linalg.norm(p, axis=-1) >= 0.43 * np.linalg.norm(un, axis=-1))
    q1 = quat.quat_normalize(jnp.asarray(rng.normal(size=(512, 4)), jnp.float32))
    q2 = quat.quat_normalize(jnp.asarray(rng.normal(size=(512, 4)), jnp.float32))
    v = _vec(rng, 512)
    np.testing.assert_allclose(np.asarray(C.stack(C.quat_mul(C.split(q1), C.split(q2)))),
                               np.asarray(quat.quat_mul(q1, q2)), atol=1e-6)
    np.testing.assert_allclose(np.asarray(C.stack(C.quat_mul_vec(C.split(q1), C.split(v)))),
                               np.asarray(quat.quat_mul_vec(q1, v)), atol=1e-5)


def test_quat_power_is_slerp_from_identity():
    rng = np.random.default_rng(2)
    q = quat.quat_normalize(jnp.asarray(rng.normal(size=(1024, 4)), jnp.float32))
    q = jnp.concatenate([q, quat.quat_from_axis_angle(jnp.array([[0.0, 1.0, 0.0]]),
                                                      jnp.array([1e-8]))])
    t = jnp.asarray(rng.uniform(0, 1, size=q.shape[0]), jnp.float32)
    got = np.asarray(C.stack(C.quat_power(C.split(q), t)))
    want = np.asarray(quat.quat_slerp(quat.identity(q.shape[:-1]), q, t))
    np.testing.assert_allclose(got, want, atol=2e-6)


def test_reduce_small_equals_numpy_on_every_axis():
    x = np.random.default_rng(0).normal(size=(4, 5, 3)).astype(np.float32)
    for axis in (0, 1, 2, -1, -2):
        np.testing.assert_array_equal(np.asarray(C.reduce_small(jnp.maximum, x, axis)), x.max(axis))
        np.testing.assert_array_equal(np.asarray(C.reduce_small(jnp.minimum, x, axis)), x.min(axis))
        # a sum adds in index order
        parts = np.moveaxis(x, axis, 0)
        want = parts[0]
        for p in parts[1:]:
            want = want + p
        np.testing.assert_array_equal(np.asarray(C.reduce_small(jnp.add, x, axis)), want)
    np.testing.assert_array_equal(np.asarray(C.sum_last(x)), (x[..., 0] + x[..., 1]) + x[..., 2])
    # inside jit and vmap too
    got = jax.jit(jax.vmap(lambda a: C.reduce_small(jnp.maximum, a, 0)))(x)
    np.testing.assert_array_equal(np.asarray(got), x.max(1))


def test_atan2_matches_float64_over_every_quadrant_scale_and_signed_zero():
    """``components.atan2`` (Cephes' polynomial) against float64 arctan2 of the same
    float32 inputs: random pairs over 12 decades in all quadrants, the octant borders
    (|y| = |x|, tan(pi/8) on both sides), the axes and every signed zero; gradients
    against x / (x^2 + y^2) and -y / (x^2 + y^2)."""
    rng = np.random.default_rng(0)
    n = 100_000
    y = (rng.normal(size=n) * 10.0 ** rng.uniform(-6, 6, n)).astype(np.float32)
    x = (rng.normal(size=n) * 10.0 ** rng.uniform(-6, 6, n)).astype(np.float32)
    t8 = np.tan(np.pi / 8)
    r = np.concatenate([np.ones(4), t8 * (1 + np.array([-1e-6, 0.0, 1e-6, 3e-7]))])
    for sy in (1, -1):
        for sx in (1, -1):
            y = np.concatenate([y, sy * r * 3.0, sy * 3.0 / r]).astype(np.float32)
            x = np.concatenate([x, sx * np.full(8, 3.0), sx * np.full(8, 3.0)]).astype(np.float32)
    got = np.asarray(jax.jit(C.atan2)(y, x), np.float64)
    np.testing.assert_allclose(got, np.arctan2(y.astype(np.float64), x.astype(np.float64)), rtol=0, atol=3e-7)
    zeros = np.array([0.0, -0.0, 1.0, -1.0, 2.5, -2.5], np.float32)
    yy, xx = np.meshgrid(zeros, zeros)
    yy, xx = yy.ravel(), xx.ravel()
    got = np.asarray(C.atan2(jnp.asarray(yy), jnp.asarray(xx)))
    want = np.arctan2(yy, xx)
    np.testing.assert_allclose(got, want, atol=3e-7)
    np.testing.assert_array_equal(np.signbit(got), np.signbit(want))  # -0 stays -0, -pi is -pi
    gy, gx = jax.vmap(jax.grad(C.atan2, argnums=(0, 1)))(jnp.asarray(y[:1000]), jnp.asarray(x[:1000]))
    r2 = x[:1000].astype(np.float64) ** 2 + y[:1000].astype(np.float64) ** 2
    scale = np.sqrt(r2)  # d/dy is 1/|p| at most: compare relative to that
    np.testing.assert_allclose(np.asarray(gy) * scale, x[:1000] / r2 * scale, atol=2e-5)
    np.testing.assert_allclose(np.asarray(gx) * scale, -y[:1000] / r2 * scale, atol=2e-5)


def test_sincos_matches_float64_over_its_domain_and_at_the_octant_borders():
    """``components.sincos`` against float64 sin and cos of the same float32 inputs:
    random angles over |x| < 8,000 (6 decades), the multiples of pi/4 and their float32
    neighbours, signed zeros; the gradients are (cos, -sin)."""
    rng = np.random.default_rng(1)
    n = 200_000
    x = (rng.uniform(-1, 1, n) * 10.0 ** rng.uniform(-3, 3.9, n)).astype(np.float32)
    k = (np.arange(-60, 61) * np.pi / 4).astype(np.float32)
    x = np.concatenate([x, k, np.nextafter(k, np.float32(np.inf)), np.nextafter(k, np.float32(-np.inf)),
                        np.array([0.0, -0.0], np.float32)])
    s, c = jax.jit(C.sincos)(x)
    x64 = x.astype(np.float64)
    np.testing.assert_allclose(np.asarray(s, np.float64), np.sin(x64), rtol=0, atol=1.5e-7)
    np.testing.assert_allclose(np.asarray(c, np.float64), np.cos(x64), rtol=0, atol=1.5e-7)
    assert np.signbit(np.asarray(s)[-1]) and not np.signbit(np.asarray(s)[-2])  # sin(-0) = -0
    ds = jax.vmap(jax.grad(lambda t: C.sincos(t)[0]))(jnp.asarray(x[:2000]))
    dc = jax.vmap(jax.grad(lambda t: C.sincos(t)[1]))(jnp.asarray(x[:2000]))
    np.testing.assert_allclose(np.asarray(ds), np.cos(x64[:2000]), atol=2e-6)
    np.testing.assert_allclose(np.asarray(dc), -np.sin(x64[:2000]), atol=2e-6)
