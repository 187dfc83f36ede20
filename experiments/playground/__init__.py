"""Drive a trained character live in the browser:
``python -m experiments.playground --weights DIR [--scene demo|flat|FILE] [--terrain NAME|FILE]
[--port 8000] [--host 127.0.0.1] [--crowd N]``.

It serves a page on http://127.0.0.1:PORT/ (three.js, installed by ``make setup`` from
npm) where the keyboard or a gamepad drives the character through the same scene
stepper as ``demo_scene``: WASD or the arrows move it relative to the camera, Shift
runs, Q strafes (faces where the camera looks), C crouches, E interacts (the door, a
chair, the box, when the page says it is in reach), R resets, F9 records what the
character did since the last F9 (into ``--record-dir``), and a mouse drag orbits.
A gamepad's left stick moves, its right stick turns the camera, the right trigger runs,
the left trigger strafes and A interacts, as in Holden's demo. Each page (browser tab)
drives its own character in the one shared scene; ``--crowd N`` adds N characters
walking circles beside the scene.

Modules: :mod:`~experiments.playground.protocol` (the messages),
:mod:`~experiments.playground.world` (the scene and its slots),
:mod:`~experiments.playground.server` (the page, the socket, the 60 fps loop).
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import signal
import sys
from pathlib import Path

from pfnn_jax.base.errors import InputError, guard

DEFAULT_PORT = 8000


def parse_args(argv=None):
    ap = argparse.ArgumentParser(prog="python -m experiments.playground", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", required=True, action="append",
                    help="an export folder (train_pfnn's export/ or Holden's network); repeat it "
                         "to switch between several from the page (M)")
    ap.add_argument("--scene", default="demo", help="demo (the door, two chairs, the box), flat "
                                                    "(no objects) or a scene file (JSON, "
                                                    "pfnn_jax/scene/file.py)")
    ap.add_argument("--terrain", default=None, help="flat, slope, steps, noise or Holden's text "
                                                    "heightmap (default: the demo's ground); the "
                                                    "page switches between these (T)")
    ap.add_argument("--port", type=int, default=DEFAULT_PORT)
    ap.add_argument("--host", default="127.0.0.1", help="address to listen on (default: this "
                                                        "machine only)")
    ap.add_argument("--crowd", type=int, default=0, help="autonomous characters (0-256)")
    ap.add_argument("--players", type=int, default=4, help="pages that may drive at once (1-16)")
    ap.add_argument("--threads", type=int, default=0,
                    help="XLA compute threads for the step (default 0: one a core; 1 spins no "
                         "second core, for a machine the server shares with a browser)")
    ap.add_argument("--max-seconds", type=float, default=None, help="stop after this long")
    ap.add_argument("--record", default=None, metavar="DIR",
                    help="write every driven character's whole session into DIR/slot<k>/ "
                         "(motion.bvh, trace.npz, metrics.json) when the server stops")
    ap.add_argument("--record-dir", default="runs/playground-recordings",
                    help="where the page's record button (F9) writes its folders")
    a = ap.parse_args(argv)
    if not (0 <= a.crowd <= 256):
        ap.error(f"--crowd must be in [0, 256], got {a.crowd}")
    if not (1 <= a.players <= 16):
        ap.error(f"--players must be in [1, 16], got {a.players}")
    if a.threads < 0:
        ap.error(f"--threads must be 0 (one a core) or more, got {a.threads}")
    if not (0 <= a.port <= 65535):
        ap.error(f"--port must be in [0, 65535], got {a.port}")
    return a


def model_name(folder) -> str:
    """A network's name on the page: its folder's, or its run's for an ``export/``."""
    p = Path(folder).resolve()
    return p.parent.name if p.name == "export" else p.name


