import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pfnn_jax.body.skeleton import fk
from pfnn_jax.geometry import quat
from pfnn_jax.solvers import ik

seeds = st.integers(0, 2**31 - 1)
two_bone = jax.jit(ik.two_bone_ik)  # compiled once: eager op-by-op dispatch is slow
fabrik = jax.jit(ik.fabrik, static_argnames=("iterations", "tolerance"))


def two_bone_case(seed, reachable=True):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=3) * 10
    l1, l2 = rng.uniform(5, 50, size=2)
    d1 = rng.normal(size=3)
    d1 /= np.linalg.norm(d1)
    d2 = rng.normal(size=3)
    d2 /= np.linalg.norm(d2)
    b = a + l1 * d1
    c = b + l2 * d2
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    lo, hi = abs(l1 - l2), l1 + l2
    dist = rng.uniform(lo + 0.02 * hi, 0.98 * hi) if reachable else rng.uniform(1.05, 3) * hi
    target = a + dist * u
    pole = a + rng.normal(size=3) * 30
    f = lambda v: jnp.asarray(v, jnp.float32)
    return f(a), f(b), f(c), f(target), f(pole), l1, l2


@given(seeds)
def test_two_bone_reachable(seed):
    a, b, c, t, pole, l1, l2 = two_bone_case(seed)
    b2, c2 = two_bone(a, b, c, t, pole)
    L = l1 + l2
    np.testing.assert_allclose(np.linalg.norm(c2 - t), 0.0, atol=1e-5 * L * 10)
    np.testing.assert_allclose(np.linalg.norm(b2 - a), l1, rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(c2 - b2), l2, rtol=1e-5)
    # pole side: the mid joint lies on the pole's side of the a-target line
    u = (t - a) / np.linalg.norm(t - a)
    rej = lambda v: v - np.dot(v, u) * u
    assert np.dot(rej(np.asarray(b2 - a)), rej(np.asarray(pole - a))) > 0
    # the pole plane contains b: (b - a) is in span(u, pole - a)
    n = np.cross(np.asarray(u), np.asarray(pole - a))
    n /= np.linalg.norm(n)
    assert abs(np.dot(np.asarray(b2 - a), n)) < 1e-3 * L


def test_two_bone_reaches_to_1e5_of_chain_length():
    errs = []
    for seed in range(200):
        a, b, c, t, pole, l1, l2 = two_bone_case(seed)
        _, c2 = two_bone(a, b, c, t, pole)
        errs.append(float(np.linalg.norm(c2 - t)) / (l1 + l2))
    assert max(errs) < 1e-5, max(errs)


@given(seeds)
def test_two_bone_unreachable_straight(seed):
    a, b, c, t, pole, l1, l2 = two_bone_case(seed, reachable=False)
    b2, c2 = two_bone(a, b, c, t, pole)
    u = (t - a) / np.linalg.norm(t - a)
    np.testing.assert_allclose(b2, a + l1 * u, atol=1e-4 * (l1 + l2))
    np.testing.assert_allclose(c2, a + (l1 + l2) * u, atol=1e-4 * (l1 + l2))
    _, _, reached = ik.two_bone_ik_rotations(a, b, c, t, pole)
    assert not bool(reached)


def test_two_bone_batched_and_jit():
    cases = [two_bone_case(s) for s in range(64)]
    stack = [jnp.stack([c[i] for c in cases]) for i in range(5)]
    f = jax.jit(ik.two_bone_ik)
    b2, c2 = f(*stack)
    assert b2.shape == (64, 3)
    for i in (0, 17, 63):
        bi, ci = ik.two_bone_ik(*cases[i][:5])
        np.testing.assert_allclose(b2[i], bi, atol=1e-4)
        np.testing.assert_allclose(c2[i], ci, atol=1e-4)
    bv, cv = jax.vmap(ik.two_bone_ik)(*stack)
    np.testing.assert_allclose(bv, b2, atol=1e-4)


