"""``cond``: :func:`jax.lax.cond` that still skips a branch when vmapped.

Vmapped with a batched predicate, ``lax.cond`` becomes a ``select``: every element runs
both branches. Where one branch is the expensive one and most elements skip it (a
scene's clip layer and IK rigs while no interaction runs), that is most of the batch's
work. :func:`cond` has ``lax.cond``'s meaning element by element, and its batching rule
(``jax.custom_batching.custom_vmap``) looks at the whole batch each time it runs:

- no element's predicate true: only ``false_fun``, over the batch;
- at most 1/d of the batch true, for each d of ``tiers`` (default: half): ``false_fun``
  over the batch and ``true_fun`` over that many elements, the true ones gathered first
  (a fixed size per tier, so the shapes stay static), their results put back in their
  rows;
- otherwise both over the batch and a select per element, as ``lax.cond`` does.

So a batch pays for ``true_fun`` only in the runs where some element takes it, and then
for a tier's share of the batch; ``false_fun`` should be the cheap branch, since it runs
over the whole batch every time. Each tier compiles ``true_fun`` once more, so a
``cond`` nested in a branch of another multiplies the copies: nest ``lax.cond`` instead.
Bit for bit where a branch runs over the whole batch; in a tier to float32 rounding,
since XLA vectorises a smaller batch's loops differently (the last bits of a ``sin``).

The branches see their operands only: pass everything they read as operands (a batched
value they closed over would reach the rule as a constant, which JAX rejects).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap


def cond(pred, true_fun, false_fun, *operands, tiers=(2,)):
    """``lax.cond(pred, true_fun, false_fun, *operands)``, batched as described above
    (``tiers``: the compacted batches' sizes as fractions 1/d of the batch)."""

    @custom_vmap
    def one(pred, operands):
        return jax.lax.cond(pred, true_fun, false_fun, *operands)

    @one.def_vmap
    def batched(axis_size, in_batched, pred, operands):
        pred_b, ops_b = in_batched
        axes = tuple(jax.tree_util.tree_map(lambda b: 0 if b else None, ops_b))

        def run(fun, ops, size=axis_size):
            return jax.vmap(lambda *o: fun(*o), in_axes=axes, axis_size=size)(*ops)

        def idle(*o):
            return run(false_fun, o)

        if not pred_b:  # one predicate for the whole batch: an ordinary cond
            out = jax.lax.cond(pred, lambda *o: run(true_fun, o), idle, *operands)
            return out, jax.tree_util.tree_map(lambda _: True, out)

        def select(p, t, f):
            def one_leaf(a, b):
                return jnp.where(p.reshape(p.shape + (1,) * (a.ndim - 1)), a, b)
            return jax.tree_util.tree_map(one_leaf, t, f)

        def both(*o):
            return select(pred, run(true_fun, o), idle(*o))

        def compacted(size):
            def branch(*o):
                rows = jnp.argsort(~pred, stable=True)[:size]  # the true elements first
                sub = jax.tree_util.tree_map(lambda x, ax: x if ax is None else x[rows], o, axes,
                                             is_leaf=lambda x: x is None)
                f = idle(*o)
                t = run(true_fun, sub, size)
                kept = select(pred[rows], t, jax.tree_util.tree_map(lambda a: a[rows], f))
                return jax.tree_util.tree_map(lambda a, b: a.at[rows].set(b, unique_indices=True), f, kept)
            return branch

        sizes = sorted({axis_size // d for d in tiers if 1 <= axis_size // d < axis_size})
        n_true = jnp.sum(pred.astype(jnp.int32))
        branches = [idle] + [compacted(s) for s in sizes] + [both]
        which = jnp.where(n_true == 0, 0, 1 + jnp.searchsorted(jnp.array(sizes, jnp.int32), n_true))
        out = jax.lax.switch(which, branches, *operands)
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return one(jnp.asarray(pred), operands)
