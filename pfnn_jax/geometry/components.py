"""Vectors and quaternions as tuples of component arrays, for elementwise kernels.

A vector is ``(x, y, z)`` and a quaternion ``(w, x, y, z)``, each entry an array of the
batch shape (...). Kernels written on components (structure of arrays) compile to plain
elementwise loops that XLA's CPU backend vectorises across the batch, where the same
maths on (..., 3) arrays slices, concatenates and reduces along a 3- or 4-wide minor
axis (three to five times slower per solve at 65,536 chains, ``bench --suite kernels``).

Angles are carried as (sin, cos) pairs where a kernel allows it, and half angles come
from :func:`half_angle`, which is exact in float32 over the whole circle (no ``1 - cos``
cancellation), so most kernels need no atan2, sin or cos at all. Where one must turn an
angle (slerp), :func:`atan2` and :func:`sincos` are polynomials XLA vectorises, where
``jnp.arctan2``, ``jnp.sin`` and ``jnp.cos`` are not on the CPU.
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
    """|u| with a finite (zero) gradient at u = 0 (as :func:`pfnn_jax.geometry.quat.safe_norm`)."""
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


# Cephes' single-precision atanf and sinf / cosf (Moshier), as elementwise polynomials:
# XLA's CPU backend evaluates jnp.arctan2 at 20-40 ns an element and jnp.sin / cos at 4-7
# (at 7,936 to 65,536 elements), these at about 1 to 2 (``bench --suite kernels``, "angles").
_ATAN = (8.05374449538e-2, -1.38776856032e-1, 1.99777106478e-1, -3.33329491539e-1)
_SIN = (-1.9515295891e-4, 8.3321608736e-3, -1.6666654611e-1)
_COS = (2.443315711809948e-5, -1.388731625493765e-3, 4.166664568298827e-2)
_PIO4_PARTS = (0.78515625, 2.4187564849853515625e-4, 3.77489497744594108e-8)  # pi/4 in 3 parts


def _horner(coeffs, z):
    out = coeffs[0]
    for c in coeffs[1:]:
        out = out * z + c
    return out


def atan2(y, x):
    """``jnp.arctan2`` for finite float32 inputs, within 2.5e-7 rad of the exact angle
    (XLA's own: 1e-7), signed zeros as IEEE's atan2. The ratio of the smaller to the
    larger magnitude (in [0, 1]) is reduced to |z| <= tan(pi/8) around 0 or 1 and
    Cephes' odd polynomial gives atan(z); the octant comes back by selects."""
    ax, ay = jnp.abs(x), jnp.abs(y)
    lo, hi = jnp.minimum(ax, ay), jnp.maximum(ax, ay)
    r = lo / jnp.where(hi > 0.0, hi, 1.0)  # in [0, 1]; (0, 0) gives 0
    mid = r > 0.41421356237309503  # tan(pi/8): atan(r) = pi/4 + atan((r - 1) / (r + 1))
    z = jnp.where(mid, (r - 1.0) / (r + 1.0), r)
    zz = z * z
    a = jnp.where(mid, 0.7853981633974483, 0.0) + (z + z * zz * _horner(_ATAN, zz))
    a = jnp.where(ay > ax, 1.5707963267948966 - a, a)
    a = jnp.where(jnp.signbit(x), 3.141592653589793 - a, a)
    return jnp.where(jnp.signbit(y), -a, a)


def sincos(x):
    """``(jnp.sin(x), jnp.cos(x))`` from one range reduction, within 1.5e-7 of the exact
    values for float32 |x| < 8192 (Cephes' domain: beyond it the reduction loses bits).
    x is reduced by the multiple j of pi/4 nearest below (made even) in three exact
    parts; the octant picks the sine or the cosine polynomial and the signs."""
    ax = jnp.abs(x)
    j = jnp.floor(ax * 1.2732395447351628).astype(jnp.int32)  # 4 / pi
    j = j + (j & 1)
    jf = j.astype(x.dtype)
    z = ((ax - jf * _PIO4_PARTS[0]) - jf * _PIO4_PARTS[1]) - jf * _PIO4_PARTS[2]  # in [-pi/4, pi/4]
    zz = z * z
    ps = z + z * zz * _horner(_SIN, zz)
    pc = 1.0 - 0.5 * zz + zz * zz * _horner(_COS, zz)
    q = (j >> 1) & 3  # quarter turns: sin, cos of (q pi/2 + z)
    swap = (q & 1) == 1
    s = jnp.where(swap, pc, ps)
    c = jnp.where(swap, ps, pc)
    s = jnp.where((q >= 2) != jnp.signbit(x), -s, s)  # sin is odd
    c = jnp.where((q == 1) | (q == 2), -c, c)
    return s, c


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
    identity (as :func:`pfnn_jax.geometry.quat.quat_between`). Normalises (|u||v| + u.v, u x v)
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
    :func:`pfnn_jax.geometry.quat.quat_slerp`, which calls this): nlerp where a and b are within
    ``eps`` of equal. An atan2 and one sine-and-cosine of t theta (:func:`atan2`,
    :func:`sincos`) instead of acos and three sines: sin(theta) is sqrt((1 - d)(1 + d)) and
    sin((1 - t) theta) = sin(theta) cos(t theta) - cos(theta) sin(t theta)."""
    d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    flip = jnp.where(d < 0.0, -1.0, 1.0)
    d = jnp.abs(d)
    close = d > 1.0 - eps
    c = jnp.where(close, 0.0, d)  # d <= 1 - eps where not close
    s = jnp.sqrt((1.0 - c) * (1.0 + c))  # sin(theta), at least sqrt(eps) where not close
    theta = atan2(s, c)
    st = jnp.where(close, 1.0, s)
    sin_t, cos_t = sincos(t * theta)
    wa = jnp.where(close, 1.0 - t, (s * cos_t - c * sin_t) / st)
    wb = jnp.where(close, t, sin_t / st) * flip
    return quat_normalize(tuple(wa * x + wb * y for x, y in zip(a, b, strict=True)), normalize_eps)


def quat_power(q, t):
    """slerp(identity, q, t): the rotation of q scaled to t times its angle, on the
    shortest arc (:func:`atan2` of the half angle, :func:`sincos` of t times it)."""
    flip = jnp.where(q[0] < 0.0, -1.0, 1.0)
    w = q[0] * flip
    v = scale(q[1:], flip)
    nv = norm(v)
    half = atan2(nv, w)
    small = nv < 1e-6
    sin_h, cos_h = sincos(t * half)
    k = jnp.where(small, t, sin_h / jnp.where(small, 1.0, nv))
    return quat_normalize((jnp.where(small, 1.0, cos_h),) + scale(v, k))