def test_two_bone_degenerate_cases_finite():
    a = jnp.zeros(3)
    b = jnp.array([0.0, -40.0, 0.0])
    c = jnp.array([0.0, -80.0, 0.0])  # already straight
    pole = jnp.array([0.0, -40.0, 50.0])
    cases = {
        "straight chain": (a, b, c, jnp.array([0.0, -60.0, 10.0]), pole),
        "target at root": (a, b, c, a, pole),
        "target on pole line": (a, b, c, jnp.array([0.0, -30.0, 37.5]), pole * 0.6),
        "pole at root": (a, b, c, jnp.array([0.0, -60.0, 10.0]), a),
        "zero upper bone": (a, a, c, jnp.array([0.0, -60.0, 10.0]), pole),
        "zero lower bone": (a, b, b, jnp.array([0.0, -30.0, 10.0]), pole),
        "all coincident": (a, a, a, jnp.array([1.0, 2.0, 3.0]), pole),
    }
    for name, args in cases.items():
        b2, c2 = ik.two_bone_ik(*args)
        assert np.all(np.isfinite(b2)) and np.all(np.isfinite(c2)), name
        l1 = np.linalg.norm(args[1] - args[0])
        l2 = np.linalg.norm(args[2] - args[1])
        np.testing.assert_allclose(np.linalg.norm(b2 - a), l1, atol=1e-3, err_msg=name)
        np.testing.assert_allclose(np.linalg.norm(c2 - b2), l2, atol=1e-3, err_msg=name)
    # straight chain, reachable target: bends towards the pole (+z) with a minimal rotation
    # (no 180-degree twist of the leg about its own axis)
    b2, c2 = ik.two_bone_ik(*cases["straight chain"])
    np.testing.assert_allclose(c2, [0.0, -60.0, 10.0], atol=1e-3)
    assert float(b2[2]) > 0
    qa, qb, _ = ik.two_bone_ik_rotations(*cases["straight chain"])
    assert float(quat.quat_angle_between(qa, quat.identity())) < np.pi / 2
    assert float(quat.quat_angle_between(qb, quat.identity())) < np.pi / 2
    g = jax.grad(lambda t: jnp.sum(ik.two_bone_ik(a, b, c, t, pole)[1]))(jnp.array([0.0, -60.0, 10.0]))
    assert np.all(np.isfinite(g))


def test_two_bone_weight_and_soften():
    a, b, c, t, pole, l1, l2 = two_bone_case(3)
    b0, c0 = ik.two_bone_ik(a, b, c, t, pole, weight=0.0)
    np.testing.assert_allclose(b0, b, atol=1e-4)
    np.testing.assert_allclose(c0, c, atol=1e-4)
    bh, ch = ik.two_bone_ik(a, b, c, t, pole, weight=0.5)
    d_half = float(np.linalg.norm(ch - t))
    assert 1e-3 < d_half < float(np.linalg.norm(c - t))
    # softening: a target at 99% of the reach is not reached, distance compressed
    u = (t - a) / np.linalg.norm(t - a)
    t99 = a + 0.99 * (l1 + l2) * u
    _, cs = ik.two_bone_ik(a, b, c, t99, pole, soften=0.8)
    reach = float(np.linalg.norm(cs - a))
    assert 0.8 * (l1 + l2) < reach < 0.99 * (l1 + l2)
    np.testing.assert_allclose(float(ik.soften_distance(jnp.float32(0.5), 1.0, 0.8)), 0.5)


