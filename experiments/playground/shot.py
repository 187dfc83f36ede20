"""A screenshot of the playground taken as a person would see it: the server in this
process, the page in headless Chromium, the forward key held for a while.
``python -m experiments.playground.shot --weights DIR --out docs/images/playground.png
[--crowd 4] [--seconds 2.5]``."""

from __future__ import annotations

import argparse
import asyncio
import threading
import time
from pathlib import Path

from pfnn_jax.base.errors import guard


def _main(argv=None):
    from experiments import playground
    from experiments.playground.browser import Browser

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--weights", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--crowd", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=2.5, help="how long the forward key is held")
    a = ap.parse_args(argv)
    args = playground.parse_args(["--weights", a.weights, "--crowd", str(a.crowd), "--port", "0"])
    pg = playground.build(args)
    pg.world.step()
    port, ready = [], threading.Event()

    def serve():
        asyncio.run(playground.serve(pg, "127.0.0.1", 0, ready=lambda p: (port.append(p), ready.set())))

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    ready.wait(120)
    try:
        with Browser() as b:
            b.open(f"http://127.0.0.1:{port[0]}/?quality=high")  # full geometry for the picture
            b.wait_for("window.playground && window.playground.frames > 10", 120)
            b.key("KeyW", True)
            time.sleep(a.seconds)
            b.screenshot(Path(a.out))
            b.key("KeyW", False)
    finally:
        pg.stop.set()
        t.join(30)
    print(f"wrote {a.out}")
    return 0


def main(argv=None) -> int:
    return guard("playground.shot", lambda: _main(argv))


if __name__ == "__main__":
    raise SystemExit(main())
