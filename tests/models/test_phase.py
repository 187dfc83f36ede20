import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax.io import holden_format
from pfnn_jax.models import phase
from tests.conftest import NETWORK, require_shared

TWO_PI = 2 * np.pi


def cubic_reference(cp, p):
    """Holden's train_pfnn.py cubic (y1 + mu(...) form), numpy float64, p in cycles."""
    k = cp.shape[0]
    s = (p % 1.0) * k
    mu = s - np.floor(s)
    k1 = int(np.floor(s)) % k
    y0, y1, y2, y3 = (cp[(k1 + d) % k] for d in (-1, 0, 1, 2))
    return (y1 + mu * (0.5 * y2 - 0.5 * y0) + mu**2 * (y0 - 2.5 * y1 + 2 * y2 - 0.5 * y3)
            + mu**3 * (1.5 * y1 - 1.5 * y2 + 0.5 * y3 - 0.5 * y0))


@pytest.mark.parametrize("k", [4, 5, 8])
def test_matches_holden_formula(k):
    cp = np.random.default_rng(k).normal(size=(k, 7))
    ps = np.random.default_rng(1).random(200)
    got = phase.phase_function(jnp.asarray(cp, jnp.float32), jnp.asarray(ps * TWO_PI, jnp.float32))
    ref = np.stack([cubic_reference(cp, p) for p in ps])
    np.testing.assert_allclose(got, ref, atol=2e-5)


@pytest.mark.parametrize("k", [4, 6])
def test_partition_of_unity_and_periodic(k):
    ph = jnp.linspace(-3 * TWO_PI, 3 * TWO_PI, 1001)
    w = phase.catmull_rom_weights(ph, k)
    assert w.shape == (1001, k)
    np.testing.assert_allclose(jnp.sum(w, -1), 1.0, atol=1e-6)
    w0 = phase.catmull_rom_weights(jnp.float32(0.0), k)
    w2pi = phase.catmull_rom_weights(jnp.float32(TWO_PI), k)
    np.testing.assert_allclose(w0, w2pi, atol=1e-5)
    np.testing.assert_allclose(w0, np.eye(k)[0], atol=1e-6)  # at a control point: that point
    np.testing.assert_allclose(phase.catmull_rom_weights(ph + TWO_PI, k), w, atol=1e-4)


@pytest.mark.parametrize("k", [4, 8])
def test_c1_at_every_control_point(k):
    cp = jnp.asarray(np.random.default_rng(2).normal(size=(k, 3)), jnp.float32)
    f = lambda p: phase.phase_function(cp, p)
    df = jax.jacfwd(f)
    h = 1e-3
    for i in range(k):
        p = TWO_PI * i / k
        # value continuity across the knot
        np.testing.assert_allclose(f(jnp.float32(p - h)), f(jnp.float32(p + h)), atol=0.05)
        np.testing.assert_allclose(f(jnp.float32(p)), cp[i], atol=1e-5)
        # derivative continuity: left and right derivatives agree
        np.testing.assert_allclose(df(jnp.float32(p - 1e-4)), df(jnp.float32(p + 1e-4)),
                                   atol=2e-2 * float(jnp.max(jnp.abs(cp))) * k)


def test_derivative_continuity_is_not_trivial():
    """The linear ablation is not C1: the same check must fail for it (guards the test)."""
    cp = jnp.asarray(np.random.default_rng(2).normal(size=(4, 3)), jnp.float32)
    d = jax.jacfwd(lambda p: phase.phase_function(cp, p, "linear"))
    left, right = d(jnp.float32(TWO_PI / 4 - 1e-4)), d(jnp.float32(TWO_PI / 4 + 1e-4))
    assert float(jnp.max(jnp.abs(left - right))) > 0.1


