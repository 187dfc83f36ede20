"""Baseline networks the PFNN paper and its successors compare against.

* ``mlp``: the same 3-layer ELU network with one weight set and no phase (Holden's
  "NN without phase");
* ``mlp_phase``: the same with the phase given as two extra inputs (cos, sin) (Holden's
  "NN with phase input"; the periodic encoding avoids a jump at 2 pi);
* ``mann``: a mixture of experts in the style of MANN (Zhang, Starke et al. 2018): a
  3-layer gating network (hidden 32, ELU, softmax over K experts) picks per-sample
  blending weights ``omega`` of K expert weight sets. Blending the expert weights,
  ``W = sum_i omega_i A_i``, is linear, so it is evaluated exactly like the PFNN's wide
  GEMM with ``omega`` in place of the Catmull-Rom coefficients (no per-sample weights).
  The gating input is the current trajectory sample's gait vector, the velocities of the
  four foot joints and the phase as (cos, sin), a choice of ours for Holden's input
  layout (MANN's own gating input was foot velocities, actions and speed);
* ``mann_manifold``: the same mixture of experts gated by the learned phase manifold
  alone, as DeepPhase gates its network (Starke, Mason and Komura 2022): the gating
  input is X's phase-manifold block (2 M values of a Periodic Autoencoder's M channels,
  :mod:`pfnn_jax.body.layout`), no gaits, foot velocities or phase angle; the network
  predicts the next frame's manifold, which the controller carries
  (:func:`pfnn_jax.models.pae.advance_manifold`). It needs a database with the
  manifold (``experiments.train_phase --manifold``);
* ``pfnn_film``: the PFNN with the style entering by feature-wise linear modulation
  (FiLM, as in Mason, Starke and Komura 2022, "Real-Time Style Modelling of Human
  Locomotion via Feature-Wise Transformations and Local Motion Phases") instead of as
  input columns: each hidden layer's pre-activation ``z`` becomes
  ``z * (1 + s F_g{l}) + s F_b{l}`` before the ELU, where ``s`` is the X's style block
  (normalised style weights, so a blend of styles blends the modulation linearly) and
  ``F_g{l}`` / ``F_b{l}`` (S, hidden) are learned per style; zero at initialisation, so
  it starts as the plain PFNN. The style columns are zeroed on the network's input
  path, so the style reaches it only through the modulation. Mason et al. generate
  (gamma, beta) with a small network from a style code; with a one-hot code a linear
  generator is the same as one learned (gamma, beta) per style, which is what this is.

All share :func:`pfnn_jax.models.network.pfnn_forward`'s dropout semantics (keep probability
before every layer) and parameter layout per expert (K, out, in).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from pfnn_jax.models import dropout, network
from pfnn_jax.models import phase as phase_lib

KINDS = ("pfnn", "mlp", "mlp_phase", "mann", "mann_manifold", "pfnn_film")


def gating_indices(rig):
    """Input columns of the MANN gating input in ``rig``'s layout: the 6 gaits of the
    current trajectory sample and the velocities of the rig's heel / toe joints."""
    from pfnn_jax.body.layout import N_GAITS

    lay = rig.layout
    gaits = [lay.x_gait(g) for g in range(N_GAITS)]
    vel = [lay.x_joint_vel + 3 * j + d for j in rig.contact_joints for d in range(3)]
    return tuple(gaits + vel)


def manifold_indices(rig):
    """Input columns of the phase-manifold block in ``rig``'s layout (empty without
    learned phase channels)."""
    lay = rig.layout
    return tuple(range(lay.x_manifold, lay.x_manifold + 2 * lay.n_phases))


def style_indices(rig):
    """Input columns of the style block in ``rig``'s layout (empty without styles)."""
    lay = rig.layout
    return tuple(range(lay.x_style, lay.x_style + lay.n_styles))


def condition_indices(kind, rig):
    """The input columns a ``kind`` reads apart from its main input: MANN's gating
    columns, the manifold-gated MANN's manifold columns, the FiLM variant's style
    columns; None for the others."""
    if kind == "mann":
        return gating_indices(rig)
    if kind not in _NEEDED_COLUMNS:
        return None
    columns, missing = _NEEDED_COLUMNS[kind]
    idx = columns(rig)
    if not idx:
        raise ValueError(f"{kind}: rig {rig.name!r} has no {missing}")
    return idx


# the kinds that need columns a plain rig lacks: (their columns, what gives them)
_NEEDED_COLUMNS = {
    "mann_manifold": (manifold_indices, "learned phase channels (a database written by "
                                        "experiments.train_phase --manifold has them)"),
    "pfnn_film": (style_indices, "styles (a styled database, data.styles, gives them)"),
}


