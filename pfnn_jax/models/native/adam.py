"""Adam in one pass per parameter array (``adam.cc`` through XLA's FFI).

:func:`one_pass_adam` is ``optax.adam(learning_rate, b1, b2, eps)`` with an extra
``apply(grads, state, params) -> (params, state)`` that does the update and applies it in
one native call per parameter array: XLA's CPU backend needs three passes, the third
reading the two new moments back (7 reads and 3 writes of each array against 4 and 3).
``init`` and ``update`` are optax's, and so is the state (``ScaleByAdamState`` then
``EmptyState``), so checkpoints move between the two. Results are optax's to float32
rounding (``adam.cc`` says why not always bit for bit). Deterministic: each element is
computed alone, whatever the threads.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pfnn_jax.models import native


@dataclasses.dataclass(frozen=True)
class OnePassAdam:
    learning_rate: float | object  # a float, or an optax schedule (step -> rate)
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8

    @property
    def _optax(self):
        return optax.adam(self.learning_rate, b1=self.b1, b2=self.b2, eps=self.eps)

    def init(self, params):
        return self._optax.init(params)

    def update(self, grads, state, params=None):
        return self._optax.update(grads, state, params)

    def apply(self, grads, state, params, l1=None, abs_sums=False):
        """(new params, new state): optax's update and ``apply_updates`` in one pass.

        ``l1``: {name: c} adds ``c sign(p)`` (``+c`` at 0, as JAX differentiates ``|p|``)
        to those arrays' gradients inside the pass (:func:`pfnn_jax.models.network.l1_gradients`
        gives Holden's), instead of a pass of its own before it. ``abs_sums``: also return
        ``sum |p|`` of each given array (a tree like ``params`` of float32 scalars, summed
        in float64 in a fixed order), the L1 term's value without a reduction pass."""
        l1 = l1 or {}
        native.load()
        adam, rest = state[0], state[1:]
        count = optax.safe_increment(adam.count)
        # as optax computes them (XLA turns its divisions by these into products)
        r1 = 1 / (1 - self.b1 ** count)
        r2 = 1 / (1 - self.b2 ** count)
        if callable(self.learning_rate):  # optax's scale_by_schedule: the rate at its count
            sched = rest[0]
            lr = -jnp.asarray(self.learning_rate(sched.count), jnp.float32)
            rest = (sched._replace(count=optax.safe_increment(sched.count)), *rest[1:])
        else:
            lr = jnp.float32(-self.learning_rate)
        scalars = jnp.stack([lr, r1.astype(jnp.float32), r2.astype(jnp.float32)])
        attrs = {"b1": np.float32(self.b1), "b2": np.float32(self.b2),
                 "one_minus_b1": np.float32(1 - self.b1), "one_minus_b2": np.float32(1 - self.b2),
                 "eps": np.float32(self.eps)}

        def one(g, p, m, v, c):
            if p.dtype != jnp.float32:
                raise TypeError(f"one_pass_adam: float32 parameters only, got {p.dtype}")
            sd = jax.ShapeDtypeStruct(p.shape, p.dtype)
            outs = (sd, sd, sd, jax.ShapeDtypeStruct((), jnp.float32))
            return jax.ffi.ffi_call("pfnn_adam", outs, input_output_aliases={1: 0, 2: 1, 3: 2})(
                g, p, m, v, scalars, **attrs, l1=np.float32(c))

        if l1 and not (isinstance(params, dict) and set(l1) <= set(params)):
            raise ValueError(f"one_pass_adam: l1 names {sorted(l1)}: keys of a dict of parameters")
        coeffs = ({k: l1.get(k, 0.0) for k in params} if l1
                  else jax.tree_util.tree_map(lambda _: 0.0, params))
        treedef = jax.tree_util.tree_structure(params)
        out = jax.tree_util.tree_map(one, grads, params, adam.mu, adam.nu, coeffs)
        outs = treedef.flatten_up_to(out)
        new_p, new_m, new_v, sums = (treedef.unflatten([o[i] for o in outs]) for i in range(4))
        new_state = (adam._replace(count=count, mu=new_m, nu=new_v), *rest)
        return (new_p, new_state, sums) if abs_sums else (new_p, new_state)


def one_pass_adam(learning_rate, b1=0.9, b2=0.999, eps=1e-8) -> OnePassAdam:
    """``optax.adam`` with a one-pass ``apply`` (:class:`OnePassAdam`); raises
    :class:`pfnn_jax.models.native.NativeUnavailable` (with the reason) where the kernel cannot be
    built or used."""
    native.load()
    lr = learning_rate if callable(learning_rate) else float(learning_rate)
    return OnePassAdam(lr, float(b1), float(b2), float(eps))
