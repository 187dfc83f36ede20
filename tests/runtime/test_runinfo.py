"""pfnn_jax.runtime.runinfo: what every run records."""

from __future__ import annotations

import shutil
import subprocess

import jax
import numpy as np
import pytest

from pfnn_jax.runtime import runinfo


def test_collect_records_versions_devices_git_and_host():
    info = runinfo.collect()
    assert info["versions"]["jax"] == jax.__version__ and info["versions"]["numpy"] == np.__version__
    assert set(runinfo.PACKAGES) <= set(info["versions"]) and info["versions"]["python"]
    assert info["devices"] and all(":" in d for d in info["devices"])
    assert info["process_count"] == jax.process_count()
    assert info["host"]["cpus"] >= 1 and info["host"]["machine"]


@pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")
def test_git_info_is_the_checkout_head_and_unknown_outside_a_repository(tmp_path):
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=runinfo.REPO, capture_output=True, text=True)
    if head.returncode:
        pytest.skip("the code is not in a git checkout")
    g = runinfo.git_info()
    assert g["hash"] == head.stdout.strip() and isinstance(g["dirty"], bool)
    assert runinfo.git_info(tmp_path) == {"hash": "unknown", "dirty": False}
