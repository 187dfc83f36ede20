"""The foot terms added to the MSE: ``loss.foot_contact`` (the stance feet's predicted
velocity) and ``loss.foot_position`` (the stance feet's horizontal position error). Each
term's value and gradient against a loop over rows and joints, the chunk's loss with them
(both optimiser paths), and what training with each does to the predicted stance feet
(the CLI's check of the weights is in test_bad_input)."""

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


def reference_velocity_term(pred_y, data_y, layout, contact_joints):
    """sum over the contacts of label x |velocity|^2, row by row, from Y's blocks by name."""
    c0, _ = layout.y_blocks()["contacts"]
    v0, v1 = layout.y_blocks()["joint_vel"]
    total = 0.0
    for p, d in zip(np.asarray(pred_y, np.float64), np.asarray(data_y, np.float64), strict=True):
        vel = p[v0:v1].reshape(layout.n_joints, 3)
        for f, j in enumerate(contact_joints):
            total += min(max(d[c0 + f], 0.0), 1.0) * float(vel[j] @ vel[j])
    return total / len(pred_y)


def reference_position_term(pred_y, data_y, layout, contact_joints):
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


# name: (the term, its columns, the row-loop reference, what its gradient multiplies
# 2 c / B by: the prediction, or the prediction's float32 difference from the data)
TERMS = {
    "foot_contact": (foot_contact_term, foot_columns, reference_velocity_term,
                     lambda pred, rows: pred),
    "foot_position": (foot_position_term, foot_position_columns, reference_position_term,
                      lambda pred, rows: np.float64(np.float32(pred) - np.float32(rows))),
}


@pytest.fixture
def smoke(smoke_cache):
    db = trainer.default_database(smoke_cache, 3.0, 0)
    X, Y, P, norm, ranges, _, groups = trainer.load_database(db)
    return db, X, Y, P, norm, trainer.rig_of_database(db)


@pytest.mark.parametrize("name", TERMS)
def test_each_term_is_its_row_loop_and_its_gradient_is_on_the_contact_joints_only(smoke, name):
    term_fn, columns, reference, grad_factor = TERMS[name]
    _, _, Y, _, _, rig = smoke
    rng = np.random.default_rng(0)
    rows = Y[rng.choice(len(Y), 64, replace=False)].astype(np.float64)
    pred = rows + rng.normal(0, 0.5, rows.shape)
    rows[:5, rig.layout.y_blocks()["contacts"][0]] = [1.7, -0.3, 0.4, 0.9, 0.0]  # clipped to [0, 1]
    cols = columns(rig.layout, rig.contact_joints)
    got = float(term_fn(jnp.asarray(pred), jnp.asarray(rows), *cols))
    want = reference(pred, rows, rig.layout, rig.contact_joints)
    assert want > 0
    np.testing.assert_allclose(got, want, rtol=2e-5)  # float32 against float64
    free = rows.copy()  # no contact, no cost
    free[:, cols[0]] = 0.0
    assert float(term_fn(jnp.asarray(pred), jnp.asarray(free), *cols)) == 0.0
    # its gradient in the predicted rows: 2 c (factor) / B on the contact joints' columns, 0 elsewhere
    grad = np.asarray(jax.grad(lambda p: term_fn(p, jnp.asarray(rows), *cols))(jnp.asarray(pred)))
    want_grad = np.zeros_like(pred)
    c = np.clip(rows[:, cols[0]], 0, 1)
    factor = grad_factor(pred, rows)
    for f in range(4):
        want_grad[:, cols[1][f]] = 2 * c[:, f, None] * factor[:, cols[1][f]] / len(pred)
    np.testing.assert_allclose(grad, want_grad, rtol=1e-5, atol=1e-12)
    with pytest.raises(ValueError, match="4 joints"):
        columns(rig.layout, rig.contact_joints[:3])