def test_two_bone_local_corrections_on_skeleton():
    """Corrections multiplied onto local rotations move the FK end effector onto the target."""
    parents = (-1, 0, 1, 2)  # pelvis -> hip -> knee -> ankle
    rng = np.random.default_rng(0)
    q = rng.normal(size=(4, 4)).astype(np.float32)
    lrot = quat.quat_normalize(jnp.asarray(q))
    lpos = jnp.array([[0, 90, 0], [10, -5, 0], [0, -42, 3], [0, -40, -2]], jnp.float32)
    grot, gpos = fk(lrot, lpos, parents)
    a, b, c = gpos[1], gpos[2], gpos[3]
    target = a + 0.8 * (c - a) + jnp.array([5.0, 3.0, -4.0])
    pole = b + jnp.array([0.0, 0.0, 30.0])
    qa, qb, reached = ik.two_bone_ik_rotations(a, b, c, target, pole)
    assert bool(reached)
    ca, cb = ik.two_bone_local_corrections(grot[1], grot[2], qa, qb)
    lrot2 = lrot.at[1].set(quat.quat_mul(lrot[1], ca)).at[2].set(quat.quat_mul(lrot[2], cb))
    _, gpos2 = fk(lrot2, lpos, parents)
    np.testing.assert_allclose(gpos2[3], target, atol=1e-3)
    b_pos, _ = ik.two_bone_ik(a, b, c, target, pole)
    np.testing.assert_allclose(gpos2[2], b_pos, atol=1e-3)
    np.testing.assert_allclose(gpos2[:2], gpos[:2], atol=1e-5)


# --- FABRIK ----------------------------------------------------------------------------

def random_chain(rng, n):
    lengths = rng.uniform(1.0, 10.0, size=n - 1)
    dirs = rng.normal(size=(n - 1, 3))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    root = rng.normal(size=3) * 5
    pts = np.concatenate([root[None], root + np.cumsum(lengths[:, None] * dirs, 0)])
    return pts.astype(np.float32), lengths


def reachable_target(rng, chain, lengths, margin=0.05):
    total = lengths.sum()
    lo = max(0.0, 2 * lengths.max() - total)
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    low, high = lo + margin * total, (1 - margin) * total
    dist = rng.uniform(low, high) if high > low else total  # 2 joints: only the sphere
    return (chain[0] + dist * u).astype(np.float32)


def check_lengths(chain_new, lengths, rtol=1e-5):
    got = np.linalg.norm(np.diff(np.asarray(chain_new, np.float64), axis=-2), axis=-1)
    np.testing.assert_allclose(got, np.broadcast_to(lengths, got.shape), rtol=rtol)


@settings(max_examples=10)
@given(seeds, st.integers(2, 7))
def test_fabrik_reachable(seed, n):
    rng = np.random.default_rng(seed)
    chain, lengths = random_chain(rng, n)
    target = reachable_target(rng, chain, lengths)
    tol = 1e-3 * lengths.sum()
    out, res = fabrik(jnp.asarray(chain), jnp.asarray(target), iterations=300, tolerance=tol)
    assert float(res) <= tol, (float(res), tol)
    np.testing.assert_allclose(np.linalg.norm(out[-1] - target), float(res), atol=1e-5)
    np.testing.assert_allclose(out[0], chain[0], atol=1e-6)  # root fixed
    check_lengths(out, lengths)


@settings(max_examples=15)
@given(seeds, st.integers(2, 6))
def test_fabrik_unreachable_straight(seed, n):
    rng = np.random.default_rng(seed)
    chain, lengths = random_chain(rng, n)
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    target = chain[0] + u * lengths.sum() * rng.uniform(1.01, 4)
    out, res = fabrik(jnp.asarray(chain), jnp.asarray(target, jnp.float32))
    cum = np.concatenate([[0], np.cumsum(lengths)])
    np.testing.assert_allclose(out, chain[0] + cum[:, None] * u, atol=1e-4 * lengths.sum())
    np.testing.assert_allclose(float(res), np.linalg.norm(target - chain[0]) - lengths.sum(),
                               rtol=1e-4)


