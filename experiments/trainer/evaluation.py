"""Validation MSE over held-out rows, in the run's own or another normalisation."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pfnn_jax.models import baselines


def mean_over_rows(row_sum, params, X, Y, Pr, idx, batch):
    """The mean over rows ``idx`` of ``row_sum(params, x, phase, y)`` (a jitted sum of
    per-row errors), ``batch`` rows at a time: the one evaluation loop."""
    total = 0.0
    for i in range(0, len(idx), batch):
        j = idx[i:i + batch]
        total += float(row_sum(params, jnp.asarray(X[j]), jnp.asarray(Pr[j]), jnp.asarray(Y[j])))
    return total / max(len(idx), 1)


def evaluate(eval_fn, params, X, Y, Pr, idx, batch=4096):
    """Validation MSE in the run's own normalisation (``eval_fn`` of ``make_functions``)."""
    return mean_over_rows(eval_fn, params, X, Y, Pr, idx, batch)


def valid_mse_in(ref, cfg, params, norm, X, Y, Pr, idx, batch=4096, gating_idx=None):
    """Validation MSE measured with the normalisation ``ref`` (so runs trained with
    different normalisations compare on one scale)."""
    xm, xs, ym, ys = (jnp.asarray(norm[k]) for k in ("Xmean", "Xstd", "Ymean", "Ystd"))
    rm, rs = jnp.asarray(ref["Ymean"]), jnp.asarray(ref["Ystd"])
    m = cfg.model

    @jax.jit
    def f(params, x, ph, y):
        pred = baselines.forward(m.kind, params, (x - xm) / xs, ph, interpolation=m.interpolation,
                                 gating_idx=gating_idx)
        return jnp.sum(jnp.mean(((pred * ys + ym - rm) / rs - (y - rm) / rs) ** 2, -1))

    return mean_over_rows(f, params, X, Y, Pr, idx, batch)
