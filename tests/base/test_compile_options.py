"""pfnn_jax.base.compile_options: the jits give jax.jit's results and pass their XLA
options to the compiler (an option XLA does not know fails, so the options reach it)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax.base import compile_options


def _f(x):
    return jnp.tanh(x) @ x.T + 1.0


def test_runtime_wide_and_train_jits_compute_what_jax_jit_does():
    x = jnp.asarray(np.random.default_rng(0).normal(size=(8, 8)), jnp.float32)
    want = np.asarray(jax.jit(_f)(x))
    for jit in (compile_options.runtime_jit, compile_options.wide_jit):
        assert np.allclose(jit(_f)(x), want, atol=1e-5)
    assert np.allclose(jax.jit(_f, compiler_options=compile_options.TRAIN)(x), want, atol=1e-5)


def test_the_options_reach_xla(monkeypatch):
    x = jnp.ones((3, 3))
    monkeypatch.setattr(compile_options, "RUNTIME", {"xla_cpu_no_such_option_here": True})
    with pytest.raises(Exception, match="no_such_option"):
        compile_options.runtime_jit(lambda a: a * 3.0)(x)
    monkeypatch.setattr(compile_options, "WIDE", {"xla_cpu_no_such_option_here": True})
    with pytest.raises(Exception, match="no_such_option"):
        compile_options.wide_jit(lambda a: a * 4.0)(x)