def test_fabrik_batched_vmap_jit_and_masking():
    rng = np.random.default_rng(1)
    chains, targets = [], []
    for _ in range(256):
        c, l = random_chain(rng, 5)
        chains.append(c)
        targets.append(reachable_target(rng, c, l))
    chains, targets = jnp.asarray(np.stack(chains)), jnp.asarray(np.stack(targets))
    f = jax.jit(lambda c, t: ik.fabrik(c, t, iterations=300, tolerance=1e-3))
    out, res = f(chains, targets)
    assert out.shape == (256, 5, 3) and res.shape == (256,)
    assert float(jnp.max(res)) <= 1e-3
    out_v, res_v = jax.vmap(lambda c, t: ik.fabrik(c, t, iterations=300, tolerance=1e-3))(chains, targets)
    # vmap and broadcasting: masked convergence gives each chain its own iterate count
    np.testing.assert_allclose(out_v, out, atol=1e-4)
    one, _ = ik.fabrik(chains[7], targets[7], iterations=300, tolerance=1e-3)
    np.testing.assert_allclose(one, out[7], atol=1e-4)
    # a chain already at its target is left untouched
    c0 = chains[:2]
    same, r0 = ik.fabrik(c0, c0[:, -1], tolerance=1e-4)
    np.testing.assert_array_equal(same, c0)


def test_fabrik_degenerate():
    chain = jnp.array([[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 3, 0]], jnp.float32)  # straight
    for target in ([1.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.5, 0.0], [0.0, -2.0, 0.0]):
        out, res = ik.fabrik(chain, jnp.asarray(target), iterations=300, tolerance=1e-4)
        assert np.all(np.isfinite(out)), target
        assert float(res) <= 1e-4, (target, float(res))
        check_lengths(out, np.ones(3), rtol=1e-4)
        np.testing.assert_allclose(out[0], 0.0, atol=1e-6)
    # zero-length bone in the chain
    zc = jnp.array([[0, 0, 0], [0, 1, 0], [0, 1, 0], [0, 2, 0]], jnp.float32)
    out, res = ik.fabrik(zc, jnp.array([1.0, 1.0, 0.0]), iterations=50)
    assert np.all(np.isfinite(out))
    check_lengths(np.asarray(out)[[0, 1, 3]], np.array([1.0, 1.0]), rtol=1e-4)
    with pytest.raises(ValueError, match="at least 2"):
        ik.fabrik(jnp.zeros((1, 3)), jnp.zeros(3))


def test_fabrik_pole():
    rng = np.random.default_rng(5)
    for _ in range(20):
        chain, lengths = random_chain(rng, 3)
        target = reachable_target(rng, chain, lengths, margin=0.1)
        pole = rng.normal(size=3).astype(np.float32) * 20
        out, res = fabrik(jnp.asarray(chain), jnp.asarray(target), pole=jnp.asarray(pole),
                             iterations=100, tolerance=1e-4)
        assert float(res) < 1e-3
        check_lengths(out, lengths)
        u = (out[2] - out[0]) / np.linalg.norm(out[2] - out[0])
        u = np.asarray(u)

        def rej(v, u=u):
            return np.asarray(v) - np.dot(np.asarray(v), u) * u

        mid = rej(out[1] - out[0])
        pv = rej(pole - out[0])
        assert np.dot(mid, pv) > 0  # the middle joint bends towards the pole


