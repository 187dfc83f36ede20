"""pfnn_jax.base.dispatch: inline dispatch is chosen before the backend starts, and computes the
same numbers. Each case runs in a fresh process: the test process's backend has started."""

import json
import subprocess
import sys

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


def _run(mode):
    done = subprocess.run([sys.executable, "-c", _CASE, mode], capture_output=True, text=True, cwd=REPO,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_inline_dispatch_before_the_backend_and_refused_after():
    inline, default = _run("inline"), _run("async")
    assert inline["before"] is False and default["before"] is False  # JAX's default: async
    assert inline["after"] is True and inline["late"] == "ok"
    assert default["after"] is False
    assert "already started with async dispatch" in default["late"]
    assert inline["value"] == default["value"]  # the same program, the same numbers
