"""Holden's PFNN features: a 60 fps clip to per-frame inputs X and outputs Y.

Reproduces ``process_data`` of Holden's ``generate_database.py`` (see
../shared/docs/pfnn-reference.md sections 1.2 to 1.5) for any skeleton of J joints:

X (120 + 6 J + 36):  trajectory positions x (12), z (12), directions x (12), z (12) at
  frames i-60, i-50, ..., i+50 in the root frame of i; 6 gaits x 12; joint positions
  (3 J) and velocities (3 J) of frame i-1 in the root frame of i-1; terrain heights at
  the 3 probes (r, centre, l) x 12.
Y (32 + 9 J):  root velocity x, z and angular velocity (frame i -> i+1), phase change,
  4 foot contacts (left heel, left toe, right heel, right toe), future trajectory
  positions x (6), z (6), directions x (6), z (6) at i+1, i+11, ..., i+51 in the root
  frame of i+1; joint positions, velocities (frame i) and root-space rotation logs.

Joint heights (y) and terrain heights are made relative to ``hmean`` per cycle by
:func:`apply_heights`. Units: centimetres, per 60 fps frame, radians.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from scipy.ndimage import gaussian_filter1d

from data_tools.bvh import _bucket as bvh_bucket
from pfnn_jax import quat
from pfnn_jax.skeleton import fk

WINDOW = 60  # frames either side (60 fps)
STEP = 10  # trajectory sample spacing
N_TRAJ = 2 * WINDOW // STEP  # 12
N_FUT = WINDOW // STEP  # 6
N_GAITS = 6
TERRAIN_WIDTH = 25.0  # cm, the side probes
VELFACTOR = 0.02  # squared cm/frame: contact threshold (Holden's velfactor)
FACING_SIGMA = 20.0  # frames: Gaussian filter of the forward direction
HEEL_HEIGHT, TOE_HEIGHT = 5.0, 4.0


def x_dim(n_joints):
    return N_TRAJ * 10 + 6 * n_joints + 3 * N_TRAJ


def y_dim(n_joints):
    return 32 + 9 * n_joints


def x_blocks(n_joints):
    """Named (start, stop) slices of X."""
    j3 = 3 * n_joints
    o = N_TRAJ * 10
    return {"traj_pos_x": (0, 12), "traj_pos_z": (12, 24), "traj_dir_x": (24, 36),
            "traj_dir_z": (36, 48), "gaits": (48, 120), "joint_pos": (o, o + j3),
            "joint_vel": (o + j3, o + 2 * j3), "terrain": (o + 2 * j3, o + 2 * j3 + 36)}


def y_blocks(n_joints):
    """Named (start, stop) slices of Y."""
    j3 = 3 * n_joints
    return {"root_vel": (0, 2), "root_angvel": (2, 3), "dphase": (3, 4), "contacts": (4, 8),
            "future_pos": (8, 20), "future_dir": (20, 32), "joint_pos": (32, 32 + j3),
            "joint_vel": (32 + j3, 32 + 2 * j3), "joint_rot": (32 + 2 * j3, 32 + 3 * j3)}


@functools.partial(jax.jit, static_argnums=(2,))
def _global(lrot, lpos, parents):
    return fk(lrot, lpos, parents)


@jax.jit
def _root_space_logs(yaw, grot):
    """log(abs(R_yaw * grot)) with R_yaw the rotation by ``yaw`` about +Y."""
    q = quat.quat_from_axis_angle(jnp.array([0.0, 1.0, 0.0]), yaw)
    return quat.quat_log(quat.quat_mul(q[:, None], grot))


def global_pose(lrot, lpos, parents):
    """FK of a (T, J) clip through one jitted call (T padded to a bucket to reuse compiles)."""
    t = lrot.shape[0]
    pad = bvh_bucket(t)
    lr = np.zeros((pad, *lrot.shape[1:]), np.float32)
    lr[..., 0] = 1.0
    lr[:t] = lrot
    lp = np.zeros((pad, *lpos.shape[1:]), np.float32)
    lp[:t] = lpos
    grot, gpos = _global(jnp.asarray(lr), jnp.asarray(lp), tuple(parents))
    return np.asarray(grot)[:t], np.asarray(gpos, np.float64)[:t]


def rotate_yaw(v, yaw):
    """Rotate vectors (..., 3) by ``yaw`` radians about +Y (yaw broadcasts over (...))."""
    c, s = np.cos(yaw), np.sin(yaw)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([c * x + s * z, y, -s * x + c * z], axis=-1)


@dataclasses.dataclass
class ClipFrames:
    """Per-frame quantities of one 60 fps clip (T frames, J joints), Holden's names."""

    gpos: np.ndarray  # (T, J, 3) world positions, cm
    forward: np.ndarray  # (T, 3) smoothed facing direction (unit, horizontal)
    yaw: np.ndarray  # (T,) rotation about +Y taking ``forward`` onto +Z (root_rotation)
    local_pos: np.ndarray  # (T-1, J, 3) x,z relative to hips, root frame; y = world height
    local_vel: np.ndarray  # (T-1, J, 3) gpos[t+1] - gpos[t] in the root frame of t
    local_rot: np.ndarray  # (T-1, J, 3) log of the root-space global rotations
    root_vel: np.ndarray  # (T-1, 3) hips displacement t -> t+1 in the root frame of t
    root_rvel: np.ndarray  # (T-1,) yaw of R_{t+1} R_t^-1, radians/frame
    contacts: np.ndarray  # (T-1, 4) left heel, left toe, right heel, right toe


