"""Holden's PFNN runtime loop (``demo/pfnn.cpp``, pre_render + post_render) as a pure stepper.

``step(spec, state, control, terrain) -> (state, pose)`` advances one 60 fps frame;
``rollout`` scans it over T frames; both jit, and vmap over characters. Units are Holden's:
centimetres, per frame, radians; Y up; a trajectory of 120 points (0-59 past, 60 now,
61-119 future) of which every 10th enters the network (pfnn-reference.md section 1.9).

This module covers the network side of the demo (control -> trajectory -> inputs ->
network -> pose -> trajectory/phase update). Foot IK and contact locking, the scripted
controls, BVH/HTML output and metrics are the rest of issue #5.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from pfnn_jax import network, quat
from pfnn_jax import phase as phase_lib
from pfnn_jax.terrain import Heightmap

LENGTH = 120
NOW = 60
N_JOINTS = 31
WIDTH = 25.0  # side terrain probes, cm


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ControllerSpec:
    """Static model: network parameters (control points), normalisation, phase mode and
    Holden's constants. ``table`` holds the 50 precomputed phases for the table modes."""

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


def make_spec(params, norm, mode="cubic"):
    """A spec from control points and Holden's four normalisation vectors."""
    p = {k: jnp.asarray(v, jnp.float32) for k, v in params.items()}
    table = phase_lib.precompute_table(p) if mode in ("linear", "constant") else None
    if mode == "holden_cubic":  # Holden's cubic mode: files 0, 12, 25, 37 as control points
        table = phase_lib.precompute_table(p)
    if mode not in ("cubic", "linear", "constant", "holden_cubic"):
        raise ValueError(f"unknown phase mode {mode!r}: cubic, holden_cubic, linear or constant")
    f = lambda k: jnp.asarray(norm[k], jnp.float32)
    return ControllerSpec(p, f("Xmean"), f("Xstd"), f("Ymean"), f("Ystd"), table, mode)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ControllerState:
    """Per-character dynamic state (all jax arrays).

    traj_pos (120, 3), traj_dir (120, 3) unit horizontal, traj_gait (120, 6) (stand, walk,
    jog, crouch, jump, bump), traj_height (120,), target_vel (3,), target_dir (3,),
    strafe (), crouch (), phase () radians, joint_pos (J, 3), joint_vel (J, 3) world,
    joint_rot (J, 4) global rotations.
    """

    traj_pos: jax.Array
    traj_dir: jax.Array
    traj_gait: jax.Array
    traj_height: jax.Array
    target_vel: jax.Array
    target_dir: jax.Array
    strafe: jax.Array
    crouch: jax.Array
    phase: jax.Array
    joint_pos: jax.Array
    joint_vel: jax.Array
    joint_rot: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Control:
    """Stick input: move (2,) in [-1, 1] (x right, y forward, camera frame), camera_dir
    (3,) horizontal, run in [0, 1] (Holden's right trigger: speed 2.5 + 5 run cm/frame,
    jog gait when > 0), strafe in [0, 1], crouch target 0/1, responsive 0/1."""

    move: jax.Array
    camera_dir: jax.Array
    run: jax.Array
    strafe: jax.Array
    crouch: jax.Array
    responsive: jax.Array

    @staticmethod
    def make(move=(0.0, 0.0), camera_dir=(0.0, 0.0, 1.0), run=0.0, strafe=0.0, crouch=0.0,
             responsive=0.0):
        f = lambda v: jnp.asarray(v, jnp.float32)
        return Control(f(move), f(camera_dir), f(run), f(strafe), f(crouch), f(responsive))


def _yaw_of(d):
    return jnp.arctan2(d[..., 0], d[..., 2])


