"""Foot IK and contact locking (pfnn_jax.solvers.foot_ik) on synthetic legs, and Holden's
two-joint solver against the numpy two-bone reference."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax.body.rig import CMU31
from pfnn_jax.controller.reference import two_bone_ik_numpy
from pfnn_jax.geometry import quat
from pfnn_jax.geometry.terrain import Heightmap, procedural
from pfnn_jax.geometry.vec import with_y
from pfnn_jax.solvers import foot_ik, ik

CFG = foot_ik.config_for(CMU31)  # the demo's constants on Holden's legs
FACING = jnp.array([0.0, 0.0, 1.0])


def leg_pose(hip_y=90.0, knee_fwd=20.0, heel_y=12.0, dz=0.0):
    """A 31-joint pose with only the legs meaningful: hips at hip_y, knees forward."""
    g = np.zeros((31, 3), np.float32)
    g[:, 1] = hip_y + 10.0
    for side, x in ((0, 10.0), (1, -10.0)):
        hip, knee, heel, toe = CFG.hips[side], CFG.knees[side], CFG.heels[side], CFG.toes[side]
        g[hip] = (x, hip_y, dz)
        g[knee] = (x, (hip_y + heel_y) / 2, dz + knee_fwd)
        g[heel] = (x, heel_y, dz)
        g[toe] = (x, heel_y - 4.0, dz + 14.0)
    return jnp.asarray(g), quat.identity((31,))


def lengths(g):
    out = []
    for s in range(2):
        ch = [CFG.hips[s], CFG.knees[s], CFG.heels[s], CFG.toes[s]]
        out += [np.linalg.norm(g[ch[i + 1]] - g[ch[i]]) for i in range(3)]
    return np.array(out)


solve = jax.jit(foot_ik.solve, static_argnums=0)


def test_pinned_feet_reach_the_ground_and_keep_bone_lengths():
    g, r = leg_pose(heel_y=12.0)  # feet 4 cm above their stance height
    st = foot_ik.initial_state(CFG, g)
    terr = procedural("flat", size=64)
    st2, g2, r2 = solve(CFG, st, g, r, jnp.ones(4), terr, FACING)
    g2 = np.asarray(g2)
    for s in range(2):
        assert g2[CFG.heels[s], 1] == pytest.approx(CFG.heel_stance, abs=1e-3)
        assert g2[CFG.toes[s], 1] == pytest.approx(CFG.toe_stance, abs=0.05)
        assert g2[CFG.knees[s], 2] > g2[CFG.hips[s], 2]  # knee still forwards
    np.testing.assert_allclose(lengths(g2), lengths(np.asarray(g)), atol=1e-3)
    assert np.all(np.asarray(st2.lock) == 1.0)  # toe contact 1 >= 0.8 locks both feet
    # the rotations moved with the positions: each joint's rotation maps its rest offset
    q = np.asarray(r2)
    for s in range(2):
        hip, knee = CFG.hips[s], CFG.knees[s]
        rest = np.asarray(g[knee] - g[hip])
        now = np.asarray(quat.quat_mul_vec(q[hip], rest))
        np.testing.assert_allclose(now, g2[knee] - g2[hip], atol=1e-3)


@pytest.mark.parametrize("now", [True, False])
def test_lock_holds_then_fades_at_holdens_rate(now):
    cfg = dataclasses.replace(CFG, lock_now=now)
    g, r = leg_pose()
    st = foot_ik.initial_state(cfg, g)
    terr = procedural("flat", size=64)
    st, g1, _ = solve(cfg, st, g, r, jnp.ones(4), terr, FACING)
    # the demo's timing holds the heel drawn in the lock's first frame; lock_now the spot
    # it had before (the initial state's: the network's pose)
    locked = np.asarray(g1)[CFG.heels[0]] if not now else with_y(g[CFG.heels[0]], g1[CFG.heels[0], 1])
    # the network's foot slides forwards 3 cm per frame while in contact: the lock holds it
    for k in range(1, 6):
        gk, rk = leg_pose(dz=3.0 * k)
        st, gk2, _ = solve(cfg, st, gk, rk, jnp.ones(4), terr, FACING)
        np.testing.assert_allclose(np.asarray(gk2)[CFG.heels[0]], locked, atol=1e-3)
    # contact drops below the threshold: the lock fades by 0.075 per frame
    locks = []
    for k in range(6, 12):
        gk, rk = leg_pose(dz=3.0 * k)
        st, _, _ = solve(cfg, st, gk, rk, jnp.full(4, 0.3), terr, FACING)
        locks.append(float(st.lock[0]))
    np.testing.assert_allclose(locks, 1.0 - 0.075 * np.arange(1, 7), atol=1e-5)


def _horizontal(v):
    return np.asarray(v)[..., [0, 2]]


@pytest.mark.parametrize("now", [True, False])
def test_a_lock_holds_from_its_first_frame_where_the_foot_was_drawn(now):
    """The network's feet slide forwards 3 cm a frame, unlocked (contact 0.3), then the
    contact reaches the threshold. With ``lock_now`` the toe (the pivot: the heel keeps
    the lock-time foot length from it at the pinned heights) stays where it was drawn
    the frame before from that frame on; with the demo's timing it moves on with the
    network for that frame and is held from the next one, there."""
    cfg = dataclasses.replace(CFG, lock_now=now)
    terr = procedural("flat", size=64)
    g, r = leg_pose()
    st = foot_ik.initial_state(cfg, g)
    toe, drawn = CFG.toes[0], []
    for k in range(8):
        gk, rk = leg_pose(dz=3.0 * k)
        st, gk2, _ = solve(cfg, st, gk, rk, jnp.full(4, 0.3 if k < 4 else 1.0), terr, FACING)
        drawn.append(_horizontal(np.asarray(gk2)[toe]))
    step = np.linalg.norm(np.diff(drawn, axis=0), axis=-1)
    np.testing.assert_allclose(step[:3], 3.0, atol=0.05)  # unlocked: the network's foot
    if now:
        np.testing.assert_allclose(step[3:], 0.0, atol=1e-3)  # held from frame 4, at frame 3's spot
    else:
        assert step[3] > 2.5  # frame 4 still moves with the network (and the toe pins down)
        np.testing.assert_allclose(step[4:], 0.0, atol=1e-3)  # held from frame 5


@pytest.mark.parametrize("pivot", [True, False])
def test_toe_pivot_holds_a_locked_toe_while_the_foot_length_changes(pivot):
    """The network's foot grows and shrinks by up to 1 cm from frame to frame while both
    feet are locked: with ``toe_pivot`` the toe stays on its locked spot; without it the
    toe lands at the network's length from the held heel, so it moves."""
    # the demo's lock timing: the lock holds the pose drawn in its first frame, g1
    cfg = dataclasses.replace(CFG, toe_pivot=pivot, lock_now=False)
    g, r = leg_pose()
    terr = procedural("flat", size=64)
    st, g1, _ = solve(cfg, foot_ik.initial_state(cfg, g), g, r, jnp.ones(4), terr, FACING)
    toe = CFG.toes[0]
    locked = _horizontal(np.asarray(g1)[toe])
    moved = []
    for k, grow in enumerate((1.0, -1.0, 0.5, -0.5, 1.0)):
        gk = g.at[toe, 2].add(grow).at[:, 2].add(0.5 * (k + 1))  # the body drifts on too
        st, gk2, _ = solve(cfg, st, gk, r, jnp.ones(4), terr, FACING)
        moved.append(np.linalg.norm(_horizontal(np.asarray(gk2)[toe]) - locked))
        assert float(np.asarray(gk2)[toe, 1]) == pytest.approx(CFG.toe_stance, abs=0.05)
    if pivot:
        assert max(moved) < 1e-3
    else:
        assert max(moved) > 0.3  # about 1.3x the length change on this steep foot


