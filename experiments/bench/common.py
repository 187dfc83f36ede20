"""What every suite shares: the timing helper, the PFNN FLOP count, the stand-in
normalisation, the table printer, the stand-in controller network and the command runner."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from pfnn_jax.body.rig import CMU31
from pfnn_jax.models import network

LAYERS = network.HOLDEN_LAYER_SIZES


def timeit(fn, *, min_time=0.3, min_reps=3, max_reps=1000):
    """Median seconds per call of ``fn()`` (which must block), after one warm-up call."""
    fn()
    times = []
    start = time.perf_counter()
    while len(times) < min_reps or (time.perf_counter() - start < min_time and len(times) < max_reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def interleaved(calls, *, rounds, block_s, by_round=None):
    """Median seconds per unit of each variant, side by side: ``calls`` maps a name to
    ``(fn, units)`` (``fn()`` blocks and does ``units`` of work: steps, frames). Each of
    ``rounds`` rounds runs every variant for about ``block_s`` seconds in turn, so that
    the machine's minute-to-minute speed hits them alike. ``by_round``, a dict, receives
    each variant's median per round (for ratios paired within a round)."""
    times = {k: [] for k in calls}
    rounds_of = {k: [] for k in calls}
    for fn, _ in calls.values():
        fn()  # compile / warm up
    for _ in range(rounds):
        for k, (fn, units) in calls.items():
            block = []
            t_end = time.perf_counter() + block_s
            while True:
                t0 = time.perf_counter()
                fn()
                block.append((time.perf_counter() - t0) / units)
                if time.perf_counter() > t_end:
                    break
            times[k] += block
            rounds_of[k].append(float(np.median(block)))
    if by_round is not None:
        by_round.update(rounds_of)
    return {k: float(np.median(v)) for k, v in times.items()}


def paced(fn, *, fps=60.0, frames=120, warmup=5):
    """Median seconds per call of ``fn()`` (which must block) called once every 1/fps s
    and sleeping in between, as a game loop capped to its frame rate calls a per-frame
    step: unlike back-to-back calls (:func:`timeit`), each call starts on a CPU that has
    been idle for most of a frame."""
    for _ in range(warmup):
        fn()
    period, times = 1.0 / fps, []
    deadline = time.perf_counter()
    for _ in range(frames):
        deadline += period
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        time.sleep(max(0.0, deadline - time.perf_counter()))
    return float(np.median(times))


def pfnn_flops(batch, n_control=4, sizes=LAYERS):
    """Multiply-add FLOPs of the wide formulation (all K control points) per batch."""
    return 2 * batch * n_control * sum(i * o for i, o in zip(sizes[:-1], sizes[1:], strict=True))


def unit_normalisation(layout):
    """Zero means, unit stds for a layout (a benchmark's stand-in normalisation)."""
    return {"Xmean": np.zeros(layout.x_dim, np.float32), "Xstd": np.ones(layout.x_dim, np.float32),
            "Ymean": np.zeros(layout.y_dim, np.float32), "Ystd": np.ones(layout.y_dim, np.float32)}


def _fmt(v):
    if isinstance(v, float):
        return f"{v:,.3g}" if abs(v) < 1000 else f"{v:,.0f}"
    return str(v)


def print_table(title, rows):
    if not rows:
        return
    keys = list(dict.fromkeys(k for r in rows for k in r))
    widths = [max(len(k), *(len(_fmt(r.get(k, ""))) for r in rows)) for k in keys]
    print(f"\n{title}")
    print("  ".join(k.rjust(w) for k, w in zip(keys, widths, strict=True)))
    for r in rows:
        print("  ".join(_fmt(r.get(k, "-")).rjust(w) for k, w in zip(keys, widths, strict=True)))


def controller_network():
    """Holden's released weights when ../shared (or ``$PFNN_SHARED``) has them, else a
    freshly initialised network (the timings do not depend on the weights' values)."""
    from experiments.paths import shared_dir
    from pfnn_jax.io import export

    rel = shared_dir() / "pfnn-release" / "network"
    if rel.exists():
        params, norm, _ = export.load_network(rel)
        return params, norm, str(rel)
    params = jax.tree_util.tree_map(np.asarray, network.init_pfnn(jax.random.PRNGKey(0)))
    norm = unit_normalisation(CMU31.layout)
    lay = CMU31.layout
    norm["Ymean"][lay.y_joint_pos + 1:lay.y_joint_vel:3] = 90.0  # a standing height: a plausible pose
    return params, norm, "init_pfnn (../shared absent)"


def module_json(module: str, args: list[str]) -> dict:
    """``python -m module args`` in a process of its own, from the repository root: the
    JSON of its last line of output; a failure raises with its last line of errors."""
    cmd = [sys.executable, "-m", module, *args]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=Path(__file__).resolve().parents[2])
    if done.returncode != 0:
        tail = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"python -m {module} {' '.join(args)} failed: {tail}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def run_command(module, args, params, norm, source, out_name, cache_dir=None):
    """Run ``python -m module --weights W args --out TMP/out_name`` as a user would (a
    separate process) and return its metrics.json with ``wall_s``, the process's wall time;
    W is Holden's folder when ``source`` is one, else the network exported to a temporary
    folder. The persistent compilation cache is off unless ``cache_dir`` is given (then it
    is that folder), so a figure never depends on what an earlier run left."""
    import os
    import time

    from pfnn_jax.runtime import compile_cache

    env = dict(os.environ)
    if cache_dir is None:
        env[compile_cache.ENV_OFF] = "1"
    else:
        env.pop(compile_cache.ENV_OFF, None)
        env[compile_cache.ENV_DIR] = str(cache_dir)
    with tempfile.TemporaryDirectory() as tmp:
        weights = source
        if not Path(source).exists():
            from pfnn_jax.io import export

            export.export_network(Path(tmp) / "net", params, norm)
            weights = str(Path(tmp) / "net")
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", module, "--weights", weights, *args, "--out",
                        str(Path(tmp) / out_name)], check=True, capture_output=True,
                       cwd=Path(__file__).resolve().parents[2], env=env)
        wall = time.perf_counter() - t0
        return {**json.loads((Path(tmp) / out_name / "metrics.json").read_text()), "wall_s": wall}


def startup_twice(module, args, params, norm, source, key):
    """The command run twice on one fresh persistent compilation cache: (first, second)
    metrics; ``key`` of ``metrics["timing"]`` is its time to the first frame."""
    with tempfile.TemporaryDirectory() as cache:
        return [run_command(module, args, params, norm, source, f"run{i}", cache_dir=cache) for i in (1, 2)]
