"""pfnn_jax.io.memory (the commands' memory log) and the numpy paths that keep eager JAX
operations out of the commands (each would compile and stay cached)."""

from __future__ import annotations

import json

import jax.numpy as jnp
import numpy as np

from pfnn_jax import terrain
from pfnn_jax.io import memory


def test_rss_and_peak_and_log():
    memory.trim()  # the heap pages earlier tests freed would otherwise go in the mark's trim
    a = memory.rss_mb()
    block = np.ones(64 * 2**20 // 8)  # 64 MB touched
    block[::512] = 2.0
    log = memory.MemoryLog()
    log.mark("after 64 MB")
    st = log.stages[0]
    assert st["stage"] == "after 64 MB" and st["peak_mb"] >= st["rss_mb"] > 0
    assert st["rss_mb"] >= a + 32  # the block is resident
    json.dumps(log.stages)  # goes into metrics.json as is
    del block
    memory.trim()  # harmless anywhere
    assert memory.peak_rss_mb() >= st["rss_mb"] - 1


def test_terrain_sample_numpy_equals_jax():
    t = terrain.procedural("noise", size=128)
    rng = np.random.default_rng(0)
    x = rng.uniform(-400, 400, 500).astype(np.float32)
    z = rng.uniform(-400, 400, 500).astype(np.float32)
    h_np = t.sample(x, z)
    h_j = t.sample(jnp.asarray(x), jnp.asarray(z))
    assert isinstance(h_np, np.ndarray)
    np.testing.assert_allclose(h_np, np.asarray(h_j), rtol=1e-5, atol=1e-4)
    # 0-d arrays (the demo's object heights) and the clamped edges
    assert np.isclose(float(t.sample(np.asarray(5000.0, np.float32), np.asarray(-5000.0, np.float32))),
                      float(t.sample(jnp.float32(5000.0), jnp.float32(-5000.0))), atol=1e-4)
