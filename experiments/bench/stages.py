"""Where a jitted call's time goes, stage by stage, from XLA's own trace.

A stage is a ``jax.named_scope`` whose name starts with a digit. The controller's frame
is a recipe of them (``1_stick`` .. ``6_network`` .. ``8_foot_ik``, ``9_post_render``),
and so is the scene's step (``1_controller``, ``2_objects``,
``3_5_interactions_layers_ik`` with its ``3_clip_layer`` .. ``4_limb_ik``,
``6_contacts``, ``7_settle``). Each XLA kernel of the compiled program carries the scopes
it was traced in (its ``op_name``); the trace's per-kernel events (``jax.profiler``, which
records them on the CPU only with ``--xla_cpu_enable_xprof_traceme=true`` in
``XLA_FLAGS`` before jax starts) give the time of each, summed here per stage. A kernel
that XLA fused across stages counts in the stage of its last (root) operation.

``python -m experiments.bench.stages [--what scene|controller] [--n 256] [--frames 60]``
prints, as JSON, per frame: the stages of ``--n`` vmapped scenes (the scene suite's
playground and walk) and the kernel time of as many controllers alone, or the stages of
``--n`` vmapped controllers (the controller suite's batched workload). ``bench --suite
scene`` and ``--suite controller`` run it in a process of its own and print the table.
Times are under the tracer, which adds a little to every kernel: compare stages with one
another, not with untraced figures.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import os
import re
import sys
import tempfile
from pathlib import Path

TRACE_FLAG = "--xla_cpu_enable_xprof_traceme=true"
UNSCOPED = "(no stage)"
_INSTR = re.compile(r"\s*(?:ROOT )?%?([\w.\-]+) = .*?metadata=\{([^}]*)\}")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_STAGE = re.compile(r"(?:\w+\()*(\d+_\w+?)\)*")


def stage_of(op_name: str) -> str:
    """The stage path of an HLO op_name: its scopes that start with a digit, joined by '/'
    (a scope traced inside a transform is written ``vmap(6_network)``: its name counts)."""
    parts = [m.group(1) for p in op_name.split("/") if (m := _STAGE.fullmatch(p))]
    return "/".join(parts) or UNSCOPED


def stages_of_instructions(hlo_text: str) -> dict[str, str]:
    """HLO instruction name -> its stage, for every instruction of a compiled module."""
    out = {}
    for line in hlo_text.splitlines():
        m = _INSTR.match(line)
        if m:
            op = _OP_NAME.search(m.group(2))
            out[m.group(1)] = stage_of(op.group(1) if op else "")
    return out


def stage_times(fn, args, *, calls: int = 3, frames: int = 1) -> dict[str, float]:
    """ms per frame of each stage of the jitted ``fn(*args)`` (``frames`` frames per call),
    summed over its kernels' trace events across ``calls`` calls after one warm-up."""
    import jax

    if TRACE_FLAG not in os.environ.get("XLA_FLAGS", ""):
        raise RuntimeError(f"XLA's CPU kernels are traced only with XLA_FLAGS={TRACE_FLAG} "
                           "set before jax starts (python -m experiments.bench.stages sets it)")
    stages = stages_of_instructions(fn.lower(*args).compile().as_text())
    jax.block_until_ready(fn(*args))
    with tempfile.TemporaryDirectory() as tmp:
        with jax.profiler.trace(tmp, create_perfetto_trace=True):
            for _ in range(calls):
                jax.block_until_ready(fn(*args))
        trace = next(Path(tmp).rglob("*perfetto_trace.json.gz"))
        events = json.loads(gzip.decompress(trace.read_bytes()))
    events = events["traceEvents"] if isinstance(events, dict) else events
    total = collections.Counter()
    for e in events:
        if e.get("ph") == "X" and e.get("name") in stages:
            total[stages[e["name"]]] += e["dur"]  # microseconds
    if not total:
        raise RuntimeError("the trace holds no events of the program's kernels")
    return {k: v / 1e3 / (calls * frames) for k, v in sorted(total.items())}


