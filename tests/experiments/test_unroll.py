"""``train.unroll``: closed-loop training inputs. The windows of consecutive frames, the
chunk's loss against a hand-made closed loop (the network's own pose fed to the next
frame), and a short run."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from experiments import train_pfnn, trainer
from experiments.configs.base import Config
from experiments.trainer.loop import replace
from experiments.trainer.steps import make_functions
from pfnn_jax.models import baselines
from tests.experiments.test_train import SMALL


def test_window_starts_begin_runs_of_consecutive_training_frames(smoke_cache):
    db = trainer.default_database(smoke_cache, 3.0, 0)
    X, Y, P, norm, ranges, _, groups = trainer.load_database(db)
    train_idx, _ = trainer.split_by_clip(ranges, 0.1, 0, groups)
    F = np.load(db / "F.npy")
    clip = np.zeros(len(F), int)
    for k, (a, b) in enumerate(ranges):
        clip[a:b] = k
    starts = trainer.data.window_starts(db, train_idx, ranges, 5)
    train = set(train_idx.tolist())
    for r in starts[:: max(1, len(starts) // 500)]:
        assert all(r + k in train and clip[r + k] == clip[r] and F[r + k] == F[r] + k for k in range(5))
    # every run of n consecutive frames gives n - 4 starts
    expected = 0
    rows = np.sort(train_idx)
    brk = np.flatnonzero((np.diff(rows) != 1) | (np.diff(F[rows]) != 1) | (np.diff(clip[rows]) != 0)) + 1
    for seg in np.split(rows, brk):
        expected += max(0, len(seg) - 4)
    assert len(starts) == expected > 0
    assert len(trainer.data.window_starts(db, train_idx, ranges, 1)) == len(train_idx)


def test_the_chunks_loss_is_the_hand_made_closed_loops(smoke_cache):
    db = trainer.default_database(smoke_cache, 3.0, 0)
    X, Y, P, norm, ranges, _, groups = trainer.load_database(db)
    rig = trainer.rig_of_database(db)
    lay = rig.layout
    cfg = replace(Config(), model={"hidden": 16, "keep_prob": 1.0}, train={"unroll": 3},
                  loss={"l1_gamma": 0.0})
    opt = optax.sgd(0.0)  # no update: the returned loss is the loss at these parameters
    chunk, _ = make_functions(cfg, opt, norm, None, None, lay)
    params = baselines.init("pfnn", jax.random.PRNGKey(1), (X.shape[1], 16, 16, Y.shape[1]), 4)
    x0, y0, n = lay.x_joint_pos, lay.y_joint_pos, 6 * rig.n_joints
    # a network whose output leans on the pose input (a fresh one barely reads it)
    params = {**params, "W0": params["W0"].at[:, :, x0:x0 + n].multiply(30.0)}
    starts = trainer.data.window_starts(db, np.arange(len(X)), ranges, 3)[:: 97][:4]
    rows = starts[:, None] + np.arange(3)  # (B, L)
    xb, yb, pb = (np.asarray(A[rows])[None] for A in (X, Y, P))
    mine = jax.tree_util.tree_map(jnp.array, params)  # (the chunk donates its parameters)
    _, _, _, loss, mse = chunk(mine, opt.init(mine), (), xb, yb, pb, jnp.zeros(1, jnp.uint32),
                               jax.random.PRNGKey(0))
    xm, xs, ym, ys = (np.asarray(norm[k], np.float64) for k in ("Xmean", "Xstd", "Ymean", "Ystd"))

    def f(x, ph):
        return np.asarray(baselines.forward("pfnn", params, jnp.asarray(x, jnp.float32),
                                            jnp.asarray(ph, jnp.float32)), np.float64)

    xn = (xb[0] - xm) / xs
    frames = [xn[:, 0]]
    for k in (1, 2):
        pose = f(frames[-1], pb[0][:, k - 1])[:, y0:y0 + n] * ys[y0:y0 + n] + ym[y0:y0 + n]
        nxt = xn[:, k].copy()
        nxt[:, x0:x0 + n] = (pose - xm[x0:x0 + n]) / xs[x0:x0 + n]
        frames.append(nxt)
    pred = np.stack([f(fr, pb[0][:, k]) for k, fr in enumerate(frames)], 1)
    want = np.mean((pred - (yb[0] - ym) / ys) ** 2)
    np.testing.assert_allclose(float(mse[0]), want, rtol=5e-5)
    # and it is not the open-loop loss (the data's own poses for every frame)
    open_loop = np.mean((np.stack([f(xn[:, k], pb[0][:, k]) for k in range(3)], 1) - (yb[0] - ym) / ys) ** 2)
    assert abs(open_loop - want) > 3e-4 * want  # six times the tolerance above


def test_a_short_closed_loop_run(smoke_cache, tmp_path):
    out = tmp_path / "u"
    res = train_pfnn.main([*SMALL, "--cache", str(smoke_cache), "--train.unroll", "4", "--max-steps", "100",
                           "--out", str(out)])
    assert res["valid_end"] < res["valid_start"]
    assert json.loads((out / "config.json").read_text())["train"]["unroll"] == 4
    with pytest.raises(SystemExit) as e:  # the command line's config check: one line, exit 2
        train_pfnn.cli([*SMALL, "--train.unroll", "0", "--out", str(tmp_path / "bad")])
    assert e.value.code == 2