def test_toe_pivot_lets_the_heel_rise_about_the_locked_toe():
    """Heel-off: the network lifts its heel (heel contacts 0, toes still 1) after both
    feet locked. The pivot keeps the toe on its spot and the heel at the lock-time foot
    length from it, at the network's height and so nearer the toe; without the pivot
    the lock holds the heel down near the height it locked at."""
    terr = procedural("flat", size=64)
    on_toes = jnp.array([0.0, 1.0, 0.0, 1.0])
    heel, toe = CFG.heels[0], CFG.toes[0]
    for pivot in (True, False):  # the demo's lock timing: the lock holds g1, its first frame
        cfg = dataclasses.replace(CFG, toe_pivot=pivot, lock_now=False)
        g, r = leg_pose()
        st, g1, _ = solve(cfg, foot_ik.initial_state(cfg, g), g, r, jnp.ones(4), terr, FACING)
        g1 = np.asarray(g1)
        foot = np.linalg.norm(g1[toe] - g1[heel])
        for heel_y in (14.0, 16.0, 18.0):
            gk, rk = leg_pose(heel_y=heel_y)
            gk = gk.at[toe].set(g[toe])  # the network's toe stays where it was
            st, gk2, _ = solve(cfg, st, gk, rk, on_toes, terr, FACING)
        gk2 = np.asarray(gk2)
        if pivot:
            np.testing.assert_allclose(_horizontal(gk2[toe]), _horizontal(g1[toe]), atol=1e-3)
            assert gk2[heel, 1] == pytest.approx(18.0, abs=1e-2)
            assert np.linalg.norm(gk2[toe] - gk2[heel]) == pytest.approx(foot, abs=1e-2)
            assert (np.linalg.norm(_horizontal(gk2[toe] - gk2[heel]))
                    < np.linalg.norm(_horizontal(g1[toe] - g1[heel])) - 1.0)
        else:  # held down (here until the leg is straight, 0.6 cm short of it)
            assert gk2[heel, 1] < g1[heel, 1] + 1.0 < 18.0 - 8.0


