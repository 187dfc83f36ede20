"""Vectors and quaternions as tuples of component arrays, for elementwise kernels.

A vector is ``(x, y, z)`` and a quaternion ``(w, x, y, z)``, each entry an array of the
batch shape (...). Kernels written on components (structure of arrays) compile to plain
elementwise loops that XLA's CPU backend vectorises across the batch, where the same
maths on (..., 3) arrays slices, concatenates and reduces along a 3- or 4-wide minor
axis (three to five times slower per solve at 65,536 chains, ``bench --suite kernels``).

Nothing here calls a transcendental function: angles are carried as (sin, cos) pairs and
half angles come from :func:`half_angle`, which is exact in float32 over the whole
circle (no ``1 - cos`` cancellation), so a kernel needs no atan2, sin or cos at all.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def reduce_small(op, x, axis=-1):
    """``op`` (``jnp.add``, ``jnp.maximum``, ``jnp.minimum``) over a short static ``axis``
    of an array, written out in index order. jax 0.10's CPU backend lowers reductions to
    YNNPACK calls, which on small (..., 3) or (..., N, 3) arrays cost several times the
    elementwise fusion this becomes (the scene's contact stage: ``bench --suite scene``).
    A sum adds in index order, as XLA's own loop does."""
    parts = [jax.lax.index_in_dim(x, i, axis, keepdims=False) for i in range(x.shape[axis])]
    out = parts[0]
    for p in parts[1:]:
        out = op(out, p)
    return out


def sum_last(x):
    """``jnp.sum(x, -1)`` for a short last axis (see :func:`reduce_small`)."""
    return reduce_small(jnp.add, x, -1)


def split(v):
    """(..., k) array -> tuple of k (...) arrays."""
    return tuple(v[..., i] for i in range(v.shape[-1]))


def stack(c):
    """Tuple of (...) arrays -> (..., k) array."""
    return jnp.stack(jnp.broadcast_arrays(*c), axis=-1)


def add(u, v):
    return tuple(a + b for a, b in zip(u, v, strict=True))


def sub(u, v):
    return tuple(a - b for a, b in zip(u, v, strict=True))


def scale(u, s):
    return tuple(a * s for a in u)


def dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def cross(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def where(cond, u, v):
    return tuple(jnp.where(cond, a, b) for a, b in zip(u, v, strict=True))


def norm(u, eps=1e-12):
    """|u| with a finite (zero) gradient at u = 0 (as :func:`pfnn_jax.quat.safe_norm`)."""
    sq = dot(u, u)
    ok = sq > eps * eps
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def perpendicular(u):
    """A vector perpendicular to u, of length at least 0.43 |u|: u x X, or u x Y when u
    is within ~25 degrees of X. Not normalised."""
    use_x = u[0] * u[0] < 0.81 * dot(u, u)
    zero = jnp.zeros_like(u[0])
    return (jnp.where(use_x, zero, -u[2]), jnp.where(use_x, u[2], zero),
            jnp.where(use_x, -u[1], u[0]))


def first_direction(*candidates):
    """The unit direction of the first ``(vector, eps)`` candidate longer than its eps;
    the last candidate is a bare vector, taken when none is, and must not be zero.

    One square root for the whole chain of fallbacks (rather than one normalisation per
    candidate), with the lengths compared squared.
    """
    *tests, last = candidates
    v = last
    for u, eps in reversed(tests):
        v = where(dot(u, u) > eps * eps, u, v)
    return scale(v, jax.lax.rsqrt(dot(v, v)))


def reject(v, u):
    """Component of v perpendicular to the unit vector u."""
    return sub(v, scale(u, dot(v, u)))


def half_angle(s, c):
    """(cos t/2, sin t/2) for the angle t = atan2(s, c) in (-pi, pi], from s and c alone.

    s and c may share any positive scale. For c >= 0 it normalises (r + c, s), for c < 0
    (|s|, sign(s) (r - c)) with r = hypot(s, c): neither branch subtracts nearly equal
    numbers, so the result keeps float32 precision next to 0 and next to pi. s = c = 0
    gives (1, 0).
    """
    sq = s * s + c * c
    r = jnp.where(sq > 0.0, jnp.sqrt(jnp.where(sq > 0.0, sq, 1.0)), 0.0)  # finite gradient at 0
    front = c >= 0.0
    sgn = jnp.where(s < 0.0, -1.0, 1.0)
    hc = jnp.where(front, r + c, jnp.abs(s))
    hs = jnp.where(front, s, sgn * (r - c))
    n2 = 2.0 * r * jnp.where(front, r + c, r - c)
    ok = n2 > 0.0
    inv = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0)
    return jnp.where(ok, hc * inv, 1.0), hs * inv


def quat_axis_half(axis, ch, sh):
    """The quaternion (cos t/2, sin t/2 axis) for a unit axis."""
    return (ch, sh * axis[0], sh * axis[1], sh * axis[2])


def quat_identity_like(x):
    one, zero = jnp.ones_like(x), jnp.zeros_like(x)
    return (one, zero, zero, zero)


def quat_mul(a, b):
    """Hamilton product a * b (applies b, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_mul_vec(q, v):
    """Rotate the vector v by the unit quaternion q."""
    w, u = q[0], q[1:]
    t = scale(cross(u, v), 2.0)
    return add(add(v, scale(t, w)), cross(u, t))


def quat_normalize(q, eps=1e-8):
    """Unit quaternion; a zero quaternion maps to the identity."""
    n = jnp.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    ok = n > eps
    inv = 1.0 / jnp.where(ok, n, 1.0)
    ident = quat_identity_like(q[0])
    return tuple(jnp.where(ok, a * inv, i) for a, i in zip(q, ident, strict=True))


def quat_between(u, v, eps=1e-6):
    """Shortest-arc rotation taking the direction of u onto that of v; antiparallel
    vectors turn 180 degrees about an axis perpendicular to u, a zero vector gives the
    identity (as :func:`pfnn_jax.quat.quat_between`). Normalises (|u||v| + u.v, u x v)
    once, with no division by |u| or |v|."""
    uu, vv = dot(u, u), dot(v, v)
    zero = (uu < eps * eps) | (vv < eps * eps)
    nuv = jnp.sqrt(uu * vv)
    w = nuv + dot(u, v)
    anti = w < eps * nuv  # cos(u, v) < -1 + eps
    q = (jnp.where(anti, 0.0, w),) + where(anti, perpendicular(u), cross(u, v))
    q = quat_normalize(q)
    return tuple(jnp.where(zero, i, a) for a, i in zip(q, quat_identity_like(w), strict=True))


def quat_slerp(a, b, t, eps=1e-6, normalize_eps=1e-8):
    """Spherical linear interpolation from a to b on the shortest arc (as
    :func:`pfnn_jax.quat.quat_slerp`, which calls this): nlerp where a and b are within
    ``eps`` of equal. Three transcendental calls per quaternion (atan2, sin, cos of t theta)
    instead of four: sin(theta) is sqrt((1 - d)(1 + d)) of the cosine d, and
    sin((1 - t) theta) = sin(theta) cos(t theta) - cos(theta) sin(t theta)."""
    d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    flip = jnp.where(d < 0.0, -1.0, 1.0)
    d = jnp.abs(d)
    close = d > 1.0 - eps
    c = jnp.where(close, 0.0, d)  # d <= 1 - eps where not close
    s = jnp.sqrt((1.0 - c) * (1.0 + c))  # sin(theta), at least sqrt(eps) where not close
    theta = jnp.arctan2(s, c)
    st = jnp.where(close, 1.0, s)
    sin_t, cos_t = jnp.sin(t * theta), jnp.cos(t * theta)
    wa = jnp.where(close, 1.0 - t, (s * cos_t - c * sin_t) / st)
    wb = jnp.where(close, t, sin_t / st) * flip
    return quat_normalize(tuple(wa * x + wb * y for x, y in zip(a, b, strict=True)), normalize_eps)


def quat_power(q, t):
    """slerp(identity, q, t): the rotation of q scaled to t times its angle, on the
    shortest arc (the one transcendental path here: atan2, sin, cos)."""
    flip = jnp.where(q[0] < 0.0, -1.0, 1.0)
    w = q[0] * flip
    v = scale(q[1:], flip)
    nv = norm(v)
    half = jnp.arctan2(nv, w)
    small = nv < 1e-6
    k = jnp.where(small, t, jnp.sin(t * half) / jnp.where(small, 1.0, nv))
    return quat_normalize((jnp.where(small, 1.0, jnp.cos(t * half)),) + scale(v, k))
