"""``loss.foot_position``: the stance-foot position term added to the MSE. Its value and
gradient against a loop over rows and joints, the chunk's loss with it and with the
velocity term beside it (both optimiser paths), and what training with it does to the
predicted stance feet's positions (the CLI's check of the weight is in test_bad_input)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from experiments import trainer
from experiments.configs.base import Config
from experiments.trainer.loop import replace
from experiments.trainer.steps import (
    foot_columns,
    foot_contact_term,
    foot_position_columns,
    foot_position_term,
    make_functions,
)
from pfnn_jax.models import baselines, native
from pfnn_jax.models.native.adam import one_pass_adam


def reference_term(pred_y, data_y, layout, contact_joints):
    """sum over the contacts of label x (dx^2 + dz^2) of the position error, row by row,
    from Y's blocks by name."""
    c0, _ = layout.y_blocks()["contacts"]
    p0, p1 = layout.y_blocks()["joint_pos"]
    total = 0.0
    for p, d in zip(np.asarray(pred_y, np.float64), np.asarray(data_y, np.float64), strict=True):
        err = (p[p0:p1] - d[p0:p1]).reshape(layout.n_joints, 3)
        for f, j in enumerate(contact_joints):
            total += min(max(d[c0 + f], 0.0), 1.0) * (err[j, 0] ** 2 + err[j, 2] ** 2)
    return total / len(pred_y)


@pytest.fixture
def smoke(smoke_cache):
    db = trainer.default_database(smoke_cache, 3.0, 0)
    X, Y, P, norm, ranges, _, groups = trainer.load_database(db)
    return db, X, Y, P, norm, trainer.rig_of_database(db)


def test_the_term_is_the_contact_weighted_horizontal_position_error_of_the_contact_joints(smoke):
    _, _, Y, _, _, rig = smoke
    rng = np.random.default_rng(0)
    rows = Y[rng.choice(len(Y), 64, replace=False)].astype(np.float64)
    pred = rows + rng.normal(0, 0.5, rows.shape)
    rows[:5, rig.layout.y_blocks()["contacts"][0]] = [1.7, -0.3, 0.4, 0.9, 0.0]  # clipped to [0, 1]
    cols = foot_position_columns(rig.layout, rig.contact_joints)
    got = float(foot_position_term(jnp.asarray(pred), jnp.asarray(rows), *cols))
    want = reference_term(pred, rows, rig.layout, rig.contact_joints)
    assert want > 0
    np.testing.assert_allclose(got, want, rtol=2e-5)
    # a height error alone costs nothing; so does any error on a row with no contact
    lifted = rows.copy()
    p0 = rig.layout.y_blocks()["joint_pos"][0]
    lifted[:, p0 + 1:p0 + 3 * rig.layout.n_joints:3] += 7.0
    assert float(foot_position_term(jnp.asarray(lifted), jnp.asarray(rows), *cols)) == 0.0
    free = rows.copy()
    free[:, cols[0]] = 0.0
    assert float(foot_position_term(jnp.asarray(pred), jnp.asarray(free), *cols)) == 0.0
    # its gradient in the predicted rows: 2 c (p - q) / B on the contact joints' x and z, 0 elsewhere
    grad = np.asarray(jax.grad(lambda p: foot_position_term(p, jnp.asarray(rows), *cols))(jnp.asarray(pred)))
    want_grad = np.zeros_like(pred)
    c = np.clip(rows[:, cols[0]], 0, 1)
    err = (pred.astype(np.float32) - rows.astype(np.float32)).astype(np.float64)  # JAX's float32 difference
    for f in range(4):
        want_grad[:, cols[1][f]] = 2 * c[:, f, None] * err[:, cols[1][f]] / len(pred)
    np.testing.assert_allclose(grad, want_grad, rtol=1e-5, atol=1e-12)
    with pytest.raises(ValueError, match="4 joints"):
        foot_position_columns(rig.layout, rig.contact_joints[:3])


