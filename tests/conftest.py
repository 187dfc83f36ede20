"""Shared test fixtures and helpers: the path to ../shared and a skip marker for tests that
need it, an input error naming its file, and the recorded viewer drawn in headless
Chromium."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

REPO = Path(__file__).resolve().parents[1]
# the commands' persistent compilation cache stays off in the suite (no writes to the
# user's cache folder, no run depending on an earlier one); test_compile_cache turns it on
os.environ.setdefault("PFNN_JAX_NO_COMPILE_CACHE", "1")
# Compile time is most of the suite's time, and many programs compile more than once (the
# same rollout in several tests, the commands' subprocesses). So the suite keeps JAX's
# compilation cache in a folder of its own, made fresh for each session (no test depends
# on an earlier session), shared by the pytest-xdist workers and the subprocesses, and
# removed at the end; and XLA compiles at backend optimisation level 0 (LLVM without its
# optimisation passes) with its classic loop emitters (--xla_cpu_use_fusion_emitters=false):
# the same arithmetic, and a scene rollout compiles in 4.2 s instead of 7.5 (the suite's
# 370 s instead of 520 on 2 cores). The commands and benches the user runs keep XLA's
# defaults. The workers inherit both from the controlling process's environment. Every
# program is cached, not only those that compile in over a second (JAX's default): most of
# the suite's programs compile in less, many of them in several tests and subprocesses
# (15.9 against 20.4 CPU minutes for the whole suite, 8:54 against 10:47 on 2 cores).
if "PYTEST_XDIST_WORKER" not in os.environ:
    import atexit
    import tempfile

    _XLA_CACHE = tempfile.mkdtemp(prefix="pfnn-jax-tests-xla-")
    atexit.register(shutil.rmtree, _XLA_CACHE, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _XLA_CACHE
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    for flag in ("xla_backend_optimization_level=0", "xla_cpu_use_fusion_emitters=false"):
        if flag.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
            os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --" + flag).strip()
SHARED = Path(os.environ.get("PFNN_SHARED", REPO.parent / "shared"))
RELEASE = SHARED / "pfnn-release"
NETWORK = RELEASE / "network"

settings.register_profile("ci", max_examples=25, deadline=None, derandomize=True)
settings.load_profile("ci")


def require_shared(path: Path):
    """Skip (with the reason) when a file or folder of ../shared is absent."""
    if not path.exists():
        pytest.skip(f"needs {path} (Holden's release / mocap in ../shared; set PFNN_SHARED)")
    return path


def snapshot(folder: Path) -> dict:
    """Every file below ``folder`` and its bytes (to check that a command changed nothing)."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def built_once(tmp_path_factory, name: str, build) -> Path:
    """A fixture's folder built by one test process and read by all of them.

    Under pytest-xdist every worker runs the session and module fixtures of the tests it
    is given, so a dataset that a module's tests share would be generated in each worker.
    This builds ``build(folder)`` once per session, under a file lock in the session's
    base temporary folder (the workers' common parent), and marks it finished; the other
    workers wait for the lock and read it. Only for folders the tests read, never write,
    and whose build is deterministic."""
    from filelock import FileLock

    root = tmp_path_factory.getbasetemp()
    if "PYTEST_XDIST_WORKER" in os.environ:
        root = root.parent
    folder, done = root / f"built-{name}", root / f"built-{name}.done"
    with FileLock(str(root / f"built-{name}.lock")):
        if not done.exists():
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir()
            build(folder)
            done.touch()
    return folder


@pytest.fixture(scope="session")
def smoke_cache(tmp_path_factory):
    """The smoke preset's embedded dataset (3 minutes), generated once per test session."""
    from experiments import trainer

    return built_once(tmp_path_factory, "smoke-cache", lambda c: trainer.default_database(c, 3.0, 0))


@pytest.fixture(scope="module")
def lafan_data(tmp_path_factory):
    """A LAFAN1-style 22-joint dataset (1 minute of synthetic clips, mirrored) and its
    database's manifest, built once per session (read by the pipeline and feature tests)."""
    import json

    from data_tools import build_database, synth

    def build(tmp):
        synth.write_dataset(tmp / "clips", minutes=1.0, seed=0, clip_seconds=30.0, skeleton="lafan1")
        build_database.build([str(tmp / "clips")], tmp / "db", progress=False, mirror=True)

    tmp = built_once(tmp_path_factory, "lafan", build)
    return tmp / "clips", json.loads((tmp / "db" / "manifest.json").read_text())


def assert_error_names_file(read, path, text, msg):
    """``read(path)`` of a file holding ``text`` raises a ValueError naming the file and ``msg``."""
    path.write_text(text)
    with pytest.raises(ValueError) as e:
        read(path)
    assert msg in str(e.value) and path.name in str(e.value), str(e.value)


def chromium():
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("needs Chromium for the viewer test (Debian: apt-get install chromium)")
    return exe


def chromium_flags(tmp_path):
    """Headless Chromium on this closed network (no background connections), fresh profile."""
    return [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=1500"]


def viewer_draws_in_chromium(page_path, tmp_path):
    """Load the page in headless Chromium: its script draws (the page says how many
    frames it drew) and the screenshot shows the scene (many colours, bright bones)."""
    flags = chromium_flags(tmp_path)
    page = page_path.as_uri()
    dom = subprocess.run(flags + ["--dump-dom", page], capture_output=True, text=True, timeout=120).stdout
    import re

    drawn = re.search(r'data-frames-drawn="(\d+)"', dom)
    assert drawn and int(drawn.group(1)) >= 1, dom[:300]
    shot = tmp_path / "shot.png"
    subprocess.run(flags + ["--window-size=800,600", f"--screenshot={shot}", page], capture_output=True,
                   timeout=120)
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    assert (img.sum(-1) > 600).sum() > 200


@pytest.fixture(scope="module")
def random_net():
    """A freshly initialised PFNN on Holden's layout whose outputs walk forwards (~2
    cm/frame, a cycle a second) in a plausible standing pose: (params, norm)."""
    import jax

    from pfnn_jax.models import network

    params = jax.tree_util.tree_map(np.asarray, network.init_pfnn(jax.random.PRNGKey(3)))
    norm = {"Xmean": np.zeros(342, np.float32), "Xstd": np.full(342, 20.0, np.float32),
            "Ymean": np.zeros(311, np.float32), "Ystd": np.ones(311, np.float32)}
    norm["Ymean"][1] = 2.0  # walks forwards ~2 cm/frame
    norm["Ymean"][3] = 1.0 / 60  # one cycle per second
    pose = np.zeros((31, 3), np.float32)
    pose[:, 1] = np.linspace(95, 5, 31)
    norm["Ymean"][32:32 + 93] = pose.ravel()
    return params, norm