def in_own_process(what: str, n: int, frames: int) -> dict:
    """``python -m experiments.bench.stages --what WHAT --n N --frames T`` in a process of
    its own (the tracing flag must be set before jax starts): its JSON."""
    from experiments.bench.common import module_json

    return module_json("experiments.bench.stages", ["--what", what, "--n", str(n), "--frames", str(frames)])


def stage_rows(ms: dict[str, float], share_name: str, total: float, skip: str | None = None) -> list[dict]:
    """Table rows, slowest stage first: its ms per frame and its share of ``total`` (NaN
    for the stages under ``skip``, which the total leaves out)."""
    def share(k, v):
        return float("nan") if (skip and k.startswith(skip)) or total <= 0 else v / total

    return [{"stage": k, "ms_per_frame_traced": v, share_name: share(k, v)}
            for k, v in sorted(ms.items(), key=lambda kv: -kv[1])]


def scene_stages(n: int, frames: int) -> dict:
    """The scene suite's setup (:func:`experiments.bench.scene.setup`) traced: per frame,
    each stage of n vmapped scenes and the kernel time of n vmapped controllers alone."""
    import jax

    from experiments.bench.workloads import scene_workload
    from pfnn_jax import controller, scene
    from pfnn_jax.base.compile_options import wide_jit

    s = scene_workload(n, frames)
    s_roll = wide_jit(jax.vmap(scene.rollout, in_axes=(None, 0, 0)))
    c_roll = wide_jit(jax.vmap(controller.rollout, in_axes=(None, 0, 0, None)))
    scene_ms = stage_times(s_roll, (s["spec"], s["scene_states"], s["scene_controls"]), frames=frames)
    ctrl_ms = stage_times(c_roll, (s["cspec"], s["ctrl_states"], s["ctrl_controls"], s["terrain"]),
                          frames=frames)
    return {"scenes": n, "frames": frames, "network": s["network"], "scene_ms": scene_ms,
            "controller_alone_ms": sum(ctrl_ms.values())}


def controller_stages(n: int, frames: int) -> dict:
    """The controller suite's batched workload (n characters with foot IK, each walking
    its own direction from its own start, flat ground): ms per frame of each stage."""
    import jax

    from experiments.bench.common import controller_network
    from experiments.bench.workloads import batch_workload
    from pfnn_jax import controller
    from pfnn_jax.base.compile_options import wide_jit
    from pfnn_jax.body.rig import CMU31  # controller_network's rig
    from pfnn_jax.geometry.terrain import Heightmap

    params, norm, source = controller_network()
    spec = controller.make_spec(params, norm, rig=CMU31)
    states, controls = batch_workload(spec, n, frames)
    roll = wide_jit(jax.vmap(controller.rollout, in_axes=(None, 0, 0, None)))
    return {"characters": n, "frames": frames, "network": source,
            "controller_ms": stage_times(roll, (spec, states, controls, Heightmap.flat()), frames=frames)}


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m experiments.bench.stages", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--what", choices=("scene", "controller"), default="scene")
    ap.add_argument("--n", type=int, default=256, help="scenes or characters, vmapped")
    ap.add_argument("--frames", type=int, default=60)
    args = ap.parse_args(argv)
    if args.n < 1 or args.frames < 1:
        ap.error("--n and --frames must be at least 1")
    if TRACE_FLAG not in os.environ.get("XLA_FLAGS", ""):  # the flag must be set before jax starts
        env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} {TRACE_FLAG}".strip()}
        argv = sys.argv[1:] if argv is None else list(argv)
        os.execve(sys.executable, [sys.executable, "-m", "experiments.bench.stages", *argv], env)
    what = scene_stages if args.what == "scene" else controller_stages
    print(json.dumps(what(args.n, args.frames)))


if __name__ == "__main__":
    from pfnn_jax.base.errors import guard

    raise SystemExit(guard("bench.stages", main))
