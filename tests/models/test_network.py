import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx
from jax.test_util import check_grads

from pfnn_jax.controller import reference
from pfnn_jax.io import export, holden_format
from pfnn_jax.models import network, phase
from tests.conftest import NETWORK, require_shared

TWO_PI = 2 * np.pi


@pytest.fixture(scope="module")
def full_params():
    p = network.init_pfnn(jax.random.PRNGKey(0))
    # non-zero biases so the bias path is checked too
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    for i in range(3):
        p[f"b{i}"] = 0.1 * jax.random.normal(keys[i], p[f"b{i}"].shape)
    return p


def inputs(b, n_in=342, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(b, n_in)).astype(np.float32)
    ph = (rng.random(b) * TWO_PI).astype(np.float32)
    return jnp.asarray(x), jnp.asarray(ph)


def test_init_shapes_and_bounds(full_params):
    p = full_params
    assert p["W0"].shape == (4, 512, 342) and p["W1"].shape == (4, 512, 512)
    assert p["W2"].shape == (4, 311, 512) and p["b2"].shape == (4, 311)
    for i, (n_in, n_out) in enumerate([(342, 512), (512, 512), (512, 311)]):
        bound = np.sqrt(6.0 / (n_in * n_out))
        w = np.asarray(p[f"W{i}"])
        assert np.abs(w).max() <= bound and np.abs(w).max() > 0.99 * bound
        # uniform: mean |w| = bound / 2, control points drawn independently
        np.testing.assert_allclose(np.abs(w).mean(), bound / 2, rtol=0.01)
        assert not np.allclose(w[0], w[1])
    z = network.init_pfnn(jax.random.PRNGKey(0))
    assert float(jnp.abs(z["b0"]).max()) == 0.0


@pytest.mark.parametrize("batch", [1, 7, 1024])
def test_forward_matches_numpy_reference(full_params, batch):
    x, ph = inputs(batch, seed=batch)
    if batch > 64:  # a large batch over 24 phases, 6 in each segment (the reference's cost)
        ph = jnp.asarray(np.resize((np.arange(24) + 0.37) * (TWO_PI / 24), batch), jnp.float32)
    ref = reference.pfnn_forward_reference(full_params, x, ph)
    got = network.pfnn_forward(full_params, x, ph)
    got_jit = jax.jit(network.pfnn_forward)(full_params, x, ph)
    scale = np.abs(ref).max()
    np.testing.assert_allclose(got, ref, atol=2e-5 * scale + 1e-6)
    np.testing.assert_allclose(got_jit, ref, atol=2e-5 * scale + 1e-6)


@pytest.mark.parametrize("formulation", ["per_control", "blend_weights", "holden_theano"])
def test_formulations_agree(full_params, formulation):
    x, ph = inputs(16, seed=3)
    a = network.pfnn_forward(full_params, x, ph)
    b = jax.jit(network.pfnn_forward, static_argnames="formulation")(
        full_params, x, ph, formulation=formulation)
    np.testing.assert_allclose(a, b, atol=1e-4)


def test_leading_batch_dims_and_phase_edges(full_params):
    x, _ = inputs(6, seed=4)
    x = x.reshape(2, 3, 342)
    ph = jnp.array([[0.0, TWO_PI, np.pi], [-0.5, 1e-7, TWO_PI - 1e-6]], jnp.float32)
    y = network.pfnn_forward(full_params, x, ph)
    assert y.shape == (2, 3, 311)
    ref = reference.pfnn_forward_reference(full_params, x.reshape(6, 342), ph.reshape(6))
    np.testing.assert_allclose(y.reshape(6, 311), ref, atol=1e-4)
    # phase 0 and 2 pi give the same network
    y0 = network.pfnn_forward(full_params, x[0, 0], jnp.float32(0.0))
    y2 = network.pfnn_forward(full_params, x[0, 0], jnp.float32(TWO_PI))
    np.testing.assert_allclose(y0, y2, atol=1e-4)


def test_shape_errors(full_params):
    with pytest.raises(ValueError, match="342"):
        network.pfnn_forward(full_params, jnp.zeros((2, 341)), jnp.zeros(2))
    with pytest.raises(ValueError, match="phase shape"):
        network.pfnn_forward(full_params, jnp.zeros((2, 342)), jnp.zeros(3))
    with pytest.raises(ValueError, match="W0"):
        network.pfnn_forward({"W0": full_params["W0"]}, jnp.zeros((2, 342)), jnp.zeros(2))


