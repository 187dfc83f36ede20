"""The IK rigs driven by the controller's Rig: two-bone limbs to hand / foot targets,
FABRIK on the spine for a head target, FK of the corrected pose."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from pfnn_jax import ik, quat
from pfnn_jax.rig import EFFECTORS
from pfnn_jax.scene.objects import door_pose
from pfnn_jax.scene.spec import limb_chains
from pfnn_jax.skeleton import fk
from pfnn_jax.vec import with_y


def pose_fk(rig, lrot, bones, root):
    """FK with per-frame bone vectors ``bones`` (J, 3) in parent frames; root (3,)."""
    return fk(lrot, bones.at[0].set(root), rig.parents)


def spine_ik(rig, gpos, grot, target, w):
    """FABRIK on the rig's spine (the hips' child .. head, its root fixed) pulling the head
    to ``target`` with weight ``w``; every chain joint turns by the swing of its bone and
    carries the joints hanging off it (the arms on the chest) rigidly."""
    SPINE = rig.spine
    chain = gpos[np.array(SPINE)]
    goal = chain[-1] + w * (target - chain[-1])
    new, _ = ik.fabrik(chain, goal, iterations=16)
    old_dir = chain[1:] - chain[:-1]
    new_dir = new[1:] - new[:-1]
    d = quat.quat_between(old_dir, new_dir)  # (5, 4) world swing of each bone
    for k, j in enumerate(SPINE[:-1]):  # joint j owns bone k (j -> next joint)
        hang = np.array([x for x in range(rig.n_joints) if x not in SPINE and owner(rig, x) == j],
                        np.int32)
        if hang.size:
            gpos = gpos.at[hang].set(new[k] + quat.quat_mul_vec(d[k], gpos[hang] - chain[k]))
            grot = grot.at[hang].set(quat.quat_mul(d[k], grot[hang]))
        grot = grot.at[j].set(quat.quat_mul(d[k], grot[j]))
    grot = grot.at[SPINE[-1]].set(quat.quat_mul(d[-1], grot[SPINE[-1]]))  # the head turns with the neck
    gpos = gpos.at[np.array(SPINE)].set(new)
    return gpos, grot


def owner(rig, x):
    """The spine joint a non-spine joint hangs from (its nearest spine ancestor), or -1."""
    p = rig.parents[x]
    while p >= 0 and p not in rig.spine:
        p = rig.parents[p]
    return p


def limb_ik(rig, gpos, grot, targets, w, facing):
    """Two-bone IK of the four limbs at once (one batched solve): hands bend their
    elbows down and back, feet their knees forwards. ``targets`` (E, 3), ``w`` (E,)."""
    chains = limb_chains(rig)
    names = list(chains)
    ch = np.array([chains[n] for n in names])  # (4, 3)
    e = np.array([EFFECTORS.index(n) for n in names])
    sign = np.array([25.0 if "foot" in n else -25.0 for n in names], np.float32)[:, None]
    down = np.array([[0.0, -20.0 if "hand" in n else 0.0, 0.0] for n in names], np.float32)
    a, b, c = gpos[ch[:, 0]], gpos[ch[:, 1]], gpos[ch[:, 2]]
    qa, qb, _ = ik.two_bone_ik_rotations(a, b, c, targets[e], b + sign * facing + down, weight=w[e])
    qb_w = quat.quat_mul(qa, quat.quat_mul(qb, quat.quat_inv(qa)))
    for k in range(len(names)):
        ja, jb = int(ch[k, 0]), int(ch[k, 1])
        below_a = np.array((jb,) + rig.descendants(jb))
        below_b = np.array(rig.descendants(jb))
        gpos = gpos.at[below_a].set(gpos[ja] + quat.quat_mul_vec(qa[k], gpos[below_a] - gpos[ja]))
        rot_a = np.array((ja,) + tuple(below_a))
        grot = grot.at[rot_a].set(quat.quat_mul(qa[k], grot[rot_a]))
        gpos = gpos.at[below_b].set(gpos[jb] + quat.quat_mul_vec(qb_w[k], gpos[below_b] - gpos[jb]))
        rot_b = np.array((jb,) + tuple(below_b))
        grot = grot.at[rot_b].set(quat.quat_mul(qb_w[k], grot[rot_b]))
    return gpos, grot


def box_frame(spec, state, b, closed):
    """World position and yaw of box b's frame (a door's closed frame if ``closed``)."""
    door = jnp.array(spec.box_is_door or (False,))[b]
    yaw0 = spec.box_yaw0[b]
    closed_pos = with_y(door_pose(spec, b, yaw0), state.box_pos[b, 1])
    use_closed = closed & door
    return (jnp.where(use_closed, closed_pos, state.box_pos[b]),
            jnp.where(use_closed, yaw0, state.box_yaw[b]))