def init(kind, key, layer_sizes, n_control=4, n_experts=4, gating_hidden=32, n_gating_in=None):
    """Parameters of a network ``kind`` (see the module docstring). MANN needs
    ``n_gating_in``, the number of its gating columns (``len(gating_indices(rig))``;
    ``mann_manifold``: ``len(manifold_indices(rig))``); ``pfnn_film`` the number of
    styles there."""
    if kind == "pfnn":
        return network.init_pfnn(key, layer_sizes, n_control)
    if kind == "pfnn_film":
        if not n_gating_in:
            raise ValueError("baselines.init: pfnn_film needs n_gating_in (the number of styles)")
        params = network.init_pfnn(key, layer_sizes, n_control)
        for i, width in enumerate(layer_sizes[1:-1]):
            params[f"F_g{i}"] = jnp.zeros((n_gating_in, width))
            params[f"F_b{i}"] = jnp.zeros((n_gating_in, width))
        return params
    if kind in ("mlp", "mlp_phase"):
        sizes = list(layer_sizes)
        if kind == "mlp_phase":
            sizes[0] += 2
        return network.init_pfnn(key, tuple(sizes), n_control=1)
    if kind in ("mann", "mann_manifold"):
        k1, k2 = jax.random.split(key)
        params = network.init_pfnn(k1, layer_sizes, n_control=n_experts)
        if n_gating_in is None:
            raise ValueError("baselines.init: MANN needs n_gating_in (len(gating_indices(rig)))")
        g_in = n_gating_in + (2 if kind == "mann" else 0)  # the phase's (cos, sin): labelled MANN only
        gsizes = (g_in, gating_hidden, gating_hidden, n_experts)
        keys = jax.random.split(k2, 3)
        for i, (a, b) in enumerate(zip(gsizes[:-1], gsizes[1:], strict=True)):
            bound = math.sqrt(6.0 / (a + b))  # Glorot uniform, as MANN's gating
            params[f"G{i}"] = jax.random.uniform(keys[i], (b, a), minval=-bound, maxval=bound)
            params[f"g{i}"] = jnp.zeros((b,))
        return params
    raise ValueError(f"unknown network kind {kind!r}; expected one of {KINDS}")


def _phase_features(phase):
    return jnp.stack([jnp.cos(phase), jnp.sin(phase)], axis=-1)


def gating(params, x, phase, *, idx, dropout_key=None, keep_prob=0.7, dropout_rng="threefry",
           phase_features=True):
    """MANN gating weights (B, K), softmax over experts; ``idx``: the gating columns of x
    (:func:`gating_indices` of the data's rig); ``phase_features``: the phase's (cos, sin)
    appended (off for ``mann_manifold``, whose columns are the manifold)."""
    g = x[:, jnp.asarray(idx)]
    if phase_features:
        g = jnp.concatenate([g, _phase_features(phase)], -1)
    keys = jax.random.split(dropout_key, 3) if dropout_key is not None else None
    for i in range(3):
        if keys is not None:
            g = dropout.dropout(keys[i], g, keep_prob, dropout_rng)
        g = g @ params[f"G{i}"].T + params[f"g{i}"]
        if i < 2:
            g = network.elu(g)
    return jax.nn.softmax(g, axis=-1)


def film_forward(params, x, phase, *, style_idx, dropout_key=None, keep_prob=0.7,
                 interpolation="cubic", formulation="wide", dropout_rng="threefry"):
    """The ``pfnn_film`` network (module docstring); x (B, n_in) normalised, phase (B,)
    radians, ``style_idx`` the style columns of x -> (B, n_out). Dropout as the PFNN's,
    on the main path only (the style modulation is never dropped)."""
    if formulation == "holden_theano":
        raise ValueError("pfnn_film: the holden_theano formulation is the plain PFNN's only")
    cols = jnp.asarray(style_idx)
    s = x[:, cols]
    h = x.at[:, cols].set(0.0)
    n = network.num_layers(params)
    c = phase_lib.phase_weights(phase, params["W0"].shape[0], interpolation).astype(h.dtype)
    layer = network.FORMULATIONS[formulation]
    keys = jax.random.split(dropout_key, n) if dropout_key is not None else None
    for i in range(n):
        if keys is not None:
            h = dropout.dropout(keys[i], h, keep_prob, dropout_rng)
        h = layer(params[f"W{i}"], params[f"b{i}"], h, c)
        if i < n - 1:
            h = network.elu(h * (1.0 + s @ params[f"F_g{i}"]) + s @ params[f"F_b{i}"])
    return h


def forward(kind, params, x, phase, *, dropout_key=None, keep_prob=0.7, interpolation="cubic",
            formulation="wide", gating_idx=None, dropout_rng="threefry"):
    """Forward pass of any ``kind``; x (B, n_in), phase (B,) radians -> (B, n_out).
    ``gating_idx``: the columns of :func:`condition_indices` (MANN's gating columns, the
    FiLM variant's style columns; required for those two). ``dropout_rng``: see
    :mod:`pfnn_jax.models.dropout`."""
    drop = {"dropout_key": dropout_key, "keep_prob": keep_prob, "dropout_rng": dropout_rng}
    if kind == "pfnn":
        return network.pfnn_forward(params, x, phase, interpolation=interpolation,
                                    formulation=formulation, **drop)
    if kind == "pfnn_film":
        if gating_idx is None:
            raise ValueError("baselines.forward: pfnn_film needs gating_idx (style_indices(rig))")
        return film_forward(params, x, phase, style_idx=gating_idx, interpolation=interpolation,
                            formulation=formulation, **drop)
    zero = jnp.zeros(x.shape[:-1])
    if kind == "mlp":
        return network.pfnn_forward(params, x, zero, interpolation="constant", **drop)
    if kind == "mlp_phase":
        xp = jnp.concatenate([x, _phase_features(phase)], -1)
        return network.pfnn_forward(params, xp, zero, interpolation="constant", **drop)
    if kind in ("mann", "mann_manifold"):
        if gating_idx is None:
            raise ValueError("baselines.forward: MANN needs gating_idx (condition_indices(kind, rig))")
        kg, kn = jax.random.split(dropout_key) if dropout_key is not None else (None, None)
        omega = gating(params, x, phase, dropout_key=kg, keep_prob=keep_prob, idx=gating_idx,
                       dropout_rng=dropout_rng, phase_features=kind == "mann")
        expert = {k: v for k, v in params.items() if k[0] in "Wb"}
        return network.blend_forward(expert, x, omega, dropout_key=kn, keep_prob=keep_prob,
                                     dropout_rng=dropout_rng)
    raise ValueError(f"unknown network kind {kind!r}; expected one of {KINDS}")


def count(params) -> int:
    return int(sum(v.size for v in jax.tree_util.tree_leaves(params)))