def _rot_y(yaw, v):
    """Rotate v (..., 3) by yaw about +Y (Holden's glm::rotate(yaw, Y) * v)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    vx, vy, vz = (jnp.broadcast_to(v[..., i], jnp.broadcast_shapes(v.shape[:-1], jnp.shape(yaw)))
                  for i in range(3))
    return jnp.stack([c * vx + s * vz, vy, -s * vx + c * vz], -1)


def mix_directions(x, y, a):
    """Holden's mix_directions: slerp between the yaws of two horizontal directions."""
    qx = quat.quat_from_axis_angle(jnp.array([0.0, 1.0, 0.0]), _yaw_of(x))
    qy = quat.quat_from_axis_angle(jnp.array([0.0, 1.0, 0.0]), _yaw_of(y))
    return quat.quat_mul_vec(quat.quat_slerp(qx, qy, a), jnp.array([0.0, 0.0, 1.0]))


def initial_state(spec: ControllerSpec, position=(0.0, 0.0, 0.0), terrain: Heightmap | None = None):
    """Holden's reset: every trajectory point at ``position`` facing +Z, standing, phase 0,
    the pose of Ymean placed at the root."""
    pos = jnp.asarray(position, jnp.float32)
    if terrain is not None:
        pos = pos.at[1].set(terrain.sample(pos[0], pos[2]))
    traj_pos = jnp.tile(pos, (LENGTH, 1))
    traj_dir = jnp.tile(jnp.array([0.0, 0.0, 1.0]), (LENGTH, 1))
    gait = jnp.zeros((LENGTH, 6)).at[:, 0].set(1.0)
    jp = spec.ymean[32:32 + 3 * N_JOINTS].reshape(N_JOINTS, 3) + pos
    return ControllerState(
        traj_pos=traj_pos, traj_dir=traj_dir, traj_gait=gait,
        traj_height=jnp.full((LENGTH,), pos[1]), target_vel=jnp.zeros(3),
        target_dir=jnp.array([0.0, 0.0, 1.0]), strafe=jnp.float32(0.0),
        crouch=jnp.float32(0.0), phase=jnp.float32(0.0), joint_pos=jp,
        joint_vel=jnp.zeros((N_JOINTS, 3)), joint_rot=quat.identity((N_JOINTS,)))


def _network(spec: ControllerSpec, x, ph):
    xn = (x - spec.xmean) / spec.xstd
    if spec.mode == "cubic":
        y = network.pfnn_forward(spec.params, xn[None], ph[None])[0]
    else:
        mode = "cubic" if spec.mode == "holden_cubic" else spec.mode
        y = network.pfnn_forward_at(phase_lib.table_lookup(spec.table, ph, mode), xn)
    return y * spec.ystd + spec.ymean


