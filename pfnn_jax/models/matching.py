"""Motion matching as a model of the controller (Holden's Motion-Matching, 2018 / 2021,
``controller.cpp`` and ``database.h``): the rows of a database are the animation; every
few frames the row whose features best match the controller's query is searched by
brute force, the animation plays on from it frame by frame, and a jump to another row is
smoothed by inertialization.

The model takes the place of the network in :func:`pfnn_jax.controller.frame.step`: it
reads the same input X the network would (the controller's trajectory and the previous
pose) and returns a row's Y (the pose, the root's motion, the contacts, the phase change
and the clip's own future trajectory), so the stick, the trajectory blend, foot IK and
post_render are the controller's, unchanged.

**Features** (:func:`features`, from an X row; the same function builds the database and
the query): the left and right foot positions and velocities (the rig's heel joints, in
the root frame of the previous frame), the hips' velocity, and the trajectory positions
and directions (x, z, root frame) 20, 40 and 50 frames ahead. Holden samples the
trajectory 20, 40 and 60 frames ahead; this layout's trajectory ends 50 frames ahead.
**Normalisation** as Holden's ``normalize_feature``: each group's offset is its mean,
its scale the mean of its columns' standard deviations divided by the group's weight
(his weights: foot positions 0.75, foot velocities 1, hip velocity 1, trajectory
positions 1, trajectory directions 1.5).

**Search** every ``search_every`` frames (Holden: 0.1 s = 6 frames at 60 fps), when
the clip being played ends, and when the stick's target velocity jumps (more than
``force_threshold`` cm/frame in a frame, at most every other frame): the row of least
squared distance, the clip's next frame kept unless another row is better. As in
Holden's ``motion_matching_search``, rows within ``ignore_end`` frames of their clip's
end and rows within ``ignore_surrounding`` frames of the one playing (in its clip) are
not candidates (both 20). A row other than the one playing next starts a transition.

**Inertialization**: at a transition the difference between the pose that would have
played and the new row's pose (Y's joint positions, velocities and rotation logs, in the
root frame) becomes an offset that decays to zero as a critically damped spring with
half-life ``halflife`` seconds, started at rest (Holden's ``decay_spring_damper_exact``;
he also carries the offset's velocity, which this takes as zero). Rotation offsets are
added to the rotation logs, a small-angle approximation of his quaternion offsets.

Model state (:func:`initial_state`): ``row`` (the row playing, -1 before the first
search), ``since`` (frames since the last search), ``offset`` / ``offset_vel`` (9 J,).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax.base import cond
from pfnn_jax.body.layout import N_TRAJ

FPS = 60.0
AHEAD = (8, 10, 11)  # trajectory samples 20, 40, 50 frames ahead (sample 6 is the current frame)
# (group, weight): Holden's feature weights
GROUPS = (("foot_pos", 0.75), ("foot_vel", 1.0), ("hip_vel", 1.0), ("traj_pos", 1.0), ("traj_dir", 1.5))
DEFAULTS = {"search_every": 6, "halflife": 0.1, "force_threshold": 0.05, "ignore_end": 20,
            "ignore_surrounding": 20}


def feature_columns(rig) -> dict[str, np.ndarray]:
    """X's columns of each feature group of ``rig``'s layout, in :data:`GROUPS` order."""
    lay = rig.layout
    heels = (rig.contact_joints[0], rig.contact_joints[2])
    pos = [lay.x_joint_pos + 3 * j + d for j in heels for d in range(3)]
    vel = [lay.x_joint_vel + 3 * j + d for j in heels for d in range(3)]
    hip = [lay.x_joint_vel + 3 * rig.hips + d for d in range(3)]
    tpos = [b * N_TRAJ + s for s in AHEAD for b in (0, 1)]  # traj_pos_x, traj_pos_z
    tdir = [b * N_TRAJ + s for s in AHEAD for b in (2, 3)]  # traj_dir_x, traj_dir_z
    return {"foot_pos": np.array(pos), "foot_vel": np.array(vel), "hip_vel": np.array(hip),
            "traj_pos": np.array(tpos), "traj_dir": np.array(tdir)}


def feature_index(rig) -> np.ndarray:
    """All feature columns of X, group after group."""
    return np.concatenate(list(feature_columns(rig).values()))


def normalisation(X, rows, rig, chunk: int = 65_536):
    """(offset, scale) per feature column from the rows ``rows`` of X: Holden's
    ``normalize_feature`` (a group's scale: its columns' mean std over its weight)."""
    cols = feature_index(rig)
    n, s, ss = 0, np.zeros(len(cols)), np.zeros(len(cols))
    for a in range(0, len(rows), chunk):
        f = np.asarray(X[np.sort(rows[a:a + chunk])][:, cols], np.float64)
        n, s, ss = n + len(f), s + f.sum(0), ss + (f * f).sum(0)
    mean = s / max(n, 1)
    std = np.sqrt(np.maximum(ss / max(n, 1) - mean * mean, 0.0))
    scale, k = np.zeros(len(cols)), 0
    for (_, weight), c in zip(GROUPS, feature_columns(rig).values(), strict=True):
        g = slice(k, k + len(c))
        scale[g] = max(float(std[g].mean()), 1e-8) / weight
        k += len(c)
    return mean.astype(np.float32), scale.astype(np.float32)


def next_rows(frames, ranges, rows):
    """For each of ``rows`` (sorted row indices of a database), the position in ``rows``
    of the row of the clip's next frame, or -1 (the clip ends, or the next frame is not
    among ``rows``). ``frames``: the database's ``F`` (each row's clip frame); ``ranges``:
    the clips' row ranges."""
    rows = np.asarray(rows)
    frames = np.asarray(frames)
    clip = np.full(len(frames), -1, np.int64)
    for k, (a, b) in enumerate(ranges):
        clip[a:b] = k
    nxt = np.full(len(rows), -1, np.int32)
    cont = (rows[1:] == rows[:-1] + 1) & (clip[rows[1:]] == clip[rows[:-1]]) \
        & (frames[rows[1:]] == frames[rows[:-1]] + 1)
    nxt[:-1][cont] = np.arange(1, len(rows), dtype=np.int32)[cont]
    return nxt


