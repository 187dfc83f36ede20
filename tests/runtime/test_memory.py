"""pfnn_jax.runtime.memory (the commands' memory log) and the numpy paths that keep eager JAX
operations out of the commands (each would compile and stay cached)."""

from __future__ import annotations

import json
import platform
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax.geometry import terrain
from pfnn_jax.runtime import memory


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


class _Compiles:
    """Counts XLA compilations (JAX's monitoring events) while active."""

    def __init__(self):
        import jax

        self.n = 0
        self._on = False
        jax.monitoring.register_event_duration_secs_listener(self._event)

    def _event(self, name, _secs, **_kw):
        if self._on and name == "/jax/core/compile/backend_compile_duration":
            self.n += 1

    def __enter__(self):
        import jax

        jax.clear_caches()  # what earlier tests compiled would otherwise hide a compile
        self.n, self._on = 0, True
        return self

    def __exit__(self, *exc):
        self._on = False


def test_host_values_reach_the_device_without_a_compile():
    from pfnn_jax.base import host

    counter = _Compiles()
    with counter:
        a = host.to_device(np.arange(6, dtype=np.float64).reshape(2, 3))
        b = host.to_device([1, 2, 3], None)
        z = host.zeros((4, 5), np.int32)
        same = host.to_device(a)
    assert counter.n == 0
    assert a.dtype == jnp.float32 and b.dtype == jnp.int32 and z.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(a), np.arange(6).reshape(2, 3))
    np.testing.assert_array_equal(np.asarray(z), np.zeros((4, 5)))
    assert same is a
    # the counter does see a compile (so 0 above is a measurement): jnp on a new shape
    with counter:
        jnp.asarray(np.zeros((7, 3), np.float32))
    assert counter.n >= 1


def test_building_the_demo_scene_compiles_only_its_jitted_steps():
    """The demo's set-up (network spec, terrain, clips, scene) made about 40 one-op programs
    eagerly, about 50 MB that stayed resident; now only the clips' Euler conversion and the
    initial state compile."""
    import jax

    from experiments import demo_scene
    from pfnn_jax import controller, scene
    from pfnn_jax.body.rig import CMU31
    from pfnn_jax.models.network import init_pfnn

    params = {k: np.asarray(v) for k, v in init_pfnn(jax.random.PRNGKey(0), (342, 8, 8, 311)).items()}
    norm = {"Xmean": np.zeros(342, np.float32), "Xstd": np.ones(342, np.float32),
            "Ymean": np.zeros(311, np.float32), "Ystd": np.ones(311, np.float32)}
    counter = _Compiles()
    with counter:
        terr = demo_scene.rugged_terrain()
        objects, interactions, _ = demo_scene.playground(terr, CMU31)
        cspec = controller.make_spec(params, norm, rig=CMU31)
        spec, ost = scene.make_scene(cspec, terr, objects, interactions)
        scene.initial_state(spec, ost, [[45.0, 0.0, 0.0]])
    assert counter.n <= 2, f"{counter.n} programs compiled while building the scene"


_HEAPS = """
import ctypes, sys, tempfile, threading
import numpy as np
from pfnn_jax.runtime import memory
one = sys.argv[1] == "one"
if one:
    assert memory.one_malloc_arena()
keep = []
def work():
    keep.extend(np.ones(1000) for _ in range(50))  # 8 KB blocks: the thread's own heap
threads = [threading.Thread(target=work) for _ in range(6)]
for t in threads:
    t.start()
for t in threads:
    t.join()
libc = ctypes.CDLL("libc.so.6")
libc.fopen.restype = ctypes.c_void_p
path = tempfile.mktemp()
fp = libc.fopen(path.encode(), b"w")
libc.malloc_info(0, ctypes.c_void_p(fp))
libc.fclose(ctypes.c_void_p(fp))
print(open(path).read().count("<heap nr="))
"""


def test_one_malloc_arena_puts_every_thread_on_the_main_heap():
    """Six threads allocating get heaps of their own by default and share the main heap
    after ``one_malloc_arena`` (counted by glibc's ``malloc_info``)."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        pytest.skip("glibc's arenas only")
    heaps = {v: int(subprocess.run([sys.executable, "-c", _HEAPS, v], capture_output=True,
                                   text=True, check=True).stdout) for v in ("default", "one")}
    assert heaps["one"] == 1 and heaps["default"] > 1, heaps