@pytest.mark.parametrize("path", ["optax", "one_pass"])
def test_the_chunks_loss_is_the_mse_plus_both_weighted_terms(smoke, path):
    if path == "one_pass" and not native.available()[0]:
        pytest.skip(f"native kernels unavailable: {native.available()[1]}")
    _, X, Y, P, norm, rig = smoke
    w_pos, w_vel = 0.03, 0.7
    base = replace(Config(), model={"hidden": 16, "keep_prob": 1.0}, loss={"l1_gamma": 0.0})
    opt = optax.sgd(0.0) if path == "optax" else one_pass_adam(0.0)  # no update: the loss at these weights
    params = baselines.init("pfnn", jax.random.PRNGKey(1), (X.shape[1], 16, 16, Y.shape[1]), 4)
    rows = np.arange(0, len(X), max(1, len(X) // 32))[:32]
    xb, yb, pb = (np.asarray(A[rows])[None] for A in (X, Y, P))
    args = (xb, yb, pb, jnp.zeros(1, jnp.uint32), jax.random.PRNGKey(0))
    copy = lambda t: jax.tree_util.tree_map(jnp.array, t)  # noqa: E731 (the chunk donates)
    ym, ys = (np.asarray(norm[k], np.float64) for k in ("Ymean", "Ystd"))
    pred = np.asarray(baselines.forward("pfnn", params, (jnp.asarray(xb[0]) - norm["Xmean"]) / norm["Xstd"],
                                        jnp.asarray(pb[0])), np.float64) * ys + ym
    term = reference_term(pred, yb[0], rig.layout, rig.contact_joints)
    vel_term = float(foot_contact_term(jnp.asarray(pred), jnp.asarray(yb[0]),
                                       *foot_columns(rig.layout, rig.contact_joints)))
    assert term > 0 and vel_term > 0
    losses = {}
    for name, weights in {"none": (0.0, 0.0), "pos": (w_pos, 0.0), "both": (w_pos, w_vel)}.items():
        cfg = replace(base, loss={"foot_position": weights[0], "foot_contact": weights[1]})
        chunk, _ = make_functions(cfg, opt, norm, None, None, rig.layout, rig.contact_joints)
        _, _, _, loss, mse = chunk(copy(params), opt.init(params), (), *args)
        losses[name] = float(loss[0]), float(mse[0])
    mse0 = losses["none"][1]
    for name in losses:  # the MSE is reported alone
        np.testing.assert_allclose(losses[name][1], mse0, rtol=1e-6)
    np.testing.assert_allclose(losses["none"][0], mse0, rtol=1e-6)
    np.testing.assert_allclose(losses["pos"][0], mse0 + w_pos * term, rtol=2e-5)
    np.testing.assert_allclose(losses["both"][0], mse0 + w_pos * term + w_vel * vel_term, rtol=2e-5)
    with pytest.raises(ValueError, match="needs the layout"):
        make_functions(replace(base, loss={"foot_position": w_pos}), opt, norm)


def test_training_with_the_term_brings_the_predicted_stance_feet_closer_to_the_data(smoke):
    _, X, Y, P, norm, rig = smoke
    rng = np.random.default_rng(3)
    steps, batch = 200, 64
    idx = rng.integers(0, len(X), (steps, batch))
    xs, ys_, ps = X[idx], Y[idx], P[idx]
    init = baselines.init("pfnn", jax.random.PRNGKey(2), (X.shape[1], 32, 32, Y.shape[1]), 4)
    held = rng.choice(len(X), 2048, replace=False)
    xm, xsd, ym, ysd = (jnp.asarray(norm[k]) for k in ("Xmean", "Xstd", "Ymean", "Ystd"))
    cols = foot_position_columns(rig.layout, rig.contact_joints)

    def trained(weight):
        cfg = replace(Config(), model={"hidden": 32}, loss={"foot_position": weight})
        opt = optax.adam(1e-3)
        chunk, _ = make_functions(cfg, opt, norm, None, None, rig.layout, rig.contact_joints)
        p = jax.tree_util.tree_map(jnp.array, init)
        p, *_ = chunk(p, opt.init(p), (), xs, ys_, ps, jnp.arange(steps, dtype=jnp.uint32),
                      jax.random.PRNGKey(0))
        pred = baselines.forward("pfnn", p, (jnp.asarray(X[held]) - xm) / xsd, jnp.asarray(P[held]))
        return float(foot_position_term(pred * ysd + ym, jnp.asarray(Y[held]), *cols))

    without, with_term = trained(0.0), trained(5.0)
    assert with_term < 0.7 * without, (with_term, without)  # measured: 0.55x
