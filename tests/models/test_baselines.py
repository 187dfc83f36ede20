import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax.body.rig import CMU31
from pfnn_jax.models import baselines, network

GATING = baselines.gating_indices(CMU31)  # Holden's layout, 342 inputs
STYLE_COLS = (339, 340, 341)  # three columns standing in for a style block (FiLM tests)
MANIFOLD_COLS = tuple(range(332, 342))  # ten columns standing in for a 5-channel manifold
CONDITION = {"mann": GATING, "pfnn_film": STYLE_COLS, "mann_manifold": MANIFOLD_COLS}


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
    gi = CONDITION.get(kind)
    p = baselines.init(kind, jax.random.PRNGKey(2), (342, 8, 8, 5), n_gating_in=len(gi or GATING))
    x = jax.random.normal(jax.random.PRNGKey(3), (4, 342))
    ph = jnp.array([0.0, 1.0, 3.0, 6.0])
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


def test_manifold_gated_mann_reads_the_manifold_and_not_the_phase():
    p = baselines.init("mann_manifold", jax.random.PRNGKey(8), (342, 8, 8, 5), n_experts=4,
                       n_gating_in=len(MANIFOLD_COLS))
    assert p["G0"].shape == (32, 10)  # the manifold alone: no (cos, sin) of the phase
    x = jax.random.normal(jax.random.PRNGKey(9), (3, 342))
    f = lambda x, ph: baselines.forward("mann_manifold", p, x, ph, gating_idx=MANIFOLD_COLS)  # noqa: E731
    np.testing.assert_array_equal(f(x, jnp.zeros(3)), f(x, jnp.array([1.0, 2.0, 3.0])))
    omega = baselines.gating(p, x, None, idx=MANIFOLD_COLS, phase_features=False)
    other = x.at[:, 332:].set(-x[:, 332:])
    assert not np.allclose(omega, baselines.gating(p, other, None, idx=MANIFOLD_COLS, phase_features=False))
    # a change outside the manifold changes the experts' input, never the gating weights
    np.testing.assert_allclose(omega, baselines.gating(p, x.at[:, :300].set(0.0), None, idx=MANIFOLD_COLS,
                                                       phase_features=False))


def test_manifold_columns_come_from_the_rig():
    rig = CMU31.replace(phase_channels=5)
    idx = baselines.manifold_indices(rig)
    assert idx == tuple(range(342, 352)) and rig.layout.x_dim == 352
    assert baselines.condition_indices("mann_manifold", rig) == idx
    assert baselines.manifold_indices(CMU31) == ()
    with pytest.raises(ValueError, match="no learned phase channels.*train_phase --manifold"):
        baselines.condition_indices("mann_manifold", CMU31)


def test_mann_without_its_gating_columns_is_refused():
    p = baselines.init("mann", jax.random.PRNGKey(0), (342, 8, 8, 5), n_gating_in=len(GATING))
    x, ph = jnp.zeros((1, 342)), jnp.zeros(1)
    with pytest.raises(ValueError, match="gating_idx"):
        baselines.forward("mann", p, x, ph)
    with pytest.raises(ValueError, match="n_gating_in"):
        baselines.init("mann", jax.random.PRNGKey(0), (342, 8, 8, 5))


def _film_params(seed=7):
    p = baselines.init("pfnn_film", jax.random.PRNGKey(seed), (342, 16, 12, 7), n_gating_in=3)
    assert {k: v.shape for k, v in p.items() if k.startswith("F_")} == {
        "F_g0": (3, 16), "F_b0": (3, 16), "F_g1": (3, 12), "F_b1": (3, 12)}
    assert all(np.all(np.asarray(v) == 0) for k, v in p.items() if k.startswith("F_"))  # identity at init
    keys = jax.random.split(jax.random.PRNGKey(seed + 1), 4)
    for key, k in zip(keys, ("F_g0", "F_b0", "F_g1", "F_b1"), strict=True):
        p[k] = 0.3 * jax.random.normal(key, p[k].shape)
    return p


def test_film_equals_an_explicit_numpy_modulated_pfnn():
    p = _film_params()
    x = np.asarray(jax.random.normal(jax.random.PRNGKey(8), (5, 342)), np.float64)
    ph = np.linspace(0.2, 6.0, 5)
    y = baselines.forward("pfnn_film", p, jnp.asarray(x, jnp.float32), jnp.asarray(ph, jnp.float32),
                          gating_idx=STYLE_COLS)
    P = {k: np.asarray(v, np.float64) for k, v in p.items()}
    from pfnn_jax.models import phase as phase_lib

    for n in range(5):  # reference: per sample, blended weights, the style columns off the input
        c = phase_lib.catmull_rom_matrix(np.array([ph[n]]), 4)[0]
        s = x[n, list(STYLE_COLS)]
        h = x[n].copy()
        h[list(STYLE_COLS)] = 0.0
        for i in range(3):
            W = np.tensordot(c, P[f"W{i}"], axes=1)
            z = W @ h + c @ P[f"b{i}"]
            if i < 2:
                z = z * (1.0 + s @ P[f"F_g{i}"]) + s @ P[f"F_b{i}"]
                z = np.maximum(z, 0) + np.expm1(np.minimum(z, 0))
            h = z
        np.testing.assert_allclose(np.asarray(y[n]), h, rtol=2e-4, atol=2e-5)


def test_film_reads_the_style_only_through_the_modulation():
    p = _film_params()
    x = jax.random.normal(jax.random.PRNGKey(9), (2, 342))
    other = x.at[:, STYLE_COLS[0]].add(1.0)
    ph = jnp.array([1.0, 4.0])
    f = lambda q, v: baselines.forward("pfnn_film", q, v, ph, gating_idx=STYLE_COLS)  # noqa: E731
    assert np.abs(np.asarray(f(p, x) - f(p, other))).max() > 1e-3
    plain = {k: (jnp.zeros_like(v) if k.startswith("F_") else v) for k, v in p.items()}
    np.testing.assert_array_equal(np.asarray(f(plain, x)), np.asarray(f(plain, other)))
    # with no modulation it is the PFNN with the style columns set to zero
    pfnn = {k: v for k, v in p.items() if not k.startswith("F_")}
    np.testing.assert_allclose(np.asarray(f(plain, x)), np.asarray(baselines.forward(
        "pfnn", pfnn, x.at[:, jnp.asarray(STYLE_COLS)].set(0.0), ph)), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="gating_idx"):
        baselines.forward("pfnn_film", p, x, ph)
    with pytest.raises(ValueError, match="no styles"):
        baselines.condition_indices("pfnn_film", CMU31)