def clip_frames(lrot, lpos, parents, idx) -> ClipFrames:
    """Holden's ``process_data`` up to the windows, for any skeleton (``idx`` from
    :meth:`data_tools.profile.Profile.indices`)."""
    grot, gpos = global_pose(lrot, lpos, parents)
    hips = idx["hips"]
    sl, sr = idx["shoulders"]
    hl, hr = idx["up_legs"]
    across = (gpos[:, sl] - gpos[:, sr]) + (gpos[:, hl] - gpos[:, hr])
    across = across / np.maximum(np.linalg.norm(across, axis=-1, keepdims=True), 1e-8)
    forward = np.cross(across, np.array([[0.0, 1.0, 0.0]]))
    forward = gaussian_filter1d(forward, FACING_SIGMA, axis=0, mode="nearest")
    forward = forward / np.maximum(np.linalg.norm(forward, axis=-1, keepdims=True), 1e-8)
    # root_rotation = between(forward, +Z): a yaw of -atan2(fx, fz)
    yaw = -np.arctan2(forward[:, 0], forward[:, 2])

    rel = gpos.copy()
    rel[:, :, 0] -= gpos[:, hips : hips + 1, 0]
    rel[:, :, 2] -= gpos[:, hips : hips + 1, 2]
    local_pos = rotate_yaw(rel[:-1], yaw[:-1, None])
    local_vel = rotate_yaw(gpos[1:] - gpos[:-1], yaw[:-1, None])
    local_rot = np.asarray(_root_space_logs(jnp.asarray(yaw[:-1], jnp.float32),
                                            jnp.asarray(grot[:-1])), np.float64)
    root_vel = rotate_yaw(gpos[1:, hips] - gpos[:-1, hips], yaw[:-1])
    # Pivots.from_quaternions(R_{t+1} * -R_t): the yaw difference, wrapped to (-pi, pi]
    d = yaw[1:] - yaw[:-1]
    root_rvel = np.arctan2(np.sin(d), np.cos(d))
    feet = idx["feet"]
    sq = np.sum((gpos[1:, feet] - gpos[:-1, feet]) ** 2, axis=-1)
    contacts = (sq < VELFACTOR).astype(np.float64)
    return ClipFrames(gpos=gpos, forward=forward, yaw=yaw, local_pos=local_pos,
                      local_vel=local_vel, local_rot=local_rot, root_vel=root_vel,
                      root_rvel=root_rvel, contacts=contacts)


