"""The playground's server: an aiohttp application that serves the page and three.js,
and a WebSocket at ``/ws`` through which each page drives one character; a task steps
the :class:`~experiments.playground.world.World` at 60 frames a second and sends every
page its frame.

Messages are those of :mod:`experiments.playground.protocol`; anything else (malformed
JSON, unknown types, out-of-range or non-finite values, a message over 4 KB, more than
``RATE`` messages a second from one page) is refused, counted and logged in one line,
and never reaches the step. A page that disconnects frees its character.
"""

from __future__ import annotations

import asyncio
import base64
import collections
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from aiohttp import WSMsgType, web

from experiments.playground import protocol, record
from experiments.playground.world import World
from pfnn_jax.base.errors import InputError
from pfnn_jax.geometry.terrain import grid_xz
from pfnn_jax.runtime.memory import peak_rss_mb, rss_mb, trim

WEB = Path(__file__).resolve().parent / "web"
THREE = WEB / "node_modules" / "three"
FPS = 60.0
RATE = 240  # messages a second one page may send (a page sends one a frame)
LATE_S = 1.5 / FPS  # a frame later than this after its due time is late
MAX_FRAME_BYTES = 64 << 10  # a larger WebSocket message closes that page's socket (counted)
MAX_UNANSWERED = 3  # frames in flight to a page (its input after each frame answers one)


def three_installed() -> bool:
    return (THREE / "build" / "three.module.js").is_file()


def chars_json(out: dict, ids: list[int]) -> str:
    """The characters ``ids`` of a frame's outputs as JSON, one array per field:
    ``{"ids", "joints", "gpos_mm", "contacts", "phase"}``. ``gpos_mm`` is every character's
    joint positions, (ids, joints, 3) integer millimetres as little-endian int32, in base
    64 (:func:`experiments.playground.protocol.decode_chars` reads it back): faster to
    serialise than the same numbers as a JSON list."""
    g = np.rint(out["gpos"][ids].astype(np.float64) * 10.0).astype("<i4")
    c = np.round(np.nan_to_num(out["contacts"][ids].astype(np.float64)), 2).tolist()
    ph = np.round(np.nan_to_num(out["phase"][ids].astype(np.float64)), 3).tolist()
    return json.dumps({"ids": [int(i) for i in ids], "joints": int(g.shape[1]),
                       "gpos_mm": base64.b64encode(g.tobytes()).decode("ascii"), "contacts": c,
                       "phase": ph}, allow_nan=False)


