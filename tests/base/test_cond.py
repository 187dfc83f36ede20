"""pfnn_jax.base.cond against jax.lax.cond: element by element the same results, vmapped at
every share of true predicates (none, a few, each tier's size, more, all), with batched
and unbatched operands, pytrees, inside a scan and nested vmaps; the batched rule runs
the true branch on as few elements as its tier allows."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax.base.cond import cond


def expensive(x, y, s):
    return {"a": jnp.sin(x) * y[..., 0] + s, "b": x[..., None] * y}


def cheap(x, y, s):
    return {"a": x + s, "b": y}


def _inputs(n, seed=0):
    rng = np.random.default_rng(seed)
    return (jnp.asarray(rng.normal(size=n), jnp.float32), jnp.asarray(rng.normal(size=(n, 3)), jnp.float32),
            jnp.float32(0.5))


@pytest.mark.parametrize("n_true", [0, 1, 4, 5, 8, 9, 16, 17, 31, 32])
def test_vmapped_equals_lax_cond_at_every_share(n_true):
    x, y, s = _inputs(32, seed=n_true)
    pred = jnp.asarray(np.random.default_rng(n_true).permutation(32) < n_true)
    ours = jax.jit(jax.vmap(lambda p, x, y: cond(p, expensive, cheap, x, y, s, tiers=(8, 4, 2))))(pred, x, y)
    want = jax.jit(jax.vmap(lambda p, x, y: jax.lax.cond(p, expensive, cheap, x, y, s)))(pred, x, y)
    compacted = 0 < n_true <= 16  # the true rows gathered into a batch of 4, 8 or 16
    for k in want:
        if compacted:  # a smaller batch's loops are vectorised differently: last bits of sin
            np.testing.assert_allclose(ours[k], want[k], rtol=1e-6, atol=1e-6, err_msg=k)
        else:
            np.testing.assert_array_equal(ours[k], want[k], err_msg=k)
    # unbatched operands broadcast; an unbatched predicate is an ordinary cond
    ours = jax.vmap(lambda p, x: cond(p, expensive, cheap, x, y[0], s))(pred, x)
    want = jax.vmap(lambda p, x: jax.lax.cond(p, expensive, cheap, x, y[0], s))(pred, x)
    np.testing.assert_allclose(ours["b"], want["b"], rtol=1e-6, atol=1e-6)
    ours = jax.vmap(lambda x, y: cond(n_true > 3, expensive, cheap, x, y, s))(x, y)
    np.testing.assert_array_equal(ours["a"], (expensive if n_true > 3 else cheap)(x, y, s)["a"])


def test_unbatched_nested_and_scanned():
    x, y, s = _inputs(12, seed=3)
    pred = x > 0.3
    for i in (0, 5):
        one = cond(pred[i], expensive, cheap, x[i], y[i], s)
        want = jax.lax.cond(pred[i], expensive, cheap, x[i], y[i], s)
        np.testing.assert_array_equal(one["a"], want["a"])
    nested = jax.vmap(jax.vmap(lambda p, x, y: cond(p, expensive, cheap, x, y, s)))(
        pred.reshape(3, 4), x.reshape(3, 4), y.reshape(3, 4, 3))
    flat = jax.vmap(lambda p, x, y: jax.lax.cond(p, expensive, cheap, x, y, s))(pred, x, y)
    np.testing.assert_array_equal(nested["b"].reshape(12, 3), flat["b"])

    def body(carry, xs):
        p, x, y = xs
        out = cond(p, expensive, cheap, x, y, carry)
        return carry + 1.0, out["a"]

    scanned = jax.jit(jax.vmap(lambda p, x, y: jax.lax.scan(body, s, (p, x, y))[1]))(
        pred.reshape(3, 4), x.reshape(3, 4), y.reshape(3, 4, 3))
    for r in range(3):
        for t in range(4):
            want = jax.lax.cond(pred[4 * r + t], expensive, cheap, x[4 * r + t], y[4 * r + t], s + t)["a"]
            np.testing.assert_array_equal(scanned[r, t], want)


def _sin_sizes(tiers, n=32):
    """The batch sizes ``true_fun`` (its sin) runs at in each branch of the batched rule."""
    x, y, s = _inputs(n)
    fn = jax.vmap(lambda p, x, y: cond(p, expensive, cheap, x, y, s, **tiers))
    switch = [e for e in jax.make_jaxpr(fn)(x > 0, x, y).jaxpr.eqns if e.primitive.name == "cond"]
    assert len(switch) == 1
    return [sorted({v.aval.shape for e in b.jaxpr.eqns if e.primitive.name == "sin" for v in e.outvars})
            for b in switch[0].params["branches"]]


def test_true_branch_runs_on_the_tier_sizes_only():
    # none true; at most half (the default tier); more (both branches over all rows)
    assert _sin_sizes({}) == [[], [(16,)], [(32,)]]
    assert _sin_sizes({"tiers": (8, 4, 2)}) == [[], [(4,)], [(8,)], [(16,)], [(32,)]]
    assert _sin_sizes({"tiers": ()}) == [[], [(32,)]]  # one copy: none true, or all rows
    assert _sin_sizes({}, n=1) == [[], [(1,)]]  # a batch of one has no tier
    x, y, s = _inputs(1)
    out = jax.vmap(lambda p, x, y: cond(p, expensive, cheap, x, y, s))(jnp.array([True]), x, y)
    np.testing.assert_array_equal(out["a"], expensive(x, y, s)["a"])
