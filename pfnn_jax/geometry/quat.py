"""Quaternions (w, x, y, z) and rotation utilities, pure JAX.

Every function broadcasts over leading batch dimensions; quaternions are the last
axis of size 4 in (w, x, y, z) order, vectors the last axis of size 3. Rotations act
on column vectors: ``quat_mul_vec(q, v) = q v q^-1`` and ``quat_mul(a, b)`` applies
``b`` first, then ``a`` (as matrices ``A @ B``).

Numerics follow Holden's Motion-Matching habits: an ``eps`` on every division,
clamps before every inverse trigonometric function and branch-free ``jnp.where``
with safe inputs, so values *and gradients* stay finite at the identity and at
180 degrees.

Holden's PFNN convention for the exp/log map (``quat_log``/``quat_exp``) is the
half-angle one: ``log(q) = axis * angle / 2`` after forcing ``w >= 0``
(``Quaternions.log`` with ``abs`` in his ``motion/Quaternions.py``), and
``exp(l) = (cos|l|, sin|l| * l / |l|)`` (``quat_exp`` in ``demo/pfnn.cpp``).
For the full-angle rotation vector use ``quat_from_scaled_angle_axis`` /
``quat_to_scaled_angle_axis``.
"""

from __future__ import annotations

import jax.numpy as jnp

from pfnn_jax.geometry import components

EPS = 1e-8

_AXES = {"x": 0, "y": 1, "z": 2}


def safe_norm(v, axis=-1, keepdims=False, eps=EPS):
    """Euclidean norm whose gradient is finite (zero) at v = 0."""
    sq = jnp.sum(v * v, axis=axis, keepdims=keepdims)
    safe = jnp.where(sq > eps * eps, sq, 1.0)
    return jnp.where(sq > eps * eps, jnp.sqrt(safe), 0.0)


def identity(shape=(), dtype=jnp.float32):
    """Identity quaternions of batch ``shape``: (*shape, 4)."""
    return jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0, 0.0], dtype), (*shape, 4))


