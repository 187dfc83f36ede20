"""Host values (numpy arrays, lists, numbers) onto the device without compiling.

Outside a trace, jax 0.10's ``jnp.asarray(numpy_array)`` and ``jnp.zeros(shape)`` each
compile a tiny XLA program for every new shape and dtype (``jit(stage)``,
``jit(broadcast_in_dim)``), and every compiled program stays resident, so a command
that builds many shapes (the demo scene) grows by one executable each.
``jax.device_put`` of a numpy array copies it and compiles nothing. Inside a trace (a
tracer argument) these fall back to ``jnp``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def to_device(x, dtype=np.float32) -> jax.Array:
    """``jnp.asarray(x, dtype)`` without a compile for host values (``dtype=None``: the
    value's own, canonicalised as JAX does: float64 -> float32 without x64)."""
    if isinstance(x, jax.Array):  # already on the device, or a tracer
        return x if dtype is None or x.dtype == dtype else jnp.asarray(x, dtype)
    return jax.device_put(np.asarray(x, dtype))


def zeros(shape, dtype=np.float32) -> jax.Array:
    """``jnp.zeros(shape, dtype)`` without a compile."""
    return jax.device_put(np.zeros(shape, dtype))
