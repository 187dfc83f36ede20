"""The persistent compilation cache of the runtime commands: a second process reuses the
first one's compiled code, changed code misses it, and it can be turned off."""

import os
import subprocess
import sys
from pathlib import Path

from pfnn_jax.io import compile_cache

REPO = Path(__file__).resolve().parents[1]
SCRIPT = """
import logging, sys
logging.basicConfig(level=logging.DEBUG, stream=sys.stdout)
from pfnn_jax.io import compile_cache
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
