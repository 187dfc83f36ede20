"""The seed paper's playground: a PFNN character opens a door, sits on two chairs, pushes a
box and walks over rough ground, with no retraining (IK rigs and keyframe clips).

    python -m experiments.demo_scene --out runs/demo_scene [--weights DIR] [--frames N] [--style NAME]

``--weights``: an export folder of ``experiments.train_pfnn`` (default ``runs/default/export``
when present) or Holden's ``../shared/pfnn-release/network``. Writes into ``--out``:
``motion.bvh`` (the character, 60 fps, cm), ``scene.glb`` (terrain and objects at the
start, trimesh), ``viewer.html`` (self-contained: the character and the moving objects),
``events.json`` (each interaction's start/end frame, object and result) and
``metrics.json`` (penetrations, IK target errors, foot skating, non-finite frames,
interactions completed vs scripted, the box's displacement, timing, peak RSS, run info).

The walk is scripted as waypoints; a pure function turns the character's state into the
stick input every frame (inside the jitted scan).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from experiments import play
from experiments.paths import REPO, shared_dir
from experiments.viewer import write_viewer
from pfnn_jax import controller, scene
from pfnn_jax.base import atomic, compile_options, host, outputs
from pfnn_jax.base.errors import InputError, MissingInput, guard
from pfnn_jax.geometry.terrain import HOLDEN_HSCALE, Heightmap, grid_xz, procedural
from pfnn_jax.io import bvh, export
from pfnn_jax.io.gltf import write_scene_glb
from pfnn_jax.runtime import compile_cache, runinfo
from pfnn_jax.runtime.memory import MemoryLog, one_malloc_arena, peak_rss_mb
from pfnn_jax.scene.autopilot import walk_waypoints
from pfnn_jax.scene.file import load_scene
from pfnn_jax.scene.metrics import interaction_events, scene_metrics

DEMO_SCENE = Path(__file__).resolve().parent / "scenes" / "demo.json"


def rugged_terrain(size=512, hscale=HOLDEN_HSCALE):
    """Mildly uneven ground (std 2 cm) with a rough patch (std 7 cm) around (300, 1100)."""
    noise = procedural("noise", size, hscale, seed=1)
    base = np.asarray(noise.heights) * 0.2
    rough = np.asarray(procedural("noise", size, hscale, seed=2).heights) * 0.7
    x, z = grid_xz(noise)
    zz, xx = np.meshgrid(z, x, indexing="ij")
    w = np.exp(-(((xx - 300.0) / 150.0) ** 2 + ((zz - 1100.0) / 150.0) ** 2))
    return Heightmap(host.to_device(base + w * rough), hscale)


def playground(terrain, rig):
    """Objects, interactions and the waypoint script of the demo (``experiments/scenes/
    demo.json``, see :mod:`pfnn_jax.scene.file`), for a character on ``rig``: its clips
    map to the rig's joints, the targets are named by role and their heights scale with
    the rig's hips height (Holden's character: 93 cm)."""
    return load_scene(DEMO_SCENE, terrain, rig)


def _main(argv=None):
    t_start = time.perf_counter()
    mem = MemoryLog()
    mem.mark("python, jax and the project imported")
    cache_dir = compile_cache.enable()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/demo_scene")
    ap.add_argument("--weights", default=None, help="export folder or Holden-format folder")
    ap.add_argument("--frames", type=int, default=3600)
    ap.add_argument("--style", default=None, help="the style of a network trained with styles")
    args = ap.parse_args(argv)
    weights = args.weights
    if weights is None:
        defaults = (REPO / "runs" / "default" / "export", shared_dir() / "pfnn-release" / "network")
        for cand in defaults:
            if cand.exists():
                weights = str(cand)
                break
        else:
            raise MissingInput("no --weights given and neither runs/default/export (run "
                               f"`python -m experiments.train_pfnn`) nor {defaults[1]} exists "
                               "(set PFNN_SHARED to the folder that holds pfnn-release/)")
    if args.frames < 2:
        raise InputError(f"must be at least 2, got {args.frames}", where="--frames")
    if args.frames > play.MAX_FRAMES:
        raise InputError(f"must be at most {play.MAX_FRAMES:,} (an hour at 60 fps), got {args.frames}",
                         where="--frames")
    out = Path(args.out)
    outputs.claim(out, "demo_scene", [weights], recognise=_earlier_demo, create=False)
    params, norm, info = export.load_network(weights)
    rig = info["rig"]
    terrain = rugged_terrain()
    objects, interactions, waypoints = playground(terrain, rig)
    cspec = controller.make_spec(params, norm, rig=rig, kind=info["kind"])
    spec, ost = scene.make_scene(cspec, terrain, objects, interactions)
    style = 0 if args.style is None else rig.style_index(args.style, "--style")
    state = scene.initial_state(spec, ost, [[45.0, 0.0, 0.0]], style=style)
    box_i = spec.names.index("box")
    box0 = np.asarray(state.box_pos)[box_i]
    mem.mark("network, terrain and scene built")
    t0 = time.perf_counter()
    wps, frames = tuple(waypoints), args.frames
    demo = compile_cache.jit_exported(lambda spec, state: walk_waypoints(spec, state, wps, frames),
                                      (spec, state), static=(wps, frames), compile_now=True,
                                      compiler_options=compile_options.RUNTIME,
                                      drop_caches_after_export=True)
    mem.mark("demo compiled (or loaded from the cache)")
    startup = {"compiled_s": time.perf_counter() - t_start, "compile_s": time.perf_counter() - t0,
               "compile_cache": str(cache_dir) if cache_dir else None}
    final, legs, outs = demo(spec, state)
    legs = int(legs)
    outs = jax.device_get(outs)
    seconds = time.perf_counter() - t0
    mem.mark("all frames run")
    startup["memory"] = mem
    with outputs.staged(out, "demo_scene", [weights], recognise=_earlier_demo) as tmp:
        m, events, n_ok, n_all = _write_outputs(tmp, args, weights, spec, state, final, legs, outs,
                                                interactions, len(waypoints), box0, box_i,
                                                terrain, rig, seconds, startup)
    print(f"demo_scene: {args.frames} frames in {seconds:.1f} s; interactions {m['interactions_completed']}"
          f"/{m['interactions_scripted']}; waypoints {m['waypoints_reached']}; penetration "
          f"{m['deepest_character_object_penetration_cm']:.2f} cm; "
          f"box moved {m['box_displacement_cm']:.0f} cm;"
          f" peak RSS {m['peak_rss_mb']:.0f} MB")
    print(json.dumps(events))
    print(f"wrote {out}/motion.bvh, scene.glb, viewer.html, events.json, metrics.json")
    return 0 if n_ok == n_all else 1


def _earlier_demo(folder: Path) -> bool:
    """A demo_scene output written before the output marker existed."""
    return (folder / "events.json").is_file() and (folder / "metrics.json").is_file()


def _write_outputs(out, args, weights, spec, state, final, legs, outs, interactions, n_waypoints,
                   box0, box_i, terrain, rig, seconds, startup=None):
    g, r = outs["gpos"][:, 0], outs["grot"][:, 0]
    finite = np.isfinite(g).all(axis=(1, 2)) & np.isfinite(r).all(axis=(1, 2))
    n_ok = int(np.argmin(finite)) if not finite.all() else len(finite)
    if n_ok:
        clip = bvh.clip_from_global(rig.names, rig.parents, g[:n_ok], r[:n_ok])
        bvh.write_bvh(out / "motion.bvh", clip)
    write_scene_glb(out / "scene.glb", terrain, spec.box_half, state.box_yaw, state.box_pos,
                    outs["root_pos"][:, 0])
    done = np.asarray(final.done)[0]
    events = interaction_events(np.asarray(outs["active"][:, 0]), done, interactions)
    atomic.write_text(out / "events.json", json.dumps(events, indent=2) + "\n")
    m = scene_metrics(spec, outs, box0, np.asarray(final.box_pos)[box_i], terrain)
    m["interactions_completed"] = int(done.sum())
    m["interactions_scripted"] = len(interactions)
    m["waypoints_reached"] = f"{legs}/{n_waypoints}"
    startup = dict(startup or {})
    mem = startup.pop("memory", None)
    m["timing"] = {"seconds_incl_compile": seconds, "frames_per_second": args.frames / seconds,
                   **startup}
    m["peak_rss_mb"] = peak_rss_mb()
    if mem is not None:
        mem.mark("outputs written (BVH, viewer)")
        m["memory_mb"] = mem.stages
    m["run"] = {"weights": weights, "rig": rig.name, "joints": rig.n_joints, "frames": args.frames,
                **runinfo.collect()}
    atomic.write_text(out / "metrics.json", json.dumps(m, indent=2, default=float) + "\n")
    boxes = {"centre": outs["box_pos"], "yaw": outs["box_yaw"], "half": np.asarray(spec.box_half),
             "names": list(spec.names[:spec.n_boxes])}
    write_viewer(out / "viewer.html", gpos=g[:max(n_ok, 1)], rig=rig,
                 root_pos=outs["root_pos"][:max(n_ok, 1), 0], contacts=outs["contacts"][:, 0],
                 lock=np.zeros((len(g), 2)), phase=outs["phase"][:, 0], terrain=terrain,
                 title="demo scene: door, two chairs, box, rough ground", boxes=boxes,
                 targets={"pos": outs["ik_targets"][:, 0], "w": outs["ik_weights"][:, 0]})
    return m, events, n_ok, len(finite)


def main(argv=None) -> int:
    """The command: bad input is one line on stderr and exit code 2 (:func:`guard`)."""
    return guard("demo_scene", lambda: _main(argv))


if __name__ == "__main__":
    one_malloc_arena()  # the command's peak memory (see pfnn_jax.runtime.memory)
    sys.exit(main())