def test_fabrik_hinge_and_cone_constraints():
    chain = jnp.array([[0, 0, 0], [0, 0, 1], [0, 0, 2], [0, 0, 3]], jnp.float32)
    cons = ik.JointConstraints.none(4).with_hinge(1, [1.0, 0.0, 0.0], 0.0, np.pi / 2)
    cons = cons.with_hinge(2, [1.0, 0.0, 0.0], 0.0, np.pi / 2)
    target = jnp.array([0.3, 1.2, 1.5])
    out, res = ik.fabrik(chain, target, constraints=cons, iterations=100, tolerance=1e-4)
    out = np.asarray(out)
    check_lengths(out, np.ones(3), rtol=1e-4)
    for i in (1, 2):  # bone i stays in the hinge plane (x constant) and bends within limits
        d = out[i + 1] - out[i]
        pd = out[i] - out[i - 1]
        assert abs(d[0]) < 1e-4  # normal to the world x hinge axis
        ang = np.arctan2(np.dot([1, 0, 0], np.cross(pd, d)), np.dot(pd, d))
        assert -1e-4 <= ang <= np.pi / 2 + 1e-4
    cone = ik.JointConstraints.none(4).with_cone(1, 0.3).with_cone(2, 0.3)
    out, _ = ik.fabrik(chain, jnp.array([2.0, 0.0, 0.5]), constraints=cone, iterations=50)
    out = np.asarray(out)
    for i in (1, 2):
        d, pd = out[i + 1] - out[i], out[i] - out[i - 1]
        cosang = np.dot(d, pd) / np.linalg.norm(d) / np.linalg.norm(pd)
        assert np.arccos(np.clip(cosang, -1, 1)) <= 0.3 + 1e-3
    check_lengths(out, np.ones(3), rtol=1e-4)


def test_two_bone_matches_numpy_reference():
    from pfnn_jax.controller.reference import two_bone_ik_numpy

    for seed in range(30):
        for reachable in (True, False):
            a, b, c, t, pole, l1, l2 = two_bone_case(seed, reachable)
            b2, c2 = two_bone(a, b, c, t, pole)
            rb, rc = two_bone_ik_numpy(a, b, c, t, pole)
            np.testing.assert_allclose(b2, rb, atol=2e-4 * (l1 + l2))
            np.testing.assert_allclose(c2, rc, atol=2e-4 * (l1 + l2))


def test_fabrik_matches_numpy_reference_iterate_for_iterate():
    from pfnn_jax.controller.reference import fabrik_numpy

    rng = np.random.default_rng(11)
    solve = jax.jit(ik.fabrik, static_argnames=("iterations", "tolerance"))
    for n in (2, 3, 6):
        cases = [random_chain(rng, n) for _ in range(5)]
        chains = np.stack([c for c, _ in cases])
        targets = np.stack([reachable_target(rng, c, l) for c, l in cases])
        for iters in (1, 3, 32):
            out, res = solve(jnp.asarray(chains), jnp.asarray(targets), iterations=iters,
                             tolerance=1e-3)
            for k, (chain, lengths) in enumerate(cases):
                ref, rres = fabrik_numpy(chain, targets[k], iterations=iters, tolerance=1e-3)
                np.testing.assert_allclose(out[k], ref, atol=1e-3 * lengths.sum())
                np.testing.assert_allclose(float(res[k]), rres, atol=1e-3 * lengths.sum())


def test_batches_of_100k_chains():
    rng = np.random.default_rng(2)
    n = 100_000
    a = np.zeros((n, 3), np.float32)
    b = a + np.array([0.0, -40.0, 0.0], np.float32) + rng.normal(size=(n, 3)).astype(np.float32)
    c = b + np.array([0.0, -40.0, 5.0], np.float32)
    t = a + np.array([0.0, -60.0, 15.0], np.float32) + rng.normal(size=(n, 3)).astype(np.float32)
    pole = b + np.array([0.0, 0.0, 50.0], np.float32)
    b2, c2 = jax.jit(ik.two_bone_ik)(*(jnp.asarray(v) for v in (a, b, c, t, pole)))
    assert float(jnp.max(jnp.linalg.norm(c2 - t, axis=-1))) < 1e-3
    chain = np.stack([a, b, c], axis=1)
    out, res = jax.jit(lambda ch, tg: ik.fabrik(ch, tg, iterations=64, tolerance=1e-3))(
        jnp.asarray(chain), jnp.asarray(t))
    assert out.shape == (n, 3, 3) and float(jnp.max(res)) <= 1e-3
