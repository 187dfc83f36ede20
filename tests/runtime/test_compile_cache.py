"""The persistent compilation cache of the runtime commands: a second process reuses the
first one's compiled code, changed code misses it, and it can be turned off."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pfnn_jax.runtime import compile_cache

REPO = Path(__file__).resolve().parents[2]
SCRIPT = """
import logging, sys
logging.basicConfig(level=logging.DEBUG, stream=sys.stdout)
from pfnn_jax.runtime import compile_cache
print("CACHE", compile_cache.enable())
import jax, jax.numpy as jnp
jax.jit(lambda x: jnp.sin(x) * {k} + 1)(jnp.ones(5)).block_until_ready()
"""


def _run(tmp, k, **env):
    e = {k: v for k, v in os.environ.items() if k != compile_cache.ENV_OFF}
    e.update({compile_cache.ENV_DIR: str(tmp / "xla"), "JAX_PLATFORMS": "cpu", **env})
    return subprocess.run([sys.executable, "-c", SCRIPT.format(k=k)], cwd=REPO, env=e, capture_output=True,
                          text=True, timeout=120, check=True).stdout


def test_a_second_run_hits_and_changed_code_misses(tmp_path):
    first = _run(tmp_path, 2)
    assert f"CACHE {tmp_path / 'xla'}" in first and "Writing jit__lambda" in first
    assert any(p.name.startswith("jit__lambda") for p in (tmp_path / "xla").iterdir())
    second = _run(tmp_path, 2)
    assert "Persistent compilation cache hit for 'jit__lambda'" in second
    changed = _run(tmp_path, 3)  # other code: another key, compiled afresh and written
    assert "cache hit for 'jit__lambda'" not in changed and "Writing jit__lambda" in changed


def test_turned_off_by_the_environment(tmp_path):
    out = _run(tmp_path, 2, **{compile_cache.ENV_OFF: "1"})
    assert "CACHE None" in out and not (tmp_path / "xla").exists()


def test_default_folder_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.delenv(compile_cache.ENV_DIR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compile_cache.default_dir() == tmp_path / "pfnn-jax" / "xla"


EXPORT_SCRIPT = """
import logging, sys
logging.basicConfig(level=logging.WARNING, stream=sys.stdout)
import dataclasses
import jax, jax.numpy as jnp, numpy as np
from pfnn_jax.runtime import compile_cache
print("CACHE", compile_cache.enable())
jax.config.update("jax_log_compiles", True)
exports = []
real_export = jax.export.export
def counting_export(*a, **k):
    exports.append(1)
    return real_export(*a, **k)
jax.export.export = counting_export

@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Spec:
    w: jax.Array
    mode: str = dataclasses.field(metadata={"static": True})

def step(spec, x, n):
    def body(c, _):
        c = jnp.tanh(spec.w @ c) * {k}
        return c, c.sum()
    return jax.lax.scan(body, x, None, length=n)

spec = Spec(jnp.asarray(np.random.default_rng(0).normal(size=(8, 8)), jnp.float32), "a")
x = jnp.ones(8)
def pre_fn(x):
    return x + 1
pre = jax.jit(pre_fn)
pre(x)  # compiled before the export
run = compile_cache.jit_exported(lambda s, x: step(s, x, 5), (spec, x), static=(5,),
                                 drop_caches_after_export={drop})
pre(x)  # compiled again only if the export dropped the caches
y1 = run(spec, x)
y2 = run(spec, y1[0])  # outputs fed back in: the same program
ref = jax.jit(lambda s, x: step(s, x, 5))(spec, x)
ref2 = jax.jit(lambda s, x: step(s, x, 5))(spec, ref[0])
got, want = jax.tree.leaves((y1, y2)), jax.tree.leaves((ref, ref2))
assert all(bool(jnp.array_equal(a, b)) for a, b in zip(got, want))
print("EXPORTS", len(exports))
"""


def _run_export(tmp, k=2, drop=False):
    script = tmp / "export_script.py"
    script.write_text(EXPORT_SCRIPT.replace("{k}", str(k)).replace("{drop}", str(drop)))
    e = {k: v for k, v in os.environ.items() if k != compile_cache.ENV_OFF}
    e.update({compile_cache.ENV_DIR: str(tmp / "xla"), "JAX_PLATFORMS": "cpu",
              "PYTHONPATH": str(REPO)})
    r = subprocess.run([sys.executable, str(script)], cwd=REPO, env=e, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout + r.stderr


@pytest.mark.slow  # (make test-all runs it)
def test_saved_programs_skip_tracing_and_changed_code_misses(tmp_path):
    first = _run_export(tmp_path)
    assert "EXPORTS 1" in first
    saved = list((tmp_path / "xla" / "exported").glob("*.jaxexport"))
    assert len(saved) == 1
    second = _run_export(tmp_path)
    assert "EXPORTS 0" in second  # loaded, not traced
    assert second.count("Compiling jit(call)") == 1  # fed-back outputs reuse the program
    assert "Persistent compilation cache hit for 'jit_call'" in second
    assert first.count("Compiling jit(pre_fn)") == 1 == second.count("Compiling jit(pre_fn)")
    changed = _run_export(tmp_path, k=3, drop=True)  # edited source: another key, exported afresh
    assert "EXPORTS 1" in changed
    # ... and with drop_caches_after_export the programs compiled before it are dropped
    assert changed.count("Compiling jit(pre_fn)") == 2
    assert _run_export(tmp_path, k=3, drop=True).count("Compiling jit(pre_fn)") == 1  # no export
    assert len(list((tmp_path / "xla" / "exported").glob("*.jaxexport"))) == 2
    for f in (tmp_path / "xla" / "exported").glob("*.jaxexport"):
        f.write_bytes(b"damaged")
    assert "EXPORTS 1" in _run_export(tmp_path)  # a damaged file is exported over


def test_saved_programs_off_with_the_cache(tmp_path):
    script = tmp_path / "export_script.py"
    script.write_text(EXPORT_SCRIPT.replace("{k}", "2").replace("{drop}", "False"))
    e = {**os.environ, compile_cache.ENV_OFF: "1", compile_cache.ENV_DIR: str(tmp_path / "xla"),
         "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, str(script)], cwd=REPO, env=e, capture_output=True,
                         text=True, timeout=120, check=True).stdout
    assert "CACHE None" in out and "EXPORTS 0" in out and not (tmp_path / "xla").exists()
