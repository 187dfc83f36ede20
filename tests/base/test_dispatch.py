"""pfnn_jax.base.dispatch: inline dispatch is chosen before the backend starts, and computes the
same numbers. Each case runs in a fresh process: the test process's backend has started."""

import json
import subprocess
import sys

import pytest

from tests.conftest import REPO

_CASE = """
import json, sys
import numpy as np
from pfnn_jax.base import dispatch
import jax, jax.numpy as jnp
out = {"before": dispatch.is_inline()}
if sys.argv[1] == "inline":
    dispatch.inline_dispatch()
    dispatch.inline_dispatch()  # again: already inline, no error
x = jnp.asarray(np.linspace(-1.0, 1.0, 4096, dtype=np.float32)).reshape(64, 64)
out["value"] = float(jax.jit(lambda a: jnp.tanh(a @ a.T).sum())(x))
out["after"] = dispatch.is_inline()
try:
    dispatch.inline_dispatch()
    out["late"] = "ok"
except RuntimeError as e:
    out["late"] = str(e)
print(json.dumps(out))
"""


def _fresh(script, arg):
    """``script`` run in a fresh process with ``arg``: the JSON object it prints last."""
    done = subprocess.run([sys.executable, "-c", script, arg], capture_output=True, text=True, cwd=REPO,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def _run(mode):
    return _fresh(_CASE, mode)


def test_inline_dispatch_before_the_backend_and_refused_after():
    inline, default = _run("inline"), _run("async")
    assert inline["before"] is False and default["before"] is False  # JAX's default: async
    assert inline["after"] is True and inline["late"] == "ok"
    assert default["after"] is False
    assert "already started with async dispatch" in default["late"]
    assert inline["value"] == default["value"]  # the same program, the same numbers


_THREADS = """
import json, os, sys
import numpy as np
from pfnn_jax.base import dispatch
import jax, jax.numpy as jnp
cores = sorted(os.sched_getaffinity(0))
out = {}
if sys.argv[1] != "default":
    out["n"] = dispatch.compute_threads(int(sys.argv[1]))
import time
x = jnp.asarray(np.linspace(-1.0, 1.0, 1024 * 1024, dtype=np.float32)).reshape(1024, 1024)
f = jax.jit(lambda a: jnp.tanh(a @ a.T).sum())
out["value"] = float(f(x))
t, c = time.perf_counter(), time.process_time()
for _ in range(10 if sys.argv[1] != "9999" else 0):
    f(x).block_until_ready()
out["cpu_per_wall"] = (time.process_time() - c) / max(time.perf_counter() - t, 1e-9)
tasks = os.listdir("/proc/self/task")
out["threads"] = len(tasks)
out["masks"] = sorted({str(sorted(os.sched_getaffinity(int(t)))) for t in tasks})
out["cores"] = str(cores)
try:
    dispatch.compute_threads(1)
    out["late"] = "ok"
except RuntimeError as e:
    out["late"] = str(e)
print(json.dumps(out))
"""


def _threads(n):
    return _fresh(_THREADS, n)


@pytest.mark.slow  # (make test-all runs it)
def test_compute_threads_sizes_the_pool_and_gives_every_thread_all_cores_back():
    import os

    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("needs at least 2 cores to tell a pool of 1 from the default")
    one, default = _threads("1"), _threads("default")
    # one compute thread cannot keep more than one core busy (a loaded machine only lowers
    # the figure; on an idle one XLA's default pool keeps both cores busy, ~1.5-2)
    assert one["n"] == 1 and one["cpu_per_wall"] < 1.2, (one, default)
    assert one["masks"] == [one["cores"]]  # no thread is left pinned to the one core
    assert one["value"] == default["value"]  # the same program, the same numbers
    assert "already started" in one["late"] and "already started" in default["late"]
    assert _threads("9999")["n"] == len(os.sched_getaffinity(0))  # at most the cores there are
