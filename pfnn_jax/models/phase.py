"""The phase function: cyclic Catmull-Rom interpolation of control points.

Paper equation 1 (Holden, Komura, Saito 2017): with phase p in radians [0, 2 pi) and K
control points a_0 .. a_{K-1} (K = 4 in the paper) spaced evenly around the cycle,

    s = K p / (2 pi),  k1 = floor(s) mod K,  mu = s - floor(s),
    k0 = k1 - 1, k2 = k1 + 1, k3 = k1 + 2 (mod K),
    Theta(p) = a_k1 + mu (a_k2/2 - a_k0/2)
               + mu^2 (a_k0 - 5/2 a_k1 + 2 a_k2 - 1/2 a_k3)
               + mu^3 (3/2 a_k1 - 3/2 a_k2 + 1/2 a_k3 - 1/2 a_k0).

Regrouped per control point this is a weighted sum ``sum_k c_k(p) a_k`` with the
Catmull-Rom basis c = (-mu/2 + mu^2 - mu^3/2, 1 - 5/2 mu^2 + 3/2 mu^3,
mu/2 + 2 mu^2 - 3/2 mu^3, -mu^2/2 + mu^3/2) on (k0, k1, k2, k3); the c sum to 1.
:func:`catmull_rom_weights` returns these as a dense (..., K) vector, which is what the
fast network formulation multiplies with (see ``pfnn_jax.models.network``).

Holden's runtime (``demo/pfnn.cpp``) instead evaluates a table of 50 precomputed
parameter sets at p = i/50 cycles. :func:`table_interpolation` reproduces its three
modes: ``constant`` (entry floor(50 p)), ``linear`` (10 entries 0, 5, .., 45) and
``cubic`` (entries 0, 12, 25, 37 used as control points; 12 and 37 are phases 0.24 and
0.74, not exactly the control points, so this mode approximates the trained function).
Phases here are radians; Holden's database stores phase in cycles [0, 1).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

TWO_PI = 2.0 * math.pi
HOLDEN_TABLE_SIZE = 50
TABLE_MODES = ("constant", "linear", "cubic")


def catmull_rom_basis(mu):
    """Cubic Catmull-Rom basis (..., 4) on control points (k0, k1, k2, k3) at mu in [0, 1]
    (the one home of the formula; a numpy ``mu`` stays numpy, e.g. float64)."""
    xp = np if isinstance(mu, np.ndarray) else jnp
    mu2 = mu * mu
    mu3 = mu2 * mu
    return xp.stack(
        [
            -0.5 * mu + mu2 - 0.5 * mu3,
            1.0 - 2.5 * mu2 + 1.5 * mu3,
            0.5 * mu + 2.0 * mu2 - 1.5 * mu3,
            -0.5 * mu2 + 0.5 * mu3,
        ],
        axis=-1,
    )


def _segment(phase, n_control):
    """Segment index k1 (int) and local parameter mu for a phase in radians."""
    s = jnp.asarray(phase) * (n_control / TWO_PI)
    fl = jnp.floor(s)
    mu = s - fl
    k1 = jnp.mod(fl.astype(jnp.int32), n_control)
    return k1, mu


def catmull_rom_indices(phase, n_control: int = 4):
    """The 4 control points that the cubic uses at ``phase`` and their weights.

    Args:
      phase: (...) radians; any real value (taken modulo 2 pi).
      n_control: number K >= 4 of control points around the cycle.
    Returns:
      indices (..., 4) int32 in [0, K) for (k0, k1, k2, k3) and weights (..., 4).
    """
    if n_control < 4:
        raise ValueError(f"the cyclic cubic needs n_control >= 4, got {n_control}")
    k1, mu = _segment(phase, n_control)
    idx = jnp.mod(k1[..., None] + jnp.arange(-1, 3), n_control)
    return idx, catmull_rom_basis(mu)


def catmull_rom_weights(phase, n_control: int = 4):
    """Dense coefficients (..., n_control) multiplying each control point (sum to 1).

    ``Theta(phase) = sum_k catmull_rom_weights(phase)[..., k] * a_k`` (paper eq. 1).
    Differentiable in ``phase``; periodic with period 2 pi; C1 at every control point.
    """
    idx, w = catmull_rom_indices(phase, n_control)
    onehot = jax.nn.one_hot(idx, n_control, dtype=w.dtype)  # (..., 4, K)
    return jnp.einsum("...j,...jk->...k", w, onehot)


def catmull_rom_matrix(phases, n_control: int = 4):
    """(n, K) float64 numpy coefficients of :func:`catmull_rom_weights` at ``phases`` (n,)
    radians, for the exports' least-squares fits (float64 where jax would give float32)."""
    phases = np.asarray(phases, np.float64)
    s = np.mod(phases / TWO_PI, 1.0) * n_control
    k1 = np.floor(s).astype(int) % n_control
    basis = catmull_rom_basis(s - np.floor(s))
    A = np.zeros((len(phases), n_control))
    for j, d in enumerate((-1, 0, 1, 2)):
        np.add.at(A, (np.arange(len(phases)), (k1 + d) % n_control), basis[:, j])
    return A


