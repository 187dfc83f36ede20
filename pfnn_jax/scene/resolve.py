"""Contact resolution: the characters' collision spheres against every object; a static
object pushes the character's root (its whole trajectory), a movable one is pushed
(shares split by mass), a door turns."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax import controller
from pfnn_jax.geometry import components
from pfnn_jax.solvers import contacts


def body_spheres(spec):
    """(joint indices (N,), radii (N,)) of the collision spheres of the controller's rig."""
    body = spec.ctrl.rig.body_spheres()
    return np.array([j for j, _ in body]), jnp.array([r for _, r in body], jnp.float32)


def body_box_contacts(spec, state, centres):
    """Collision spheres (N, 3) against every box: a Contact on components (its point and
    normal (x, y, z) tuples) with (B, N) leaves. The boxes turn about +Y only."""
    _, rad = body_spheres(spec)
    sphere = tuple(v[None] for v in components.split(centres))
    box = tuple(v[:, None] for v in components.split(state.box_pos))
    half = tuple(v[:, None] for v in components.split(spec.box_half))
    yaw = state.box_yaw[:, None]
    return contacts.sphere_yaw_box(sphere, rad[None], box, jnp.cos(yaw), jnp.sin(yaw), half)


def largest_push(depth, nx, nz):
    """Per object (leading axis): the largest horizontal push each way over its spheres,
    summed (so two spheres in one wall push once, not twice). depth (B, N), and the
    contact normals' x and z components nx, nz (B, N).
    Pushes are horizontal: characters and boxes move on the ground, never up or down."""
    # a horizontal move of depth / |n_h|^2 along n_h separates the pair along n (capped
    # at 10x the depth for steep normals: a knee on a seat top is not thrown sideways);
    # written on the x and z components (small reductions are slow on the CPU: components)
    s = jnp.maximum(nx * nx + nz * nz, 0.1)

    def both_ways(v):  # the largest push each way over the spheres (axis -1), summed; a
        # way no sphere pushes adds nothing (all pushing +x: the largest, not largest + least)
        return (jnp.maximum(components.reduce_small(jnp.maximum, v, -1), 0.0)
                + jnp.minimum(components.reduce_small(jnp.minimum, v, -1), 0.0))

    return jnp.stack([both_ways(depth * nx / s), jnp.zeros(depth.shape[:-1], depth.dtype),
                      both_ways(depth * nz / s)], -1)


def resolve(spec, state, gpos_all, exempt):
    """Character spheres vs objects. Returns (root corrections (C, 3), box pushes (B, 3),
    door angular pushes (B,), sphere pushes (S, 3)). ``exempt`` (C,): a box each
    character is interacting with without collisions (``Interaction.collide=False``), or
    -1: its contact is the clip and the IK targets, so it is not resolved. Every (character,
    object) pair is one entry of a static table, evaluated vmapped over characters and
    batched over objects; the objects' pushes sum over characters."""
    idx, rad = body_spheres(spec)
    fix, box_push, door_push, sph_push = jax.vmap(
        lambda g, e: _pushes_of_one_character(spec, state, g[idx], rad, e))(gpos_all, exempt)
    return fix, box_push.sum(0), door_push.sum(0), sph_push.sum(0)


