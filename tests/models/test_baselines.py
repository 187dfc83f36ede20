import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax.body.rig import CMU31
from pfnn_jax.models import baselines, network

GATING = baselines.gating_indices(CMU31)  # Holden's layout, 342 inputs


def test_mann_equals_explicit_blended_expert_weights():
    key = jax.random.PRNGKey(0)
    p = baselines.init("mann", key, (342, 16, 16, 7), n_experts=4, n_gating_in=len(GATING))
    x = jax.random.normal(jax.random.PRNGKey(1), (5, 342))
    ph = jnp.linspace(0, 6, 5)
    y = baselines.forward("mann", p, x, ph, gating_idx=GATING)
    omega = baselines.gating(p, x, ph, idx=GATING)
    np.testing.assert_allclose(jnp.sum(omega, -1), 1.0, atol=1e-6)
    # reference: per-sample weights W = sum_i omega_i A_i (MANN's formulation)
    for s in range(5):
        h = x[s]
        for i in range(3):
            W = jnp.tensordot(omega[s], p[f"W{i}"], axes=1)
            b = omega[s] @ p[f"b{i}"]
            h = W @ h + b
            if i < 2:
                h = network.elu(h)
        np.testing.assert_allclose(y[s], h, atol=1e-5)


@pytest.mark.parametrize("kind", baselines.KINDS)
def test_kinds_shapes_dropout_and_grads(kind):
    p = baselines.init(kind, jax.random.PRNGKey(2), (342, 8, 8, 5), n_gating_in=len(GATING))
    x = jax.random.normal(jax.random.PRNGKey(3), (4, 342))
    ph = jnp.array([0.0, 1.0, 3.0, 6.0])
    gi = GATING if kind == "mann" else None
    f = jax.jit(lambda q, k: baselines.forward(kind, q, x, ph, dropout_key=k, gating_idx=gi))
    y = jax.jit(lambda q: baselines.forward(kind, q, x, ph, gating_idx=gi))(p)
    assert y.shape == (4, 5) and np.all(np.isfinite(y))
    yd = f(p, jax.random.PRNGKey(4))
    assert not np.allclose(y, yd)
    g = jax.jit(jax.grad(lambda q: jnp.sum(baselines.forward(kind, q, x, ph, gating_idx=gi) ** 2)))(p)
    assert all(np.all(np.isfinite(v)) for v in jax.tree_util.tree_leaves(g))


def test_mlp_ignores_phase_and_mlp_phase_does_not():
    x = jax.random.normal(jax.random.PRNGKey(5), (2, 342))
    p = baselines.init("mlp", jax.random.PRNGKey(6), (342, 8, 8, 5))
    np.testing.assert_allclose(baselines.forward("mlp", p, x, jnp.array([0.0, 0.0])),
                               baselines.forward("mlp", p, x, jnp.array([1.0, 2.0])))
    q = baselines.init("mlp_phase", jax.random.PRNGKey(6), (342, 8, 8, 5))
    assert q["W0"].shape == (1, 8, 344)
    assert not np.allclose(baselines.forward("mlp_phase", q, x, jnp.array([0.0, 0.0])),
                           baselines.forward("mlp_phase", q, x, jnp.array([1.0, 2.0])))
    with pytest.raises(ValueError, match="unknown network kind"):
        baselines.init("rnn", jax.random.PRNGKey(0), (3, 4, 5))


def test_gating_indices_point_at_gaits_and_foot_velocities():
    idx = baselines.gating_indices(CMU31)
    assert idx[:6] == (54, 66, 78, 90, 102, 114)  # gait g of trajectory sample 6 (now)
    assert idx[6] == 120 + 93 + 3 * 4  # LeftFoot velocity x


def test_mann_without_its_gating_columns_is_refused():
    p = baselines.init("mann", jax.random.PRNGKey(0), (342, 8, 8, 5), n_gating_in=len(GATING))
    x, ph = jnp.zeros((1, 342)), jnp.zeros(1)
    with pytest.raises(ValueError, match="gating_idx"):
        baselines.forward("mann", p, x, ph)
    with pytest.raises(ValueError, match="n_gating_in"):
        baselines.init("mann", jax.random.PRNGKey(0), (342, 8, 8, 5))