def test_gradients_small_network():
    p = network.init_pfnn(jax.random.PRNGKey(2), (5, 6, 4), n_control=4)
    p["b0"] = p["b0"] + 0.3
    x = jax.random.normal(jax.random.PRNGKey(3), (3, 5))
    ph = jnp.array([0.3, 2.5, 5.9])
    f = lambda params, xx, pp: network.pfnn_forward(params, xx, pp)
    check_grads(f, (p, x, ph), order=1, modes=["fwd", "rev"], atol=1e-2, rtol=1e-2)
    # gradient through the phase is non-zero (the phase function matters)
    g = jax.grad(lambda pp: jnp.sum(f(p, x, pp)))(ph)
    assert np.all(np.abs(g) > 0)


def test_dropout_statistics():
    n = 200
    p = {"W0": jnp.broadcast_to(jnp.eye(n), (4, n, n)), "b0": jnp.zeros((4, n))}
    x = jnp.ones((400, n))
    y = network.pfnn_forward(p, x, jnp.zeros(400), dropout_key=jax.random.PRNGKey(0))
    vals = np.unique(np.round(np.asarray(y), 5))
    np.testing.assert_allclose(vals, [0.0, round(1 / 0.7, 5)], atol=1e-5)  # inverted scaling
    keep = float(jnp.mean(y > 0))
    assert abs(keep - 0.7) < 0.005, keep  # 80,000 draws: std 0.0016
    np.testing.assert_allclose(float(jnp.mean(y)), 1.0, atol=0.01)  # expectation preserved
    # dropout is applied before every layer, including the raw input
    p3 = network.init_pfnn(jax.random.PRNGKey(5), (8, 8, 8, 8))
    xs = jnp.ones((1, 8))
    a = network.pfnn_forward(p3, xs, jnp.zeros(1), dropout_key=jax.random.PRNGKey(1))
    b = network.pfnn_forward(p3, xs, jnp.zeros(1), dropout_key=jax.random.PRNGKey(1))
    np.testing.assert_array_equal(a, b)  # deterministic given the key
    assert not np.allclose(a, network.pfnn_forward(p3, xs, jnp.zeros(1)))


def test_l1_regulariser(full_params):
    want = 0.01 * sum(float(jnp.mean(jnp.abs(full_params[f"W{i}"]))) for i in range(3)) / 6
    np.testing.assert_allclose(float(network.l1_regulariser(full_params)), want, rtol=1e-6)


def test_pfnn_forward_at_table():
    small = network.init_pfnn(jax.random.PRNGKey(9), (342, 32, 32, 311))
    small["b1"] = small["b1"] + 0.2
    x, ph = inputs(5, seed=6)
    table = phase.precompute_table(small)
    for mode in ("constant", "linear", "cubic"):
        y = jax.jit(lambda t, x, p, mode=mode: network.pfnn_forward_at(
            phase.table_lookup(t, p, mode), x))(table, x, ph)
        assert y.shape == (5, 311) and np.all(np.isfinite(y))
        # each sample's gathered network equals the forward with that sample's own table set
        y0 = jax.jit(lambda t, x0, p0, mode=mode: network.pfnn_forward_at(
            phase.table_lookup(t, p0, mode), x0))(table, x[0], ph[0])
        np.testing.assert_allclose(y[0], y0, atol=1e-4)
    # at a table phase, constant mode equals the exact forward
    at = phase.table_lookup(table, jnp.float32(TWO_PI * 13 / 50), "constant")
    np.testing.assert_allclose(network.pfnn_forward_at(at, x[0]),
                               network.pfnn_forward(small, x[0], jnp.float32(TWO_PI * 13 / 50)),
                               atol=1e-4)


def test_table_coefficients_give_the_table():
    small = network.init_pfnn(jax.random.PRNGKey(4), (12, 8, 8, 5))
    table = phase.precompute_table(small)
    c = phase.table_coefficients(50, 4)
    for k, v in small.items():
        np.testing.assert_allclose(np.tensordot(np.asarray(c), np.asarray(v), 1), table[k], atol=1e-6)