def _pushes_of_one_character(spec, state, centres, rad, exempt_box):
    """One character's row of the pair table: (its root correction (3,), box pushes (B, 3),
    door angular pushes (B,), sphere pushes (S, 3))."""
    m_c = spec.settings.character_mass
    fix = jnp.zeros(3)
    box_push, door_push = jnp.zeros((spec.n_boxes, 3)), jnp.zeros((spec.n_boxes,))
    if spec.n_boxes:
        door = jnp.array(spec.box_is_door)
        movable = jnp.array(spec.box_movable)
        share = m_c / (m_c + jnp.maximum(spec.box_mass, 1e-6))  # to the object
        ct = body_box_contacts(spec, state, centres)
        depth = jnp.maximum(-ct.distance, 0.0)  # (B, N)
        depth = jnp.where((jnp.arange(spec.n_boxes) == exempt_box)[:, None], 0.0, depth)
        push = largest_push(depth, ct.normal[0], ct.normal[2])  # (B, 3)
        # doors: half the overlap turns the door (an angular impulse about the hinge), half
        # pushes the character (all of it once the door is at a limit)
        # on the horizontal components: the lever r from the hinge, the push f, and the
        # torque about +Y, (r x f)_y = r_z f_x - r_x f_z
        rx = ct.point[0] - spec.box_hinge[:, None, 0]
        rz = ct.point[2] - spec.box_hinge[:, None, 1]
        fx, fz = -depth * ct.normal[0], -depth * ct.normal[2]
        torque = components.sum_last(rz * fx - rx * fz)
        lever = jnp.maximum(components.reduce_small(jnp.maximum, rx * rx + rz * rz, -1), 1.0)
        door_push = jnp.where(door, 0.5 * torque / lever, 0.0)
        at_limit = ((state.box_yaw <= spec.box_limits[:, 0] + 1e-3)
                    | (state.box_yaw >= spec.box_limits[:, 1] - 1e-3))
        to_char = jnp.where(door, jnp.where(at_limit, 1.0, 0.5), jnp.where(movable, 1.0 - share, 1.0))
        box_push = jnp.where(movable[:, None], -share[:, None] * push, 0.0)
        fix = fix + components.reduce_small(jnp.add, to_char[:, None] * push, 0)
    sph_push = jnp.zeros((spec.n_spheres, 3))
    if spec.n_spheres:
        ct = contacts.sphere_sphere(centres[None], rad[None], state.sph_pos[:, None],
                                    spec.sph_radius[:, None])  # (S, N) leaves
        depth = jnp.maximum(-ct.distance, 0.0)
        push = largest_push(depth, ct.normal[..., 0], ct.normal[..., 2])  # (S, 3)
        mov = (spec.sph_mass > 0)[:, None]
        sh = (m_c / (m_c + jnp.maximum(spec.sph_mass, 1e-6)))[:, None]
        sph_push = jnp.where(mov, -sh * push, 0.0)
        fix = fix + jnp.sum(jnp.where(mov, (1.0 - sh) * push, push), 0)
    return fix, box_push, door_push, sph_push


def penetration(spec, state, gpos_all, exempt):
    """Deepest character-object overlap (cm, >= 0) of the collision spheres, but for the
    object each character is interacting with (``exempt``, see :func:`resolve`)."""
    idx, rad = body_spheres(spec)

    def one(g, e):
        deepest = jnp.zeros(())
        if spec.n_boxes:
            ct = body_box_contacts(spec, state, g[idx])
            d = jnp.where((jnp.arange(spec.n_boxes) == e)[:, None], -jnp.inf, -ct.distance)
            deepest = jnp.maximum(deepest, jnp.max(d))
        if spec.n_spheres:
            ct = contacts.sphere_sphere(g[idx][None], rad[None], state.sph_pos[:, None],
                                        spec.sph_radius[:, None])
            deepest = jnp.maximum(deepest, jnp.max(-ct.distance))
        return deepest

    return jnp.maximum(jnp.max(jax.vmap(one)(gpos_all, exempt)), 0.0)


def shift_character(cs: controller.ControllerState, d):
    """Move a character's whole state (trajectory, joints, foot locks) by d (3,)."""
    foot = dataclasses.replace(cs.foot, heel_pos=cs.foot.heel_pos + d, toe_pos=cs.foot.toe_pos + d)
    return dataclasses.replace(cs, traj_x=cs.traj_x + d[0], traj_y=cs.traj_y + d[1],
                               traj_z=cs.traj_z + d[2], joint_pos=cs.joint_pos + d, foot=foot)
