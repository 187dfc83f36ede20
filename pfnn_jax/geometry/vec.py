"""Small vector helpers, the one home for each: yaw rotations about +Y, yaw of a direction,
the short-arc turn between two yaws, unit vectors (plain and guarded), replacing the height. Vectors are
(..., 3) with Y up; yaw is radians about +Y with yaw 0 facing +Z (Holden's convention).

Each works on numpy arrays in numpy (the data pipeline keeps float64) and on anything
else in jax.numpy (inside jit and vmap).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from pfnn_jax.geometry import components, quat

UP = np.array([0.0, 1.0, 0.0], np.float32)  # world up (Y up)


def _xp(*arrays):
    return np if all(isinstance(a, (np.ndarray, np.generic, float, int)) for a in arrays) else jnp


def rotate_yaw(yaw, v):
    """``v`` (..., 3) rotated by ``yaw`` about +Y (Holden's ``glm::rotate(yaw, Y) * v``);
    yaw broadcasts against v's leading dims."""
    xp = _xp(yaw, v)
    c, s = xp.cos(yaw), xp.sin(yaw)
    shape = xp.broadcast_shapes(v.shape[:-1], xp.shape(yaw))
    vx, vy, vz = (xp.broadcast_to(v[..., i], shape) for i in range(3))
    return xp.stack([c * vx + s * vz, vy, -s * vx + c * vz], -1)


def rotate_yaw_xz(yaw, x, z):
    """:func:`rotate_yaw` on separate x and z components (the y component does not
    change): returns (x', z'), the same products in the same order. For code that keeps
    its points one array per component (the controller's trajectory): under vmap a
    (..., 3) stack puts the three components on the minor axis, where a CPU cannot
    vectorise the elementwise work."""
    xp = _xp(yaw, x, z)
    return rotate_cs_xz(xp.cos(yaw), xp.sin(yaw), x, z)


def rotate_cs_xz(c, s, x, z):
    """:func:`rotate_yaw_xz` by the yaw whose cosine and sine are ``c``, ``s``."""
    return c * x + s * z, -s * x + c * z


def yaw_of(d):
    """The yaw (radians) of horizontal directions d (..., 3): 0 for +Z."""
    xp = _xp(d)
    return xp.arctan2(d[..., 0], d[..., 2])


def yaw_difference(to, frm):
    """The turn from yaw ``frm`` to yaw ``to`` along the shorter arc, in [-pi, pi)."""
    xp = _xp(to, frm)
    return xp.mod(to - frm + xp.pi, 2 * xp.pi) - xp.pi


def yaw_quat(yaw):
    """The rotation by ``yaw`` about +Y as a quaternion (w, x, y, z)."""
    return quat.quat_from_axis_angle(jnp.array([0.0, 1.0, 0.0]), yaw)


def unit(v, eps: float = 1e-8):
    """v / |v| over the last axis (a zero vector stays near zero)."""
    xp = _xp(v)
    return v / xp.maximum(xp.linalg.norm(v, axis=-1, keepdims=True), eps)


def unit_or(v, fallback, eps: float = 1e-9):
    """v / |v| over the (short) last axis, or ``fallback`` (assumed unit) where |v| <= eps;
    jnp, with a finite gradient at v = 0 (IK, contact normals)."""
    sq = components.sum_last(v * v)[..., None]
    ok = sq > eps * eps
    return jnp.where(ok, v / jnp.sqrt(jnp.where(ok, sq, 1.0)), fallback)


def with_y(v, y):
    """v (..., 3) with its y component replaced (a concatenate, not a scatter: scatters are
    slow loops on a CPU, above all under vmap)."""
    xp = _xp(v, y)
    return xp.stack([v[..., 0], xp.broadcast_to(y, v.shape[:-1]), v[..., 2]], -1)
