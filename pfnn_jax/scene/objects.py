"""Object dynamics: boxes slide on the terrain with Coulomb friction and come to rest on
the terrain or on a box below, doors turn about their hinges with damping, spheres roll."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from pfnn_jax.geometry import quat
from pfnn_jax.geometry.vec import yaw_quat
from pfnn_jax.solvers import contacts


def support_height(spec, state, b):
    """Height where box b's bottom rests: the highest terrain under its corners, or the
    top of a box below whose footprint overlaps its own (stacking; footprints compared
    as discs of 0.7 times their half-diagonals)."""
    half = spec.box_half[b]
    corners = contacts.box_corners(state.box_pos[b], yaw_quat(state.box_yaw[b]), half)
    h = jnp.max(spec.terrain.sample(corners[:, 0], corners[:, 2]))
    d = state.box_pos[b] - state.box_pos  # (B, 3)
    xz = np.array([0, 2])
    reach = 0.7 * (jnp.linalg.norm(half[xz]) + jnp.linalg.norm(spec.box_half[:, xz], axis=-1))
    below = (state.box_pos[:, 1] < state.box_pos[b, 1]) & (jnp.arange(spec.n_boxes) != b)
    overlap = (jnp.abs(d[:, 0]) < reach) & (jnp.abs(d[:, 2]) < reach) & below
    tops = jnp.where(overlap, state.box_pos[:, 1] + spec.box_half[:, 1], -jnp.inf)
    return jnp.maximum(h, jnp.max(tops))


def settle_objects(spec, state):
    """Put movable boxes and spheres on their supports (no sinking, no hovering)."""
    pos = state.box_pos
    for b in range(spec.n_boxes):
        if spec.box_is_door[b] or not spec.box_movable[b]:
            continue
        y = support_height(spec, dataclasses.replace(state, box_pos=pos), b) + spec.box_half[b, 1]
        pos = pos.at[b, 1].set(y)
    sp = state.sph_pos
    if spec.n_spheres:
        ground = spec.terrain.sample(sp[:, 0], sp[:, 2]) + spec.sph_radius
        sp = sp.at[:, 1].set(jnp.where(spec.sph_mass > 0, ground, sp[:, 1]))
    return dataclasses.replace(state, box_pos=pos, sph_pos=sp)


def door_pose(spec, b, angle):
    """Centre of door b at hinge angle (about +Y)."""
    h = spec.box_hinge[b]
    off = quat.quat_mul_vec(yaw_quat(angle), spec.box_hinge_offset[b])
    return jnp.array([h[0], 0.0, h[1]]) + off


def integrate_objects(spec, state):
    vel = state.box_vel
    pos = state.box_pos
    for b in range(spec.n_boxes):
        if not spec.box_movable[b]:
            continue
        v = vel[b] * jnp.array([1.0, 0.0, 1.0])
        speed = jnp.linalg.norm(v)
        dv = spec.box_friction[b] * spec.settings.gravity * spec.settings.dt
        v = jnp.where(speed > dv, v * (1.0 - dv / jnp.maximum(speed, 1e-6)), 0.0)
        vel = vel.at[b].set(jnp.where(spec.box_mass[b] > 0, v, 0.0))
        pos = pos.at[b].set(pos[b] + vel[b] * spec.settings.dt)
    yaw, dvel = state.box_yaw, state.door_vel * jnp.exp(-spec.settings.door_damping * spec.settings.dt)
    for b in range(spec.n_boxes):
        if not spec.box_is_door[b]:
            continue
        a = jnp.clip(yaw[b] + dvel[b] * spec.settings.dt, spec.box_limits[b, 0], spec.box_limits[b, 1])
        yaw = yaw.at[b].set(a)
        c = door_pose(spec, b, a)
        pos = pos.at[b].set(jnp.array([c[0], pos[b, 1], c[2]]))
    sv, sp = state.sph_vel, state.sph_pos
    if spec.n_spheres:
        sv = sv * jnp.array([1.0, 0.0, 1.0])
        speed = jnp.linalg.norm(sv, axis=-1, keepdims=True)
        dv = (spec.sph_friction * spec.settings.gravity * spec.settings.dt)[:, None]
        sv = jnp.where(speed > dv, sv * (1.0 - dv / jnp.maximum(speed, 1e-6)), 0.0)
        sv = jnp.where(spec.sph_mass[:, None] > 0, sv, 0.0)
        sp = sp + sv * spec.settings.dt
    st = dataclasses.replace(state, box_pos=pos, box_vel=vel, box_yaw=yaw, door_vel=dvel,
                             sph_pos=sp, sph_vel=sv)
    return settle_objects(spec, st)
