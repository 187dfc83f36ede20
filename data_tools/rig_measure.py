"""A rig's proportions measured from its database rows (offline, by ``build_database``):
stance heights, foot length, hips height, the stick's walk and jog speeds, the joints'
mean frames."""

from __future__ import annotations

import numpy as np

from pfnn_jax.body.rig import Rig
from pfnn_jax.geometry import quat


def measure(rig: Rig, X, Y, *, S=None, max_rows: int = 200_000, seed: int = 0) -> Rig:
    """The rig with its proportions measured from database rows (heights relative to the
    cycle's ground, as the database stores them): stance heights = median heel / toe
    height while in contact; foot length = median heel-toe distance; hips height = median;
    walk / jog speeds = median root speed over rows whose current gait is walk / jog
    (without 100 walk rows, over the rows that move; without those, the rig's own; the
    jog speed falls back to 3x walk without jog rows); frames = the normalised mean
    of each joint's root-space rotation. With ``S`` (each row's style index, for a rig with
    styles), each style's walk and jog speeds the same way over that style's rows."""
    lay = rig.layout
    n = X.shape[0]
    rows = np.sort(np.random.default_rng(seed).choice(n, min(n, max_rows), replace=False))
    x = np.asarray(X[rows], np.float64)
    y = np.asarray(Y[rows], np.float64)
    J = rig.n_joints
    pos = y[:, lay.y_joint_pos : lay.y_joint_pos + 3 * J].reshape(-1, J, 3)
    c = y[:, lay.y_contacts : lay.y_contacts + 4] > 0.5
    cj = rig.contact_joints
    h = pos[:, cj, 1]
    heel = np.concatenate([h[c[:, 0], 0], h[c[:, 2], 2]])
    toe = np.concatenate([h[c[:, 1], 1], h[c[:, 3], 3]])
    foot = np.linalg.norm(pos[:, [cj[0], cj[2]]] - pos[:, [cj[1], cj[3]]], axis=-1)
    speed = np.linalg.norm(y[:, lay.y_root_vel : lay.y_root_vel + 2], axis=-1)
    walk = x[:, lay.x_gait(1)] > 0.5
    jog = x[:, lay.x_gait(2)] > 0.5
    walk_speed, jog_speed = _speeds(speed, walk, jog, rig.walk_speed, min_rows=100)
    style_speeds = None
    if S is not None and rig.styles:
        s = np.asarray(S)[rows]
        style_speeds = tuple(
            tuple(round(v, 4) for v in _speeds(speed[s == k], walk[s == k], jog[s == k], walk_speed,
                                               min_rows=20, jog_fallback=jog_speed / walk_speed))
            for k in range(len(rig.styles)))
    logs = y[:, lay.y_joint_rot : lay.y_joint_rot + 3 * J].reshape(-1, J, 3).mean(0)
    q = np.asarray(quat.quat_exp(np.asarray(logs, np.float32)))
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    r = lambda v, d: round(float(v), d)
    return rig.replace(
        heel_stance=r(np.median(heel), 3) if heel.size else rig.heel_stance,
        toe_stance=r(np.median(toe), 3) if toe.size else rig.toe_stance,
        foot_length=r(np.median(foot), 3),
        hip_height=r(np.median(pos[:, 0, 1]), 3),
        walk_speed=r(walk_speed, 4),
        jog_speed=r(jog_speed, 4),
        frames=tuple(tuple(r(v, 6) for v in qq) for qq in q),
        style_speeds=style_speeds,
    )


def _speeds(speed, walk, jog, walk_default, *, min_rows, jog_fallback=3.0):
    """(walk, jog) speed: medians over the walk and jog rows (the moving rows without walk
    rows; ``walk_default`` without either; ``jog_fallback`` x walk without jog rows), the
    jog at least 1.2x the walk."""
    moving = speed > 0.1  # cm/frame
    if walk.sum() > min_rows:
        walk_speed = float(np.median(speed[walk]))
    elif moving.sum() > min_rows:
        walk_speed = float(np.median(speed[moving]))
    else:  # rows that hardly move (a standing clip): keep the rig's own speed
        walk_speed = walk_default
    jog_speed = float(np.median(speed[jog])) if jog.sum() > min_rows else jog_fallback * walk_speed
    return walk_speed, max(jog_speed, walk_speed * 1.2)
