"""Holden's PFNN features: a 60 fps clip to per-frame inputs X and outputs Y.

Reproduces ``process_data`` of Holden's ``generate_database.py`` (see
../shared/docs/pfnn-reference.md sections 1.2 to 1.5) for any skeleton of J joints; the
X / Y layout is :class:`pfnn_jax.body.layout.Layout` (the one definition).

Joint heights (y) and terrain heights are made relative to ``hmean`` per cycle by
:func:`apply_heights`. Units: centimetres, per 60 fps frame, radians.

Extended windows (an option of the database builder; Holden has none): a frame whose
trajectory window (60 frames either side) reaches past an end of the clip gets its
window from the root trajectory extended at the clip's end velocity (the mean hips
velocity over the last ``EXTEND_FIT`` frames), the facing and the gait held; such rows
are marked (:func:`windows` returns the mask). Short takes (most of Bandai's and
100STYLE's clips) then give rows for every complete cycle.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from scipy.ndimage import gaussian_filter1d

from pfnn_jax.body.layout import N_GAITS, STEP, WINDOW, Layout
from pfnn_jax.body.skeleton import fk
from pfnn_jax.geometry import quat
from pfnn_jax.geometry.vec import rotate_yaw, unit
from pfnn_jax.io.bvh import bucket as bvh_bucket

TERRAIN_WIDTH = 25.0  # cm, the side probes
VELFACTOR = 0.02  # squared cm/frame: contact threshold (Holden's velfactor)
FACING_SIGMA = 20.0  # frames: Gaussian filter of the forward direction
HEEL_HEIGHT, TOE_HEIGHT = 5.0, 4.0  # Holden's foot-down offsets of the flat terrain fit
EXTEND_FIT = 10  # frames at each end whose mean velocity extends the root trajectory


@functools.partial(jax.jit, static_argnums=(2,))
def _global(lrot, lpos, parents):
    return fk(lrot, lpos, parents)


@jax.jit
def _root_space_logs(yaw, grot):
    """log(abs(R_yaw * grot)) with R_yaw the rotation by ``yaw`` about +Y."""
    q = quat.quat_from_axis_angle(jnp.array([0.0, 1.0, 0.0]), yaw)
    return quat.quat_log(quat.quat_mul(q[:, None], grot))


def root_space_logs(yaw, grot):
    """(T, J, 3) float64 logs of the root-space global rotations (T padded to a bucket,
    as :func:`global_pose`, so clips of many lengths share a few compiles)."""
    t = yaw.shape[0]
    pad = bvh_bucket(t)
    y = np.zeros(pad, np.float32)
    y[:t] = yaw
    g = np.zeros((pad, *grot.shape[1:]), np.float32)
    g[..., 0] = 1.0
    g[:t] = grot
    return np.asarray(_root_space_logs(jnp.asarray(y), jnp.asarray(g)), np.float64)[:t]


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


def clip_frames(lrot, lpos, parents, idx, contact_speed: float = VELFACTOR ** 0.5) -> ClipFrames:
    """Holden's ``process_data`` up to the windows, for any skeleton (``idx`` from
    :meth:`data_tools.profile.Profile.indices`)."""
    grot, gpos = global_pose(lrot, lpos, parents)
    hips = idx["hips"]
    sl, sr = idx["shoulders"]
    hl, hr = idx["up_legs"]
    across = (gpos[:, sl] - gpos[:, sr]) + (gpos[:, hl] - gpos[:, hr])
    across = unit(across)
    forward = np.cross(across, np.array([[0.0, 1.0, 0.0]]))
    forward = gaussian_filter1d(forward, FACING_SIGMA, axis=0, mode="nearest")
    forward = unit(forward)
    # root_rotation = between(forward, +Z): a yaw of -atan2(fx, fz)
    yaw = -np.arctan2(forward[:, 0], forward[:, 2])

    rel = gpos.copy()
    rel[:, :, 0] -= gpos[:, hips : hips + 1, 0]
    rel[:, :, 2] -= gpos[:, hips : hips + 1, 2]
    local_pos = rotate_yaw(yaw[:-1, None], rel[:-1])
    local_vel = rotate_yaw(yaw[:-1, None], gpos[1:] - gpos[:-1])
    local_rot = root_space_logs(yaw[:-1], grot[:-1])
    root_vel = rotate_yaw(yaw[:-1], gpos[1:, hips] - gpos[:-1, hips])
    # Pivots.from_quaternions(R_{t+1} * -R_t): the yaw difference, wrapped to (-pi, pi]
    d = yaw[1:] - yaw[:-1]
    root_rvel = np.arctan2(np.sin(d), np.cos(d))
    feet = idx["feet"]
    sq = np.sum((gpos[1:, feet] - gpos[:-1, feet]) ** 2, axis=-1)
    threshold = VELFACTOR if contact_speed == VELFACTOR ** 0.5 else contact_speed ** 2
    contacts = (sq < threshold).astype(np.float64)
    return ClipFrames(gpos=gpos, forward=forward, yaw=yaw, local_pos=local_pos,
                      local_vel=local_vel, local_rot=local_rot, root_vel=root_vel,
                      root_rvel=root_rvel, contacts=contacts)


EXTEND_STYLES = ("velocity", "rest")


def extended_trajectory(cf: ClipFrames, hips: int, pad: int, style: str = "velocity"):
    """Hips positions (T + 2 pad, 3), facing directions and yaws of the clip with ``pad``
    frames added at each end. ``velocity``: the hips move on at the mean velocity of the
    clip's first / last ``EXTEND_FIT`` frames (horizontally; the height held); ``rest``:
    the hips stand still before the first and after the last frame (a synthetic start and
    stop, for data that records none). The facing is held."""
    hp, t = cf.gpos[:, hips], cf.gpos.shape[0]
    k = min(EXTEND_FIT, t - 1)
    flat = np.array([1.0, 0.0, 1.0]) * (style == "velocity")
    v0 = (hp[k] - hp[0]) / max(k, 1) * flat
    v1 = (hp[-1] - hp[-1 - k]) / max(k, 1) * flat
    steps = np.arange(1, pad + 1)[:, None]
    head = hp[0] - steps[::-1] * v0
    tail = hp[-1] + steps * v1
    fwd = np.concatenate([np.repeat(cf.forward[:1], pad, 0), cf.forward,
                          np.repeat(cf.forward[-1:], pad, 0)])
    yaw = np.concatenate([np.full(pad, cf.yaw[0]), cf.yaw, np.full(pad, cf.yaw[-1])])
    return np.concatenate([head, hp, tail]), fwd, yaw


def window_frames(t: int, extend: bool):
    """Frames that get a row: Holden's [60, T - 61), or every frame with a previous and a
    next one, [1, T - 1), with extended windows."""
    return np.arange(1, t - 1) if extend else np.arange(WINDOW, t - WINDOW - 1)


def windows(cf: ClipFrames, phase, gait, hips: int, extend: bool = False, style: str = "velocity"):
    """X (without terrain) and Y rows, Holden's loop (see :class:`pfnn_jax.body.layout.Layout`).

    phase (T,) in cycles [0, 1); gait (T, 6). Returns (frames (N,), P (N,), X (N, 120 +
    6 J), Y (N, 32 + 9 J), extended (N,) bool: the window reaches past an end of the
    clip); joint heights are absolute (see :func:`apply_heights`). Without ``extend`` the
    frames are Holden's and no row is extended; ``style`` is that of
    :func:`extended_trajectory` (``rest`` also gives the padding the stand gait).
    """
    t = cf.gpos.shape[0]
    dphase = phase[1:] - phase[:-1]
    wrap = dphase < 0
    dphase[wrap] = (1.0 - phase[:-1] + phase[1:])[wrap]
    frames = window_frames(t, extend)
    if len(frames) == 0:
        return frames, np.zeros(0), None, None, np.zeros(0, bool)
    pad = WINDOW + 1
    hp, fwd, yaw = extended_trajectory(cf, hips, pad, style)
    g0, g1 = gait[:1], gait[-1:]
    if style == "rest":
        g0 = g1 = np.eye(N_GAITS)[:1]
    gx = np.concatenate([np.repeat(g0, pad, 0), gait, np.repeat(g1, pad, 0)])
    e = frames + pad  # indices into the extended arrays
    past = e[:, None] + np.arange(-WINDOW, WINDOW, STEP)[None]  # (N, 12)
    fut = e[:, None] + 1 + np.arange(0, WINDOW, STEP)[None]  # (N, 6)
    extended = (frames - WINDOW < 0) | (frames + WINDOW + 1 > t - 1)
    yaw_i = yaw[e][:, None]
    yaw_n = yaw[e + 1][:, None]
    rootposs = rotate_yaw(yaw_i, hp[past] - hp[e][:, None])
    rootdirs = rotate_yaw(yaw_i, fwd[past])
    rootgait = gx[past]  # (N, 12, 6)
    posn = rotate_yaw(yaw_n, hp[fut] - hp[e + 1][:, None])
    dirn = rotate_yaw(yaw_n, fwd[fut])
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
    return frames, phase[frames], X, Y, extended


def apply_heights(X, Y, heights, hmean, layout: Layout):
    """Holden's per-cycle height alignment: joint y in X and Y minus ``hmean`` and the 36
    terrain heights (r, centre, l; 12 each) minus ``hmean`` appended to X.

    X (N, 120 + 6J), Y (N, 32 + 9J), heights (N, 36), hmean (N,) -> (X (N, 156 + 6J), Y).
    """
    X = X.copy()
    Y = Y.copy()
    xo, yo, j3 = layout.x_joint_pos, layout.y_joint_pos, 3 * layout.n_joints
    X[:, xo + 1 : xo + j3 : 3] -= hmean[:, None]
    Y[:, yo + 1 : yo + j3 : 3] -= hmean[:, None]
    return np.concatenate([X, heights - hmean[:, None]], axis=1), Y


def probe_points(cf: ClipFrames, frames, hips: int, style: str = "velocity"):
    """World x,z of the 3 terrain probes (r, centre, l) at the 12 trajectory samples
    (of the extended trajectory where a window reaches past the clip).

    The side probes sit at +-25 cm along the root frame's x axis of each sample
    (Holden's "r" is local +x). Returns (N, 3, 12, 2).
    """
    pad = WINDOW + 1
    hp, _, yaw = extended_trajectory(cf, hips, pad, style)
    past = frames[:, None] + pad + np.arange(-WINDOW, WINDOW, STEP)[None]
    centre = hp[past][..., [0, 2]]
    side = rotate_yaw(-yaw[past],
                      np.broadcast_to(np.array([TERRAIN_WIDTH, 0.0, 0.0]), past.shape + (3,)))[..., [0, 2]]
    return np.stack([centre + side, centre, centre - side], axis=1)
