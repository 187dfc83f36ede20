"""Run the PFNN character controller on a scripted stick input and write what it did.

    python -m experiments.play --weights ../shared/pfnn-release/network --control circle \\
        --frames 1200 --out runs/play-circle [--terrain flat|slope|steps|noise|FILE.txt] \\
        [--mode cubic|holden_cubic|linear|constant] [--no-ik] [--style NAME]

``--weights`` is an export folder of ``experiments.train_pfnn`` (``<out>/export``) or a
folder of Holden's binaries (``W0_000.bin``..., ``Xmean.bin``...). ``--control`` is one
of walk_forward, jog_forward, circle, zigzag, stop_and_go, crouch_walk, strafe, or a
JSON file of timed stick values (format: ``pfnn_jax/controller/stick.py``; for a network
trained with styles its keys may name styles). ``--style NAME``: for a network trained
with styles (``--preset bandai-style``), the style the character starts in and is asked
for wherever the control does not name one.

Writes into ``--out``:

* ``motion.bvh``: the displayed pose at 60 fps on the network's rig (its skeleton), Y up,
  centimetres (Blender: File > Import > Motion Capture (.bvh), Scale 0.01 for metres,
  Forward -Z, Up Y, the defaults);
* ``trace.npz``: per frame ``root_pos`` (T, 3), ``facing`` (T, 3), ``phase`` (T,),
  ``contacts`` (T, 4), ``lock`` (T, 2), ``gpos`` (T, J, 3) after foot IK and
  ``gpos_raw`` before it, ``target_vel`` (T, 3), ``style`` (T, S) the style weights;
* ``viewer.html``: a self-contained page that plays the run (open it in a browser);
* ``metrics.json``: foot skating, contact height error, penetration, speed tracking,
  bone-length error, non-finite frames, cadence, timing and peak memory (RSS), plus
  the run's config, versions and git hash.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np
from tqdm import tqdm

from experiments.viewer import write_viewer
from pfnn_jax import controller
from pfnn_jax.base import atomic, compile_options, outputs
from pfnn_jax.base.errors import guard
from pfnn_jax.controller import metrics, stick
from pfnn_jax.geometry import terrain as terrain_lib
from pfnn_jax.io import bvh, export
from pfnn_jax.runtime import compile_cache, runinfo
from pfnn_jax.runtime.memory import MemoryLog, one_malloc_arena, peak_rss_mb

CHUNK = 300  # frames per jitted scan (progress bar granularity)
MAX_FRAMES = 216_000  # an hour at 60 fps: the bound of what a typo may cost


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", required=True, help="export folder or Holden-format folder")
    ap.add_argument("--control", default="walk_forward",
                    help=f"{', '.join(stick.SCRIPTS)} or a .json file")
    ap.add_argument("--frames", type=int, default=1200, help="frames at 60 fps (default 1200)")
    ap.add_argument("--out", default=None, help="output folder (default runs/play-<control>)")
    ap.add_argument("--terrain", default="flat",
                    help=f"{', '.join(terrain_lib.PROCEDURAL)} or Holden's text heightmap file")
    ap.add_argument("--mode", default="cubic", choices=("cubic", "holden_cubic", "linear", "constant"))
    ap.add_argument("--no-ik", action="store_true", help="show the network's pose without foot IK")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--style", default=None, help="a style of a network trained with styles")
    args = ap.parse_args(argv)
    if args.frames < 2:
        ap.error(f"--frames must be at least 2, got {args.frames}")
    if args.frames > MAX_FRAMES:
        ap.error(f"--frames must be at most {MAX_FRAMES:,} (an hour at 60 fps; the trace keeps every "
                 f"frame in memory), got {args.frames}")
    return args


def simulate(spec, state, controls, terr, *, progress=True, on_first=None):
    """Roll the controller over all frames in jitted chunks; returns the stacked poses.
    ``on_first()`` is called when the first chunk of frames is ready (start-up timing)."""
    t = controls.move.shape[0]
    runs = {}  # one program per chunk length (the last chunk may be shorter)
    parts = []
    controls = jax.tree_util.tree_map(np.asarray, controls)  # sliced on the host: no programs
    with tqdm(total=t, unit="frame", disable=not progress, desc="play") as bar:
        for s in range(0, t, CHUNK):
            c = jax.tree_util.tree_map(lambda a, s=s: a[s:s + CHUNK], controls)
            n = c.move.shape[0]
            if n not in runs:
                runs[n] = compile_cache.jit_exported(controller.rollout, (spec, state, c, terr),
                                                     compiler_options=compile_options.RUNTIME)
            state, poses = runs[n](spec, state, c, terr)
            parts.append(jax.device_get(poses))
            if s == 0 and on_first is not None:
                on_first()
            bar.update(c.move.shape[0])
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _main(argv=None):
    t_start = time.perf_counter()
    mem = MemoryLog()
    mem.mark("python, jax and the project imported")
    args = parse_args(argv)
    cache_dir = compile_cache.enable()
    out = Path(args.out or f"runs/play-{Path(args.control).stem}")
    inputs = [p for p in (args.weights, args.control, args.terrain) if Path(p).exists()]
    outputs.claim(out, "play", inputs, recognise=_earlier_play, create=False)
    params, norm, info = export.load_network(args.weights)
    rig = info["rig"]
    controls = stick.get(args.control, args.frames, rig.styles)
    start_style = 0
    if args.style is not None:
        start_style = rig.style_index(args.style, "--style")
        if controls.style is None:
            controls = stick.with_style(controls, controller.style_weights(rig, args.style))
    terr = terrain_lib.load(args.terrain)
    spec = controller.make_spec(params, norm, mode=args.mode, rig=rig, use_foot_ik=not args.no_ik,
                                kind=info["kind"])
    state = controller.initial_state(spec, terrain=terr, style=start_style)
    mem.mark("network, controls and terrain loaded")
    t0 = time.perf_counter()
    first = {}

    def on_first():
        first.setdefault("s", time.perf_counter() - t_start)
        mem.mark("rollout compiled (or loaded from the cache), first chunk run")

    poses = simulate(spec, state, controls, terr, progress=not args.quiet, on_first=on_first)
    mem.mark("all frames run")
    seconds = time.perf_counter() - t0
    startup = {"first_chunk_ready_s": first.get("s"), "first_chunk_frames": min(CHUNK, args.frames),
               "compile_cache": str(cache_dir) if cache_dir else None}
    with outputs.staged(out, "play", inputs, recognise=_earlier_play) as tmp:
        first_bad, m = _write_outputs(tmp, args, argv, poses, terr, rig, info, seconds, startup,
                                      mem)
    st = m["speed_tracking"]
    print(f"{args.control}: {args.frames} frames in {seconds:.1f} s; speed along the target "
          f"{st['along_target_cm_per_frame']:.2f} / {st['target_moving_cm_per_frame']:.2f} cm/frame "
          f"({100 * st['backwards_fraction']:.0f}% of frames against it); "
          f"cadence {m['cadence_hz']:.2f} Hz; skating {m['foot_skating_cm_per_frame']['mean']:.3f} "
          f"cm/frame (before IK {m['foot_skating_before_ik_cm_per_frame']:.3f}); "
          f"non-finite frames {m['non_finite_frames']}; peak RSS {m['peak_rss_mb']:.0f} MB")
    print(f"wrote {out}/motion.bvh, trace.npz, viewer.html, metrics.json")
    return 0 if first_bad is None else 1


def _earlier_play(folder: Path) -> bool:
    """A play output written before the output marker existed."""
    return (folder / "metrics.json").is_file() and (folder / "trace.npz").is_file()


def _write_outputs(out, args, argv, poses, terr, rig, info, seconds, startup=None, mem=None):
    trace = {"root_pos": poses["root_pos"], "facing": poses["root_dir"], "phase": poses["phase"],
             "contacts": poses["contacts"], "lock": poses["lock"], "gpos": poses["gpos"],
             "gpos_raw": poses["gpos_raw"], "target_vel": poses["target_vel"]}
    np.savez_compressed(out / "trace.npz", **trace, style=poses["style"])
    m = metrics.summarize(trace, terr, rig)
    finite = np.isfinite(poses["gpos"]).all(axis=(1, 2)) & np.isfinite(poses["grot"]).all(axis=(1, 2))
    first_bad = int(np.argmin(finite)) if not finite.all() else None
    n_ok = first_bad if first_bad is not None else len(finite)
    if n_ok >= 1:
        clip = bvh.clip_from_global(rig.names, rig.parents, poses["gpos"][:n_ok],
                                    poses["grot"][:n_ok])
        bvh.write_bvh(out / "motion.bvh", clip)
    write_viewer(out / "viewer.html", gpos=poses["gpos"][:max(n_ok, 1)],
                 rig=rig, root_pos=poses["root_pos"][:max(n_ok, 1)],
                 contacts=poses["contacts"], lock=poses["lock"], phase=poses["phase"], terrain=terr,
                 title=f"{args.control} on {Path(args.terrain).name} ({args.mode})"
                       + (f", {args.style}" if args.style else ""))
    m["timing"] = {"seconds_incl_compile": seconds, "frames_per_second": args.frames / seconds,
                   **(startup or {})}
    m["peak_rss_mb"] = peak_rss_mb()
    if mem is not None:
        mem.mark("outputs written (BVH, trace, viewer)")
        m["memory_mb"] = mem.stages
    m["run"] = {"argv": sys.argv if argv is None else list(argv), "weights": str(args.weights),
                "weights_source": {k: v for k, v in info.items() if k not in ("residual", "rig")},
                "rig": rig.name, "joints": rig.n_joints,
                "control": args.control, "frames": args.frames, "terrain": args.terrain,
                "mode": args.mode, "foot_ik": not args.no_ik, "style": args.style,
                "styles": list(rig.styles), **runinfo.collect()}
    if first_bad is not None:
        m["first_non_finite_frame"] = first_bad
    atomic.write_text(out / "metrics.json", json.dumps(m, indent=2, default=float) + "\n")
    return first_bad, m


def main(argv=None) -> int:
    """The command: bad input is one line on stderr and exit code 2 (:func:`guard`)."""
    return guard("play", lambda: _main(argv))


if __name__ == "__main__":
    one_malloc_arena()  # the command's peak memory (see pfnn_jax.runtime.memory)
    sys.exit(main())
