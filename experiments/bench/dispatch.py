"""The per-frame ``Stepper`` call with JAX's CPU dispatch async (its default) or inline.

``python -m experiments.bench.dispatch [--inline] [--quick]`` times, in a process of its
own (the mode is fixed when JAX's backend starts, :mod:`pfnn_jax.base.dispatch`), one
character's ``controller.Stepper`` frame with foot IK in cubic and constant mode, called
back to back and paced at 60 fps (``common.paced``), and the network alone called once a
frame against the same network inside a scan (:func:`network_call_over_scan`), and
prints one JSON line. ``bench --suite controller`` runs it in alternating processes,
async then inline, and reports the median of each mode (rows ``dispatch``).
"""

from __future__ import annotations

import argparse
import json

MODES = ("cubic", "constant")


def measure(inline: bool, quick: bool) -> dict:
    from pfnn_jax.base import dispatch

    if inline:
        dispatch.inline_dispatch()  # before the first computation

    from experiments.bench.common import controller_network, paced, timeit
    from pfnn_jax import controller
    from pfnn_jax.body.rig import CMU31  # controller_network's rig
    from pfnn_jax.geometry.terrain import Heightmap

    params, norm, source = controller_network()
    terr, ctrl = Heightmap.flat(), controller.Control.make(move=(0.0, 1.0))
    out = {"dispatch": "inline" if dispatch.is_inline() else "async", "network": source}
    for mode in MODES:
        spec = controller.make_spec(params, norm, mode=mode, rig=CMU31)
        stepper = controller.Stepper(spec, controller.initial_state(spec), terr)
        for _ in range(30):  # settle into walking
            stepper(ctrl)
        call = lambda s=stepper: s(ctrl)  # noqa: E731
        out[f"{mode}_ms_per_frame_call"] = timeit(call, min_time=0.3 if quick else 1.5) * 1e3
        out[f"{mode}_ms_per_frame_call_paced_60fps"] = paced(call, frames=60 if quick else 120) * 1e3
    out.update(network_call_over_scan(params, quick))
    return out


def network_call_over_scan(params, quick=False):
    """The exact-cubic network at batch 1 (as the controller's cubic mode calls it):
    one jitted call per frame from Python against the same forward pass inside a jitted
    scan over ``frames`` inputs (ms per frame each, and their difference)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from experiments.bench.common import timeit
    from pfnn_jax.base.compile_options import runtime_jit
    from pfnn_jax.models import network

    params = jax.tree_util.tree_map(jnp.asarray, params)
    frames = 60 if quick else 240
    rng = np.random.default_rng(0)
    x_dim = params["W0"].shape[-1]
    xs = jnp.asarray(rng.standard_normal((frames, x_dim), dtype=np.float32))
    phs = jnp.asarray(rng.uniform(0, 2 * np.pi, frames).astype(np.float32))

    def one(p, x, ph):
        return network.pfnn_forward(p, x[None], ph[None])[0]

    call = runtime_jit(one)
    scan = runtime_jit(lambda p, xs, phs: jax.lax.scan(lambda c, a: (c, one(p, *a)), 0, (xs, phs))[1])
    x0, ph0 = xs[0], phs[0]
    min_time = 0.3 if quick else 1.5
    t_call = timeit(lambda: jax.block_until_ready(call(params, x0, ph0)), min_time=min_time)
    t_scan = timeit(lambda: jax.block_until_ready(scan(params, xs, phs)), min_reps=3,
                    min_time=min_time) / frames
    return {"network_ms_per_call": t_call * 1e3, "network_ms_per_frame_scan": t_scan * 1e3,
            "network_call_over_scan_ms": (t_call - t_scan) * 1e3}


def in_own_process(inline: bool, quick: bool) -> dict:
    """:func:`measure` in a fresh process: its JSON."""
    from experiments.bench.common import module_json

    return module_json("experiments.bench.dispatch", [*(["--inline"] if inline else []),
                                                      *(["--quick"] if quick else [])])


def alternating(quick: bool, pairs: int | None = None) -> list[dict]:
    """Async then inline, ``pairs`` times (2, or 1 with ``quick``), each in its own
    process: one row per mode with the median of its processes and their range."""
    import numpy as np

    runs = {False: [], True: []}
    for _ in range(pairs or (1 if quick else 2)):
        for inline in (False, True):
            runs[inline].append(in_own_process(inline, quick))
    rows = []
    for inline, rs in runs.items():
        row = {"dispatch": "inline" if inline else "async (JAX's default)", "processes": len(rs)}
        for key in (k for k in rs[0] if k.endswith(("_ms_per_frame_call", "_paced_60fps"))
                    or k.startswith("network_")):
            vals = [r[key] for r in rs]
            row[key] = float(np.median(vals))
            row[key + "_range"] = f"{min(vals):.3f}-{max(vals):.3f}"
        rows.append(row)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m experiments.bench.dispatch", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--inline", action="store_true", help="inline dispatch (pfnn_jax.base.dispatch)")
    ap.add_argument("--quick", action="store_true", help="shorter timings")
    args = ap.parse_args(argv)
    print(json.dumps(measure(args.inline, args.quick)))


if __name__ == "__main__":
    from pfnn_jax.base.errors import guard

    raise SystemExit(guard("bench.dispatch", main))
