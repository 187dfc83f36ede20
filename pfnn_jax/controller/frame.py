"""One frame of Holden's runtime loop (``demo/pfnn.cpp``, pre_render + post_render):
:func:`step`, and :func:`rollout` scanning it. A recipe of nine named blocks: the stick's
targets, the gait, the future trajectory's blend, the terrain heights, the network's input,
the network, the pose, foot IK, and post_render's trajectory and phase update."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax.body.layout import N_CONTACTS, N_GAITS, STEP
from pfnn_jax.controller.spec import LENGTH, NOW, Control, ControllerSpec, ControllerState
from pfnn_jax.geometry import components, quat
from pfnn_jax.geometry.terrain import Heightmap
from pfnn_jax.geometry.vec import rotate_cs_xz, rotate_yaw, rotate_yaw_xz, unit, yaw_difference, yaw_of
from pfnn_jax.models import baselines, network, pae
from pfnn_jax.solvers import foot_ik

WIDTH = 25.0  # side terrain probes, cm
# the gaits (stand, walk, jog, crouch, jump, bump) as one-hot rows; the demo feeds bump as 0
_GAITS = np.eye(N_GAITS, dtype=np.float32)
_NO_BUMP = 1.0 - _GAITS[5]


def _one_hot(gait: int):
    return jnp.asarray(_GAITS[gait])

# b @ CUMSUM: the running sums of b (..., 59) over its last axis, as one matrix product
# (jnp.cumsum becomes a slow reduce-window on a CPU)
CUMSUM = np.triu(np.ones((LENGTH - NOW - 1,) * 2, np.float32))


def future_from_y():
    """(7, 59): Y's future points (every 10th frame, from NOW on) -> the 59 future frames,
    each linear between the two points around it (Holden's post_render)."""
    i = np.arange(NOW + 1, LENGTH)
    m = np.mod((i - NOW) / STEP, 1.0)
    k = i // STEP - NOW // STEP
    a = np.zeros((NOW // STEP + 1, len(i)))
    a[k, np.arange(len(i))] = 1 - m
    a[k + 1, np.arange(len(i))] += m
    return a.astype(np.float32)


FUTURE_FROM_Y = future_from_y()  # as one small matrix product: no gathers under vmap


def mix_yaws(ax, ay, a):
    """The yaw ``a`` of the way from ``ax`` to ``ay`` along the shorter arc."""
    return ax + a * yaw_difference(ay, ax)


def mix_directions(x, y, a):
    """Holden's mix_directions: slerp between the yaw rotations of two horizontal
    directions (applied to +Z). A slerp of two rotations about one axis moves the angle
    linearly along the shorter arc, which is what this computes (no quaternions)."""
    yaw = mix_yaws(yaw_of(x), yaw_of(y), a)
    return jnp.stack([jnp.sin(yaw), jnp.zeros_like(yaw), jnp.cos(yaw)], -1)


def _next_style(spec: ControllerSpec, style, want):
    """The style weights moved towards ``want`` by at most ``spec.style_rate`` each (none
    asked for, or no styles: unchanged)."""
    if want is None or style.shape[-1] == 0:
        return style
    return style + jnp.clip(want - style, -spec.style_rate, spec.style_rate)


def _speeds(rig, style):
    """The stick's (walk, jog) speeds, cm/frame: the rig's, or its styles' blended by the
    style weights."""
    if not rig.styles:
        return rig.walk_speed, rig.jog_speed
    blended = style @ rig.speeds_of_styles()
    return blended[0], blended[1]


def _manifold_in(spec: ControllerSpec, state: ControllerState):
    """X's phase-manifold block: the state's manifold (empty without learned phase
    channels, and for motion matching, whose query has none)."""
    if not spec.rig.layout.n_phases or spec.kind == "matching":
        return jnp.zeros((0,), jnp.float32)
    return state.model["manifold"]


def network_output(spec: ControllerSpec, x, ph):
    """Y (denormalised) for X at phase ``ph``: any model kind evaluated exactly
    (:func:`pfnn_jax.models.baselines.forward`), or a PFNN through Holden's precomputed
    phase table (modes ``holden_cubic``, ``linear``, ``constant``; :func:`make_spec` allows
    them for cubic PFNNs only)."""
    lay = spec.rig.layout
    if spec.style_blend == "outputs" and lay.n_styles > 1:
        return _style_blended_output(spec, x, ph)
    xn = (x - spec.xmean) / spec.xstd
    if spec.mode == "cubic":
        y = baselines.forward(spec.kind, spec.params, xn[None], ph[None],
                              interpolation=spec.interpolation, gating_idx=spec.gating_idx)[0]
    else:
        mode = "cubic" if spec.mode == "holden_cubic" else spec.mode
        y = network.table_forward(spec.params, spec.table, xn, ph, mode)
    return y * spec.ystd + spec.ymean


def _style_blended_output(spec: ControllerSpec, x, ph):
    """Y for X blended over styles in the outputs: the network at the two largest style
    weights' own one-hot codes (one batch of two), its outputs mixed by those weights
    renormalised. A pure style gives the network's output at its code exactly."""
    lay = spec.rig.layout
    a = lay.x_style
    w = x[a:a + lay.n_styles]
    top = jnp.argsort(w)[-2:]
    wt = w[top] / jnp.maximum(jnp.sum(w[top]), 1e-8)
    codes = jax.nn.one_hot(top, lay.n_styles, dtype=x.dtype)
    xs = jnp.broadcast_to(x, (2,) + x.shape).at[:, a:a + lay.n_styles].set(codes)
    xn = (xs - spec.xmean) / spec.xstd
    y = baselines.forward(spec.kind, spec.params, xn, jnp.broadcast_to(ph, (2,)),
                          interpolation=spec.interpolation, gating_idx=spec.gating_idx)
    return (wt @ y) * spec.ystd + spec.ymean


def model_output(spec: ControllerSpec, x, state: ControllerState, target_vel):
    """(Y denormalised, the model's new state): the network's output at the state's phase
    (with learned phase channels, the state's manifold advanced by the network's
    prediction, :func:`pfnn_jax.models.pae.advance_manifold`), or motion matching's row
    (:mod:`pfnn_jax.models.matching`, which also searches when the stick's target
    velocity ``target_vel`` jumped from the state's this frame)."""
    if spec.kind == "matching":
        from pfnn_jax.models import matching

        jump = jnp.linalg.norm(target_vel - state.target_vel) > spec.params["force_threshold"]
        return matching.output(spec.params, x, state.model, spec.rig, force=jump)
    y = network_output(spec, x, state.phase)
    lay = spec.rig.layout
    if not lay.n_phases:
        return y, state.model
    m = lay.n_phases  # the learned phase manifold, moved on by the network's prediction
    nxt = pae.advance_manifold(state.model["manifold"], y[lay.y_manifold:lay.y_manifold + 2 * m],
                               y[lay.y_phase_change:lay.y_phase_change + m])
    return y, {**state.model, "manifold": nxt}


def step(spec: ControllerSpec, state: ControllerState, control: Control, terrain: Heightmap):
    """One frame of Holden's demo loop. Returns (new state, pose dict): ``gpos`` (J, 3) and
    ``grot`` (J, 4) the displayed pose (after foot IK), ``lrot`` (J, 4) its local joint
    rotations on the rig's hierarchy, ``gpos_raw``/``grot_raw`` the
    network's pose before it, ``contacts`` (4,) Y[4:8] (l heel, l toe, r heel, r toe),
    ``lock`` (2,) foot locks, ``root_pos`` (3,), ``root_dir`` (3,), ``phase`` () the
    phase the network was evaluated at, ``target_vel`` (3,), ``style`` (S,) the style
    weights the network was given. Each block of the frame is a
    ``jax.named_scope`` (``1_stick`` .. ``9_post_render``), so that a profile
    (:mod:`experiments.bench.stages`) splits the frame by them."""
    rig, lay = spec.rig, spec.rig.layout
    J = rig.n_joints
    # --- targets from the stick (camera frame) ---------------------------------------
    with jax.named_scope("1_stick"):
        cam = control.camera_dir * jnp.array([1.0, 0.0, 1.0])
        cam = unit(cam)
        style = _next_style(spec, state.style, control.style)
        walk_speed, jog_speed = _speeds(rig, style)
        speed = walk_speed + (jog_speed - walk_speed) * control.run
        vel_new = speed * rotate_yaw(yaw_of(cam), jnp.array([control.move[0], 0.0, control.move[1]]))
        target_vel = state.target_vel + spec.velocity_smooth * (vel_new - state.target_vel)
        strafe = state.strafe + spec.strafe_smooth * (control.strafe - state.strafe)
        vnorm = jnp.linalg.norm(target_vel)
        vel_dir = jnp.where(vnorm < 1e-5, state.target_dir, target_vel / jnp.maximum(vnorm, 1e-8))
        dir_new = mix_directions(vel_dir, cam, strafe)
        target_dir = mix_directions(state.target_dir, dir_new, spec.direction_smooth)
        crouch = state.crouch + spec.crouch_smooth * (control.crouch - state.crouch)

    # --- gait at the current point ---------------------------------------------------------
    with jax.named_scope("2_gait"):
        stand = 1.0 - jnp.clip(vnorm / 0.1, 0.0, 1.0)
        g_stand = _one_hot(0) * stand
        g_crouch = _one_hot(3) * crouch
        g_jog = _one_hot(2)
        g_walk = _one_hot(1)
        g_target = jnp.where(vnorm < 0.1, g_stand,
                             jnp.where(crouch > 0.1, g_crouch, jnp.where(control.run > 0, g_jog, g_walk)))
        gait_now = state.traj_gait_by_kind[:, NOW]
        g_now = gait_now + spec.gait_smooth * (g_target - gait_now)

    # --- future trajectory blend ----------------------------------------------------------
    with jax.named_scope("3_future"):
        t = (np.arange(NOW + 1, LENGTH, dtype=np.float32) - NOW) / (LENGTH / 2)
        log_rest = np.log1p(-t).astype(np.float32)  # (1 - t) ** bias = exp(bias log(1 - t))
        resp = control.responsive > 0.5
        bias_pos = jnp.where(resp, 2.0, 0.5 + 0.5 * strafe)
        bias_dir = jnp.where(resp, 5.0 + (3.0 - 5.0) * strafe, 2.0 + (0.5 - 2.0) * strafe)
        scale_pos = 1.0 - jnp.exp(bias_pos * log_rest)
        scale_dir = 1.0 - jnp.exp(bias_dir * log_rest)
        px, py, pz = state.traj_x, state.traj_y, state.traj_z
        sdx, sdy, sdz = state.traj_dx, state.traj_dy, state.traj_dz
        deltas = jnp.stack([px[NOW + 1:] - px[NOW:-1], pz[NOW + 1:] - pz[NOW:-1]])  # (2, 59)
        blended = deltas + scale_pos * (target_vel[::2, None] - deltas)
        fut = jnp.stack([px[NOW], pz[NOW]])[:, None] + blended @ CUMSUM  # running sums
        # the 59 future points' angles on components' polynomials (XLA's CPU atan2, sin
        # and cos are not vectorised: 10x and 6.5x slower at 65,536 elements)
        yaw_fut = mix_yaws(components.atan2(sdx[NOW + 1:], sdz[NOW + 1:]),
                           yaw_of(target_dir), scale_dir)
        sin_fut, cos_fut = components.sincos(yaw_fut)
        pos_x = jnp.concatenate([px[:NOW + 1], fut[0]])
        pos_z = jnp.concatenate([pz[:NOW + 1], fut[1]])
        dir_x = jnp.concatenate([sdx[:NOW + 1], sin_fut])
        dir_z = jnp.concatenate([sdz[:NOW + 1], cos_fut])

    # --- heights (one batched terrain query: future points, then side probes) -------------------
    with jax.named_scope("4_heights"):
        # the points the network sees, NOW among them: every STEP-th, taken as strided slices
        # (an index array becomes a gather whose vmapped layout a CPU cannot vectorise)
        idx = slice(0, LENGTH, STEP)
        n_idx = len(range(LENGTH)[idx])
        yaw = components.atan2(dir_x[idx], dir_z[idx])
        sin_yaw, cos_yaw = components.sincos(yaw)
        side_x, side_z = rotate_cs_xz(cos_yaw, sin_yaw, WIDTH, 0.0)
        qx = jnp.concatenate([pos_x[NOW:], pos_x[idx] + side_x, pos_x[idx] - side_x])
        qz = jnp.concatenate([pos_z[NOW:], pos_z[idx] + side_z, pos_z[idx] - side_z])
        probe_h = terrain.sample(qx, qz)
        n_fut = LENGTH - NOW
        pos_y = jnp.concatenate([py[:NOW], probe_h[:n_fut]])
        root_h = jnp.mean(pos_y[::STEP])
        root_pos = jnp.array([pos_x[NOW], root_h, pos_z[NOW]])
        root_yaw = yaw[NOW // STEP]

    # --- network input ------------------------------------------------------------------------
    with jax.named_scope("5_input"):
        traj_x_cs, traj_z_cs = rotate_yaw_xz(-root_yaw, pos_x[idx] - root_pos[0], pos_z[idx] - root_pos[2])
        dir_x_cs, dir_z_cs = rotate_yaw_xz(-root_yaw, dir_x[idx], dir_z[idx])
        past = slice(0, NOW, STEP)
        n_past = len(range(LENGTH)[past])
        gait_in = jnp.concatenate([state.traj_gait_by_kind[:, past],
                             jnp.broadcast_to(g_now[:, None], (N_GAITS, n_idx - n_past))], 1)
        gait_in = gait_in * _NO_BUMP[:, None]  # the demo feeds the bump gait as 0
        prev_pos = jnp.array([px[NOW - 1], state.traj_height[NOW - 1], pz[NOW - 1]])
        prev_yaw = jnp.arctan2(sdx[NOW - 1], sdz[NOW - 1])
        joint_pos_cs = rotate_yaw(-prev_yaw, state.joint_pos - prev_pos)
        joint_vel_cs = rotate_yaw(-prev_yaw, state.joint_vel)
        h_r = probe_h[n_fut:n_fut + n_idx] - root_h
        h_c = pos_y[idx] - root_h
        h_l = probe_h[n_fut + n_idx:] - root_h
        x = jnp.concatenate([traj_x_cs, traj_z_cs, dir_x_cs, dir_z_cs,
                             gait_in.reshape(-1), joint_pos_cs.reshape(-1), joint_vel_cs.reshape(-1),
                             h_r, h_c, h_l, style, _manifold_in(spec, state)])
    with jax.named_scope("6_network"):
        y_out, model_state = model_output(spec, x, state, target_vel)  # Y, denormalised

    # --- pose ---------------------------------------------------------------------------------
    with jax.named_scope("7_pose"):
        ypos = y_out[lay.y_joint_pos:lay.y_joint_vel].reshape(J, 3)
        yvel = y_out[lay.y_joint_vel:lay.y_joint_rot].reshape(J, 3)
        yrot = y_out[lay.y_joint_rot:lay.y_joint_rot + 3 * J].reshape(J, 3)
        contacts = y_out[lay.y_contacts:lay.y_contacts + N_CONTACTS]
        pos = rotate_yaw(root_yaw, ypos) + root_pos
        vel = rotate_yaw(root_yaw, yvel)
        root_q = quat.quat_from_axis_angle(jnp.array([0.0, 1.0, 0.0]), root_yaw)
        rot = quat.quat_mul(root_q, quat.quat_exp(yrot))
        joint_pos = (state.joint_pos + vel) + spec.joint_smooth * (pos - (state.joint_pos + vel))
        out_pos, out_rot, foot = joint_pos, rot, state.foot
    if spec.use_foot_ik:
        with jax.named_scope("8_foot_ik"):
            facing = rotate_yaw(root_yaw, jnp.array([0.0, 0.0, 1.0]))
            foot, out_pos, out_rot = foot_ik.solve(spec.ik, state.foot, joint_pos, rot, contacts, terrain,
                                                   facing)

    # --- post_render: trajectory and phase update ----------------------------------------------
    with jax.named_scope("9_post_render"):
        # every array moves one point into the past; the future is Y's, from the new root
        stand_amount = (1.0 - g_now[0]) ** 0.25
        gait = jnp.concatenate([state.traj_gait_by_kind[:, 1:NOW],
                                jnp.broadcast_to(g_now[:, None], (N_GAITS, LENGTH - NOW + 1))], 1)
        heights = jnp.concatenate([state.traj_height[1:NOW], root_h[None], root_h[None],
                                   state.traj_height[NOW + 1:]])
        ux, uz = rotate_yaw_xz(root_yaw, y_out[lay.y_root_vel], y_out[lay.y_root_vel + 1])
        now_x, now_y, now_z = pos_x[NOW] + stand_amount * ux, pos_y[NOW], pos_z[NOW] + stand_amount * uz
        now_dx, now_dz = rotate_yaw_xz(stand_amount * -y_out[lay.y_root_angvel], dir_x[NOW], dir_z[NOW])
        # the new root's yaw as its cosine and sine (no atan2, cos, sin: fused into the 59
        # future points below, XLA would compute those three once per point)
        now_len = jnp.maximum(jnp.sqrt(now_dx * now_dx + now_dz * now_dz), 1e-8)
        new_cos, new_sin = now_dz / now_len, now_dx / now_len
        w = NOW // STEP
        yb = jnp.stack([y_out[lay.y_future + w * b:lay.y_future + w * b + w + 1] for b in range(4)])
        fut_x, fut_z, fut_dx, fut_dz = yb @ FUTURE_FROM_Y  # Holden reads one past each block
        fx, fz = rotate_cs_xz(new_cos, new_sin, fut_x, fut_z)
        fdx, fdz = rotate_cs_xz(new_cos, new_sin, fut_dx, fut_dz)
        fdn = jnp.maximum(jnp.sqrt(fdx * fdx + fdz * fdz), 1e-8)
        if spec.kind == "matching":
            # motion matching's query is the trajectory the stick asks for (Holden's desired
            # trajectory), not the played clip's own future: the future blended this frame,
            # one frame on, from the new root (the last point goes on at the last step)
            fx, fz, fdx, fdz = (jnp.concatenate([a[NOW + 2:], 2 * a[-1:] - a[-2:-1]]) for a in
                                (pos_x - pos_x[NOW + 1], pos_z - pos_z[NOW + 1], dir_x, dir_z))
            fdn = jnp.maximum(jnp.sqrt(fdx * fdx + fdz * fdz), 1e-8)
        zeros = jnp.zeros(LENGTH - NOW - 1, pos_x.dtype)
        traj = dict(traj_x=jnp.concatenate([pos_x[1:NOW + 1], now_x[None], fx + now_x]),
                    traj_y=jnp.concatenate([pos_y[1:NOW + 1], now_y[None], zeros + now_y]),
                    traj_z=jnp.concatenate([pos_z[1:NOW + 1], now_z[None], fz + now_z]),
                    traj_dx=jnp.concatenate([dir_x[1:NOW + 1], now_dx[None], fdx / fdn]),
                    traj_dy=jnp.concatenate([sdy[1:NOW + 1], sdy[NOW:NOW + 1], zeros]),
                    traj_dz=jnp.concatenate([dir_z[1:NOW + 1], now_dz[None], fdz / fdn]))
        dphase = (stand_amount * 0.9 + 0.1) * 2 * jnp.pi * y_out[lay.y_dphase]
        new_phase = jnp.mod(state.phase + dphase, 2 * jnp.pi)

    new_state = ControllerState(
        **traj, traj_gait_by_kind=gait, traj_height=heights,
        target_vel=target_vel, target_dir=target_dir, strafe=strafe, crouch=crouch,
        phase=new_phase, joint_pos=joint_pos, joint_vel=vel, joint_rot=rot, foot=foot, style=style,
        model=model_state)
    parents = np.maximum(np.asarray(rig.parents), 0)
    lrot = jnp.concatenate([out_rot[:1], quat.quat_inv_mul(out_rot[parents[1:]], out_rot[1:])])
    pose = {"gpos": out_pos, "grot": out_rot, "lrot": lrot, "gpos_raw": joint_pos, "grot_raw": rot,
            "contacts": contacts, "lock": foot.lock, "root_pos": root_pos,
            "root_dir": jnp.stack([sdx[NOW], sdy[NOW], sdz[NOW]]), "phase": state.phase,
            "target_vel": target_vel, "style": style}
    return new_state, pose


def rollout(spec, state, controls: Control, terrain):
    """Scan ``step`` over T frames of controls (leaves with a leading T axis)."""

    def body(st, c):
        st, pose = step(spec, st, c, terrain)
        return st, pose

    return jax.lax.scan(body, state, controls)


