"""The IK rigs (pfnn_jax.scene.rigs): limb and spine IK against the per-part scatters they
replaced, on random poses."""


import jax.numpy as jnp
import numpy as np

from data_tools import synth
from pfnn_jax.body.rig import CMU31
from pfnn_jax.body.skeleton import fk
from pfnn_jax.geometry import quat
from pfnn_jax.scene.interactions import EFFECTORS


def _random_pose(rig, offsets, seed):
    """A random pose of ``rig`` (world positions and rotations) from random local turns."""
    rng = np.random.default_rng(seed)
    lrot = quat.quat_normalize(jnp.asarray(rng.normal(size=(rig.n_joints, 4)) * [4, 1, 1, 1], jnp.float32))
    grot, gpos = fk(lrot, jnp.asarray(offsets, jnp.float32), rig.parents)
    return gpos, grot, rng


def _limb_ik_a_scatter_per_part(rig, gpos, grot, targets, w, facing):
    """The IK rigs' limbs as first written: per limb, a scatter turning the root's subtree
    by qa about the root, then one turning the middle joint's subtree by qa qb qa^-1
    about the middle joint's new position (the reference for ``rigs.limb_ik``)."""
    from pfnn_jax.scene.spec import limb_chains
    from pfnn_jax.solvers import ik

    chains = limb_chains(rig)
    names = list(chains)
    ch = np.array([chains[n] for n in names])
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


def test_limb_ik_moves_each_limb_as_a_scatter_per_part_would():
    """``rigs.limb_ik`` (one pass of rigid parts over the joints) against the per-limb
    scatters it replaced, on random poses, targets and weights: same positions and
    rotations, joints off the limbs untouched, and the hands and feet on reachable
    targets at weight 1."""
    from pfnn_jax.scene.rigs import limb_ik, limb_parts
    from pfnn_jax.scene.spec import limb_chains

    off = synth.rest_offsets()
    chains = limb_chains(CMU31)  # the effectors' order: EFFECTORS starts with the four limbs
    assert list(chains) == list(EFFECTORS[:4])
    roots = np.array([ch[0] for ch in chains.values()] + [CMU31.hips, CMU31.head])
    ends = np.array([ch[2] for ch in chains.values()] + [CMU31.hips, CMU31.head])
    for seed in range(4):
        gpos, grot, rng = _random_pose(CMU31, off, seed)
        # 85% of the way from each limb's root to its end, plus a few cm: within reach
        targets = (gpos[roots] + 0.85 * (gpos[ends] - gpos[roots])
                   + jnp.asarray(rng.normal(size=(6, 3)) * 2, jnp.float32))
        w = jnp.asarray(rng.uniform(0, 1, 6) if seed else np.ones(6), jnp.float32)
        facing = jnp.asarray([np.sin(seed), 0.0, np.cos(seed)], jnp.float32)
        got = limb_ik(CMU31, gpos, grot, targets, w, facing)
        ref = _limb_ik_a_scatter_per_part(CMU31, gpos, grot, targets, w, facing)
        np.testing.assert_allclose(got[0], ref[0], atol=2e-4)
        np.testing.assert_allclose(got[1], ref[1], atol=2e-6)
        off_limbs = limb_parts(CMU31) < 0
        np.testing.assert_array_equal(got[0][off_limbs], gpos[off_limbs])
        np.testing.assert_array_equal(got[1][off_limbs], grot[off_limbs])
        if seed == 0:  # weight 1: the hands and feet on their targets
            assert float(jnp.abs(got[0][ends[:4]] - targets[:4]).max()) < 1e-3
    # every limb's root, middle joint and what hangs below it, nothing else
    assert (limb_parts(CMU31) >= 0).sum() == sum(2 + len(CMU31.descendants(ch[1])) for ch in chains.values())


def test_spine_ik_carries_what_hangs_off_the_spine_and_the_head():
    """``rigs.spine_ik``: every joint hanging off a spine joint (the arms on the chest, a
    head-top joint added to Holden's rig) keeps its offset in that joint's frame, the
    hips and legs stay, and the head reaches a reachable target at weight 1."""
    from pfnn_jax.body.rig import from_roles
    from pfnn_jax.scene.rigs import spine_ik, spine_parts

    names = CMU31.names + ("HeadTop",)
    parents = CMU31.parents + (CMU31.head,)
    rig = from_roles("cmu31+top", names, parents, hips="Hips", shoulders=("LeftArm", "RightArm"),
                     up_legs=("LeftUpLeg", "RightUpLeg"),
                     feet=(("LeftFoot", "LeftToeBase"), ("RightFoot", "RightToeBase")), head="Head")
    off = np.concatenate([synth.rest_offsets(), [[0.0, 10.0, 0.0]]]).astype(np.float32)
    gpos, grot, rng = _random_pose(rig, off, 7)
    target = gpos[rig.head] + jnp.asarray([0.0, -5.0, 6.0], jnp.float32)
    new_pos, new_rot = spine_ik(rig, gpos, grot, target, jnp.float32(1.0))
    assert float(jnp.linalg.norm(new_pos[rig.head] - target)) < 0.05
    part = spine_parts(rig)
    spine = np.array(rig.spine)
    for j in range(rig.n_joints):
        if part[j] < 0:
            np.testing.assert_array_equal(new_pos[j], gpos[j])
            np.testing.assert_array_equal(new_rot[j], grot[j])
            continue
        s = spine[part[j]]  # the spine joint it hangs off (itself for spine joints)
        turn_new = quat.quat_mul(new_rot[s], quat.quat_inv(grot[s]))
        turn_old = quat.quat_mul(new_rot[j], quat.quat_inv(grot[j]))
        assert float(jnp.abs(quat.quat_abs(turn_new) - quat.quat_abs(turn_old)).max()) < 1e-5, names[j]
        want = new_pos[s] + quat.quat_mul_vec(turn_new, gpos[j] - gpos[s])
        np.testing.assert_allclose(new_pos[j], want, atol=1e-3, err_msg=names[j])
    assert part[names.index("HeadTop")] == len(spine) - 1
    assert spine[part[rig.arms[0][2]]] == rig.chest  # a wrist hangs off the chest
    assert float(jnp.linalg.norm(new_pos[-1] - gpos[-1])) > 1.0  # the head-top moved with the head
