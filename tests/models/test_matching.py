"""Motion matching (:mod:`pfnn_jax.models.matching`) against independent numpy references:
the features' columns and Holden's normalisation, the clip's next rows, the brute-force
search, the spring decay's closed form, and the frame-by-frame playing, searching and
inertialized transitions; then driven by the controller on the embedded dataset."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax.body.layout import N_TRAJ
from pfnn_jax.models import matching


@pytest.fixture(scope="module")
def rig():
    from pfnn_jax.body.rig import CMU31

    return CMU31


def _rows(rig, n, seed=0):
    rng = np.random.default_rng(seed)
    lay = rig.layout
    X = rng.normal(size=(n, lay.x_dim)).astype(np.float32) * rng.uniform(0.5, 3, lay.x_dim).astype(np.float32)
    Y = rng.normal(size=(n, lay.y_dim)).astype(np.float32)
    return X, Y


def test_feature_columns_name_the_feet_hips_and_future_trajectory(rig):
    lay = rig.layout
    cols = matching.feature_columns(rig)
    lh, rh = rig.contact_joints[0], rig.contact_joints[2]
    assert cols["foot_pos"].tolist() == [lay.x_joint_pos + 3 * lh + d for d in range(3)] + \
        [lay.x_joint_pos + 3 * rh + d for d in range(3)]
    assert cols["hip_vel"].tolist() == [lay.x_joint_vel + 3 * rig.hips + d for d in range(3)]
    # trajectory x / z positions, then directions, 20, 40 and 50 frames ahead (samples 8, 10, 11)
    assert cols["traj_pos"].tolist() == [8, N_TRAJ + 8, 10, N_TRAJ + 10, 11, N_TRAJ + 11]
    assert cols["traj_dir"].tolist() == [2 * N_TRAJ + 8, 3 * N_TRAJ + 8, 2 * N_TRAJ + 10, 3 * N_TRAJ + 10,
                                         2 * N_TRAJ + 11, 3 * N_TRAJ + 11]
    assert len(matching.feature_index(rig)) == 27


def test_normalisation_is_holdens_group_std_over_weight(rig):
    X, _ = _rows(rig, 500)
    rows = np.arange(0, 500, 2)
    offset, scale = matching.normalisation(X, rows, rig, chunk=37)
    f = X[rows][:, matching.feature_index(rig)].astype(np.float64)
    np.testing.assert_allclose(offset, f.mean(0), rtol=1e-5, atol=1e-5)
    k = 0
    for (_, w), c in zip(matching.GROUPS, matching.feature_columns(rig).values(), strict=True):
        g = f[:, k:k + len(c)]
        np.testing.assert_allclose(scale[k:k + len(c)], g.std(0).mean() / w, rtol=1e-4)
        k += len(c)


def test_next_rows_follow_a_clips_consecutive_frames_among_the_rows():
    frames = np.array([5, 6, 7, 5, 6, 7, 8, 0, 1, 2])
    ranges = [(0, 7), (7, 10)]  # clip 0 holds two passes over its frames; clip 1 starts at 0
    rows = np.array([0, 1, 2, 3, 4, 6, 7, 8, 9])  # row 5 left out
    nxt = matching.next_rows(frames, ranges, rows)
    # 0->1, 1->2, 2 ends (frame 7 -> 5), 3->4, 4: row 5 missing, 6: the clip ends, 7->8, 8->9, 9 ends
    assert nxt.tolist() == [1, 2, -1, 4, -1, -1, 7, 8, -1]


def test_search_is_the_brute_force_nearest_row(rig):
    X, Y = _rows(rig, 400, seed=1)
    frames = np.arange(400)
    params = matching.build(X, Y, np.arange(400), frames, [(0, 400)], rig, ignore_end=0)
    p = jax.tree_util.tree_map(jnp.asarray, params)
    # a database row's own X finds that row, at cost ~0
    row, cost = matching.search(p, matching.query(p, jnp.asarray(X[123]), rig))
    assert int(row) == 123 and abs(float(cost)) < 1e-3
    q = np.random.default_rng(2).normal(size=(50, X.shape[1])).astype(np.float32) * 2
    f = params["features"].astype(np.float64)
    qf = (q[:, matching.feature_index(rig)] - params["offset"]) / params["scale"]
    want = np.argmin(((f[None] - qf[:, None]) ** 2).sum(-1), 1)
    got = [int(matching.search(p, jnp.asarray(v))[0]) for v in qf.astype(np.float32)]
    assert got == want.tolist()
    near = matching.nearest_rows(p, jnp.asarray(qf, jnp.float32), block=16)
    assert np.asarray(near).tolist() == want.tolist()
    np.testing.assert_array_equal(np.asarray(matching.predict(p, jnp.asarray(q), rig)), Y[want])


def test_decay_is_the_critically_damped_closed_form():
    h = 0.1
    y = 2 * np.log(2) / h
    x0 = np.array([1.0, -3.0])
    x, v = jnp.asarray(x0), jnp.zeros(2)
    for _ in range(30):
        x, v = matching.decay(x, v, h)
    t = 30 / 60
    np.testing.assert_allclose(x, x0 * (1 + y * t) * np.exp(-y * t), rtol=1e-5)
    np.testing.assert_allclose(v, -x0 * y * y * t * np.exp(-y * t), rtol=1e-4)
    # n small steps are one step of the summed time
    x1, v1 = matching.decay(jnp.asarray(x0), jnp.zeros(2), h, dt=t)
    np.testing.assert_allclose(x, x1, rtol=1e-5)
    np.testing.assert_allclose(v, v1, rtol=1e-4, atol=1e-6)


def test_output_plays_the_clip_searches_every_n_frames_and_inertializes(rig):
    X, Y = _rows(rig, 60, seed=3)
    frames = np.concatenate([np.arange(30), np.arange(30)])
    params = matching.build(X, Y, np.arange(60), frames, [(0, 30), (30, 60)], rig, search_every=4,
                            ignore_end=0, ignore_surrounding=0)
    p = jax.tree_util.tree_map(jnp.asarray, params)
    lay = rig.layout
    pose = slice(lay.y_joint_pos, lay.y_dim)
    out = jax.jit(lambda x, s, force: matching.output(p, x, s, rig, force=force))
    s = matching.initial_state(rig)
    y, s = out(jnp.asarray(X[10]), s, False)  # no row yet: searched, no transition offset
    assert int(s["row"]) == 10 and int(s["since"]) == 0
    np.testing.assert_allclose(y, Y[10], atol=1e-6)
    for k in (11, 12, 13):  # plays on whatever the query says until the next search
        y, s = out(jnp.asarray(X[45]), s, False)
        assert int(s["row"]) == k
        np.testing.assert_allclose(y, Y[k], atol=1e-6)
    y, s = out(jnp.asarray(X[45]), s, False)  # the 4th frame: a search, a jump to row 45
    assert int(s["row"]) == 45 and int(s["since"]) == 0
    h = 2 * np.log(2) / 0.1
    keep = (1 + h / 60) * np.exp(-h / 60)  # one frame of the spring's decay from rest
    want = Y[45].copy()
    want[pose] += keep * (Y[14, pose] - Y[45, pose])  # the pose that would have played, decaying
    np.testing.assert_allclose(y, want, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(y[:lay.y_joint_pos], Y[45, :lay.y_joint_pos])  # root, contacts: the row's
    y, s = out(jnp.asarray(X[20]), s, True)  # forced the frame after a search: not yet
    assert int(s["row"]) == 46
    y, s = out(jnp.asarray(X[20]), s, True)  # a forced search (the stick jumped)
    assert int(s["row"]) == 20
    # the last frame of a clip: the next frame searches whatever the interval
    s = {**s, "row": jnp.int32(29), "since": jnp.int32(0)}
    _, s = out(jnp.asarray(X[5]), s, False)
    assert int(s["row"]) == 5 and int(s["since"]) == 0


def test_runs_and_holdens_barred_rows(rig):
    nxt = np.array([1, 2, -1, 4, -1, 6, 7, 8, 9, -1])
    seg, to_end = matching.runs_of(nxt)
    assert seg.tolist() == [0, 0, 0, 1, 1, 2, 2, 2, 2, 2]
    assert to_end.tolist() == [2, 1, 0, 1, 0, 4, 3, 2, 1, 0]
    X, Y = _rows(rig, 100, seed=5)
    frames = np.arange(100)
    params = matching.build(X, Y, np.arange(100), frames, [(0, 50), (50, 100)], rig,
                            ignore_end=5, ignore_surrounding=3)
    p = jax.tree_util.tree_map(jnp.asarray, params)
    q = matching.query(p, jnp.asarray(X[47]), rig)
    row, _ = matching.search(p, q)  # 47 is 2 frames from its clip's end: barred
    assert int(row) != 47 and not 45 <= int(row) <= 49
    q = matching.query(p, jnp.asarray(X[21]), rig)
    assert int(matching.search(p, q)[0]) == 21  # no row playing: the exact row
    # playing row 19 next: 21 is its neighbour (no candidate), so 19 is kept unless another
    # row beats it; a far row's own query finds that far row
    row, cost = matching.search(p, q, jnp.int32(19))
    f = params["features"]
    costs = ((f - np.asarray(q)) ** 2).sum(-1)
    allowed = [r for r in range(100) if not (16 <= r <= 22 and r != 19) and params["to_end"][r] >= 5]
    best = min(allowed, key=lambda r: costs[r])
    assert int(row) == (best if costs[best] < costs[19] else 19)
    q = matching.query(p, jnp.asarray(X[70]), rig)
    assert int(matching.search(p, q, jnp.int32(19))[0]) == 70


def test_build_and_check_refuse_what_does_not_fit(rig):
    X, Y = _rows(rig, 20)
    with pytest.raises(ValueError, match="unknown options"):
        matching.build(X, Y, np.arange(20), np.arange(20), [(0, 20)], rig, search_evry=3)
    with pytest.raises(ValueError, match="search_every >= 1"):
        matching.build(X, Y, np.arange(20), np.arange(20), [(0, 20)], rig, search_every=0)
    params = matching.build(X, Y, np.arange(20), np.arange(20), [(0, 20)], rig)
    with pytest.raises(ValueError, match="do not fit rig"):
        matching.check({**params, "Y": params["Y"][:, :-1]}, rig, "here")
    with pytest.raises(ValueError, match="lack"):
        matching.check({k: v for k, v in params.items() if k != "next"}, rig, "here")
    assert matching.memory_bytes(params) == sum(np.asarray(v).nbytes for v in params.values())


def test_vmapped_characters_search_on_their_own_frames(rig):
    """Characters stepped together (a scene's vmap) give what each gives alone: one
    searching, the others playing on."""
    X, Y = _rows(rig, 60, seed=4)
    frames = np.concatenate([np.arange(30), np.arange(30)])
    params = matching.build(X, Y, np.arange(60), frames, [(0, 30), (30, 60)], rig, ignore_end=0,
                            ignore_surrounding=0)
    p = jax.tree_util.tree_map(jnp.asarray, params)
    s0 = matching.initial_state(rig)
    states = [s0, {**s0, "row": jnp.int32(3), "since": jnp.int32(1)},
              {**s0, "row": jnp.int32(40), "since": jnp.int32(2)}]
    xs = jnp.asarray(X[[12, 50, 7]])
    alone = [matching.output(p, xs[i], states[i], rig) for i in range(3)]
    batch = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *states)
    y, s = jax.jit(jax.vmap(lambda x, st: matching.output(p, x, st, rig)))(xs, batch)
    assert np.asarray(s["row"]).tolist() == [12, 4, 41]
    for i in range(3):
        np.testing.assert_allclose(y[i], alone[i][0], rtol=1e-6, atol=1e-6)