def test_demo_mode_only_lifts_feet_and_never_below_ground():
    cfg = dataclasses.replace(CFG, pin_to_ground=False)
    g, r = leg_pose(heel_y=2.0)  # heel below the 5 cm minimum
    st = foot_ik.initial_state(cfg, g)
    _, g2, _ = jax.jit(foot_ik.solve, static_argnums=0)(cfg, st, g, r, jnp.zeros(4),
                                                        procedural("flat", size=64), FACING)
    g2 = np.asarray(g2)
    for s in range(2):
        assert g2[cfg.heels[s], 1] >= cfg.heel_height - 1e-3
        assert g2[cfg.toes[s], 1] >= cfg.toe_height - 1e-3
    g, r = leg_pose(heel_y=30.0)  # a raised foot with no contact stays where it is
    _, g3, _ = jax.jit(foot_ik.solve, static_argnums=0)(cfg, st, g, r, jnp.zeros(4),
                                                        procedural("flat", size=64), FACING)
    np.testing.assert_allclose(np.asarray(g3)[cfg.heels[0]], np.asarray(g)[cfg.heels[0]], atol=1e-3)


def test_slope_foot_follows_the_surface():
    terr = procedural("slope", size=256)  # 10% incline along +Z
    g, r = leg_pose(heel_y=15.0)
    st = foot_ik.initial_state(CFG, g)
    _, g2, _ = solve(CFG, st, g, r, jnp.ones(4), terr, FACING)
    g2 = np.asarray(g2)
    for j, h in ((CFG.heels[0], CFG.heel_stance), (CFG.toes[0], CFG.toe_stance)):
        assert g2[j, 1] - float(terr.sample(g2[j, 0], g2[j, 2])) == pytest.approx(h, abs=0.1)