def _out_shapes(jaxpr):
    """Shapes of every value a (flat) jaxpr computes."""
    return {v.aval.shape for eqn in jaxpr.eqns for v in eqn.outvars}


def test_table_forward_batched_equals_each_samples_entries():
    """A batch (direct or vmapped, nested too) gives what each sample's own table entries
    give, without building a weight matrix per sample; one sample reads its entries."""
    small = network.init_pfnn(jax.random.PRNGKey(9), (342, 32, 32, 311))
    small["b1"] = small["b1"] + 0.2
    x, ph = inputs(6, seed=8)
    ph = ph.at[0].set(TWO_PI * 13 / 50).at[1].set(TWO_PI * 0.999999)  # an entry, the wrap
    table = {**phase.precompute_table(small), "coefficients": phase.table_coefficients(50, 4)}
    for mode in ("constant", "linear", "cubic"):
        ref = np.stack([network.pfnn_forward_at(phase.table_lookup(
            {k: v for k, v in table.items() if k != "coefficients"}, ph[i], mode), x[i])
            for i in range(6)])
        one = [network.table_forward(small, table, x[i], ph[i], mode) for i in range(6)]
        np.testing.assert_allclose(np.stack(one), ref, atol=1e-5, err_msg=mode)
        f = lambda x, p, mode=mode: network.table_forward(small, table, x, p, mode)
        np.testing.assert_allclose(jax.jit(jax.vmap(f))(x, ph), ref, atol=2e-4, err_msg=mode)
        np.testing.assert_allclose(f(x, ph), ref, atol=2e-4, err_msg=mode)
        nested = jax.jit(jax.vmap(jax.vmap(f)))(x.reshape(2, 3, -1), ph.reshape(2, 3))
        np.testing.assert_allclose(nested.reshape(6, -1), ref, atol=2e-4, err_msg=mode)
        shapes = _out_shapes(jax.make_jaxpr(jax.vmap(f))(x, ph).jaxpr)  # (the gather's: (6, 32, 342))
        assert (6, 32, 342) not in shapes and (6, 1, 32, 342) not in shapes, mode
    # a table per sample (networks batched too) still works, through each sample's entries
    tables = jax.tree_util.tree_map(lambda a: jnp.stack([a, 2 * a]), table)
    both = jax.vmap(lambda t, x, p: network.table_forward(small, t, x, p, "constant"))(
        tables, x[:2], ph[:2])
    np.testing.assert_allclose(both[0], network.table_forward(small, table, x[0], ph[0], "constant"),
                               atol=1e-5)
    with pytest.raises(ValueError, match="table mode"):
        network.table_forward(small, table, x[0], ph[0], "nearest")


def test_nnx_module_matches_functional():
    m = network.PFNN((10, 16, 16, 7), rngs=nnx.Rngs(params=0, dropout=1))
    x, ph = inputs(4, n_in=10, seed=7)
    np.testing.assert_allclose(m(x, ph), network.pfnn_forward(m.params(), x, ph), atol=1e-6)
    y_drop = m(x, ph, rngs=nnx.Rngs(dropout=3))
    assert not np.allclose(y_drop, m(x, ph))
    state = nnx.to_pure_dict(nnx.state(m, nnx.Param))
    assert set(state) == {"W0", "b0", "W1", "b1", "W2", "b2"}


def test_released_network_forward_matches_phase_file():
    """The forward of the recovered control points equals Holden's file 013 network."""
    folder = require_shared(NETWORK)
    params, norm, info = export.load_network(folder)
    assert info["residual"] < 1e-4 and norm["Xstd"].shape == (342,)
    f13 = holden_format.load_phase_files(folder, indices=[13])[13]
    x = (np.random.default_rng(0).normal(size=(3, 342)) * norm["Xstd"] + norm["Xmean"])
    xn = jnp.asarray((x - norm["Xmean"]) / norm["Xstd"], jnp.float32)
    ph = jnp.full((3,), TWO_PI * 13 / 50, jnp.float32)
    y = network.pfnn_forward({k: jnp.asarray(v) for k, v in params.items()}, xn, ph)
    y_file = network.pfnn_forward_at({k: jnp.asarray(v) for k, v in f13.items()}, xn)
    np.testing.assert_allclose(y, y_file, atol=1e-4)