def quat_mul(a, b):
    """Hamilton product a * b: (..., 4) x (..., 4) -> (..., 4). Applies b, then a."""
    aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
    bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q):
    """Conjugate (w, -x, -y, -z)."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def quat_inv(q):
    """Inverse of a unit quaternion (its conjugate)."""
    return quat_conj(q)


def quat_inv_mul(a, b):
    """inv(a) * b."""
    return quat_mul(quat_inv(a), b)


def quat_mul_inv(a, b):
    """a * inv(b)."""
    return quat_mul(a, quat_inv(b))


def quat_normalize(q, eps=EPS):
    """Unit quaternion; a zero quaternion maps to the identity."""
    n = safe_norm(q, keepdims=True)
    ident = jnp.zeros_like(q).at[..., 0].set(1.0)
    return jnp.where(n > eps, q / jnp.where(n > eps, n, 1.0), ident)


def quat_abs(q):
    """The same rotation with w >= 0 (Holden's ``Quaternions.__abs__``)."""
    return jnp.where(q[..., :1] < 0.0, -q, q)


def quat_mul_vec(q, v):
    """Rotate vectors: q v q^-1. q (..., 4), v (..., 3) -> (..., 3).

    On components (:func:`pfnn_jax.geometry.components.quat_mul_vec`, ``v + w t + u x t`` with
    ``t = 2 u x v``): the same arithmetic as two ``jnp.cross`` calls, without their slices
    and concatenations."""
    return components.stack(components.quat_mul_vec(components.split(q), components.split(v)))


def quat_inv_mul_vec(q, v):
    """Rotate vectors by the inverse of q."""
    return quat_mul_vec(quat_inv(q), v)


def quat_from_axis_angle(axis, angle):
    """Rotation of ``angle`` radians about ``axis`` (normalised here).

    axis (..., 3), angle (...) -> (..., 4). A zero axis gives the identity.
    """
    n = safe_norm(axis, keepdims=True)
    unit = axis / jnp.where(n > EPS, n, 1.0)
    half = 0.5 * jnp.asarray(angle)[..., None]
    return jnp.concatenate([jnp.cos(half), jnp.sin(half) * unit], axis=-1)


def quat_to_axis_angle(q):
    """Unit axis (..., 3) and angle (...) in [0, pi] of a unit quaternion.

    The identity returns axis (1, 0, 0) and angle 0.
    """
    q = quat_abs(q)
    s = safe_norm(q[..., 1:])
    angle = 2.0 * jnp.arctan2(s, q[..., 0])
    default = jnp.zeros_like(q[..., 1:]).at[..., 0].set(1.0)
    axis = jnp.where(s[..., None] > EPS, q[..., 1:] / jnp.where(s > EPS, s, 1.0)[..., None],
                     default)
    return axis, angle


def quat_log(q):
    """Holden's quaternion log: axis * angle / 2 after forcing w >= 0. (..., 4) -> (..., 3).

    Smooth at the identity (Taylor branch) and finite at 180 degrees (w = 0).
    """
    q = quat_abs(q)
    w = q[..., :1]
    v = q[..., 1:]
    s = safe_norm(v, keepdims=True)
    half = jnp.arctan2(s, w)  # angle / 2 in [0, pi/2]
    small = s < 1e-4
    # half / s -> 1/w * (1 - s^2 / (3 w^2)) as s -> 0 (w -> 1).
    w_safe = jnp.where(small, w, 1.0)
    taylor = (1.0 / w_safe) * (1.0 - (s * s) / (3.0 * w_safe * w_safe))
    ratio = jnp.where(small, taylor, half / jnp.where(small, 1.0, s))
    return v * ratio


def quat_exp(l):
    """Holden's quaternion exp: (cos|l|, sin|l| l/|l|). (..., 3) -> (..., 4).

    Inverse of :func:`quat_log` for |l| <= pi/2. (Holden's C++ returns the identity for
    |l| < 0.01; here the Taylor series is used instead, which agrees to 1e-5.)
    """
    n = safe_norm(l, keepdims=True)
    small = n < 1e-4
    n_safe = jnp.where(small, 1.0, n)
    sinc = jnp.where(small, 1.0 - n * n / 6.0, jnp.sin(n_safe) / n_safe)
    return jnp.concatenate([jnp.cos(n), sinc * l], axis=-1)


def quat_from_scaled_angle_axis(v):
    """Rotation vector (axis * full angle) to quaternion: ``quat_exp(v / 2)``."""
    return quat_exp(0.5 * v)


def quat_to_scaled_angle_axis(q):
    """Quaternion to rotation vector (axis * full angle, angle in [0, pi])."""
    return 2.0 * quat_log(q)


def quat_from_euler(angles, order: str):
    """Euler angles (radians) in the order of ``order`` to a quaternion.

    ``order`` is a 3-letter string of x/y/z as a BVH CHANNELS line lists them, e.g.
    ``"zyx"`` for ``Zrotation Yrotation Xrotation``; ``angles[..., i]`` belongs to
    ``order[i]``. The rotation is R = R_{order[0]} R_{order[1]} R_{order[2]} (intrinsic,
    the BVH convention). Any permutation of xyz is accepted. angles (..., 3) -> (..., 4).
    """
    order = order.lower()
    if len(order) != 3 or any(c not in _AXES for c in order):
        raise ValueError(f"euler order must be 3 letters of x/y/z, got {order!r}")
    q = None
    for i, c in enumerate(order):
        axis = jnp.zeros(3).at[_AXES[c]].set(1.0)
        qi = quat_from_axis_angle(axis, angles[..., i])
        q = qi if q is None else quat_mul(q, qi)
    return q


def quat_to_matrix(q):
    """Rotation matrices (..., 3, 3) from unit quaternions (..., 4)."""
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def quat_from_matrix(m):
    """Unit quaternions (..., 4), w >= 0, from rotation matrices (..., 3, 3).

    Uses the numerically best of the four Shepperd branches per element.
    """
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    cands = jnp.stack(
        [
            jnp.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                       m[..., 1, 0] - m[..., 0, 1]], -1),
            jnp.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22,
                       m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
            jnp.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                       1 - m00 + m11 - m22, m[..., 1, 2] + m[..., 2, 1]], -1),
            jnp.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                       m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        axis=-2,
    )  # (..., 4 branches, 4)
    diag = jnp.stack([1 + tr, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = jnp.argmax(diag, axis=-1)
    q = jnp.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    return quat_abs(quat_normalize(q))


def quat_to_euler(q, order: str):
    """Inverse of :func:`quat_from_euler` for Tait-Bryan orders (all letters distinct).

    Returns angles (..., 3) in radians in the order of ``order``; the middle angle lies
    in [-pi/2, pi/2]. At gimbal lock (middle angle +-pi/2) the split between the first and
    last angle is arbitrary but the rotation is reproduced.
    """
    order = order.lower()
    if sorted(order) != ["x", "y", "z"]:
        raise ValueError(f"quat_to_euler needs a permutation of 'xyz', got {order!r}")
    i, j, k = (_AXES[c] for c in order)
    s = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    r = quat_to_matrix(q)
    b = jnp.arcsin(jnp.clip(s * r[..., i, k], -1.0, 1.0))
    a = jnp.arctan2(-s * r[..., j, k], r[..., k, k])
    c = jnp.arctan2(-s * r[..., i, j], r[..., i, i])
    # Gimbal lock: put everything into the first angle, solved from a 2x2 block.
    lock = jnp.abs(s * r[..., i, k]) > 1.0 - 1e-6
    a_lock = jnp.arctan2(s * r[..., k, j], r[..., j, j])
    a = jnp.where(lock, a_lock, a)
    c = jnp.where(lock, 0.0, c)
    return jnp.stack([a, b, c], axis=-1)


def quat_between(u, v, eps=1e-6):
    """Shortest-arc rotation taking the direction of u onto the direction of v.

    u, v (..., 3), any non-zero lengths -> (..., 4). Antiparallel vectors give a 180
    degree turn about an axis perpendicular to u; a zero vector gives the identity.
    """
    nu = safe_norm(u, keepdims=True)
    nv = safe_norm(v, keepdims=True)
    zero = (nu < eps) | (nv < eps)
    un = u / jnp.where(nu < eps, 1.0, nu)
    vn = v / jnp.where(nv < eps, 1.0, nv)
    c = jnp.cross(un, vn)
    d = jnp.sum(un * vn, axis=-1, keepdims=True)
    q = jnp.concatenate([1.0 + d, c], axis=-1)
    # Antiparallel: pick an axis perpendicular to u (cross with the least aligned basis).
    ax = jnp.where(jnp.abs(un[..., :1]) < 0.9, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
    perp = jnp.cross(un, ax)
    q180 = jnp.concatenate([jnp.zeros_like(d), perp], axis=-1)
    anti = d < -1.0 + eps
    q = jnp.where(anti, q180, q)
    q = quat_normalize(q)
    return jnp.where(zero, jnp.zeros_like(q).at[..., 0].set(1.0), q)


def quat_nlerp(a, b, t):
    """Normalised linear interpolation on the shortest arc. t (...) broadcasts."""
    t = jnp.asarray(t)[..., None]
    b = jnp.where(jnp.sum(a * b, axis=-1, keepdims=True) < 0.0, -b, b)
    return quat_normalize((1.0 - t) * a + t * b)


def quat_slerp(a, b, t, eps=1e-6):
    """Spherical linear interpolation on the shortest arc. t (...) broadcasts.

    Falls back to nlerp when a and b are (nearly) equal. Computed on components
    (:func:`pfnn_jax.geometry.components.quat_slerp`): XLA fuses it into plain elementwise loops,
    where the same maths on (..., 4) arrays left (..., 1) intermediates and a small
    reduction in the normalisation (the scene's clip layer: ``bench --suite scene``).
    """
    a, b, t = jnp.broadcast_arrays(a, b, jnp.asarray(t)[..., None])
    q = components.quat_slerp(components.split(a), components.split(b), t[..., 0], eps, EPS)
    return components.stack(q)


def quat_unroll(q, axis: int = 0):
    """Flip signs so successive quaternions along ``axis`` (time) lie in one hemisphere.

    q (..., 4) with time on ``axis`` (default 0, e.g. (T, J, 4)). The represented
    rotations are unchanged; this removes the sign jumps that make the log map and
    interpolation discontinuous (the fix of crazii's PR #8 to Holden's pipeline).
    """
    q = jnp.moveaxis(q, axis, 0)
    dots = jnp.sum(q[1:] * q[:-1], axis=-1, keepdims=True)
    flips = jnp.where(dots < 0.0, -1.0, 1.0)
    signs = jnp.concatenate([jnp.ones_like(flips[:1]), jnp.cumprod(flips, axis=0)], axis=0)
    return jnp.moveaxis(q * signs, 0, axis)


def quat_angle_between(a, b):
    """Angle (radians, [0, pi]) of the rotation taking a to b."""
    d = jnp.abs(jnp.sum(a * b, axis=-1))
    return 2.0 * jnp.arccos(jnp.clip(d, 0.0, 1.0))
