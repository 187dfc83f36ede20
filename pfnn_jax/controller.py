"""Holden's PFNN runtime loop (``demo/pfnn.cpp``, pre_render + post_render) as a pure stepper.

``step(spec, state, control, terrain) -> (state, pose)`` advances one 60 fps frame;
``rollout`` scans it over T frames; both jit, and vmap over characters. Units are Holden's:
centimetres, per frame, radians; Y up; a trajectory of 120 points (0-59 past, 60 now,
61-119 future) of which every 10th enters the network (pfnn-reference.md section 1.9).

After the network the displayed pose goes through Holden's foot IK and contact locking
(:mod:`pfnn_jax.foot_ik`); as in the demo that changes the output pose only, never the
joint positions fed back to the network. Scripted stick input is in
:mod:`pfnn_jax.stick`, the output metrics in :mod:`pfnn_jax.metrics`; the command
``python -m experiments.play`` writes BVH, a trace, an HTML viewer and the metrics.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax import baselines, components, foot_ik, host, network, quat
from pfnn_jax import phase as phase_lib
from pfnn_jax.compile_options import runtime_jit
from pfnn_jax.rig import Rig
from pfnn_jax.terrain import Heightmap
from pfnn_jax.vec import rotate_cs_xz, rotate_yaw, rotate_yaw_xz, yaw_difference, yaw_of

LENGTH = 120
NOW = 60
WIDTH = 25.0  # side terrain probes, cm
# b @ _CUMSUM: the running sums of b (..., 59) over its last axis, as one matrix product
# (jnp.cumsum becomes a slow reduce-window on a CPU)
_CUMSUM = np.triu(np.ones((LENGTH - NOW - 1,) * 2, np.float32))


def _future_from_y():
    """(7, 59): Y's future points (every 10th frame, from NOW on) -> the 59 future frames,
    each linear between the two points around it (Holden's post_render)."""
    i = np.arange(NOW + 1, LENGTH)
    m = np.mod((i - NOW) / 10.0, 1.0)
    k = i // 10 - NOW // 10
    a = np.zeros((NOW // 10 + 1, len(i)))
    a[k, np.arange(len(i))] = 1 - m
    a[k + 1, np.arange(len(i))] += m
    return a.astype(np.float32)


_FUTURE_FROM_Y = _future_from_y()  # as one small matrix product: no gathers under vmap


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ControllerSpec:
    """Static model: network parameters (control points), normalisation, phase mode,
    the :class:`pfnn_jax.rig.Rig` (joints, roles, X / Y layout, stance heights, the stick's
    walk and jog speeds) and Holden's constants. ``table`` holds the 50 precomputed
    phases for the table modes and, under ``coefficients``, each entry's coefficients over
    the control points (vmapped characters multiply through those:
    :func:`pfnn_jax.network.table_forward`)."""

    params: dict
    xmean: jax.Array
    xstd: jax.Array
    ymean: jax.Array
    ystd: jax.Array
    table: dict | None = None
    mode: str = dataclasses.field(default="cubic", metadata={"static": True})
    velocity_smooth: float = dataclasses.field(default=0.9, metadata={"static": True})
    direction_smooth: float = dataclasses.field(default=0.9, metadata={"static": True})
    strafe_smooth: float = dataclasses.field(default=0.9, metadata={"static": True})
    crouch_smooth: float = dataclasses.field(default=0.9, metadata={"static": True})
    gait_smooth: float = dataclasses.field(default=0.1, metadata={"static": True})
    joint_smooth: float = dataclasses.field(default=0.5, metadata={"static": True})
    use_foot_ik: bool = dataclasses.field(default=True, metadata={"static": True})
    ik: foot_ik.FootIKConfig = dataclasses.field(default=foot_ik.FootIKConfig(),
                                                 metadata={"static": True})
    rig: Rig = dataclasses.field(default=None, metadata={"static": True})  # make_spec sets it
    # the network: a PFNN (exact cubic, or Holden's table modes above) or any model of
    # pfnn_jax.baselines, evaluated exactly with its own interpolation
    kind: str = dataclasses.field(default="pfnn", metadata={"static": True})
    interpolation: str = dataclasses.field(default="cubic", metadata={"static": True})
    gating_idx: tuple | None = dataclasses.field(default=None, metadata={"static": True})


def make_spec(params, norm, mode="cubic", *, rig: Rig, use_foot_ik=True,
              ik: foot_ik.FootIKConfig | None = None, kind="pfnn", interpolation="cubic",
              gating_idx=None):
    """A spec from control points and Holden's four normalisation vectors.

    ``mode``: ``cubic`` (exact Catmull-Rom over the 4 control points, the training
    function), ``holden_cubic`` (his cubic mode: cubic over the table entries 0/12/25/37),
    ``linear`` (10 table entries) or ``constant`` (50). ``rig``: the network's rig
    (``load_network``'s ``info["rig"]``: a network is always made for one rig, so
    there is no default); its sizes must fit the weights. ``use_foot_ik`` toggles the
    demo's foot IK (its Start button; on by default, as in the demo); ``ik`` its
    constants (the rig's legs and stance heights are filled in,
    :func:`pfnn_jax.foot_ik.config_for`). ``kind`` / ``interpolation``: a network
    trained as another model of :mod:`pfnn_jax.baselines` or with another phase
    interpolation (the ablations), evaluated exactly (``mode`` cubic); ``gating_idx``:
    MANN's gating columns."""
    n_in = np.shape(params["W0"])[-1] - (2 if kind == "mlp_phase" else 0)
    rig.check_dims(n_in, np.shape(params["W2"])[-2], "controller")
    exact_only = kind != "pfnn" or interpolation != "cubic"
    if exact_only and mode != "cubic":
        raise ValueError(f"controller: mode {mode!r} is for PFNNs trained with the cubic; "
                         f"a {kind} / {interpolation} network is evaluated exactly (mode cubic)")
    if np.shape(norm["Xmean"])[-1] != rig.layout.x_dim or np.shape(norm["Ymean"])[-1] != rig.layout.y_dim:
        raise ValueError(f"controller: normalisation sizes {np.shape(norm['Xmean'])} / "
                         f"{np.shape(norm['Ymean'])} do not fit rig {rig.name!r}")
    p = {k: host.to_device(v) for k, v in params.items()}
    if mode not in ("cubic", "linear", "constant", "holden_cubic"):
        raise ValueError(f"unknown phase mode {mode!r}: cubic, holden_cubic, linear or constant")
    table = None
    if mode != "cubic":  # Holden's 50 phases (holden_cubic: files 0, 12, 25, 37 as control points)
        table = phase_lib.precompute_table(p)
        k = jax.tree_util.tree_leaves(p)[0].shape[0]
        table["coefficients"] = phase_lib.table_coefficients(phase_lib.HOLDEN_TABLE_SIZE, k)
    f = lambda k: host.to_device(norm[k])
    return ControllerSpec(p, f("Xmean"), f("Xstd"), f("Ymean"), f("Ystd"), table, mode,
                          use_foot_ik=use_foot_ik, ik=foot_ik.config_for(rig, ik), rig=rig,
                          kind=kind, interpolation=interpolation,
                          gating_idx=None if gating_idx is None else tuple(int(i) for i in gating_idx))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ControllerState:
    """Per-character dynamic state (all jax arrays).

    The trajectory is kept one array per axis (the array convention's one exception,
    :mod:`pfnn_jax`): ``traj_x`` / ``traj_y`` / ``traj_z`` (120,) positions, ``traj_dx`` /
    ``traj_dy`` / ``traj_dz`` (120,) unit horizontal directions, ``traj_gait_by_kind``
    (6, 120) stand, walk, jog, crouch, jump, bump (as Holden's ``Trajectory`` keeps its
    gaits), because vmapped over characters a (..., 120, 3) array puts the three
    components on the minor axis, where a CPU cannot vectorise the step's elementwise
    work, and a (..., 3, 120) one is carried through a scan in a layout of XLA's choosing
    that every frame's new trajectory is transposed into (``bench --suite controller``
    measures it; docs/performance.md). The properties ``traj_pos`` (..., 120, 3),
    ``traj_dir`` and ``traj_gait`` (..., 120, 6) give the conventional layout,
    ``traj_pos_by_axis`` / ``traj_dir_by_axis`` (..., 3, 120) the stacked one.
    traj_height (120,), target_vel (3,), target_dir (3,),
    strafe (), crouch (), phase () radians, joint_pos (J, 3), joint_vel (J, 3) world,
    joint_rot (J, 4) global rotations, foot: the foot-lock state (:class:`FootIKState`).
    """

    traj_x: jax.Array
    traj_y: jax.Array
    traj_z: jax.Array
    traj_dx: jax.Array
    traj_dy: jax.Array
    traj_dz: jax.Array
    traj_gait_by_kind: jax.Array
    traj_height: jax.Array
    target_vel: jax.Array
    target_dir: jax.Array
    strafe: jax.Array
    crouch: jax.Array
    phase: jax.Array
    joint_pos: jax.Array
    joint_vel: jax.Array
    joint_rot: jax.Array
    foot: foot_ik.FootIKState

    @property
    def traj_pos_by_axis(self) -> jax.Array:
        """(..., 3, 120) trajectory positions x / y / z, cm."""
        return jnp.stack([self.traj_x, self.traj_y, self.traj_z], -2)

    @property
    def traj_dir_by_axis(self) -> jax.Array:
        """(..., 3, 120) trajectory directions x / y / z."""
        return jnp.stack([self.traj_dx, self.traj_dy, self.traj_dz], -2)

    @property
    def traj_pos(self) -> jax.Array:
        """(..., 120, 3) trajectory positions, cm."""
        return jnp.swapaxes(self.traj_pos_by_axis, -1, -2)

    @property
    def traj_dir(self) -> jax.Array:
        """(..., 120, 3) trajectory directions (unit, horizontal)."""
        return jnp.swapaxes(self.traj_dir_by_axis, -1, -2)

    @property
    def traj_gait(self) -> jax.Array:
        """(..., 120, 6) gait weights: stand, walk, jog, crouch, jump, bump."""
        return jnp.swapaxes(self.traj_gait_by_kind, -1, -2)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Control:
    """Stick input: move (2,) in [-1, 1] (x right, y forward, camera frame), camera_dir
    (3,) horizontal, run in [0, 1] (Holden's right trigger: speed walk + (jog - walk) run
    cm/frame with the rig's speeds, 2.5 + 5 run for Holden's; jog gait when > 0), strafe
    in [0, 1], crouch target 0/1, responsive 0/1."""

    move: jax.Array
    camera_dir: jax.Array
    run: jax.Array
    strafe: jax.Array
    crouch: jax.Array
    responsive: jax.Array

    @staticmethod
    def make(move=(0.0, 0.0), camera_dir=(0.0, 0.0, 1.0), run=0.0, strafe=0.0, crouch=0.0,
             responsive=0.0):
        f = host.to_device
        return Control(f(move), f(camera_dir), f(run), f(strafe), f(crouch), f(responsive))


def mix_yaws(ax, ay, a):
    """The yaw ``a`` of the way from ``ax`` to ``ay`` along the shorter arc."""
    return ax + a * yaw_difference(ay, ax)


def mix_directions(x, y, a):
    """Holden's mix_directions: slerp between the yaw rotations of two horizontal
    directions (applied to +Z). A slerp of two rotations about one axis moves the angle
    linearly along the shorter arc, which is what this computes (no quaternions)."""
    yaw = mix_yaws(yaw_of(x), yaw_of(y), a)
    return jnp.stack([jnp.sin(yaw), jnp.zeros_like(yaw), jnp.cos(yaw)], -1)


def initial_state(spec: ControllerSpec, position=(0.0, 0.0, 0.0), terrain: Heightmap | None = None):
    """Holden's reset: every trajectory point at ``position`` facing +Z, standing, phase 0,
    the pose of Ymean placed at the root. One jitted computation: run eagerly, its few
    dozen operations would each compile and keep an executable resident."""
    return _initial_state(spec, host.to_device(position), terrain)


@jax.jit
def _initial_state(spec, position, terrain):
    pos = position
    if terrain is not None:
        pos = pos.at[1].set(terrain.sample(pos[0], pos[2]))
    along = lambda v: jnp.full((LENGTH,), v, jnp.float32)  # one trajectory axis, constant
    gait = jnp.zeros((6, LENGTH)).at[0].set(1.0)
    lay, J = spec.rig.layout, spec.rig.n_joints
    jp = spec.ymean[lay.y_joint_pos:lay.y_joint_pos + 3 * J].reshape(J, 3) + pos
    return ControllerState(
        traj_x=along(pos[0]), traj_y=along(pos[1]), traj_z=along(pos[2]), traj_dx=along(0.0),
        traj_dy=along(0.0), traj_dz=along(1.0), traj_gait_by_kind=gait,
        traj_height=along(pos[1]), target_vel=jnp.zeros(3),
        target_dir=jnp.array([0.0, 0.0, 1.0]), strafe=jnp.float32(0.0),
        crouch=jnp.float32(0.0), phase=jnp.float32(0.0), joint_pos=jp,
        joint_vel=jnp.zeros((J, 3)), joint_rot=quat.identity((J,)),
        foot=foot_ik.initial_state(spec.ik, jp))


def _network(spec: ControllerSpec, x, ph):
    xn = (x - spec.xmean) / spec.xstd
    if spec.kind != "pfnn" or spec.interpolation != "cubic":
        y = baselines.forward(spec.kind, spec.params, xn[None], ph[None],
                              interpolation=spec.interpolation, gating_idx=spec.gating_idx)[0]
    elif spec.mode == "cubic":
        y = network.pfnn_forward(spec.params, xn[None], ph[None])[0]
    else:
        mode = "cubic" if spec.mode == "holden_cubic" else spec.mode
        y = network.table_forward(spec.params, spec.table, xn, ph, mode)
    return y * spec.ystd + spec.ymean


def step(spec: ControllerSpec, state: ControllerState, control: Control, terrain: Heightmap):
    """One frame of Holden's demo loop. Returns (new state, pose dict): ``gpos`` (J, 3) and
    ``grot`` (J, 4) the displayed pose (after foot IK), ``lrot`` (J, 4) its local joint
    rotations on the rig's hierarchy, ``gpos_raw``/``grot_raw`` the
    network's pose before it, ``contacts`` (4,) Y[4:8] (l heel, l toe, r heel, r toe),
    ``lock`` (2,) foot locks, ``root_pos`` (3,), ``root_dir`` (3,), ``phase`` () the
    phase the network was evaluated at, ``target_vel`` (3,). Each block of the frame is a
    ``jax.named_scope`` (``1_stick`` .. ``9_post_render``), so that a profile
    (:mod:`experiments.bench.stages`) splits the frame by them."""
    s = state
    rig, lay = spec.rig, spec.rig.layout
    J = rig.n_joints
    # --- targets from the stick (camera frame) ---------------------------------------
    with jax.named_scope("1_stick"):
        cam = control.camera_dir * jnp.array([1.0, 0.0, 1.0])
        cam = cam / jnp.maximum(jnp.linalg.norm(cam), 1e-8)
        speed = rig.walk_speed + (rig.jog_speed - rig.walk_speed) * control.run
        vel_new = speed * rotate_yaw(yaw_of(cam), jnp.array([control.move[0], 0.0, control.move[1]]))
        target_vel = s.target_vel + spec.velocity_smooth * (vel_new - s.target_vel)
        strafe = s.strafe + spec.strafe_smooth * (control.strafe - s.strafe)
        vnorm = jnp.linalg.norm(target_vel)
        vel_dir = jnp.where(vnorm < 1e-5, s.target_dir, target_vel / jnp.maximum(vnorm, 1e-8))
        dir_new = mix_directions(vel_dir, cam, strafe)
        target_dir = mix_directions(s.target_dir, dir_new, spec.direction_smooth)
        crouch = s.crouch + spec.crouch_smooth * (control.crouch - s.crouch)

    # --- gait at the current point ---------------------------------------------------------
    with jax.named_scope("2_gait"):
        stand = 1.0 - jnp.clip(vnorm / 0.1, 0.0, 1.0)
        g_stand = jnp.array([1.0, 0, 0, 0, 0, 0]) * stand
        g_crouch = jnp.array([0.0, 0, 0, 1, 0, 0]) * crouch
        g_jog = jnp.array([0.0, 0, 1, 0, 0, 0])
        g_walk = jnp.array([0.0, 1, 0, 0, 0, 0])
        g_target = jnp.where(vnorm < 0.1, g_stand,
                             jnp.where(crouch > 0.1, g_crouch, jnp.where(control.run > 0, g_jog, g_walk)))
        gait_now = s.traj_gait_by_kind[:, NOW]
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
        px, py, pz = s.traj_x, s.traj_y, s.traj_z
        sdx, sdy, sdz = s.traj_dx, s.traj_dy, s.traj_dz
        deltas = jnp.stack([px[NOW + 1:] - px[NOW:-1], pz[NOW + 1:] - pz[NOW:-1]])  # (2, 59)
        blended = deltas + scale_pos * (target_vel[::2, None] - deltas)
        fut = jnp.stack([px[NOW], pz[NOW]])[:, None] + blended @ _CUMSUM  # running sums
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
        # the points the network sees, NOW among them: every 10th, taken as strided slices
        # (an index array becomes a gather whose vmapped layout a CPU cannot vectorise)
        idx = slice(0, LENGTH, 10)
        n_idx = len(range(LENGTH)[idx])
        yaw = components.atan2(dir_x[idx], dir_z[idx])
        sin_yaw, cos_yaw = components.sincos(yaw)
        side_x, side_z = rotate_cs_xz(cos_yaw, sin_yaw, WIDTH, 0.0)
        qx = jnp.concatenate([pos_x[NOW:], pos_x[idx] + side_x, pos_x[idx] - side_x])
        qz = jnp.concatenate([pos_z[NOW:], pos_z[idx] + side_z, pos_z[idx] - side_z])
        hq = terrain.sample(qx, qz)
        n_fut = LENGTH - NOW
        pos_y = jnp.concatenate([py[:NOW], hq[:n_fut]])
        root_h = jnp.mean(pos_y[::10])
        root_pos = jnp.array([pos_x[NOW], root_h, pos_z[NOW]])
        root_yaw = yaw[NOW // 10]

    # --- network input ------------------------------------------------------------------------
    with jax.named_scope("5_input"):
        traj_x_cs, traj_z_cs = rotate_yaw_xz(-root_yaw, pos_x[idx] - root_pos[0], pos_z[idx] - root_pos[2])
        dir_x_cs, dir_z_cs = rotate_yaw_xz(-root_yaw, dir_x[idx], dir_z[idx])
        past = slice(0, NOW, 10)
        n_past = len(range(LENGTH)[past])
        g = jnp.concatenate([s.traj_gait_by_kind[:, past],
                             jnp.broadcast_to(g_now[:, None], (6, n_idx - n_past))], 1)
        g = g * np.array([1, 1, 1, 1, 1, 0], np.float32)[:, None]  # the demo feeds the bump gait as 0
        prev_pos = jnp.array([px[NOW - 1], s.traj_height[NOW - 1], pz[NOW - 1]])
        prev_yaw = jnp.arctan2(sdx[NOW - 1], sdz[NOW - 1])
        joint_pos_cs = rotate_yaw(-prev_yaw, s.joint_pos - prev_pos)
        joint_vel_cs = rotate_yaw(-prev_yaw, s.joint_vel)
        h_r = hq[n_fut:n_fut + n_idx] - root_h
        h_c = pos_y[idx] - root_h
        h_l = hq[n_fut + n_idx:] - root_h
        x = jnp.concatenate([traj_x_cs, traj_z_cs, dir_x_cs, dir_z_cs,
                             g.reshape(-1), joint_pos_cs.reshape(-1), joint_vel_cs.reshape(-1),
                             h_r, h_c, h_l])
    with jax.named_scope("6_network"):
        y = _network(spec, x, s.phase)

    # --- pose ---------------------------------------------------------------------------------
    with jax.named_scope("7_pose"):
        ypos = y[lay.y_joint_pos:lay.y_joint_vel].reshape(J, 3)
        yvel = y[lay.y_joint_vel:lay.y_joint_rot].reshape(J, 3)
        yrot = y[lay.y_joint_rot:lay.y_dim].reshape(J, 3)
        contacts = y[lay.y_contacts:lay.y_contacts + 4]
        pos = rotate_yaw(root_yaw, ypos) + root_pos
        vel = rotate_yaw(root_yaw, yvel)
        root_q = quat.quat_from_axis_angle(jnp.array([0.0, 1.0, 0.0]), root_yaw)
        rot = quat.quat_mul(root_q, quat.quat_exp(yrot))
        joint_pos = (s.joint_pos + vel) + spec.joint_smooth * (pos - (s.joint_pos + vel))
        out_pos, out_rot, foot = joint_pos, rot, s.foot
    if spec.use_foot_ik:
        with jax.named_scope("8_foot_ik"):
            facing = rotate_yaw(root_yaw, jnp.array([0.0, 0.0, 1.0]))
            foot, out_pos, out_rot = foot_ik.solve(spec.ik, s.foot, joint_pos, rot, contacts, terrain,
                                                   facing)

    # --- post_render: trajectory and phase update ----------------------------------------------
    with jax.named_scope("9_post_render"):
        # every array moves one point into the past; the future is Y's, from the new root
        stand_amount = (1.0 - g_now[0]) ** 0.25
        gait = jnp.concatenate([s.traj_gait_by_kind[:, 1:NOW],
                                jnp.broadcast_to(g_now[:, None], (6, LENGTH - NOW + 1))], 1)
        heights = jnp.concatenate([s.traj_height[1:NOW], root_h[None], root_h[None], s.traj_height[NOW + 1:]])
        ux, uz = rotate_yaw_xz(root_yaw, y[lay.y_root_vel], y[lay.y_root_vel + 1])
        now_x, now_y, now_z = pos_x[NOW] + stand_amount * ux, pos_y[NOW], pos_z[NOW] + stand_amount * uz
        now_dx, now_dz = rotate_yaw_xz(stand_amount * -y[lay.y_root_angvel], dir_x[NOW], dir_z[NOW])
        # the new root's yaw as its cosine and sine (no atan2, cos, sin: fused into the 59
        # future points below, XLA would compute those three once per point)
        now_len = jnp.maximum(jnp.sqrt(now_dx * now_dx + now_dz * now_dz), 1e-8)
        new_cos, new_sin = now_dz / now_len, now_dx / now_len
        w = NOW // 10
        yb = jnp.stack([y[lay.y_future + w * b:lay.y_future + w * b + w + 1] for b in range(4)])
        fut_x, fut_z, fut_dx, fut_dz = yb @ _FUTURE_FROM_Y  # Holden reads one past each block
        fx, fz = rotate_cs_xz(new_cos, new_sin, fut_x, fut_z)
        fdx, fdz = rotate_cs_xz(new_cos, new_sin, fut_dx, fut_dz)
        fdn = jnp.maximum(jnp.sqrt(fdx * fdx + fdz * fdz), 1e-8)
        zeros = jnp.zeros(LENGTH - NOW - 1, pos_x.dtype)
        traj = dict(traj_x=jnp.concatenate([pos_x[1:NOW + 1], now_x[None], fx + now_x]),
                    traj_y=jnp.concatenate([pos_y[1:NOW + 1], now_y[None], zeros + now_y]),
                    traj_z=jnp.concatenate([pos_z[1:NOW + 1], now_z[None], fz + now_z]),
                    traj_dx=jnp.concatenate([dir_x[1:NOW + 1], now_dx[None], fdx / fdn]),
                    traj_dy=jnp.concatenate([sdy[1:NOW + 1], sdy[NOW:NOW + 1], zeros]),
                    traj_dz=jnp.concatenate([dir_z[1:NOW + 1], now_dz[None], fdz / fdn]))
        new_phase = jnp.mod(s.phase + (stand_amount * 0.9 + 0.1) * 2 * jnp.pi * y[lay.y_dphase], 2 * jnp.pi)

    new_state = ControllerState(
        **traj, traj_gait_by_kind=gait, traj_height=heights,
        target_vel=target_vel, target_dir=target_dir, strafe=strafe, crouch=crouch,
        phase=new_phase, joint_pos=joint_pos, joint_vel=vel, joint_rot=rot, foot=foot)
    parents = np.maximum(np.asarray(rig.parents), 0)
    lrot = jnp.concatenate([out_rot[:1], quat.quat_inv_mul(out_rot[parents[1:]], out_rot[1:])])
    pose = {"gpos": out_pos, "grot": out_rot, "lrot": lrot, "gpos_raw": joint_pos, "grot_raw": rot,
            "contacts": contacts, "lock": foot.lock, "root_pos": root_pos,
            "root_dir": jnp.stack([sdx[NOW], sdy[NOW], sdz[NOW]]), "phase": s.phase, "target_vel": target_vel}
    return new_state, pose


def rollout(spec, state, controls: Control, terrain):
    """Scan ``step`` over T frames of controls (leaves with a leading T axis)."""

    def body(st, c):
        st, pose = step(spec, st, c, terrain)
        return st, pose

    return jax.lax.scan(body, state, controls)


class Stepper:
    """One character stepped one frame per call, for an interactive loop.

    Equivalent to calling the jitted :func:`step` each frame, but the state and the pose
    cross the jit boundary as ONE packed float32 array each: every output array of a jitted
    call costs several microseconds on a CPU, and ``step`` returns 29 of them, which
    would double the frame time. ``stepper(control)`` returns the pose as a dict of
    numpy arrays (views of one host array); ``stepper.state`` unpacks the state.

    In an interactive loop, call :func:`pfnn_jax.dispatch.inline_dispatch` before the
    process's first JAX computation: each call then runs on the calling thread instead of
    waking one of JAX's, which is faster for a frame this small on a CPU
    (:mod:`pfnn_jax.dispatch`).
    """

    def __init__(self, spec: ControllerSpec, state: ControllerState, terrain: Heightmap):
        from jax.flatten_util import ravel_pytree

        self.spec, self.terrain = spec, terrain
        self._flat, self._unravel = ravel_pytree(state)
        shapes = jax.eval_shape(step, spec, state, Control.make(), terrain)[1]
        self._pose_layout = [(k, v.shape, int(np.prod(v.shape))) for k, v in sorted(shapes.items())]
        unravel = self._unravel
        # Holden's constant mode: the host picks the phase's table entry (the call returns
        # the next frame's index) and passes it in as a one-entry table, so the network
        # multiplies by it in place instead of first copying it out of the 50-entry table
        # (2.4 MB a frame). The Stepper keeps one device array per entry.
        self._entries = None
        if spec.mode == "constant" and spec.table is not None:
            n = jax.tree_util.tree_leaves(spec.table)[0].shape[0]
            self._entries = [{k: a[i:i + 1] for k, a in spec.table.items() if k != "coefficients"}
                             for i in range(n)]
            self._idx = int(phase_lib.table_interpolation(state.phase, "constant", n)[0][0])
            self._call_spec = dataclasses.replace(spec, table=None)
        else:
            n, self._call_spec = None, spec

        def packed(spec, flat, control, terrain, entry=None):
            if entry is not None:
                spec = dataclasses.replace(spec, table=entry)
            st, pose = step(spec, unravel(flat), control, terrain)
            flat_pose = [jnp.ravel(pose[k]).astype(jnp.float32) for k, _, _ in self._pose_layout]
            if entry is not None:
                nxt = phase_lib.table_interpolation(st.phase, "constant", n)[0]
                flat_pose.append(nxt.astype(jnp.float32))
            return ravel_pytree(st)[0], jnp.concatenate(flat_pose)

        self._fn = runtime_jit(packed)

    def __call__(self, control: Control) -> dict:
        if self._entries is None:
            self._flat, pose = self._fn(self.spec, self._flat, control, self.terrain)
        else:
            self._flat, pose = self._fn(self._call_spec, self._flat, control, self.terrain,
                                        self._entries[self._idx])
        pose = np.asarray(pose)
        if self._entries is not None:
            self._idx = int(pose[-1])
        out, o = {}, 0
        for k, shape, n in self._pose_layout:
            out[k] = pose[o:o + n].reshape(shape)
            o += n
        return out

    @property
    def state(self) -> ControllerState:
        return self._unravel(self._flat)