def test_the_position_term_counts_the_horizontal_error_only(smoke):
    _, _, Y, _, _, rig = smoke
    rows = Y[:64].astype(np.float64)
    lifted = rows.copy()
    p0 = rig.layout.y_blocks()["joint_pos"][0]
    lifted[:, p0 + 1:p0 + 3 * rig.layout.n_joints:3] += 7.0  # every joint 7 cm higher
    cols = foot_position_columns(rig.layout, rig.contact_joints)
    assert float(np.clip(rows[:, cols[0]], 0, 1).sum()) > 0
    assert float(foot_position_term(jnp.asarray(lifted), jnp.asarray(rows), *cols)) == 0.0
    shifted = rows.copy()
    shifted[:, p0:p0 + 3 * rig.layout.n_joints:3] += 3.0  # every joint 3 cm along x
    want = 9.0 * float(np.clip(rows[:, cols[0]], 0, 1).sum(1).mean())
    np.testing.assert_allclose(float(foot_position_term(jnp.asarray(shifted), jnp.asarray(rows), *cols)),
                               want, rtol=1e-4)


@pytest.mark.parametrize("path", ["optax", "one_pass"])
def test_the_chunks_loss_is_the_mse_plus_the_weighted_terms(smoke, path):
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
    vel_term = reference_velocity_term(pred, yb[0], rig.layout, rig.contact_joints)
    pos_term = reference_position_term(pred, yb[0], rig.layout, rig.contact_joints)
    assert vel_term > 0 and pos_term > 0
    losses = {}
    for name, (wp, wv) in {"none": (0.0, 0.0), "vel": (0.0, w_vel), "pos": (w_pos, 0.0),
                           "both": (w_pos, w_vel)}.items():
        cfg = replace(base, loss={"foot_position": wp, "foot_contact": wv})
        chunk, _ = make_functions(cfg, opt, norm, None, None, rig.layout, rig.contact_joints)
        _, _, _, loss, mse = chunk(copy(params), opt.init(params), (), *args)
        losses[name] = float(loss[0]), float(mse[0])
    mse0 = losses["none"][1]
    for name in losses:  # the MSE is reported alone
        np.testing.assert_allclose(losses[name][1], mse0, rtol=1e-6)
    np.testing.assert_allclose(losses["none"][0], mse0, rtol=1e-6)
    np.testing.assert_allclose(losses["vel"][0], mse0 + w_vel * vel_term, rtol=2e-5)
    np.testing.assert_allclose(losses["pos"][0], mse0 + w_pos * pos_term, rtol=2e-5)
    np.testing.assert_allclose(losses["both"][0], mse0 + w_pos * pos_term + w_vel * vel_term, rtol=2e-5)
    for field in ("foot_position", "foot_contact"):
        with pytest.raises(ValueError, match="needs the layout"):
            make_functions(replace(base, loss={field: 0.5}), opt, norm)


# the term, its weight, and the largest share of the term trained without it allowed
# (measured: 0.16 for the velocity term at 5, 0.55 for the position term at 5)
EFFECTS = {"foot_contact": (5.0, 0.5), "foot_position": (5.0, 0.7)}


@pytest.mark.parametrize("name", EFFECTS)
def test_training_with_a_term_brings_the_predicted_stance_feet_towards_it(smoke, name):
    term_fn, columns, _, _ = TERMS[name]
    weight, share = EFFECTS[name]
    _, X, Y, P, norm, rig = smoke
    rng = np.random.default_rng(3)
    steps, batch = 200, 64
    idx = rng.integers(0, len(X), (steps, batch))
    xs, ys_, ps = X[idx], Y[idx], P[idx]
    init = baselines.init("pfnn", jax.random.PRNGKey(2), (X.shape[1], 32, 32, Y.shape[1]), 4)
    held = rng.choice(len(X), 2048, replace=False)
    xm, xsd, ym, ysd = (jnp.asarray(norm[k]) for k in ("Xmean", "Xstd", "Ymean", "Ystd"))
    cols = columns(rig.layout, rig.contact_joints)

    def trained_term(w):
        cfg = replace(Config(), model={"hidden": 32}, loss={name: w})
        opt = optax.adam(1e-3)
        chunk, _ = make_functions(cfg, opt, norm, None, None, rig.layout, rig.contact_joints)
        p = jax.tree_util.tree_map(jnp.array, init)
        p, *_ = chunk(p, opt.init(p), (), xs, ys_, ps, jnp.arange(steps, dtype=jnp.uint32),
                      jax.random.PRNGKey(0))
        pred = baselines.forward("pfnn", p, (jnp.asarray(X[held]) - xm) / xsd, jnp.asarray(P[held]))
        return float(term_fn(pred * ysd + ym, jnp.asarray(Y[held]), *cols))

    without, with_term = trained_term(0.0), trained_term(weight)
    assert with_term < share * without, (with_term, without)