def runs_of(nxt):
    """(segment id, frames to the run's last row) per row, from the next-row table
    ``nxt``: a run is a chain of rows each the next frame of the one before."""
    n = len(nxt)
    starts = np.ones(n, bool)
    starts[nxt[nxt >= 0]] = False
    segment = np.cumsum(starts).astype(np.int32) - 1  # chains are runs of consecutive rows
    idx = np.arange(n)
    last = np.zeros(n, np.int64)
    ends = np.flatnonzero(nxt < 0)
    last[:] = ends[np.searchsorted(ends, idx)]
    return segment, (last - idx).astype(np.int32)


def build(X, Y, rows, frames, ranges, rig, **options) -> dict:
    """The model's parameters from the database rows ``rows`` (X, Y as stored: raw units):
    ``features`` (N, F) normalised and weighted, ``offset`` / ``scale`` (F,), ``Y`` (N,
    y_dim), ``next`` (N,), ``sqnorm`` (N,) the features' squared lengths, ``segment`` /
    ``to_end`` (N,) (:func:`runs_of`), and the options of :data:`DEFAULTS` as scalars."""
    rows = np.sort(np.asarray(rows))
    offset, scale = normalisation(X, rows, rig)
    cols = feature_index(rig)
    feats = np.empty((len(rows), len(cols)), np.float32)
    ys = np.empty((len(rows), Y.shape[1]), np.float32)
    for a in range(0, len(rows), 65_536):
        r = rows[a:a + 65_536]
        feats[a:a + len(r)] = (np.asarray(X[r][:, cols], np.float32) - offset) / scale
        ys[a:a + len(r)] = Y[r]
    opts = {**DEFAULTS, **options}
    unknown = set(opts) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"matching.build: unknown options {sorted(unknown)}; known: {sorted(DEFAULTS)}")
    if int(opts["search_every"]) < 1 or not float(opts["halflife"]) > 0:
        raise ValueError(f"matching.build: search_every >= 1 and halflife > 0, got {opts}")
    nxt = next_rows(frames, ranges, rows)
    segment, to_end = runs_of(nxt)
    return {"features": feats, "sqnorm": np.sum(feats.astype(np.float64) ** 2, -1).astype(np.float32),
            "offset": offset, "scale": scale, "Y": ys, "next": nxt, "segment": segment, "to_end": to_end,
            "ignore_end": np.int32(opts["ignore_end"]),
            "ignore_surrounding": np.int32(opts["ignore_surrounding"]),
            "search_every": np.int32(opts["search_every"]), "halflife": np.float32(opts["halflife"]),
            "force_threshold": np.float32(opts["force_threshold"])}


def check(params, rig, where: str) -> None:
    """The parameters fit ``rig``'s layout, or a ValueError naming ``where``."""
    need = {"features", "sqnorm", "offset", "scale", "Y", "next", "segment", "to_end", "search_every",
            "halflife", "force_threshold", "ignore_end", "ignore_surrounding"}
    missing = sorted(need - set(params))
    if missing:
        raise ValueError(f"{where}: motion matching parameters lack {missing}")
    n_f = len(feature_index(rig))
    n = np.shape(params["features"])[0]
    if np.shape(params["features"]) != (n, n_f) or np.shape(params["Y"]) != (n, rig.layout.y_dim) \
            or np.shape(params["next"]) != (n,) or n == 0:
        raise ValueError(f"{where}: features {np.shape(params['features'])}, Y {np.shape(params['Y'])}, "
                         f"next {np.shape(params['next'])} do not fit rig {rig.name!r} "
                         f"({n_f} features, Y of {rig.layout.y_dim})")


