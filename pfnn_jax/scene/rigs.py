"""The IK rigs driven by the controller's Rig: two-bone limbs to hand / foot targets,
FABRIK on the spine for a head target, FK of the corrected pose."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from pfnn_jax.body.rig import EFFECTORS
from pfnn_jax.body.skeleton import fk
from pfnn_jax.geometry import quat
from pfnn_jax.geometry.vec import with_y
from pfnn_jax.scene.objects import door_pose
from pfnn_jax.scene.spec import limb_chains
from pfnn_jax.solvers import ik


def pose_fk(rig, lrot, bones, root):
    """FK with per-frame bone vectors ``bones`` (J, 3) in parent frames; root (3,)."""
    return fk(lrot, bones.at[0].set(root), rig.parents)


def rigid_parts(gpos, grot, part_of, q, pivot, new_pivot):
    """Move rigid parts of a pose, all in one pass over the joints.

    Joint j of part e = ``part_of[j]`` (a static numpy (J,) array; -1: not moved) goes to
    ``new_pivot[e] + q[e] (gpos[j] - pivot[e])`` and turns by ``q[e]`` (world space).
    ``q`` (P, 4), ``pivot`` and ``new_pivot`` (P, 3). Each part's values reach its joints
    through a select on a constant mask (elementwise, fused with the rotation), where a
    scatter per part would write the whole pose P times and a gather runs element by
    element on XLA's CPU backend."""
    part_of = np.asarray(part_of)

    def per_joint(x, rest):  # (P, C) -> (J, C): x[part_of[j]], or ``rest`` where -1
        out = jnp.broadcast_to(jnp.asarray(rest, x.dtype), (part_of.size, x.shape[-1]))
        for e in np.unique(part_of[part_of >= 0]):
            out = jnp.where((part_of == e)[:, None], x[e], out)
        return out

    q_j = per_joint(q, [1.0, 0.0, 0.0, 0.0])
    return (per_joint(new_pivot, [0.0] * 3) + quat.quat_mul_vec(q_j, gpos - per_joint(pivot, [0.0] * 3)),
            quat.quat_mul(q_j, grot))


def spine_parts(rig) -> np.ndarray:
    """(J,) part of each joint for :func:`spine_ik`: spine joint k is part k, a joint
    hanging off spine joint k (the arms on the chest, anything on the head) part k too,
    the rest (hips, legs) -1."""
    spine = list(rig.spine)
    on = [x if x in spine else owner(rig, x) for x in range(rig.n_joints)]  # a spine joint or -1
    return np.array([spine.index(s) if s >= 0 else -1 for s in on], np.int32)


def spine_ik(rig, gpos, grot, target, w):
    """FABRIK on the rig's spine (the hips' child .. head, its root fixed) pulling the head
    to ``target`` with weight ``w``; every chain joint turns by the swing of its bone (the
    head with the neck) and carries the joints hanging off it (the arms on the chest)
    rigidly."""
    chain = gpos[np.array(rig.spine)]
    goal = chain[-1] + w * (target - chain[-1])
    new, _ = ik.fabrik(chain, goal, iterations=16)
    d = quat.quat_between(chain[1:] - chain[:-1], new[1:] - new[:-1])  # world swing of each bone
    d = jnp.concatenate([d, d[-1:]])  # the head turns with the bone that ends at it
    return rigid_parts(gpos, grot, spine_parts(rig), d, chain, new)


def owner(rig, x):
    """The spine joint a non-spine joint hangs from (its nearest spine ancestor), or -1."""
    p = rig.parents[x]
    while p >= 0 and p not in rig.spine:
        p = rig.parents[p]
    return p


def limb_parts(rig) -> np.ndarray:
    """(J,) part of each joint for :func:`limb_ik`, the L limbs in ``limb_chains`` order:
    limb k's root joint is part k, its middle joint and everything below it part L + k,
    the rest -1. ValueError if two limbs share a joint (the parts must be disjoint)."""
    chains = list(limb_chains(rig).values())
    part = np.full(rig.n_joints, -1, np.int32)
    for k, (ja, jb, _) in enumerate(chains):
        for j, e in [(ja, k), *((x, len(chains) + k) for x in (jb, *rig.descendants(jb)))]:
            if part[j] >= 0:
                raise ValueError(f"rig {rig.name!r}: joint {rig.names[j]!r} lies on two IK limbs")
            part[j] = e
    return part


def limb_ik(rig, gpos, grot, targets, w, facing):
    """Two-bone IK of the four limbs at once (one batched solve): hands bend their
    elbows down and back, feet their knees forwards. ``targets`` (E, 3), ``w`` (E,).
    The root joint a turns by qa about itself; the middle joint b and all below it move
    rigidly, by qa qb about b's new position ``a + qa (b - a)``."""
    chains = limb_chains(rig)
    names = list(chains)
    ch = np.array([chains[n] for n in names])  # (4, 3)
    e = np.array([EFFECTORS.index(n) for n in names])
    sign = np.array([25.0 if "foot" in n else -25.0 for n in names], np.float32)[:, None]
    down = np.array([[0.0, -20.0 if "hand" in n else 0.0, 0.0] for n in names], np.float32)
    a, b, c = gpos[ch[:, 0]], gpos[ch[:, 1]], gpos[ch[:, 2]]
    qa, qb, _ = ik.two_bone_ik_rotations(a, b, c, targets[e], b + sign * facing + down, weight=w[e])
    b_new = a + quat.quat_mul_vec(qa, b - a)
    return rigid_parts(gpos, grot, limb_parts(rig), jnp.concatenate([qa, quat.quat_mul(qa, qb)]),
                       jnp.concatenate([a, b]), jnp.concatenate([a, b_new]))


def box_frame(spec, state, b, closed):
    """World position and yaw of box b's frame (a door's closed frame if ``closed``)."""
    door = jnp.array(spec.box_is_door or (False,))[b]
    yaw0 = spec.box_yaw0[b]
    closed_pos = with_y(door_pose(spec, b, yaw0), state.box_pos[b, 1])
    use_closed = closed & door
    return (jnp.where(use_closed, closed_pos, state.box_pos[b]),
            jnp.where(use_closed, yaw0, state.box_yaw[b]))