def linear_weights(phase, n_control: int = 4):
    """Dense coefficients (..., K) of cyclic piecewise-linear interpolation (an ablation)."""
    k1, mu = _segment(phase, n_control)
    w = jax.nn.one_hot(k1, n_control) * (1.0 - mu)[..., None]
    return w + jax.nn.one_hot(jnp.mod(k1 + 1, n_control), n_control) * mu[..., None]


def constant_weights(phase, n_control: int = 4):
    """Dense coefficients (..., K) of piecewise-constant interpolation (an ablation)."""
    k1, _ = _segment(phase, n_control)
    return jax.nn.one_hot(k1, n_control)


INTERPOLATIONS = {"cubic": catmull_rom_weights, "linear": linear_weights,
                  "constant": constant_weights}


def phase_weights(phase, n_control: int = 4, interpolation: str = "cubic"):
    """Dense (..., K) coefficients for ``interpolation`` in {cubic, linear, constant}."""
    try:
        fn = INTERPOLATIONS[interpolation]
    except KeyError:
        raise ValueError(
            f"unknown interpolation {interpolation!r}; expected one of {sorted(INTERPOLATIONS)}"
        ) from None
    return fn(phase, n_control)


def blend(tree, weights):
    """``sum_k weights[..., k] * leaf[k]`` for every leaf with leading axis K.

    weights (..., K); each leaf (K, *s) -> (..., *s).
    """
    return jax.tree_util.tree_map(lambda a: jnp.tensordot(weights, a, axes=(-1, 0)), tree)


def phase_function(control_points, phase, interpolation: str = "cubic"):
    """Evaluate the phase function on a pytree of control points (leading axis K)."""
    k = jax.tree_util.tree_leaves(control_points)[0].shape[0]
    return blend(control_points, phase_weights(phase, k, interpolation))


# --- Holden's runtime table of precomputed phases -------------------------------------

def table_phases(n_table: int = HOLDEN_TABLE_SIZE):
    """Radian phases 2 pi i / n_table of the precomputed table (Holden: p = i/50)."""
    return jnp.arange(n_table, dtype=jnp.float32) * (TWO_PI / n_table)


def precompute_table(control_points, n_table: int = HOLDEN_TABLE_SIZE):
    """The cubic phase function at :func:`table_phases`: leaves (n_table, *s)."""
    return phase_function(control_points, table_phases(n_table))


def table_coefficients(n_table: int = HOLDEN_TABLE_SIZE, n_control: int = 4):
    """(n_table, K): each table entry's Catmull-Rom coefficients over the control points
    (entry i of :func:`precompute_table` is ``sum_k C[i, k] a_k``). Looked up like the
    entries, they give any table mode's phase function as coefficients over the control
    points (what :func:`pfnn_jax.models.network.table_forward` multiplies a batch with)."""
    return catmull_rom_weights(table_phases(n_table), n_control)


def table_interpolation(phase, mode: str = "constant", n_table: int = HOLDEN_TABLE_SIZE):
    """Table entries and weights Holden's C++ runtime blends at ``phase`` (radians).

    Returns indices (..., m) into the table and weights (..., m): m = 1 for
    ``constant`` (entry floor(n p)), 2 for ``linear`` (10 entries int(i n / 10); lerp),
    4 for ``cubic`` (entries int(i n / 4) used as Catmull-Rom control points).
    """
    p = jnp.mod(jnp.asarray(phase) / TWO_PI, 1.0)
    if mode == "constant":
        idx = jnp.mod(jnp.floor(p * n_table).astype(jnp.int32), n_table)
        return idx[..., None], jnp.ones_like(p)[..., None]
    if mode == "linear":
        sub = jnp.array([int(i * n_table / 10) for i in range(10)], jnp.int32)
        s = p * 10.0
        k = jnp.mod(jnp.floor(s).astype(jnp.int32), 10)
        mu = s - jnp.floor(s)
        idx = jnp.stack([sub[k], sub[jnp.mod(k + 1, 10)]], -1)
        return idx, jnp.stack([1.0 - mu, mu], -1)
    if mode == "cubic":
        sub = jnp.array([int(i * n_table / 4) for i in range(4)], jnp.int32)  # 0 12 25 37
        local, w = catmull_rom_indices(p * TWO_PI, 4)
        return sub[local], w
    raise ValueError(f"unknown table mode {mode!r}; expected one of {TABLE_MODES}")


def table_lookup(table, phase, mode: str = "constant"):
    """Parameters at ``phase`` from a precomputed table (leaves (n_table, *s)).

    phase (...) -> leaves (..., *s); gathers only the 1, 2 or 4 entries the mode needs.
    """
    n_table = jax.tree_util.tree_leaves(table)[0].shape[0]
    idx, w = table_interpolation(phase, mode, n_table)

    def one(a):
        if idx.ndim == 1:  # one phase: m dynamic slices (XLA's CPU gather is ~10x slower)
            out = w[0] * jax.lax.dynamic_index_in_dim(a, idx[0], keepdims=False)
            for i in range(1, idx.shape[0]):
                out = out + w[i] * jax.lax.dynamic_index_in_dim(a, idx[i], keepdims=False)
            return out
        g = a[idx]  # (..., m, *s)
        wb = w.reshape(w.shape + (1,) * (a.ndim - 1))
        return jnp.sum(wb * g, axis=w.ndim - 1)

    return jax.tree_util.tree_map(one, table)
