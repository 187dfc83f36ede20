"""The phase-functioned neural network (Holden et al. 2017, section 4).

Parameters are a dict pytree of control points in Holden's (out, in) layout::

    {"W0": (K, 512, 342), "b0": (K, 512),
     "W1": (K, 512, 512), "b1": (K, 512),
     "W2": (K, 311, 512), "b2": (K, 311)}

The network at phase p (radians) has weights ``W_l(p) = sum_k c_k(p) W_l[k]`` with the
Catmull-Rom coefficients c of :func:`pfnn_jax.models.phase.catmull_rom_weights` (paper eq. 1),
and computes (paper eq. 2-3, ELU hidden units, dropout before every layer)::

    h1 = ELU(W0(p) drop(x) + b0(p)),  h2 = ELU(W1(p) drop(h1) + b1(p)),
    y  = W2(p) drop(h2) + b2(p).

Because the blend is linear, ``W_l(p) h = sum_k c_k (W_l[k] h)``: :func:`pfnn_forward`
evaluates each layer as ONE wide GEMM of the batch against all K control points stacked
as a (K*out, in) matrix (a free reshape of the stored layout, no transpose), then a
small (B, K) x (B, K, out) contraction. It never builds a per-sample weight matrix.
The other formulations are kept for the benchmark and as references.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import nnx
from jax.custom_batching import custom_vmap

from pfnn_jax.body.rig import CMU31 as _CMU31
from pfnn_jax.models import dropout
from pfnn_jax.models import phase as phase_lib

HOLDEN_LAYER_SIZES = (_CMU31.layout.x_dim, 512, 512, _CMU31.layout.y_dim)  # 342, 512, 512, 311
HOLDEN_KEEP_PROB = 0.7


def _layer_names(n_layers):
    return [(f"W{i}", f"b{i}") for i in range(n_layers)]


def num_layers(params) -> int:
    n = sum(1 for k in params if k.startswith("W"))
    if n == 0 or any(f"b{i}" not in params or f"W{i}" not in params for i in range(n)):
        raise ValueError(f"PFNN params need keys W0..W{n - 1}, b0..b{n - 1}; got {sorted(params)}")
    return n


def init_pfnn(key, layer_sizes=HOLDEN_LAYER_SIZES, n_control: int = 4, dtype=jnp.float32):
    """Holden's initialisation: W uniform in +-sqrt(6 / (in * out)) (a product, not
    Glorot's sum), each control point drawn independently; biases zero.

    Returns the parameter dict described in the module docstring.
    """
    if len(layer_sizes) < 2:
        raise ValueError(f"layer_sizes needs at least input and output sizes, got {layer_sizes}")
    params = {}
    keys = jax.random.split(key, len(layer_sizes) - 1)
    for i, (n_in, n_out) in enumerate(zip(layer_sizes[:-1], layer_sizes[1:], strict=True)):
        bound = math.sqrt(6.0 / (n_in * n_out))
        params[f"W{i}"] = jax.random.uniform(keys[i], (n_control, n_out, n_in), dtype,
                                             -bound, bound)
        params[f"b{i}"] = jnp.zeros((n_control, n_out), dtype)
    return params


def elu(x):
    """ELU(x) = max(x, 0) + exp(min(x, 0)) - 1 (Holden's form)."""
    return jnp.maximum(x, 0.0) + jnp.expm1(jnp.minimum(x, 0.0))


def _check_inputs(params, x, phase):
    """Clear errors for missing keys and mismatched shapes (before any tracing work)."""
    num_layers(params)  # validates the W{l}/b{l} keys
    w0 = params["W0"]
    if x.shape[-1] != w0.shape[-1]:
        raise ValueError(f"x has {x.shape[-1]} features but W0 expects {w0.shape[-1]} (W0 {w0.shape})")
    if jnp.shape(phase) != x.shape[:-1]:
        raise ValueError(f"phase shape {jnp.shape(phase)} must equal x's batch shape {x.shape[:-1]}")


def _layer_wide(W, b, h, c, seg=None):
    """One layer as a single GEMM over stacked control points. h (B, in), c (B, K)."""
    k, n_out, n_in = W.shape
    z = jax.lax.dot_general(h, W.reshape(k * n_out, n_in), (((1,), (1,)), ((), ())))
    z = z.reshape(h.shape[0], k, n_out)
    return jnp.einsum("bk,bko->bo", c, z) + c @ b


def _layer_per_control(W, b, h, c, seg=None):
    """K separate GEMMs, outputs blended afterwards."""
    out = c @ b
    for k in range(W.shape[0]):
        out = out + c[:, k : k + 1] * (h @ W[k].T)
    return out


def _layer_blend_weights(W, b, h, c, seg=None):
    """Per-sample blended weights (B, out, in): what Holden's Theano graph computes."""
    Wb = jnp.einsum("bk,koi->boi", c, W)
    return jnp.einsum("boi,bi->bo", Wb, h) + c @ b


def _layer_holden_theano(W, b, h, c, seg):
    """Holden's Theano graph literally: per sample, gather the 4 control points the cubic
    uses and evaluate ``y1 + mu (...) + mu^2 (...) + mu^3 (...)`` on full weight tensors
    (``seg`` = (indices (B, 4), mu (B,)) from the phase)."""
    idx, mu = seg

    def cubic(a):
        y0, y1, y2, y3 = (a[idx[:, d]] for d in range(4))
        m = mu.reshape((-1,) + (1,) * (a.ndim - 1))
        return (y1 + m * (0.5 * y2 - 0.5 * y0) + m**2 * (y0 - 2.5 * y1 + 2.0 * y2 - 0.5 * y3)
                + m**3 * (1.5 * y1 - 1.5 * y2 + 0.5 * y3 - 0.5 * y0))

    return jnp.einsum("boi,bi->bo", cubic(W), h) + cubic(b)


FORMULATIONS = {
    "wide": _layer_wide,
    "per_control": _layer_per_control,
    "blend_weights": _layer_blend_weights,
    "holden_theano": _layer_holden_theano,
}


def pfnn_forward(params, x, phase, *, dropout_key=None, keep_prob: float = HOLDEN_KEEP_PROB,
                 interpolation: str = "cubic", formulation: str = "wide",
                 dropout_rng: str = "threefry"):
    """PFNN forward pass.

    Args:
      params: control-point dict (see module docstring), leaves (K, out, in) / (K, out).
      x: (..., n_in) normalised inputs (342 for Holden's layout).
      phase: (...) phase in radians (any real; taken modulo 2 pi).
      dropout_key: PRNG key; when given, dropout with ``keep_prob`` (the KEEP
        probability, 0.7 in the paper) is applied before each layer (inverted scaling).
      dropout_rng: the masks' random bits, ``threefry`` or ``counter``
        (:mod:`pfnn_jax.models.dropout`).
      interpolation: ``cubic`` (paper), or ``linear``/``constant`` for ablations.
      formulation: ``wide`` (fastest, default) or the references ``per_control``,
        ``blend_weights`` (per-sample weights from one einsum) and ``holden_theano``
        (per-sample weights built with Holden's gather-and-cubic graph).
    Returns:
      (..., n_out) normalised outputs (311 for Holden's layout).
    """
    _check_inputs(params, x, phase)
    batch = x.shape[:-1]
    h = x.reshape(-1, x.shape[-1])
    k = params["W0"].shape[0]
    flat_phase = jnp.reshape(phase, (-1,))
    c = phase_lib.phase_weights(flat_phase, k, interpolation).astype(h.dtype)
    seg = None
    if formulation == "holden_theano":
        if interpolation != "cubic":
            raise ValueError("the holden_theano formulation is the cubic only")
        idx, _ = phase_lib.catmull_rom_indices(flat_phase, k)
        s_ = flat_phase * (k / phase_lib.TWO_PI)
        seg = (idx, (s_ - jnp.floor(s_)).astype(h.dtype))
    y = blend_forward(params, h, c, dropout_key=dropout_key, keep_prob=keep_prob,
                      formulation=formulation, seg=seg, dropout_rng=dropout_rng)
    return y.reshape(*batch, y.shape[-1])


def blend_forward(params, x, c, *, dropout_key=None, keep_prob: float = HOLDEN_KEEP_PROB,
                  formulation: str = "wide", seg=None, dropout_rng: str = "threefry"):
    """The network whose weights are ``sum_k c[:, k] W[k]`` per sample (c (B, K)).

    The PFNN passes Catmull-Rom coefficients; a mixture of experts (MANN) passes its
    gating weights. x (B, n_in) -> (B, n_out); dropout as in :func:`pfnn_forward`.
    """
    n = num_layers(params)
    layer = FORMULATIONS[formulation]
    keys = jax.random.split(dropout_key, n) if dropout_key is not None else None
    h = x
    for i, (wn, bn) in enumerate(_layer_names(n)):
        if keys is not None:
            h = dropout.dropout(keys[i], h, keep_prob, dropout_rng)
        h = layer(params[wn], params[bn], h, c, seg)
        if i < n - 1:
            h = elu(h)
    return h


def pfnn_forward_at(params_at_phase, x):
    """Forward pass with parameters already evaluated at one phase (leaves (out, in)/(out,)).

    Useful with :func:`pfnn_jax.models.phase.table_lookup` (Holden's runtime modes).
    x (..., n_in) -> (..., n_out); if the leaves have extra leading dims they must match
    x's batch dims (one parameter set per sample).
    """
    n = num_layers(params_at_phase)
    h = x
    for i, (wn, bn) in enumerate(_layer_names(n)):
        h = jnp.einsum("...oi,...i->...o", params_at_phase[wn], h) + params_at_phase[bn]
        if i < n - 1:
            h = elu(h)
    return h


def _table_forward(params, table, x, phase, mode):
    if jnp.ndim(phase) == 0 or "coefficients" not in table:  # multiply by the entries
        entries = {k: v for k, v in table.items() if k != "coefficients"}
        return pfnn_forward_at(phase_lib.table_lookup(entries, phase, mode), x)
    c = phase_lib.table_lookup({"c": table["coefficients"]}, jnp.reshape(phase, (-1,)), mode)["c"]
    y = blend_forward(params, x.reshape(-1, x.shape[-1]), c.astype(x.dtype))
    return y.reshape(*x.shape[:-1], y.shape[-1])


def _table_forward_for(mode):
    def raw(params, table, x, phase):
        return _table_forward(params, table, x, phase, mode)

    one = custom_vmap(raw)

    @one.def_vmap
    def batched(axis_size, in_batched, params, table, x, phase):
        p_b, t_b, x_b, ph_b = in_batched
        if any(jax.tree_util.tree_leaves((p_b, t_b))):  # a network per sample: no shared GEMM
            axes = jax.tree_util.tree_map(lambda b: 0 if b else None, tuple(in_batched))
            return jax.vmap(raw, in_axes=axes)(params, table, x, phase), True
        x = x if x_b else jnp.broadcast_to(x, (axis_size, *x.shape))
        phase = phase if ph_b else jnp.broadcast_to(phase, (axis_size, *jnp.shape(phase)))
        return _table_forward(params, table, x, phase, mode), True

    return one


_TABLE_FORWARD = {m: _table_forward_for(m) for m in phase_lib.TABLE_MODES}


def table_forward(params, table, x, phase, mode: str = "constant"):
    """The network at ``phase`` in one of Holden's table modes (``constant``, ``linear``,
    ``cubic`` over entries 0/12/25/37: :func:`pfnn_jax.models.phase.table_interpolation`).

    One sample (x (n_in,), phase ()) multiplies by the 1, 2 or 4 table entries it needs,
    as his C++ runtime does. A batch, or the same call vmapped (many characters), cannot
    afford a 2.4 MB entry per sample (several times slower than the exact cubic):
    it evaluates the same function through the control points, since a table mode's
    parameters are ``sum_m w_m entry_m = sum_k c_k a_k`` with ``c`` the entries'
    Catmull-Rom coefficients (``table["coefficients"]``, :func:`pfnn_jax.models.phase.table_coefficients`)
    looked up with the same weights: one wide GEMM as :func:`blend_forward`, equal to the
    table's products to float32 rounding. Without ``coefficients`` a batch gathers entries.
    ``params``: the control points the table was computed from.
    """
    if mode not in _TABLE_FORWARD:
        raise ValueError(f"unknown table mode {mode!r}; expected one of {phase_lib.TABLE_MODES}")
    return _TABLE_FORWARD[mode](params, table, x, phase)


def l1_regulariser(params, gamma: float = 0.01, abs_sums=None):
    """Holden's L1 term: gamma * sum_l mean|W_l| / (2 * n_layers) (weights only; the
    division by 6 for 3 layers comes from his sum over six parameter layers).
    ``abs_sums``: {name: sum |W|} already computed (the one-pass Adam returns them)."""
    n = num_layers(params)
    if abs_sums is None:
        means = [jnp.mean(jnp.abs(params[f"W{i}"])) for i in range(n)]
    else:
        means = [abs_sums[f"W{i}"] / math.prod(params[f"W{i}"].shape) for i in range(n)]
    return gamma * sum(means) / (2 * n)


def l1_gradients(params, gamma: float = 0.01) -> dict:
    """{name: c}: the gradient of :func:`l1_regulariser` is ``c sign(W)`` for each weight
    array (``+c`` at 0, as JAX differentiates ``|W|``), c = gamma / (2 n_layers W.size).
    What the one-pass Adam folds into its pass (:mod:`pfnn_jax.models.native.adam`)."""
    n = num_layers(params)
    return {f"W{i}": gamma / (2 * n) / math.prod(params[f"W{i}"].shape) for i in range(n)}


class PFNN(nnx.Module):
    """flax.nnx wrapper around :func:`pfnn_forward` for users who prefer modules.

    The parameters are ``nnx.Param`` leaves named W0, b0, ... with the layout above;
    ``nnx.to_pure_dict(nnx.state(model, nnx.Param))`` gives the functional dict.
    """

    def __init__(self, layer_sizes=HOLDEN_LAYER_SIZES, n_control: int = 4, *,
                 keep_prob: float = HOLDEN_KEEP_PROB, rngs: nnx.Rngs):
        params = init_pfnn(rngs.params(), layer_sizes, n_control)
        self.n_layers = len(layer_sizes) - 1
        self.keep_prob = keep_prob
        for name, value in params.items():
            setattr(self, name, nnx.Param(value))

    def params(self):
        return {name: getattr(self, name)[...] for pair in _layer_names(self.n_layers)
                for name in pair}

    def __call__(self, x, phase, *, rngs: nnx.Rngs | None = None):
        """x (..., n_in), phase (...) radians; dropout only when ``rngs`` is given."""
        key = rngs.dropout() if rngs is not None else None
        return pfnn_forward(self.params(), x, phase, dropout_key=key, keep_prob=self.keep_prob)
