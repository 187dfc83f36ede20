"""The several-hosts path for real: ``train_pfnn --coordinator/--num-processes/--process-id``
run as two processes on this machine (``jax.distributed.initialize``, gloo CPU
collectives), one CPU device each, so the batch is sharded over two processes.

It must reproduce the one-process run's loss curve to float32 tolerance (the same
batches, the same dropout masks: threefry bits do not depend on the sharding; only the
order of the batch-mean reduction differs), resume from its own checkpoint, and leave one
run folder written by process 0 alone. About 30 s on 2 cores.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import REPO

SMOKE = ["--preset", "smoke", "--train.log_every", "10", "--train.eval_every", "50",
         "--train.checkpoint_every", "50", "--train.steps_per_call", "10"]


def _env():
    env = dict(os.environ, PFNN_JAX_NO_COMPILE_CACHE="1", JAX_PLATFORMS="cpu")
    # one CPU device per process: only the suite's compile-time flags (conftest) stay
    kept = [f for f in env.pop("XLA_FLAGS", "").split()
            if "optimization_level" in f or "fusion_emitters" in f]
    if kept:
        env["XLA_FLAGS"] = " ".join(kept)
    return env


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _train(cache, out, steps):
    return [sys.executable, "-m", "experiments.train_pfnn", *SMOKE, "--cache", str(cache),
            "--out", str(out), "--train.max_steps", str(steps)]


def _one_process(cache, out, steps):
    p = subprocess.run(_train(cache, out, steps), cwd=REPO, env=_env(), capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    return p


def _two_processes(cache, out, steps):
    port = _free_port()
    procs = [subprocess.Popen(_train(cache, out, steps) + [
        "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", str(i)],
        cwd=REPO, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for i in range(2)]
    try:
        res = [p.communicate(timeout=300) for p in procs]
    finally:
        for p in procs:
            p.kill()
    for p, (_, err) in zip(procs, res, strict=True):
        assert p.returncode == 0, err[-3000:]
    return res


def _curve(out):
    return [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines() if x.strip()]


@pytest.mark.slow  # (make test-all runs it)
def test_two_processes_reproduce_the_one_process_loss_curve_and_resume(tmp_path, smoke_cache):
    ref = tmp_path / "one"
    _one_process(smoke_cache, ref, 150)
    two = tmp_path / "two"
    (out0, _), (out1, _) = _two_processes(smoke_cache, two, 150)
    assert "on 2 device(s)" in out0 and "done:" in out0
    # process 1 trains silently (gloo's own connection line aside) and writes nothing
    assert [x for x in out1.splitlines() if not x.startswith("[Gloo]")] == []
    run = json.loads((two / "run.json").read_text())
    assert run["process_count"] == 2 and run["devices_used"] == 2
    # as if killed after step 100's checkpoint: both processes resume from process 0's files
    shutil.rmtree(two / "checkpoints" / "150")
    (two / "checkpoints" / "sha256_150.json").unlink()
    (out0, _), _ = _two_processes(smoke_cache, two, 150)
    assert "resuming from checkpoint at step 100" in out0

    a, b = _curve(ref), _curve(two)
    assert [m["step"] for m in a] == [m["step"] for m in b]
    assert len(a) >= 10
    for key in ("train_loss", "train_mse", "valid_mse"):
        pa = np.array([m[key] for m in a if key in m])
        pb = np.array([m[key] for m in b if key in m])
        assert len(pa) == len(pb) >= 3
        np.testing.assert_allclose(pb, pa, rtol=2e-5, err_msg=key)
    # the exported networks agree to float32 tolerance too
    fa = sorted(p.name for p in (ref / "export").iterdir())
    assert fa == sorted(p.name for p in (two / "export").iterdir())
    for name in fa:
        if name.endswith(".bin"):
            x = np.fromfile(ref / "export" / name, np.float32)
            y = np.fromfile(two / "export" / name, np.float32)
            np.testing.assert_allclose(y, x, rtol=1e-3, atol=1e-5, err_msg=name)
