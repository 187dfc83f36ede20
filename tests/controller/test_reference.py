"""pfnn_jax.controller.reference, the oracles of the kernel tests, on cases with known
answers: analytic two-bone IK, FABRIK on a reachable and an unreachable target, the PFNN
at a control point and between two (the cubic through the control points)."""

from __future__ import annotations

import numpy as np
import pytest

from pfnn_jax.controller import reference

RNG = np.random.default_rng(0)


def test_two_bone_ik_reaches_a_reachable_target_keeps_the_bones_and_bends_to_the_pole():
    a, b, c = np.zeros(3), np.array([0.0, -40.0, 0.0]), np.array([0.0, -80.0, 0.0])
    target, pole = np.array([10.0, -60.0, 5.0]), np.array([0.0, -40.0, 100.0])
    b2, c2 = reference.two_bone_ik_numpy(a, b, c, target, pole)
    assert np.allclose(c2, target)
    assert np.isclose(np.linalg.norm(b2 - a), 40.0) and np.isclose(np.linalg.norm(c2 - b2), 40.0)
    u = target / np.linalg.norm(target)
    assert np.dot(b2 - np.dot(b2, u) * u, pole) > 0  # the knee points to the pole's side
    # out of reach: the straight leg towards the target
    far = np.array([0.0, -200.0, 0.0])
    b3, c3 = reference.two_bone_ik_numpy(a, b, c, far, pole)
    assert np.allclose(c3, [0.0, -80.0, 0.0]) and np.allclose(b3, [0.0, -40.0, 0.0], atol=1e-6)


def test_fabrik_converges_on_a_reachable_target_and_straightens_towards_an_unreachable_one():
    chain = np.cumsum(np.vstack([np.zeros(3), RNG.normal(size=(4, 3)) * 10.0]), 0)
    lengths = np.linalg.norm(np.diff(chain, axis=0), axis=1)
    target = chain[0] + 0.6 * lengths.sum() * np.array([0.6, 0.0, 0.8])
    p, res = reference.fabrik_numpy(chain, target, iterations=200, tolerance=1e-6)
    assert res <= 1e-6 and np.allclose(p[-1], target, atol=1e-6) and np.allclose(p[0], chain[0])
    assert np.allclose(np.linalg.norm(np.diff(p, axis=0), axis=1), lengths)
    far = chain[0] + 2.0 * lengths.sum() * np.array([0.0, 1.0, 0.0])
    p, res = reference.fabrik_numpy(chain, far)
    assert np.allclose(p[-1], chain[0] + lengths.sum() * np.array([0.0, 1.0, 0.0]))
    assert res == pytest.approx(lengths.sum())


def test_the_pfnn_reference_is_each_control_points_network_at_its_phase_and_the_cubic_between():
    k, n_in, hidden, n_out = 4, 5, 6, 3
    shapes = [(n_in, hidden), (hidden, hidden), (hidden, n_out)]  # (in, out) of each layer
    params = {f"W{i}": RNG.normal(size=(k, o, n)) * 0.5 for i, (n, o) in enumerate(shapes)}
    params.update({f"b{i}": RNG.normal(size=(k, o)) * 0.1 for i, o in enumerate([hidden, hidden, n_out])})
    x = RNG.normal(size=(1, n_in))

    def net(j, w=None):  # the plain ELU network of control point j (or of weights w)
        w = w or {name: a[j] for name, a in params.items()}
        h = x[0]
        for i in range(3):
            h = w[f"W{i}"] @ h + w[f"b{i}"]
            if i < 2:
                h = np.where(h > 0, h, np.exp(h) - 1)
        return h

    for j in range(k):  # at phase 2 pi j / k the weights are control point j's
        assert np.allclose(reference.pfnn_forward_reference(params, x, [2 * np.pi * j / k])[0], net(j))
    # halfway between control points 1 and 2: Catmull-Rom at mu = 1/2, -1/16 p0 + 9/16 p1 + 9/16 p2 - 1/16 p3
    w = {name: (-a[0] + 9 * a[1] + 9 * a[2] - a[3]) / 16 for name, a in params.items()}
    assert np.allclose(reference.pfnn_forward_reference(params, x, [2 * np.pi * 1.5 / k])[0], net(None, w))
