"""pfnn_jax.base.host: host values onto the device without compiling."""

from __future__ import annotations

import logging

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax.base import host


def test_to_device_and_zeros_give_the_values_and_dtypes_of_jnp():
    x = np.arange(12.0).reshape(3, 4)  # float64 on the host
    d = host.to_device(x)
    assert isinstance(d, jax.Array) and d.dtype == jnp.float32 and np.array_equal(d, x)
    assert host.to_device([1, 2, 3], np.int32).dtype == jnp.int32
    assert host.to_device(x, None).dtype == jnp.asarray(x).dtype  # canonicalised like jnp
    z = host.zeros((2, 5), np.int32)
    assert z.dtype == jnp.int32 and z.shape == (2, 5) and not np.any(z)
    on = jnp.ones(3, jnp.float32)
    assert host.to_device(on) is on  # already there: the same array
    assert host.to_device(on, np.int32).dtype == jnp.int32


def test_to_device_inside_a_trace_falls_back_to_jnp():
    f = jax.jit(lambda t: host.to_device(t, np.float32) * 2.0)
    assert np.array_equal(f(jnp.arange(3)), [0.0, 2.0, 4.0])


def test_to_device_compiles_nothing(caplog):
    shape = (3, 17, 5)  # a shape nothing else in the suite uses
    with caplog.at_level(logging.WARNING), jax.log_compiles():
        host.to_device(np.ones(shape))
        host.zeros(shape[::-1])
    assert not [r for r in caplog.records if "ompil" in r.getMessage()], caplog.text