def test_gradients_finite_at_zero_and_two_pi():
    cp = jnp.asarray(np.random.default_rng(3).normal(size=(4, 2)), jnp.float32)
    for p in (0.0, TWO_PI, -1e-7):
        g = jax.grad(lambda q: jnp.sum(phase.phase_function(cp, q)))(jnp.float32(p))
        assert np.isfinite(g)


def test_bad_n_control():
    with pytest.raises(ValueError, match="n_control"):
        phase.catmull_rom_weights(jnp.float32(0.1), 3)
    with pytest.raises(ValueError, match="interpolation"):
        phase.phase_weights(jnp.float32(0.1), 4, "quintic")
    with pytest.raises(ValueError, match="table mode"):
        phase.table_interpolation(jnp.float32(0.1), "bogus")


def test_ablation_weights():
    ph = jnp.float32(TWO_PI * (1 / 4 + 0.3 / 4))
    np.testing.assert_allclose(phase.linear_weights(ph, 4), [0, 0.7, 0.3, 0], atol=1e-5)
    np.testing.assert_allclose(phase.constant_weights(ph, 4), [0, 1, 0, 0])


def test_table_modes_match_holden_cpp():
    """Holden's pfnn.cpp runtime modes on a 50-entry table of a random cubic."""
    cp = {"W": jnp.asarray(np.random.default_rng(4).normal(size=(4, 5, 3)), jnp.float32)}
    table = phase.precompute_table(cp)
    assert table["W"].shape == (50, 5, 3)
    tab = np.asarray(table["W"])
    for p in np.random.default_rng(5).random(50):
        ph = jnp.float32(p * TWO_PI)
        const = phase.table_lookup(table, ph, "constant")["W"]
        np.testing.assert_allclose(const, tab[int(p * 50)], atol=1e-6)
        k, mu = int(p * 10), p * 10 - int(p * 10)
        lin = phase.table_lookup(table, ph, "linear")["W"]
        np.testing.assert_allclose(lin, (1 - mu) * tab[5 * k] + mu * tab[5 * ((k + 1) % 10)],
                                   atol=1e-4)
        cub = phase.table_lookup(table, ph, "cubic")["W"]
        ref = cubic_reference(tab[[0, 12, 25, 37]], p)
        np.testing.assert_allclose(cub, ref, atol=1e-4)
        exact = phase.phase_function(cp, ph)["W"]
        # all three modes approximate the trained function
        np.testing.assert_allclose(cub, exact, atol=0.15)
    # batched phases
    assert phase.table_lookup(table, jnp.zeros((7,)), "cubic")["W"].shape == (7, 5, 3)


def test_reproduces_holden_release(capsys):
    """Recover the 4 control points from files 000/012/025/037 and check 013 and 049."""
    folder = require_shared(NETWORK)
    sets = holden_format.load_phase_files(folder, indices=[0, 12, 25, 37])
    cp, resid = holden_format.recover_control_points(sets)
    assert resid < 1e-4
    np.testing.assert_allclose(cp["W0"][0], sets[0]["W0"], atol=1e-9)
    np.testing.assert_allclose(cp["W1"][2], sets[25]["W1"], atol=1e-7)
    check = holden_format.load_phase_files(folder, indices=[13, 49])
    cpj = {k: jnp.asarray(v) for k, v in cp.items()}
    worst = {}
    for i in (13, 49):
        ev = phase.phase_function(cpj, jnp.float32(TWO_PI * i / 50))
        for name in cp:
            err = float(np.max(np.abs(np.asarray(ev[name]) - check[i][name])))
            worst[(i, name)] = err
            assert err < 1e-5, (i, name, err)
    with capsys.disabled():
        print("\nmax |cubic - released file|:", {f"{i:03d}/{n}": f"{e:.1e}" for (i, n), e in worst.items()})


def test_recover_rejects_ill_conditioned():
    sets = {i: {"W": np.zeros((2, 2), np.float32)} for i in (0, 12, 13)}
    with pytest.raises(ValueError, match="do not determine"):
        holden_format.recover_control_points(sets)