def windows(cf: ClipFrames, phase, gait, hips: int):
    """X (without terrain) and Y rows for frames i in [60, T - 61), Holden's loop.

    phase (T,) in cycles [0, 1); gait (T, 6). Returns (frames (N,), P (N,), X (N, 120 +
    6 J), Y (N, 32 + 9 J)); joint heights are absolute (see :func:`apply_heights`).
    """
    t = cf.gpos.shape[0]
    dphase = phase[1:] - phase[:-1]
    wrap = dphase < 0
    dphase[wrap] = (1.0 - phase[:-1] + phase[1:])[wrap]
    frames = np.arange(WINDOW, t - WINDOW - 1)
    if len(frames) == 0:
        return frames, np.zeros(0), None, None
    past = frames[:, None] + np.arange(-WINDOW, WINDOW, STEP)[None]  # (N, 12)
    fut = frames[:, None] + 1 + np.arange(0, WINDOW, STEP)[None]  # (N, 6)
    hp = cf.gpos[:, hips]
    yaw_i = cf.yaw[frames][:, None]
    yaw_n = cf.yaw[frames + 1][:, None]
    rootposs = rotate_yaw(hp[past] - hp[frames][:, None], yaw_i)
    rootdirs = rotate_yaw(cf.forward[past], yaw_i)
    rootgait = gait[past]  # (N, 12, 6)
    posn = rotate_yaw(hp[fut] - hp[frames + 1][:, None], yaw_n)
    dirn = rotate_yaw(cf.forward[fut], yaw_n)
    n = len(frames)
    X = np.concatenate([
        rootposs[..., 0], rootposs[..., 2], rootdirs[..., 0], rootdirs[..., 2],
        *[rootgait[..., g] for g in range(N_GAITS)],
        cf.local_pos[frames - 1].reshape(n, -1), cf.local_vel[frames - 1].reshape(n, -1),
    ], axis=1)
    Y = np.concatenate([
        cf.root_vel[frames][:, [0, 2]], cf.root_rvel[frames][:, None], dphase[frames][:, None],
        cf.contacts[frames],
        posn[..., 0], posn[..., 2], dirn[..., 0], dirn[..., 2],
        cf.local_pos[frames].reshape(n, -1), cf.local_vel[frames].reshape(n, -1),
        cf.local_rot[frames].reshape(n, -1),
    ], axis=1)
    return frames, phase[frames], X, Y


def apply_heights(X, Y, heights, hmean, n_joints):
    """Holden's per-cycle height alignment: joint y in X and Y minus ``hmean`` and the 36
    terrain heights (r, centre, l; 12 each) minus ``hmean`` appended to X.

    X (N, 120 + 6J), Y (N, 32 + 9J), heights (N, 36), hmean (N,) -> (X (N, 156 + 6J), Y).
    """
    X = X.copy()
    Y = Y.copy()
    xo = N_TRAJ * 10
    X[:, xo + 1 : xo + 3 * n_joints : 3] -= hmean[:, None]
    Y[:, 33 : 32 + 3 * n_joints : 3] -= hmean[:, None]
    return np.concatenate([X, heights - hmean[:, None]], axis=1), Y


def probe_points(cf: ClipFrames, frames, hips: int):
    """World x,z of the 3 terrain probes (r, centre, l) at the 12 trajectory samples.

    The side probes sit at +-25 cm along the root frame's x axis of each sample
    (Holden's "r" is local +x). Returns (N, 3, 12, 2).
    """
    past = frames[:, None] + np.arange(-WINDOW, WINDOW, STEP)[None]
    centre = cf.gpos[past, hips][..., [0, 2]]
    side = rotate_yaw(np.broadcast_to(np.array([TERRAIN_WIDTH, 0.0, 0.0]), past.shape + (3,)),
                      -cf.yaw[past])[..., [0, 2]]
    return np.stack([centre + side, centre, centre - side], axis=1)
