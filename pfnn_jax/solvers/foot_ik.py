"""Foot IK after the network: Holden's demo contact locking and leg IK on terrain.

A pure function of (config, lock state, pose, contacts, terrain), as in ``demo/pfnn.cpp``
``pre_render`` ("Perform IK") and pfnn-reference.md section 1.9:

1. Targets: each heel/toe key is the network's joint position blended towards its locked
   position by the lock amount; the terrain height under it is smoothed over frames
   (``smoothness`` 0.5) and the key is lifted to at least ``heel_height`` (5 cm) /
   ``toe_height`` (4 cm) above it.
2. Leg: Holden's analytic two-joint IK (hip, knee, heel) to the heel key
   (:func:`pfnn_jax.solvers.ik.two_joint_holden`): the knee bends in its current plane, forwards
   as the network poses it (and forwards along the facing if the leg is straight).
3. Foot: the heel joint is turned so the foot points at the toe key (pitch limited to
   +-``heel_max_bend`` cm) and its side axis follows the terrain under +-10 cm side probes,
   blended by ``clamp(toe contact * 2.5, 0, 1)``; then, if the toe is still below
   ``toe_height`` over the terrain, the foot is pitched up just enough (an addition: the
   demo's blend can leave a fading, half-locked toe in the ground).
   Option ``pin_to_ground`` (on by default; a deviation from the demo, which only lifts
   keys): a heel/toe in contact (weight ``clamp(own contact * 2.5, 0, 1)``) is put at
   ``heel_stance``/``toe_stance`` above the terrain, the in-contact heights of Holden's
   data on flat ground (8 and 4 cm, measured with his released weights), and no key
   goes below those heights (the demo's minimums are 5 and 4 cm). Without it, feet the
   network places above uneven ground stay there (up to ~12 cm on hmap_001_smooth);
   with it they stay within 2 cm (tests/controller/test_holden_weights.py). The foot's pitch is then
   chosen so the toe lands at its key's height (up to ``pin_max_bend`` cm over a 15 cm
   foot, about 50 degrees, instead of the demo's 4 cm), so it follows a slope; and the
   whole body is lowered (``hip_drop``) when a pinned heel would be out of the leg's
   reach (``reach_margin`` cm short of straight), as game pelvis IK does: over a dip the
   network's hips, at the mean trajectory height, can be too high to reach, and at the
   end of a stance a locked heel lies further behind the hips than the network's. It goes
   down at once by what the reach needs and comes back up smoothed like the heights
   (``drop_at_once``; False smooths the way down too, as before 2026-12-25, and leaves
   the heel short of its key by half the need's growth every frame).
4. Locks: a foot locks (amount 1, current heel/toe position kept) when its toe contact
   reaches ``threshold`` (0.8) from an unlocked state, and fades by ``fade`` (0.075) per
   frame while the contact is below it.

5. Option ``toe_pivot`` (on by default; an addition, off gives the behaviour above): a
   locked toe is the foot's pivot, as a real foot rolls over its toes at the end of
   stance. The heel's key takes the network's heel height (lifted and pinned as in
   step 1) instead of the height it was locked at, and is put at the lock-time
   heel-to-toe distance from the toe's key, along the lock-time foot direction, by
   weight lock amount x ``clamp(toe contact * 2.5, 0, 1)`` (the network's heel
   otherwise: the heel is not held once the toe leaves the ground); the toe is drawn at
   that distance from the heel, and the foot's pitch is not limited, by the same weight.
   Without it a lock holds the heel's whole position, so a heel the network lifts is
   held down until the leg is out of reach and slides with the body, and the toe lands
   at the network's foot length from the heel, which changes from frame to frame; on a
   foot that stands steeply (Bandai's: toe 1 cm, heel 8.3 cm above the ground, 9 cm
   apart) each change moves the toe 1.3x as far (docs/results/bandai.md).
6. Option ``lock_now`` (on by default; an addition, off gives the demo's timing): a
   lock holds from the frame whose contact starts it, at the heel and toe positions
   drawn in the frame before (while a foot is unlocked its lock positions follow the
   drawn foot). The demo computes its locks after its IK, so a lock holds from the next
   frame, at the position drawn in the starting frame, and the foot moves on for one
   frame after its contact is reached: at a jog 0.5-0.8 cm, half or more of the skating
   left after IK.

Differences from the demo (documented, small): locks are stored per foot (the demo keeps
equal heel and toe locks); the toe joint's own bend (the demo's toe_max_bend 0/10) is
not applied, since no joint of the 31 hangs below the toe, so it changes no position;
the demo's "skip if within eps of the target" shortcut is dropped (it only avoids a
sub-centimetre correction). The IK changes the displayed pose only: the network's own
state (joint positions fed back as input) is untouched, as in the demo.

Shapes: ``gpos`` (J, 3) cm, ``grot`` (J, 4) global (w, x, y, z). The leg joints, stance
heights and foot length come from the rig (:func:`config_for`); the bare
:class:`FootIKConfig` defaults are Holden's CMU rig's.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from pfnn_jax.body.rig import Rig
from pfnn_jax.geometry import quat
from pfnn_jax.geometry.terrain import Heightmap
from pfnn_jax.geometry.vec import UP, unit, with_y
from pfnn_jax.solvers import ik


@dataclasses.dataclass(frozen=True)
class FootIKConfig:
    """Holden's ``IK`` struct constants and a rig's leg joints (static; the defaults are
    Holden's CMU rig: build one for any rig with :func:`config_for`)."""

    fade: float = 0.075
    threshold: float = 0.8
    smoothness: float = 0.5
    heel_height: float = 5.0
    toe_height: float = 4.0
    heel_max_bend: float = 4.0
    side_probe: float = 10.0
    blend_scale: float = 2.5
    pin_to_ground: bool = True
    heel_stance: float = 8.0
    pin_max_bend: float = 12.0
    reach_margin: float = 1.0
    toe_stance: float = 4.0
    foot_length: float = 15.0
    toe_pivot: bool = True  # a locked toe is the foot's pivot (an addition: step 5 above)
    drop_at_once: bool = True  # pin_to_ground's body drop goes down at once (False: smoothed)
    lock_now: bool = True  # a lock holds from the frame it starts, where the foot was drawn (step 6)
    # the legs' joints (left, right): the rig's, filled in by config_for (no default rig)
    hips: tuple[int, int] | None = None  # up-legs
    knees: tuple[int, int] | None = None
    heels: tuple[int, int] | None = None
    toes: tuple[int, int] | None = None
    toe_contacts: tuple[int, int] = (1, 3)  # columns of the 4 contacts (l heel, l toe, r heel, r toe)


def config_for(rig: Rig, base: FootIKConfig | None = None) -> FootIKConfig:
    """``base`` (Holden's constants by default) with the rig's legs, stance heights and foot
    length. The demo's minimum key heights (5 / 4 cm for his 8 / 4 cm stance) scale with
    the rig's stance heights; for Holden's rig every value is his."""
    base = base or FootIKConfig()
    (lu, lk, lh, lt), (ru, rk, rh, rt) = rig.legs
    return dataclasses.replace(
        base, hips=(lu, ru), knees=(lk, rk), heels=(lh, rh), toes=(lt, rt),
        heel_stance=rig.heel_stance, toe_stance=rig.toe_stance, foot_length=rig.foot_length,
        heel_height=base.heel_height * rig.heel_stance / 8.0,
        toe_height=base.toe_height * rig.toe_stance / 4.0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FootIKState:
    """lock (2,) per foot (left, right) in [0, 1]; heel_pos/toe_pos (2, 3) locked
    positions; heel_h/toe_h (2,) smoothed terrain heights under the keys (cm); hip_drop ()
    the smoothed downward shift of the body (cm, ``pin_to_ground`` only)."""

    lock: jax.Array
    heel_pos: jax.Array
    toe_pos: jax.Array
    heel_h: jax.Array
    toe_h: jax.Array
    hip_drop: jax.Array


def initial_state(cfg: FootIKConfig, gpos) -> FootIKState:
    z = jnp.zeros(2, gpos.dtype)
    return FootIKState(z, gpos[jnp.array(cfg.heels)], gpos[jnp.array(cfg.toes)], z, z,
                       jnp.zeros((), gpos.dtype))


def _replace_rows(a, rows: dict):
    """a (J, C) with the rows {index: (C,)} replaced, as one concatenate of slices."""
    return jnp.stack([rows[j] if j in rows else a[j] for j in range(a.shape[0])])


def _frame(z, x):
    """Orthonormal rotation matrices (..., 3, 3) with columns (x, y, z) from forward z and
    side x (Gram-Schmidt, z kept)."""
    z = unit(z)
    y = unit(jnp.cross(z, x))
    x = jnp.cross(y, z)
    return jnp.stack([x, y, z], -1)


def _pitch_to(heel, length, hdir, target_y, lo, hi):
    """Point at ``length`` from ``heel`` along horizontal unit ``hdir`` pitched so its
    height is ``target_y`` (the sine clipped to [lo, hi])."""
    sin = jnp.clip((target_y - heel[..., 1]) / jnp.maximum(length, 1e-8), lo, hi)
    return heel + length[..., None] * (jnp.sqrt(1.0 - sin ** 2)[..., None] * hdir
                                       + sin[..., None] * UP)


def _blend(q, w):
    """Blend from the identity to q by w (nlerp: a per-frame correction needs no slerp)."""
    return quat.quat_nlerp(quat.identity(q.shape[:-1], q.dtype), q, w)


def solve(cfg: FootIKConfig, st: FootIKState, gpos, grot, contacts, terrain: Heightmap, facing):
    """One frame of foot IK, both legs at once. ``contacts`` (4,) the network's Y[4:8];
    ``facing`` (3,) the character's horizontal forward. Returns (new state, gpos, grot)."""
    hips, knees, heels, toes = (jnp.array(j) for j in (cfg.hips, cfg.knees, cfg.heels, cfg.toes))
    toe_c = contacts[jnp.array(cfg.toe_contacts)]
    heel_c = contacts[jnp.array(cfg.toe_contacts) - 1]
    H, K, E, T = gpos[hips], gpos[knees], gpos[heels], gpos[toes]  # (2, 3) each

    # 1. keys: locked blend, smoothed terrain heights, minimum heights (and pinning)
    start = (st.lock == 0.0) & (toe_c >= cfg.threshold)
    lock_in = jnp.where(start, 1.0, st.lock) if cfg.lock_now else st.lock  # this frame's lock
    lk = lock_in[:, None]
    key_h = E + lk * (st.heel_pos - E)
    key_t = T + lk * (st.toe_pos - T)
    ground = terrain.sample(jnp.stack([key_h[:, 0], key_t[:, 0]]), jnp.stack([key_h[:, 2], key_t[:, 2]]))
    heel_h = st.heel_h + cfg.smoothness * (ground[0] - st.heel_h)
    toe_h = st.toe_h + cfg.smoothness * (ground[1] - st.toe_h)
    min_heel = cfg.heel_stance if cfg.pin_to_ground else cfg.heel_height
    min_toe = cfg.toe_stance if cfg.pin_to_ground else cfg.toe_height
    kh = jnp.maximum(key_h[:, 1], heel_h + min_heel)
    kt = jnp.maximum(key_t[:, 1], toe_h + min_toe)
    wh = jnp.clip(heel_c * cfg.blend_scale, 0.0, 1.0)
    wt = jnp.clip(toe_c * cfg.blend_scale, 0.0, 1.0)
    if cfg.pin_to_ground:  # unsmoothed ground: no lag while pinned
        kh = kh + wh * (ground[0] + cfg.heel_stance - kh)
        kt = kt + wt * (ground[1] + cfg.toe_stance - kt)
    key_h = with_y(key_h, kh)
    key_t = with_y(key_t, kt)
    blend = jnp.clip(toe_c * cfg.blend_scale, 0.0, 1.0)
    if cfg.toe_pivot:  # the heel key: on the lock-time foot length around the toe key
        pivot = lock_in * wt
        lock_len = jnp.linalg.norm(st.toe_pos - st.heel_pos, axis=-1)
        lock_dir = unit(with_y(st.toe_pos - st.heel_pos, 0.0))
        kh = jnp.maximum(E[:, 1], heel_h + min_heel)  # the network's heel height, not the lock's
        if cfg.pin_to_ground:
            kh = kh + wh * (ground[0] + cfg.heel_stance - kh)
        across = jnp.sqrt(jnp.maximum(lock_len ** 2 - (kh - kt) ** 2, 0.0))
        key_h = with_y(E + pivot[:, None] * (key_t - across[:, None] * lock_dir - E), kh)

    hip_drop = st.hip_drop
    if cfg.pin_to_ground:  # lower the body when a pinned heel is out of reach
        reach = (jnp.linalg.norm(K - H, axis=-1) + jnp.linalg.norm(E - K, axis=-1)
                 - cfg.reach_margin)
        d = key_h - H
        need = -jnp.sqrt(jnp.maximum(reach ** 2 - d[:, 0] ** 2 - d[:, 2] ** 2, 0.0)) - d[:, 1]
        need = jnp.where(jnp.sum(d * d, -1) > reach ** 2, jnp.maximum(need, 0.0), 0.0)
        want = jnp.max(need * wh)
        rate = jnp.where(want > st.hip_drop, 1.0, cfg.smoothness) if cfg.drop_at_once else cfg.smoothness
        hip_drop = st.hip_drop + rate * (want - st.hip_drop)
        gpos = gpos - hip_drop * UP
        H, K, E, T = H - hip_drop * UP, K - hip_drop * UP, E - hip_drop * UP, T - hip_drop * UP

    # 2. two-bone leg IK, knee bending forwards: qa about the hip, then qa qb on the shin
    qa, qb = ik.two_joint_holden(H, K, E, key_h, jnp.broadcast_to(facing, H.shape))
    ql = quat.quat_mul(qa, qb)
    K2 = H + quat.quat_mul_vec(qa, K - H)
    E2 = K2 + quat.quat_mul_vec(ql, E - K)
    T2 = E2 + quat.quat_mul_vec(ql, T - E)
    rH = quat.quat_mul(qa, grot[hips])
    rK, rE, rT = (quat.quat_mul(ql, grot[j]) for j in (knees, heels, toes))

    # 3. foot orientation: point at the toe key, side axis along the terrain
    fwd = T2 - E2
    side = unit(jnp.cross(jnp.broadcast_to(UP, fwd.shape), fwd))
    length = jnp.linalg.norm(fwd, axis=-1)
    if cfg.toe_pivot:  # the toe at the lock-time foot length from the heel
        drawn = length + pivot * (lock_len - length)
        fwd = fwd * (drawn / jnp.maximum(length, 1e-8))[:, None]
        length = drawn
    if cfg.pin_to_ground:  # pitch so the toe lands at its key's height (foot length kept)
        hdir = unit(with_y(key_t - E2, 0.0))
        lim = cfg.pin_max_bend / cfg.foot_length
        if cfg.toe_pivot:  # a pivoting foot's keys are a foot length apart: no bend limit
            lim = lim + pivot * (1.0 - lim)
        ty = key_t[:, 1]
        for _ in range(3):  # fixed point: the height target where the toe lands
            floor = _pitch_to(E2, length, hdir, ty, -lim, lim)
            ty = ty + wt * (terrain.sample(floor[:, 0], floor[:, 2]) + cfg.toe_stance - ty)
    else:
        floor = with_y(key_t, jnp.clip(key_t[:, 1], E2[:, 1] - cfg.heel_max_bend,
                                        E2[:, 1] + cfg.heel_max_bend))
    sides = jnp.stack([E2 + cfg.side_probe * side, E2 - cfg.side_probe * side])  # (2, 2, 3)
    sy = jnp.clip(terrain.sample(sides[..., 0], sides[..., 2]) + cfg.toe_height,
                  E2[:, 1] - cfg.heel_max_bend, E2[:, 1] + cfg.heel_max_bend)
    sides = with_y(sides, sy)
    target = _frame(floor - E2, sides[0] - sides[1])
    current = _frame(fwd, side)
    q = _blend(quat.quat_from_matrix(target @ jnp.swapaxes(current, -1, -2)), blend)
    T3 = E2 + quat.quat_mul_vec(q, fwd)
    # 3b. no toe below the ground: pitch the foot up just enough (identity otherwise)
    d = T3 - E2
    floor_y = terrain.sample(T3[:, 0], T3[:, 2]) + cfg.toe_height
    up = _pitch_to(E2, jnp.linalg.norm(d, axis=-1), unit(with_y(d, 0.0)), floor_y, -1.0, 0.95)
    q2 = _blend(quat.quat_between(d, up - E2), jnp.where(T3[:, 1] < floor_y, 1.0, 0.0))
    T4 = E2 + quat.quat_mul_vec(q2, d)
    qf = quat.quat_mul(q2, q)
    rE, rT = quat.quat_mul(qf, rE), quat.quat_mul(qf, rT)

    rows_p, rows_r = {}, {}
    for s in range(2):
        rows_p.update({cfg.knees[s]: K2[s], cfg.heels[s]: E2[s], cfg.toes[s]: T4[s]})
        rows_r.update({cfg.hips[s]: rH[s], cfg.knees[s]: rK[s], cfg.heels[s]: rE[s],
                       cfg.toes[s]: rT[s]})
    gpos = _replace_rows(gpos, rows_p)
    grot = _replace_rows(grot, rows_r)

    # 4. locks, and their positions from the solved pose: the demo takes them when a lock
    # starts (after its IK); lock_now (6.) follows the drawn foot while it is unlocked
    fading = (lock_in > 0.0) & (toe_c < cfg.threshold)
    lock = jnp.where(start, 1.0, jnp.where(fading, jnp.clip(lock_in - cfg.fade, 0.0, 1.0), lock_in))
    take = ((lock == 0.0) if cfg.lock_now else start)[:, None]
    heel_pos = jnp.where(take, E2, st.heel_pos)
    toe_pos = jnp.where(take, T4, st.toe_pos)
    return FootIKState(lock, heel_pos, toe_pos, heel_h, toe_h, hip_drop), gpos, grot