def build(args):
    """(Playground) from the command line's arguments: every ``--weights`` loaded (the
    first is stepped), the terrains the page may switch to (the ``--terrain`` given or the
    scene's ground first, then the procedural ones)."""
    from experiments.demo_scene import rugged_terrain
    from experiments.playground.server import Playground
    from experiments.playground.world import Choices
    from pfnn_jax import controller
    from pfnn_jax.geometry import terrain as terrain_lib
    from pfnn_jax.io import export

    models = []
    for folder in args.weights:
        params, norm, info = export.load_network(folder)
        models.append((model_name(folder), controller.make_spec(params, norm, rig=info["rig"],
                                                                kind=info["kind"])))
    names = [n for n, _ in models]
    for i, n in enumerate(names):  # two folders of one name: the page tells them apart
        if names.count(n) > 1:
            models[i] = (f"{n} ({i + 1})", models[i][1])
    terrains = []
    if args.terrain is not None:
        first = terrain_lib.load(args.terrain)  # a bad file: one line before serving
        terrains.append((Path(args.terrain).name, lambda: first))
    if args.scene == "demo" and args.terrain is None:
        terrains.append(("demo ground", rugged_terrain))
    for name in terrain_lib.PROCEDURAL:
        if name != args.terrain:
            terrains.append((name, lambda name=name: terrain_lib.procedural(name, size=512)))
    choices = Choices(models, terrains, scene=args.scene, players=args.players, crowd=args.crowd)
    world = choices.world(0, 0)
    return Playground(world, model=models[0][0], rig_name=world.cspec.rig.name, record_dir=args.record_dir,
                      record_all=args.record, choices=choices)


async def serve(pg, host: str, port: int, *, max_seconds=None, ready=None):
    """Serve until Ctrl-C, SIGTERM, ``pg.stop`` or ``max_seconds``."""
    from aiohttp import web

    from experiments.playground.server import make_app

    runner = web.AppRunner(make_app(pg), access_log=None, handle_signals=False)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    try:
        await site.start()
    except OSError as e:
        await runner.cleanup()
        raise InputError(f"--port {port}: cannot listen on {host}:{port} ({e.strerror or e}); "
                         "choose another --port") from None
    bound = runner.addresses[0][1] if port == 0 else port
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, pg.stop.set)
        except (NotImplementedError, RuntimeError):
            pass
    if ready is not None:
        ready(bound)
    stepping = asyncio.create_task(pg.run())
    try:
        if max_seconds is None:
            await pg.stop.wait()
        else:
            try:
                await asyncio.wait_for(pg.stop.wait(), max_seconds)
            except TimeoutError:
                pass
    finally:
        pg.stop.set()
        await stepping
        for ws in list(pg.pages):
            await ws.close()
        await runner.cleanup()
    return bound


def _main(argv=None):
    from experiments.playground.server import three_installed

    args = parse_args(argv)
    if not three_installed():
        raise InputError("three.js is not installed (experiments/playground/web/node_modules): run "
                         "`make setup`, which installs it with npm")
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"playground: warning: listening on {args.host}: other machines can reach this server",
              file=sys.stderr)
    from pfnn_jax.runtime import compile_cache, memory

    if args.threads:
        from pfnn_jax.base import dispatch

        dispatch.compute_threads(args.threads)
    compile_cache.enable()
    if args.record is not None:
        from pfnn_jax.base import outputs

        outputs.claim(args.record, "playground", args.weights, create=False)  # refused before serving
    pg = build(args)
    print("playground: compiling the scene step (once per model; cached after)...", flush=True)
    pg.world.step()
    memory.trim()  # what the compile took and freed, back to the system
    gc.freeze()  # the objects of start-up out of the collector's way: shorter pauses while stepping

    def ready(port):
        print(f"playground: {pg.model} on rig {pg.rig_name}, scene {args.scene}, "
              f"{pg.world.players} player slots, crowd {pg.world.crowd}: open "
              f"http://{args.host}:{port}/  (Ctrl-C stops)", flush=True)

    asyncio.run(serve(pg, args.host, args.port, max_seconds=args.max_seconds, ready=ready))
    print(f"playground: stopped after {pg.frames} frames ({pg.late} late), "
          f"{sum(pg.refused.values())} messages refused", flush=True)
    if args.record is not None:
        for path in pg.save_sessions():
            print(f"playground: wrote {path}/ (motion.bvh, trace.npz, metrics.json, viewer.html)", flush=True)
    return 0


def main(argv=None) -> int:
    """The command: bad input is one line on stderr and exit code 2."""
    return guard("playground", lambda: _main(argv))