def test_unreachable_and_degenerate_legs_stay_finite():
    g, r = leg_pose(hip_y=80.0)
    g = g + jnp.array([0.0, 100.0, 0.0])  # pinned feet 1 m below the legs. reach: the body drops
    st = foot_ik.initial_state(CFG, g)
    st2, g2, r2 = solve(CFG, st, g, r, jnp.ones(4), Heightmap.flat(), FACING)
    assert np.all(np.isfinite(np.asarray(g2))) and np.all(np.isfinite(np.asarray(r2)))
    assert 90.0 < float(st2.hip_drop) < 100.0  # the ~95 cm needed, at once
    assert float(np.asarray(g2)[CFG.heels[0], 1]) == pytest.approx(CFG.heel_stance, abs=0.5)
    slow = dataclasses.replace(CFG, drop_at_once=False)  # smoothed on the way down too
    st3, g3, _ = solve(slow, st, g, r, jnp.ones(4), Heightmap.flat(), FACING)
    assert 40.0 < float(st3.hip_drop) < 50.0  # half the ~95 cm needed (smoothing 0.5)
    for _ in range(15):
        st3, g3, _ = solve(slow, st3, g, r, jnp.ones(4), Heightmap.flat(), FACING)
    assert float(np.asarray(g3)[CFG.heels[0], 1]) == pytest.approx(CFG.heel_stance, abs=0.5)
    # the need gone (the heel contacts off), the body comes back up smoothed either way
    drops = []
    for _ in range(3):
        st2, _, _ = solve(CFG, st2, g, r, jnp.array([0.0, 1.0, 0.0, 1.0]), Heightmap.flat(), FACING)
        drops.append(float(st2.hip_drop))
    np.testing.assert_allclose(np.diff(np.log(drops)), np.log(0.5), atol=1e-4)
    g, r = leg_pose(knee_fwd=0.0)  # exactly straight legs
    g = g.at[CFG.knees[0]].set(g[CFG.hips[0]])  # and a zero-length thigh
    _, g3, r3 = solve(CFG, foot_ik.initial_state(CFG, g), g, r, jnp.ones(4), Heightmap.flat(), FACING)
    assert np.all(np.isfinite(np.asarray(g3))) and np.all(np.isfinite(np.asarray(r3)))


@pytest.mark.parametrize("seed", range(6))
def test_two_joint_holden_matches_two_bone_reference(seed):
    """Reachable targets: Holden's solver puts the end on the target (as the numpy
    reference does), keeping both bone lengths."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=3)
    b = a + rng.normal(size=3) * 20 + [0, -40, 0]
    c = b + rng.normal(size=3) * 20 + [0, -40, 0]
    length = np.linalg.norm(b - a) + np.linalg.norm(c - b)
    d = rng.normal(size=3)
    t = a + d / np.linalg.norm(d) * rng.uniform(0.3, 0.9) * length
    qa, qb = jax.jit(ik.two_joint_holden)(*(jnp.asarray(v, jnp.float32) for v in (a, b, c, t)),
                                          jnp.array([0.0, 0.0, 1.0]))
    b2 = a + np.asarray(quat.quat_mul_vec(qa, jnp.asarray(b - a, jnp.float32)))
    c2 = b2 + np.asarray(quat.quat_mul_vec(quat.quat_mul(qa, qb), jnp.asarray(c - b, jnp.float32)))
    _, rc = two_bone_ik_numpy(a, b, c, t, b)
    np.testing.assert_allclose(rc, t, atol=1e-6 * length)
    np.testing.assert_allclose(c2, t, atol=2e-3 * length)
    assert np.linalg.norm(b2 - a) == pytest.approx(np.linalg.norm(b - a), rel=1e-4)
    assert np.linalg.norm(c2 - b2) == pytest.approx(np.linalg.norm(c - b), rel=1e-4)
