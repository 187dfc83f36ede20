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

from pfnn_jax import native


@dataclasses.dataclass(frozen=True)
class OnePassAdam:
    learning_rate: float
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

    def apply(self, grads, state, params):
        """(new params, new state): optax's update and ``apply_updates`` in one pass."""
        native.load()
        adam, rest = state[0], state[1:]
        count = optax.safe_increment(adam.count)
        # as optax computes them (XLA turns its divisions by these into products)
        r1 = 1 / (1 - self.b1 ** count)
        r2 = 1 / (1 - self.b2 ** count)
        scalars = jnp.stack([jnp.float32(-self.learning_rate), r1.astype(jnp.float32),
                             r2.astype(jnp.float32)])
        attrs = {"b1": np.float32(self.b1), "b2": np.float32(self.b2),
                 "one_minus_b1": np.float32(1 - self.b1), "one_minus_b2": np.float32(1 - self.b2),
                 "eps": np.float32(self.eps)}

        def one(g, p, m, v):
            if p.dtype != jnp.float32:
                raise TypeError(f"one_pass_adam: float32 parameters only, got {p.dtype}")
            sd = jax.ShapeDtypeStruct(p.shape, p.dtype)
            return jax.ffi.ffi_call("pfnn_adam", (sd, sd, sd), input_output_aliases={1: 0, 2: 1, 3: 2})(
                g, p, m, v, scalars, **attrs)

        out = jax.tree_util.tree_map(one, grads, params, adam.mu, adam.nu)
        leaves, treedef = jax.tree_util.tree_flatten(params)
        outs = treedef.flatten_up_to(out)
        new_p, new_m, new_v = (treedef.unflatten([o[i] for o in outs]) for i in range(3))
        return new_p, (adam._replace(count=count, mu=new_m, nu=new_v), *rest)


def one_pass_adam(learning_rate, b1=0.9, b2=0.999, eps=1e-8) -> OnePassAdam:
    """``optax.adam`` with a one-pass ``apply`` (:class:`OnePassAdam`); raises
    :class:`pfnn_jax.native.NativeUnavailable` (with the reason) where the kernel cannot be
    built or used."""
    native.load()
    return OnePassAdam(float(learning_rate), float(b1), float(b2), float(eps))