class Playground:
    """The server's state: the world, the pages (WebSocket -> slot) and the counters."""

    def __init__(self, world: World, *, model: str, rig_name: str, log=None, record_dir=None,
                 record_all=None, choices=None):
        self.world, self.model, self.rig_name = world, model, rig_name
        self.choices = choices  # a world.Choices: the models and terrains a page may switch to
        self.switching = None  # the task building the next world, while this one steps
        self.segment = 0  # worlds switched to so far (--record writes one folder a world)
        self.pages: dict = {}
        self.unanswered: dict = {}  # page -> frames sent since its last input message
        self.every: dict = {}  # page -> it gets every k-th frame (its input's fps)
        self.free = list(range(world.players))
        self.refused = collections.Counter()
        self.log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self.frames = self.late = 0
        self.step_ms = 0.0
        self.intervals = collections.deque(maxlen=600)
        self.last = None  # the newest frame's outputs
        self._chars, self._chars_frame = "{}", None  # chars_json's cache
        self._hud, self._hud_frame = {}, None  # hud's
        self.last_world = world  # and the world that stepped it
        self.generation = self.last_generation = 0  # worlds switched to: hello and frames carry it
        self.stop = asyncio.Event()
        # the record button's folders (record_dir/<time>-slot<k>), and --record's: every
        # slot's whole session, written into record_all/slot<k> when the server stops
        self.record_dir = Path(record_dir) if record_dir else Path("runs") / "playground-recordings"
        self.record_all = Path(record_all) if record_all else None
        self.recordings: dict[int, record.Recording] = {}
        self.sessions: dict[int, record.Recording] = {}

    # --- the step loop ---------------------------------------------------------------
    async def run(self):
        t0 = time.perf_counter()
        prev = None
        while not self.stop.is_set():
            due = t0 + self.frames / FPS
            now = time.perf_counter()
            if now < due:
                await asyncio.sleep(due - now)
            now = time.perf_counter()
            if now - due > LATE_S:
                self.late += 1
                if now - due > 0.25:  # far behind (a stall): start the clock again
                    t0 = now - self.frames / FPS
            if prev is not None:
                self.intervals.append(now - prev)
            prev = now
            s = time.perf_counter()
            self.last_world = self.world  # the frame's world (a switch may swap self.world)
            self.last_generation = self.generation
            self.last = self.last_world.step()
            self.step_ms = 1000.0 * (time.perf_counter() - s)
            for slot in self.pages.values():
                self.recordings[slot].add(self.last, slot)
                if self.record_all is not None:
                    self.sessions.setdefault(slot, record.Recording()).add(self.last, slot)
            self.frames += 1
            await self.broadcast()

    def hud(self) -> dict:
        """The HUD's figures, computed once a frame for every page."""
        if self._hud_frame != self.frames:
            self._hud, self._hud_frame = self._hud_now(), self.frames
        return self._hud

    def _hud_now(self) -> dict:
        iv = np.asarray(self.intervals) if self.intervals else np.asarray([1.0 / FPS])
        return {"step_ms": round(self.step_ms, 2), "fps": round(float(1.0 / np.mean(iv)), 1),
                "p99_interval_ms": round(float(np.percentile(iv, 99) * 1000), 1), "late": self.late,
                "frames": self.frames, "peak_mb": round(peak_rss_mb()), "rss_mb": round(rss_mb()),
                "refused": sum(self.refused.values()),
                "resets": self.world.resets, "model": self.model, "rig": self.rig_name,
                "characters": len(self.shown()), "switching": self.switching is not None}

    def shown(self) -> list[int]:
        """The slots on screen: the driven ones and the crowd."""
        w = self.last_world if self.last is not None else self.world
        return sorted(self.pages.values()) + list(range(w.players, w.n))

    def chars_json(self) -> str:
        """:func:`chars_json` of the newest frame, built once a frame for every page."""
        key = (self.frames, id(self.last), len(self.pages))
        if self._chars_frame != key:
            self._chars, self._chars_frame = chars_json(self.last, self.shown()), key
        return self._chars

    def frame_message(self, slot: int | None) -> str:
        out, w = self.last, self.last_world
        msg = {"type": "frame", "frame": self.frames, "world": self.last_generation, "you": slot,
               "boxes": {"pos": np.round(out["box_pos"].astype(np.float64), 1).ravel().tolist(),
                         "yaw": np.round(out["box_yaw"].astype(np.float64), 4).tolist()},
               "hud": self.hud()}
        if slot is not None:
            names = [it.name for it in w.spec.interactions]
            a = int(out["active"][slot])
            tr = w.trajectory(slot)
            gait = w.gait(slot)
            msg.update(reach=[n for n, r in zip(names, out["reach"][slot], strict=True) if r],
                       active=names[a] if a >= 0 else None,
                       traj={"pos": np.round(tr["pos"].astype(np.float64), 1).ravel().tolist(),
                             "dir": np.round(tr["dir"].astype(np.float64), 3).ravel().tolist()},
                       root=np.round(out["root_pos"][slot].astype(np.float64), 1).tolist(),
                       stick=[round(float(v), 3) for v in w.sticks[slot].move],
                       input_ms=w.input_ms(slot),
                       gait=["stand", "walk", "jog", "crouch", "jump", "bump"][int(np.argmax(gait))])
        head = json.dumps(msg, allow_nan=False)
        return f'{head[:-1]}, "chars": {self.chars_json()}}}'

    async def broadcast(self):
        for ws, slot in list(self.pages.items()):
            if ws.closed:
                continue
            if self.frames % self.every.get(ws, 1):
                continue  # the page asked for fewer frames a second
            if self.unanswered.get(ws, 0) >= MAX_UNANSWERED and self.frames % 30:
                continue  # a page that draws slower than 60 fps gets the newest frames only
                # (and one every half second whatever it answers, so a page never stalls)
            self.unanswered[ws] = self.unanswered.get(ws, 0) + 1
            try:
                await ws.send_str(self.frame_message(slot))
            except (ConnectionError, RuntimeError):
                pass

    def box_info(self) -> dict:
        spec = self.world.spec
        return {"half": np.asarray(spec.box_half), "names": list(spec.names[:spec.n_boxes])}

    def info(self) -> dict:
        return {"model": self.model, "scene": [it.name for it in self.world.spec.interactions]}

    def save(self, slot: int) -> dict:
        """The record button: the slot's frames since it connected or last recorded."""
        rec = self.recordings.get(slot)
        folder = self.record_dir / f"{time.strftime('%Y%m%d-%H%M%S')}-slot{slot}"
        try:
            path = record.write(folder, rec, self.world.cspec.rig, self.world.terrain, self.info(),
                                self.box_info())
        except (ValueError, OSError) as e:  # nothing yet, a full disk, a folder not ours
            self.log(f"playground: could not record slot {slot}: {e}")
            return {"type": "recorded", "error": str(e)[:300]}
        self.recordings[slot] = record.Recording()
        self.log(f"playground: recorded slot {slot} ({len(rec.frames)} frames) in {path}")
        return {"type": "recorded", "path": str(path), "frames": len(rec.frames)}

    def save_sessions(self) -> list[Path]:
        """``--record DIR``: every slot's whole session into DIR/slot<k> (at the stop)."""
        written = []
        for slot, rec in sorted(self.sessions.items()):
            if rec.frames:
                name = f"slot{slot}" if self.segment == 0 else f"slot{slot}-{self.segment + 1}"
                written.append(record.write(self.record_all / name, rec, self.world.cspec.rig,
                                            self.world.terrain, self.info(), self.box_info()))
        return written

    # --- switching the model or the terrain ----------------------------------------------
    def switch(self, m: dict, page: str) -> None:
        """Start building the world a ``switch`` message asks for (the old one steps on)."""
        c = self.choices
        if c is None:
            return self.refuse("switch: this server has one model and one terrain", page)
        if self.switching is not None:
            return self.refuse("switch: a switch is already under way", page)
        model, terrain = m.get("model", c.model), m.get("terrain", c.terrain)
        if model >= len(c.models) or terrain >= len(c.terrains):
            return self.refuse(f"switch: index out of range ({len(c.models)} models, "
                               f"{len(c.terrains)} terrains)", page)
        if (model, terrain) == (c.model, c.terrain):
            return None
        self.log(f"playground: switching to {c.models[model][0]} on {c.terrains[terrain][0]} ...")
        self.switching = asyncio.get_running_loop().create_task(self._switch(model, terrain))
        return None

    async def _switch(self, model: int, terrain: int) -> None:
        c = self.choices
        try:
            def build():
                w = c.world(model, terrain)
                w.step()  # compiled here, not in the step loop
                trim()
                return w
            world = await asyncio.to_thread(build)
        except (InputError, ValueError) as e:
            self.log(f"playground: could not switch: {e}")
            self.switching = None
            return
        if self.record_all is not None:  # the session so far belongs to the old world
            self.save_sessions()
            self.sessions.clear()
            self.segment += 1
        c.model, c.terrain = model, terrain
        self.world = world
        self.generation += 1
        self.model, self.rig_name = c.models[model][0], world.cspec.rig.name
        for slot in self.pages.values():
            world.reset(slot)
            self.recordings[slot] = record.Recording()
        self.switching = None
        self.log(f"playground: now {self.model} (rig {self.rig_name}) on {c.terrains[terrain][0]}")
        for ws, slot in list(self.pages.items()):
            try:
                await ws.send_str(json.dumps(self.hello(slot)))
            except (ConnectionError, RuntimeError):
                pass

    def hello(self, slot: int) -> dict:
        w, rig = self.world, self.world.cspec.rig
        x, z = grid_xz(w.terrain)
        k = max(1, int(math.ceil(len(x) / 128)))
        h = np.asarray(w.terrain.heights, np.float64)[::k, ::k]
        lh, lt, rh, rt = rig.contact_joints
        return {"type": "hello", "world": self.generation, "you": slot,
                "parents": [int(p) for p in rig.parents],
                "names": list(rig.names), "feet": [int(lh), int(lt), int(rh), int(rt)],
                "boxes": {"names": list(w.spec.names[:w.spec.n_boxes]),
                          "half": np.round(np.asarray(w.spec.box_half, np.float64), 1).tolist()},
                "interactions": [it.name for it in w.spec.interactions], "crouch": w.can_crouch,
                "styles": list(rig.styles),
                "terrain": {"x": np.round(x[::k], 1).tolist(), "z": np.round(z[::k], 1).tolist(),
                            "h": np.round(h, 1).ravel().tolist()},
                "model": self.model, "rig": self.rig_name, "fps": FPS,
                **(self.choices.names() if self.choices is not None else
                   {"models": [self.model], "terrains": [], "choice": {"model": 0, "terrain": 0}})}

    # --- the pages -------------------------------------------------------------------
    def refuse(self, why: str, page: str):
        self.refused[why.split(" ")[0]] += 1
        self.log(f"playground: refused a message from {page}: {why}")

    async def socket(self, request):
        # no permessage-deflate: deflating a crowd frame (about 40 KB) costs more than a
        # millisecond a page, and the pages are local
        ws = web.WebSocketResponse(max_msg_size=MAX_FRAME_BYTES, heartbeat=20.0, compress=False)
        await ws.prepare(request)
        page = request.remote or "?"
        if not self.free:
            await ws.send_str(json.dumps({"type": "full", "players": self.world.players}))
            await ws.close()
            return ws
        slot = self.free.pop(0)
        self.world.reset(slot)
        self.pages[ws] = slot
        self.recordings[slot] = record.Recording()
        window, count = time.monotonic(), 0
        try:
            try:
                await ws.send_str(json.dumps(self.hello(slot)))
            except ConnectionError:
                return ws
            async for msg in ws:
                now = time.monotonic()
                if now - window >= 1.0:
                    window, count = now, 0
                count += 1
                if count > RATE:
                    if count == RATE + 1:
                        self.refuse(f"rate: more than {RATE} messages a second", page)
                    else:
                        self.refused["rate"] += 1
                    continue
                if msg.type != WSMsgType.TEXT:
                    if msg.type in (WSMsgType.BINARY,):
                        self.refuse("binary: messages are JSON text", page)
                    continue
                try:
                    m = protocol.parse(msg.data)
                except protocol.ProtocolError as e:
                    self.refuse(str(e), page)
                    continue
                self.unanswered[ws] = 0
                if m["type"] == "reset":
                    self.world.reset(slot)
                elif m["type"] == "record":
                    await ws.send_str(json.dumps(self.save(slot)))
                elif m["type"] == "switch":
                    self.switch(m, page)
                elif m.get("style", 0) >= len(self.world.cspec.rig.styles) and "style" in m:
                    n = len(self.world.cspec.rig.styles)
                    self.refuse(f"style: index {m['style']} out of range ({n} styles)", page)
                else:
                    if "fps" in m:
                        self.every[ws] = max(1, round(FPS / m["fps"]))
                    self.world.sticks[slot].update(m)
            if ws.exception() is not None:
                self.refuse(f"closed: {type(ws.exception()).__name__}: {ws.exception()}"[:200], page)
        finally:
            self.pages.pop(ws, None)
            self.unanswered.pop(ws, None)
            self.every.pop(ws, None)
            self.world.reset(slot)
            self.free.append(slot)
            self.free.sort()
        return ws


async def _index(request):
    return web.FileResponse(WEB / "index.html")


def make_app(pg: Playground) -> web.Application:
    app = web.Application()
    app.router.add_get("/", _index)
    app.router.add_get("/ws", pg.socket)
    app.router.add_static("/web/", WEB, follow_symlinks=False)
    if three_installed():
        app.router.add_static("/three/", THREE, follow_symlinks=False)
    return app
