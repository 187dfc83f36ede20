"""Slow, obvious numpy references for the fast kernels (one chain at a time).

They are written independently of the JAX versions (plain loops, float64, no shared
helpers) and serve two purposes: tests compare the kernels against them, and
``python -m experiments.bench`` reports the kernels' speed-up over them.
The PFNN forward reference lives beside the network (``network.pfnn_forward_reference``).
"""

from __future__ import annotations

import numpy as np


def _unit(v):
    n = np.linalg.norm(v)
    return v / n if n > 1e-12 else v * 0.0


def two_bone_ik_numpy(a, b, c, target, pole):
    """Positions (b_new, c_new) of analytic two-bone IK for ONE chain (3-vectors)."""
    a, b, c, target, pole = (np.asarray(v, np.float64) for v in (a, b, c, target, pole))
    l1 = np.linalg.norm(b - a)
    l2 = np.linalg.norm(c - b)
    d = target - a
    dist = np.linalg.norm(d)
    u = _unit(d)
    reach = min(max(dist, abs(l1 - l2)), l1 + l2)
    v = (pole - a) - np.dot(pole - a, u) * u
    v = _unit(v)
    if l1 < 1e-12 or reach < 1e-12:
        cos_a = 1.0
    else:
        cos_a = np.clip((l1 * l1 + reach * reach - l2 * l2) / (2 * l1 * reach), -1.0, 1.0)
    sin_a = np.sqrt(max(0.0, 1.0 - cos_a * cos_a))
    b_new = a + l1 * (cos_a * u + sin_a * v)
    c_new = a + reach * u
    return b_new, c_new


def fabrik_numpy(chain, target, iterations=32, tolerance=1e-3):
    """FABRIK (Aristidou and Lasenby 2011) for ONE unconstrained chain (N, 3).

    Returns (chain_new, residual); unreachable targets give the straight chain.
    """
    p = np.array(chain, np.float64)
    target = np.asarray(target, np.float64)
    n = len(p)
    lengths = np.linalg.norm(p[1:] - p[:-1], axis=-1)
    root = p[0].copy()
    if np.linalg.norm(target - root) >= lengths.sum():
        u = _unit(target - root)
        cum = np.concatenate([[0.0], np.cumsum(lengths)])
        p = root + cum[:, None] * u
        return p, float(np.linalg.norm(p[-1] - target))
    for _ in range(iterations):
        if np.linalg.norm(p[-1] - target) <= tolerance:
            break
        p[-1] = target
        for i in range(n - 2, -1, -1):
            p[i] = p[i + 1] + lengths[i] * _unit(p[i] - p[i + 1])
        p[0] = root
        for i in range(n - 1):
            p[i + 1] = p[i] + lengths[i] * _unit(p[i + 1] - p[i])
    return p, float(np.linalg.norm(p[-1] - target))