def step(spec: ControllerSpec, state: ControllerState, control: Control, terrain: Heightmap):
    """One frame of Holden's demo loop. Returns (new state, pose dict with ``gpos`` (J, 3),
    ``grot`` (J, 4), ``contacts`` (4,), ``root_pos`` (3,), ``root_dir`` (3,))."""
    s = state
    # --- targets from the stick (camera frame) ---------------------------------------
    cam = control.camera_dir * jnp.array([1.0, 0.0, 1.0])
    cam = cam / jnp.maximum(jnp.linalg.norm(cam), 1e-8)
    speed = 2.5 + 5.0 * control.run
    vel_new = speed * _rot_y(_yaw_of(cam), jnp.array([control.move[0], 0.0, control.move[1]]))
    target_vel = s.target_vel + spec.velocity_smooth * (vel_new - s.target_vel)
    strafe = s.strafe + spec.strafe_smooth * (control.strafe - s.strafe)
    vnorm = jnp.linalg.norm(target_vel)
    vel_dir = jnp.where(vnorm < 1e-5, s.target_dir, target_vel / jnp.maximum(vnorm, 1e-8))
    dir_new = mix_directions(vel_dir, cam, strafe)
    target_dir = mix_directions(s.target_dir, dir_new, spec.direction_smooth)
    crouch = s.crouch + spec.crouch_smooth * (control.crouch - s.crouch)

    # --- gait at the current point ---------------------------------------------------------
    stand = 1.0 - jnp.clip(vnorm / 0.1, 0.0, 1.0)
    g_stand = jnp.array([1.0, 0, 0, 0, 0, 0]) * stand
    g_crouch = jnp.array([0.0, 0, 0, 1, 0, 0]) * crouch
    g_jog = jnp.array([0.0, 0, 1, 0, 0, 0])
    g_walk = jnp.array([0.0, 1, 0, 0, 0, 0])
    g_target = jnp.where(vnorm < 0.1, g_stand,
                         jnp.where(crouch > 0.1, g_crouch, jnp.where(control.run > 0, g_jog, g_walk)))
    g_now = s.traj_gait[NOW] + spec.gait_smooth * (g_target - s.traj_gait[NOW])
    gait = s.traj_gait.at[NOW].set(g_now)

    # --- future trajectory blend ------------------------------------------------------------
    t = (jnp.arange(NOW + 1, LENGTH) - NOW) / (LENGTH / 2)
    resp = control.responsive > 0.5
    bias_pos = jnp.where(resp, 2.0, 0.5 + 0.5 * strafe)
    bias_dir = jnp.where(resp, 5.0 + (3.0 - 5.0) * strafe, 2.0 + (0.5 - 2.0) * strafe)
    scale_pos = 1.0 - (1.0 - t) ** bias_pos
    scale_dir = 1.0 - (1.0 - t) ** bias_dir
    deltas = s.traj_pos[NOW + 1:] - s.traj_pos[NOW:-1]
    blended = deltas + scale_pos[:, None] * (target_vel - deltas)
    fut_pos = s.traj_pos[NOW] + jnp.cumsum(blended, axis=0)
    fut_dir = jax.vmap(mix_directions, in_axes=(0, None, 0))(s.traj_dir[NOW + 1:], target_dir,
                                                             scale_dir)
    traj_pos = s.traj_pos.at[NOW + 1:].set(fut_pos)
    traj_dir = s.traj_dir.at[NOW + 1:].set(fut_dir)
    gait = gait.at[NOW + 1:].set(jnp.broadcast_to(g_now, (LENGTH - NOW - 1, 6)))

    # --- heights ----------------------------------------------------------------------------
    fut_h = terrain.sample(traj_pos[NOW:, 0], traj_pos[NOW:, 2])
    traj_pos = traj_pos.at[NOW:, 1].set(fut_h)
    root_h = jnp.mean(traj_pos[::10, 1])
    heights = s.traj_height.at[NOW].set(root_h)
    yaw = _yaw_of(traj_dir)
    root_pos = jnp.array([traj_pos[NOW, 0], root_h, traj_pos[NOW, 2]])
    root_yaw = yaw[NOW]

    # --- network input ------------------------------------------------------------------------
    idx = jnp.arange(0, LENGTH, 10)
    lpos = _rot_y(-root_yaw, traj_pos[idx] - root_pos)
    ldir = _rot_y(-root_yaw, traj_dir[idx])
    g = gait[idx].at[:, 5].set(0.0)  # the demo feeds the bump gait as 0
    prev_pos = jnp.array([traj_pos[NOW - 1, 0], heights[NOW - 1], traj_pos[NOW - 1, 2]])
    prev_yaw = yaw[NOW - 1]
    jpos = _rot_y(-prev_yaw, s.joint_pos - prev_pos)
    jvel = _rot_y(-prev_yaw, s.joint_vel)
    side = _rot_y(yaw[idx], jnp.array([WIDTH, 0.0, 0.0]))
    h_r = terrain.sample(traj_pos[idx, 0] + side[:, 0], traj_pos[idx, 2] + side[:, 2]) - root_h
    h_c = traj_pos[idx, 1] - root_h
    h_l = terrain.sample(traj_pos[idx, 0] - side[:, 0], traj_pos[idx, 2] - side[:, 2]) - root_h
    x = jnp.concatenate([lpos[:, 0], lpos[:, 2], ldir[:, 0], ldir[:, 2], g.T.reshape(-1),
                         jpos.reshape(-1), jvel.reshape(-1), h_r, h_c, h_l])
    y = _network(spec, x, s.phase)

    # --- pose ---------------------------------------------------------------------------------
    J3 = 3 * N_JOINTS
    ypos = y[32:32 + J3].reshape(N_JOINTS, 3)
    yvel = y[32 + J3:32 + 2 * J3].reshape(N_JOINTS, 3)
    yrot = y[32 + 2 * J3:32 + 3 * J3].reshape(N_JOINTS, 3)
    pos = _rot_y(root_yaw, ypos) + root_pos
    vel = _rot_y(root_yaw, yvel)
    root_q = quat.quat_from_axis_angle(jnp.array([0.0, 1.0, 0.0]), root_yaw)
    rot = quat.quat_mul(root_q, quat.quat_exp(yrot))
    joint_pos = (s.joint_pos + vel) + spec.joint_smooth * (pos - (s.joint_pos + vel))

    # --- post_render: trajectory and phase update ----------------------------------------------
    traj_pos = jnp.concatenate([traj_pos[1:NOW + 1], traj_pos[NOW:]], 0)
    traj_dir = jnp.concatenate([traj_dir[1:NOW + 1], traj_dir[NOW:]], 0)
    gait = jnp.concatenate([gait[1:NOW + 1], gait[NOW:]], 0)
    heights = jnp.concatenate([heights[1:NOW + 1], heights[NOW:]], 0)
    stand_amount = (1.0 - gait[NOW, 0]) ** 0.25
    update = _rot_y(root_yaw, jnp.array([y[0], 0.0, y[1]]))
    new_now = traj_pos[NOW] + stand_amount * update
    new_dir = _rot_y(stand_amount * -y[2], traj_dir[NOW])
    new_yaw = _yaw_of(new_dir)
    w = NOW // 10
    i = jnp.arange(NOW + 1, LENGTH)
    m = jnp.mod((i - NOW) / 10.0, 1.0)
    k = i // 10 - w
    yx, yz, dx, dz = (y[8 + w * b:] for b in range(4))  # Holden reads one past each block
    fx = (1 - m) * yx[k] + m * yx[k + 1]
    fz = (1 - m) * yz[k] + m * yz[k + 1]
    fdx = (1 - m) * dx[k] + m * dx[k + 1]
    fdz = (1 - m) * dz[k] + m * dz[k + 1]
    zeros = jnp.zeros_like(fx)
    fpos = _rot_y(new_yaw, jnp.stack([fx, zeros, fz], -1)) + new_now
    fdir = _rot_y(new_yaw, jnp.stack([fdx, zeros, fdz], -1))
    fdir = fdir / jnp.maximum(jnp.linalg.norm(fdir, axis=-1, keepdims=True), 1e-8)
    traj_pos = traj_pos.at[NOW].set(new_now).at[NOW + 1:].set(fpos)
    traj_dir = traj_dir.at[NOW].set(new_dir).at[NOW + 1:].set(fdir)
    new_phase = jnp.mod(s.phase + (stand_amount * 0.9 + 0.1) * 2 * jnp.pi * y[3], 2 * jnp.pi)

    new_state = ControllerState(
        traj_pos=traj_pos, traj_dir=traj_dir, traj_gait=gait, traj_height=heights,
        target_vel=target_vel, target_dir=target_dir, strafe=strafe, crouch=crouch,
        phase=new_phase, joint_pos=joint_pos, joint_vel=vel, joint_rot=rot)
    pose = {"gpos": joint_pos, "grot": rot, "contacts": y[4:8], "root_pos": root_pos,
            "root_dir": traj_dir[NOW - 1], "phase": s.phase, "target_vel": target_vel}
    return new_state, pose


def rollout(spec, state, controls: Control, terrain):
    """Scan ``step`` over T frames of controls (leaves with a leading T axis)."""

    def body(st, c):
        st, pose = step(spec, st, c, terrain)
        return st, pose

    return jax.lax.scan(body, state, controls)
