"""``bench --suite playground``: the live playground's server under load, with a headless
Chromium page on the same machine.

Two runs of ``python -m experiments.playground`` (a process of its own each, Holden's
network from ``../shared`` or the default run's export):

* ``crowd``: one page in Chromium, one Python client driving a character, and
  ``--crowd 63`` (64 characters in the scene). From the server's own counters: steps a
  second, the p99 interval between steps, the share of late frames (over 1.5 frame
  periods after their due time), peak RSS; the latency from a stick press arriving at
  the server to the character's root velocity turning towards it (the client presses,
  waits for the frames to show the turn, releases; the median of ``presses``), and the
  same with Holden's responsive mode held (the page's V key) for 10 more presses.
* ``one``: a single driven character and no crowd: the server's CPU use (cores, from
  /proc) over the run.

Each runs twice: with XLA's default of one compute thread a core, and with
``--threads 1``; the targets are judged on the better crowd run (the fewer late frames).
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from experiments.paths import REPO, shared_dir


def _weights() -> Path:
    for p in (shared_dir() / "pfnn-release" / "network", REPO / "runs" / "default" / "export"):
        if p.exists():
            return p
    raise FileNotFoundError("needs ../shared/pfnn-release/network or runs/default/export")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _start(crowd: int, seconds: float, threads: int = 0):
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "experiments.playground", "--weights", str(_weights()),
                             "--port", str(port), "--crowd", str(crowd), "--max-seconds", str(seconds),
                             "--threads", str(threads)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for line in proc.stdout:
        if "open http" in line:
            return proc, port
    raise RuntimeError(f"the playground did not start: {proc.wait()}")


async def _drive(port: int, seconds: float, presses: int, responsive_presses: int = 0):
    """Presses (``presses``, then ``responsive_presses`` more holding Holden's responsive
    mode), then steady walking until ``seconds``: (latencies [(respond, turn)],
    responsive latencies, round trips, the last frame's HUD)."""
    import aiohttp

    latencies, fast, round_trips, last = [], [], [], None
    async with aiohttp.ClientSession() as s, s.ws_connect(f"http://127.0.0.1:{port}/ws",
                                                          max_msg_size=1 << 24) as ws:
        await ws.receive()  # hello

        async def frame():
            while True:
                d = json.loads((await ws.receive()).data)
                if d["type"] == "frame":
                    return d

        mode = {"responsive": 0.0}

        async def send(move, cam):
            await ws.send_str(json.dumps({"type": "input", "move": move, "camera": cam, **mode}))

        async def hold(move, cam, frames):
            f = None
            for _ in range(frames):
                f = await frame()
                await send(move, cam)
            return f

        def angle(v, want):  # degrees between a root velocity and a direction
            return float(np.degrees(np.arccos(np.clip(v @ want / max(np.linalg.norm(v), 1e-9), -1, 1))))

        t_end = time.perf_counter() + seconds
        k = 0
        while time.perf_counter() < t_end:
            if k < presses + responsive_presses:
                mode["responsive"] = 1.0 if k >= presses else 0.0
                out = fast if k >= presses else latencies
                old = [float(np.cos(k - 1)), float(np.sin(k - 1))]
                cam = [float(np.cos(k)), float(np.sin(k))]  # each press turns the stick 1 rad (57 deg)
                await hold([0, 1], old, 89)  # walking steadily along the old direction
                a = np.asarray((await hold([0, 1], old, 1))["root"])
                prev = np.asarray((await hold([0, 1], old, 1))["root"])
                want = np.array([cam[0], cam[1]])
                start = angle((prev - a)[[0, 2]], want)
                t0 = time.perf_counter()
                await send([0, 1], cam)
                responded = float("nan")
                while True:
                    f = await frame()
                    await send([0, 1], cam)
                    v = (np.asarray(f["root"]) - prev)[[0, 2]]
                    prev = np.asarray(f["root"])
                    age = (f["input_ms"] or 0.0) / 1000.0  # the server's own clock
                    if age <= 0:
                        continue  # stepped before the press arrived
                    if np.isnan(responded) and angle(v, want) < start - 5.0:
                        responded = age  # the root velocity turns towards it (5 degrees)
                    if np.linalg.norm(v) > 0.3 and angle(v, want) < 25.0:
                        round_trips.append(time.perf_counter() - t0)
                        out.append((responded, age))  # and points within 25 degrees of it
                        break
                    if time.perf_counter() - t0 > 3:
                        out.append((responded, float("nan")))
                        round_trips.append(float("nan"))
                        break
                k += 1
            else:
                mode["responsive"] = 0.0
                last = await hold([0, 0.5], [0, 1], 30)
        last = last or await frame()
    return latencies, fast, round_trips, last["hud"]


def _ms(stat, seconds) -> float | None:
    """``stat`` of the finite ``seconds``, in ms (None when there are none)."""
    finite = [x for x in seconds if np.isfinite(x)]
    return round(1000.0 * float(stat(finite)), 1) if finite else None


def _run(crowd: int, seconds: float, presses: int, page: bool, threads: int = 0, responsive_presses: int = 0):
    from experiments.playground.browser import Browser, chromium_path

    proc, port = _start(crowd, seconds + 30, threads)
    browser = Browser(width=800, height=450) if page and chromium_path() else None
    try:
        if browser is not None:
            browser.open(f"http://127.0.0.1:{port}/")
            browser.wait_for("window.playground && window.playground.frame", 60)
        c0, t0 = _cpu_seconds(proc.pid), time.perf_counter()
        lat, fast, trips, hud = asyncio.run(_drive(port, seconds, presses, responsive_presses))
        cores = (_cpu_seconds(proc.pid) - c0) / (time.perf_counter() - t0)
    finally:
        if browser is not None:
            browser.close()
        proc.terminate()
        proc.wait(30)
    return {"characters": hud["characters"], "seconds": seconds, "frames": hud["frames"],
            "steps_per_s": round(hud["fps"], 1), "p99_interval_ms": hud["p99_interval_ms"],
            "late_pct": round(100.0 * hud["late"] / max(hud["frames"], 1), 2), "peak_rss_mb": hud["peak_mb"],
            "rss_mb": hud.get("rss_mb"),
            "server_cores": round(cores, 3), "step_ms": hud["step_ms"],
            "press_to_respond_ms_median": _ms(np.nanmedian, [r for r, _ in lat]),
            "press_to_turn_ms_median": _ms(np.nanmedian, [t for _, t in lat]),
            "press_to_turn_ms_max": _ms(np.nanmax, [t for _, t in lat]),
            "press_round_trip_ms_median": _ms(np.nanmedian, trips),
            "responsive_press_to_respond_ms_median": _ms(np.nanmedian, [r for r, _ in fast]),
            "responsive_press_to_turn_ms_median": _ms(np.nanmedian, [t for _, t in fast]),
            "responsive_presses": len(fast),
            "press_to_respond_ms": [None if not np.isfinite(r) else round(1000.0 * r, 1) for r, _ in lat],
            "presses": len(lat), "page": browser is not None}


def suite_playground(quick: bool = False) -> dict:
    secs = 20.0 if quick else 300.0
    fast = 2 if quick else 10  # presses holding the responsive mode, after the plain ones
    crowd = _run(63, secs, 5 if quick else 20, page=True, responsive_presses=fast)
    crowd1 = _run(63, secs, 5 if quick else 20, page=True, threads=1, responsive_presses=fast)
    one = _run(0, 15.0 if quick else 60.0, 3 if quick else 12, page=False)
    one1 = _run(0, 15.0 if quick else 60.0, 3 if quick else 12, page=False, threads=1)
    rows = [{"run": "1 driven + crowd 63, page in Chromium", **crowd},
            {"run": "the same, --threads 1", **crowd1},
            {"run": "1 driven, no crowd, no page", **one},
            {"run": "the same, --threads 1", **one1}]
    best = min((crowd, crowd1), key=lambda r: r["late_pct"])
    targets = {"60 steps/s": best["steps_per_s"] >= 59.0, "p99 <= 20 ms": best["p99_interval_ms"] <= 20.0,
               "late < 0.5%": best["late_pct"] < 0.5,
               "press to respond <= 100 ms": (best["press_to_respond_ms_median"] or 1e9) <= 100.0,
               "RSS <= 600 MiB": best["peak_rss_mb"] <= 600,
               "one driven <= 0.5 core": min(one["server_cores"], one1["server_cores"]) <= 0.5}
    return {"playground": rows, "summary": {"met": sum(targets.values()), "of": len(targets)},
            "targets": targets}
