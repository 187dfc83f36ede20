"""Pairwise contact queries between spheres, capsules, oriented boxes and the terrain.

Every function returns a :class:`Contact` with ONE sign convention:

* ``distance`` (...): signed separation, > 0 apart, < 0 overlapping (minus the depth);
* ``normal`` (..., 3): unit vector pointing from shape B towards shape A, i.e. the
  direction to move A (by ``-distance``) to separate the two;
* ``point`` (..., 3): the closest point on B's surface (the contact point).

(:func:`point_yaw_box` and :func:`sphere_yaw_box`, for boxes turned about +Y only, take
and return their vectors on components, as (x, y, z) tuples of arrays: the same
convention, one array per axis.)

Shapes: a sphere is (centre (..., 3), radius (...)); a capsule is a segment (p0, p1) and a
radius; a box is (centre (..., 3), rotation quaternion (..., 4) (w, x, y, z), half
extents (..., 3)). Centimetres, Y up. All functions broadcast, jit, vmap and return
finite values in degenerate cases (coincident centres, zero-length capsules, a point
exactly on a box face).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from pfnn_jax.geometry import components, quat
from pfnn_jax.geometry.vec import UP, unit_or


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Contact:
    distance: jax.Array
    point: jax.Array
    normal: jax.Array


def _norm(v):
    return jnp.sqrt(jnp.maximum(components.sum_last(v * v), 1e-24))


def sphere_sphere(ca, ra, cb, rb) -> Contact:
    """Sphere A (ca, ra) against sphere B (cb, rb). Coincident centres separate along +Y."""
    d = ca - cb
    n = unit_or(d, jnp.broadcast_to(UP, d.shape))
    rb = jnp.asarray(rb)
    return Contact(_norm(d) - ra - rb, cb + rb[..., None] * n, n)


def closest_point_segment(p0, p1, x):
    """Closest point to x on the segment p0-p1 (a zero-length segment is its point)."""
    d = p1 - p0
    t = jnp.clip(jnp.sum((x - p0) * d, -1) / jnp.maximum(jnp.sum(d * d, -1), 1e-12), 0.0, 1.0)
    return p0 + t[..., None] * d


def capsule_sphere(p0, p1, rc, cs, rs) -> Contact:
    """Capsule A (segment p0-p1, radius rc) against sphere B (cs, rs)."""
    return sphere_sphere(closest_point_segment(p0, p1, cs), rc, cs, rs)


def _in_box_frame(local, half):
    """The point ``local`` (x, y, z components, in the box's frame) against the box of
    half extents ``half``: (signed distance, closest surface point, outward normal), the
    latter two in the box's frame too. Outside: the clamped point; inside: the face of
    least penetration (the first of the nearest faces, in x, y, z order, as ``argmin``)."""
    clamped = tuple(jnp.clip(v, -h, h) for v, h in zip(local, half, strict=True))
    d_out = components.sub(local, clamped)
    gap = tuple(h - jnp.abs(v) for v, h in zip(local, half, strict=True))  # >= 0 inside
    outside = (gap[0] < 0) | (gap[1] < 0) | (gap[2] < 0)
    first = (gap[0] <= gap[1]) & (gap[0] <= gap[2])
    second = ~first & (gap[1] <= gap[2])
    face = (first, second, ~first & ~second)
    sign = tuple(jnp.where(v >= 0, 1.0, -1.0) for v in local)
    n_in = tuple(jnp.where(f, sg, 0.0) for f, sg in zip(face, sign, strict=True))
    surf_in = tuple(jnp.where(f, sg * h, v) for f, sg, h, v in zip(face, sign, half, local, strict=True))
    n_out = jnp.sqrt(jnp.maximum(components.dot(d_out, d_out), 1e-24))
    unit_out = tuple(jnp.where(n_out > 1e-9, v / n_out, f) for v, f in zip(d_out, n_in, strict=True))
    inside_depth = jnp.minimum(jnp.minimum(gap[0], gap[1]), gap[2])
    return (jnp.where(outside, n_out, -inside_depth), components.where(outside, clamped, surf_in),
            components.where(outside, unit_out, n_in))


def point_box(x, centre, rot, half) -> Contact:
    """A point (radius 0) against box B: signed distance to its surface, the closest
    surface point and the outward normal there (for a point inside: the nearest face)."""
    q = components.split(rot)
    local = components.quat_mul_vec((q[0], *(-v for v in q[1:])), components.split(x - centre))
    dist, p_local, n_local = _in_box_frame(local, components.split(half))
    return Contact(dist, centre + components.stack(components.quat_mul_vec(q, p_local)),
                   components.stack(components.quat_mul_vec(q, n_local)))


def sphere_box(c, r, centre, rot, half) -> Contact:
    """Sphere A (c, r) against oriented box B (centre, rot, half extents)."""
    pc = point_box(c, centre, rot, half)
    return Contact(pc.distance - r, pc.point, pc.normal)


def point_yaw_box(x, centre, cos_yaw, sin_yaw, half) -> Contact:
    """:func:`point_box` for a box turned about +Y only (the scene's boxes and doors), on
    components (:mod:`pfnn_jax.geometry.components`): ``x``, ``centre`` and ``half`` are (x, y, z)
    tuples of broadcastable arrays, the box's yaw is given as its cosine and sine, and the
    Contact's point and normal are (x, y, z) tuples too. The same cases and the same
    choice of face as :func:`point_box` (the first of the nearest faces, in x, y, z
    order: both call ``_in_box_frame``), with the quaternion rotations replaced by the
    yaw's 2-D rotation in x-z."""
    dx, dy, dz = components.sub(x, centre)
    # into the box's frame: the inverse yaw (rotation by -yaw about +Y)
    local = (cos_yaw * dx - sin_yaw * dz, dy, sin_yaw * dx + cos_yaw * dz)
    dist, p_local, n_local = _in_box_frame(local, half)

    def to_world(v):  # the yaw itself
        return (cos_yaw * v[0] + sin_yaw * v[2], v[1], cos_yaw * v[2] - sin_yaw * v[0])

    return Contact(dist, components.add(centre, to_world(p_local)), to_world(n_local))


def sphere_yaw_box(c, r, centre, cos_yaw, sin_yaw, half) -> Contact:
    """Sphere A (c, r) against a box turned about +Y only, on components: see
    :func:`point_yaw_box`."""
    pc = point_yaw_box(c, centre, cos_yaw, sin_yaw, half)
    return Contact(pc.distance - r, pc.point, pc.normal)


def capsule_box(p0, p1, r, centre, rot, half, iters: int = 24) -> Contact:
    """Capsule A (p0-p1, r) against oriented box B. The distance from a point of the
    segment to the (convex) box is convex along the segment, so a golden-section search
    finds the closest segment point (``iters`` steps: 0.618^24 ~ 1e-5 of the length)."""
    g = 0.6180339887498949

    def f(t):
        return point_box(p0 + t[..., None] * (p1 - p0), centre, rot, half).distance

    lo = jnp.zeros(p0.shape[:-1])
    hi = jnp.ones(p0.shape[:-1])

    def body(_, lh):
        lo, hi = lh
        a = hi - g * (hi - lo)
        b = lo + g * (hi - lo)
        left = f(a) < f(b)
        return jnp.where(left, lo, a), jnp.where(left, b, hi)

    lo, hi = jax.lax.fori_loop(0, iters, body, (lo, hi))
    t = 0.5 * (lo + hi)
    return sphere_box(p0 + t[..., None] * (p1 - p0), r, centre, rot, half)


def terrain_normal(terrain, x, z, eps=None):
    """Unit normal of the heightfield at (x, z) from central differences."""
    e = terrain.hscale if eps is None else eps
    dhdx = (terrain.sample(x + e, z) - terrain.sample(x - e, z)) / (2 * e)
    dhdz = (terrain.sample(x, z + e) - terrain.sample(x, z - e)) / (2 * e)
    n = jnp.stack([-dhdx, jnp.ones_like(dhdx), -dhdz], -1)
    return n / _norm(n)[..., None]


def sphere_terrain(c, r, terrain) -> Contact:
    """Sphere A against the terrain (B), as a heightfield: the vertical gap between the
    sphere's lowest point and the surface below its centre, projected on the surface
    normal (exact on a plane, first order on gentle curvature)."""
    x, z = c[..., 0], c[..., 2]
    h = terrain.sample(x, z)
    n = terrain_normal(terrain, x, z)
    dist = (c[..., 1] - h) * n[..., 1] - r
    return Contact(dist, jnp.stack([x, h, z], -1), n)


def box_corners(centre, rot, half):
    """The 8 corners (..., 8, 3) of an oriented box."""
    s = jnp.array([[i, j, k] for i in (-1.0, 1.0) for j in (-1.0, 1.0) for k in (-1.0, 1.0)])
    local = s * half[..., None, :]
    return centre[..., None, :] + quat.quat_mul_vec(rot[..., None, :], local)


def box_terrain(centre, rot, half, terrain) -> Contact:
    """Box A against the terrain: the deepest (or closest) of its 8 corners."""
    corners = box_corners(centre, rot, half)
    x, z = corners[..., 0], corners[..., 2]
    h = terrain.sample(x, z)
    n = terrain_normal(terrain, x, z)
    d = (corners[..., 1] - h) * n[..., 1]
    k = jnp.argmin(d, axis=-1)
    dist = jnp.take_along_axis(d, k[..., None], axis=-1)[..., 0]
    point = jnp.take_along_axis(jnp.stack([x, h, z], -1), k[..., None, None], axis=-2)[..., 0, :]
    normal = jnp.take_along_axis(n, k[..., None, None], axis=-2)[..., 0, :]
    return Contact(dist, point, normal)