def initial_state(rig) -> dict:
    """Before the first frame: no row playing, no offset."""
    d = 9 * rig.n_joints
    return {"row": jnp.int32(-1), "since": jnp.int32(0), "offset": jnp.zeros(d, jnp.float32),
            "offset_vel": jnp.zeros(d, jnp.float32)}


def query(params, x, rig):
    """(F,) the normalised, weighted features of X row(s) ``x`` (..., x_dim)."""
    return (x[..., feature_index(rig)] - params["offset"]) / params["scale"]


def search(params, q, current=-1):
    """(row, cost) of the database row nearest to the query ``q`` (F,); ``current`` the
    row that would play next (-1: none), kept unless a candidate is strictly better, and
    whose neighbours in its clip are no candidates."""
    f = params["features"]
    # |f - q|^2 = |f|^2 - 2 f.q + |q|^2: one matrix-vector product over the rows
    cost = params["sqnorm"] - 2.0 * (f @ q) + q @ q
    rows = jnp.arange(cost.shape[0])
    c = jnp.maximum(current, 0)
    near = (current >= 0) & (params["segment"] == params["segment"][c]) \
        & (jnp.abs(rows - c) <= params["ignore_surrounding"])
    barred = near | (params["to_end"] < params["ignore_end"])
    masked = jnp.where(barred, jnp.inf, cost)
    row = jnp.argmin(masked)
    keep = (current >= 0) & ~(masked[row] < cost[c])
    row = jnp.where(keep, c, row)
    return row.astype(jnp.int32), jnp.where(keep, cost[c], masked[row])


def nearest_rows(params, q, block: int = 64):
    """(B,) the nearest database row of each query ``q`` (B, F), searched ``block``
    queries at a time (a block's costs are rows x block floats)."""
    f, ff = params["features"], params["sqnorm"]
    n = q.shape[0]
    pad = (-n) % block
    qb = jnp.pad(q, ((0, pad), (0, 0))).reshape(-1, block, q.shape[1])
    rows = jax.lax.map(lambda b: jnp.argmin(ff[:, None] - 2.0 * (f @ b.T), axis=0), qb)
    return rows.reshape(-1)[:n].astype(jnp.int32)


def predict(params, x, rig, block: int = 64):
    """(B, y_dim) the Y of the nearest row to each X row of ``x`` (B, x_dim): the model's
    one-step prediction (a search every frame, no transition offset)."""
    return params["Y"][nearest_rows(params, query(params, x, rig), block)]


def decay(x, v, halflife, dt=1.0 / FPS):
    """Holden's ``decay_spring_damper_exact``: a critically damped spring's offset ``x``
    and its velocity ``v`` after ``dt`` seconds, decaying to 0 with half-life ``halflife``."""
    y = 2.0 * np.log(2.0) / halflife  # halflife_to_damping(h) / 2 = (4 ln 2 / h) / 2
    j1 = v + x * y
    e = jnp.exp(-y * dt)
    return e * (x + j1 * dt), e * (v - j1 * y * dt)


def output(params, x, state, rig, force=False):
    """(Y (y_dim,) raw, new state) for the controller's input ``x`` (x_dim,): the row that
    plays this frame, its pose plus the decaying transition offset. ``force``: search
    this frame (the stick's target jumped)."""
    lay = rig.layout
    row = state["row"]
    playing = row >= 0
    candidate = jnp.where(playing, params["next"][jnp.maximum(row, 0)], -1)
    due = (state["since"] + 1 >= params["search_every"]) | (force & (state["since"] >= 1))
    do_search = (candidate < 0) | due
    # (a cond that still skips the search when vmapped: the characters of a scene search
    # on their own frames, and a batch runs the search only where one of them does)
    best, _ = cond.cond(do_search, lambda p, xx, c: search(p, query(p, xx, rig), c),
                        lambda p, xx, c: (c.astype(jnp.int32), jnp.float32(0.0)), params, x, candidate)
    jump = playing & (best != candidate)
    pose = slice(lay.y_joint_pos, lay.y_dim)
    # the pose that would have played: the next row's, or at a clip's end the last row's
    would = params["Y"][jnp.where(candidate >= 0, candidate, jnp.maximum(row, 0))][pose]
    new = params["Y"][best]
    offset = jnp.where(jump, state["offset"] + would - new[pose], state["offset"])
    offset_vel = state["offset_vel"]
    offset, offset_vel = decay(offset, offset_vel, params["halflife"])
    y = new.at[pose].add(offset)
    since = jnp.where(do_search, 0, state["since"] + 1).astype(jnp.int32)
    return y, {"row": best, "since": since, "offset": offset, "offset_vel": offset_vel}


def memory_bytes(params) -> int:
    """Bytes the model keeps: the feature database, the poses and the next-row table."""
    return int(sum(np.asarray(v).nbytes for v in jax.tree_util.tree_leaves(params)))
