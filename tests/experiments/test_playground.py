"""The live playground: its messages (protocol), its world (one scene step for every
slot, resets of non-finite characters), the server over a real WebSocket (hello, frames,
driving, interactions, refused messages, several pages), the command's errors, and the
page in headless Chromium (it draws; the keyboard drives the character). The tests that
walk keep away from the door, which the door test needs closed."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import threading
import time

import jax
import numpy as np
import pytest

from experiments import playground
from experiments.playground import protocol, server
from experiments.playground.world import World, build_scene
from pfnn_jax import controller
from pfnn_jax.body.rig import CMU31
from pfnn_jax.geometry.terrain import procedural
from pfnn_jax.io import export
from tests.conftest import NETWORK, require_shared

# --- protocol ---------------------------------------------------------------------

def test_protocol_takes_the_documented_messages():
    m = protocol.parse(json.dumps({"type": "input", "move": [0.6, 0.8], "camera": [0, 2], "run": 1,
                                   "strafe": 0.5, "crouch": 0, "responsive": 1, "interact": True}))
    assert m == {"type": "input", "move": [0.6, 0.8], "camera": [0.0, 1.0], "run": 1.0, "strafe": 0.5,
                 "crouch": 0.0, "responsive": 1.0, "interact": True}
    assert protocol.parse('{"type": "input"}') == {"type": "input"}
    assert protocol.parse('{"type": "reset"}') == {"type": "reset"}
    assert protocol.parse('{"type": "switch", "model": 1}') == {"type": "switch", "model": 1}
    assert protocol.parse('{"type": "switch", "terrain": 2, "model": 0}') == {"type": "switch", "model": 0,
                                                                               "terrain": 2}
    assert protocol.parse('{"type": "input", "fps": 10}') == {"type": "input", "fps": 10.0}
    long = protocol.parse('{"type": "input", "move": [1, 1]}')["move"]
    assert math.hypot(*long) == pytest.approx(1.0)  # a diagonal is not faster


@pytest.mark.parametrize("text, why", [
    ("{", "not JSON"), ("[1]", "a JSON object"), ('{"type": "fly"}', "unknown message type"),
    ('{"type": "input", "speed": 3}', "unknown field"), ('{"type": "input", "move": [0, NaN]}', "finite"),
    ('{"type": "input", "move": [0, 2]}', "[-1, 1]"), ('{"type": "input", "run": true}', "finite number"),
    ('{"type": "input", "move": [0]}', "list of 2"), ('{"type": "input", "camera": [0, 0]}', "non-zero"),
    ('{"type": "input", "interact": 1}', "true or false"), ('{"type": "reset", "x": 1}', "no fields"),
    ("[" * 5000, "bytes"), ('{"type": "input", "crouch": 1e400}', "finite"),
    ('{"type": "switch"}', "a model and / or a terrain"),
    ('{"type": "switch", "model": -1}', "index in [0, 64)"),
    ('{"type": "switch", "model": true}', "index"), ('{"type": "switch", "terrain": 1.5}', "index"),
    ('{"type": "switch", "model": 0, "rig": 1}', "a model and / or a terrain"),
    ('{"type": "input", "responsive": 2}', "[0, 1]"), ('{"type": "input", "fps": 0}', "[1, 60]"),
    ('{"type": "input", "fps": 61}', "[1, 60]"),
])
def test_protocol_refuses_everything_else(text, why):
    with pytest.raises(protocol.ProtocolError, match=__import__("re").escape(why)):
        protocol.parse(text)


# --- the world ----------------------------------------------------------------------

@pytest.fixture(scope="module")
def holden():
    require_shared(NETWORK)
    params, norm, info = export.load_network(NETWORK)
    return controller.make_spec(params, norm, rig=info["rig"])


@pytest.fixture(scope="module")
def random_spec():
    from pfnn_jax.models import network

    params = jax.tree_util.tree_map(np.asarray, network.init_pfnn(jax.random.PRNGKey(3)))
    norm = {"Xmean": np.zeros(342, np.float32), "Xstd": np.full(342, 20.0, np.float32),
            "Ymean": np.zeros(311, np.float32), "Ystd": np.ones(311, np.float32)}
    pose = np.zeros((31, 3), np.float32)
    pose[:, 1] = np.linspace(95, 5, 31)
    norm["Ymean"][32:32 + 93] = pose.ravel()
    return controller.make_spec(params, norm, rig=CMU31)


def test_a_non_finite_character_is_reset_counted_and_never_shown(random_spec):
    terr = procedural("flat", size=128)
    w = World(random_spec, terr, [], [], players=2, crowd=1)
    w.step()
    good = w.last_gpos.copy()
    import dataclasses

    bad_chars = jax.tree_util.tree_map(lambda a: a.at[1].set(np.nan) if a.dtype.kind == "f" else a,
                                       w.state.chars)
    w.state = dataclasses.replace(w.state, chars=bad_chars)
    out = w.step()
    assert w.resets >= 1 and bool(out["reset"][1]) and not out["reset"][0]
    assert np.all(np.isfinite(out["gpos"])) and np.allclose(out["gpos"][1], good[1])
    out = w.step()  # the reset character stands at its start again
    assert np.all(np.isfinite(out["gpos"])) and not out["reset"].any()
    assert np.linalg.norm(out["root_pos"][1][[0, 2]] - w.starts[1][[0, 2]]) < 5.0


def test_crouch_reaches_the_step_only_for_a_network_whose_data_crouched(holden, random_spec):
    from experiments.playground.world import crouches

    terr = procedural("flat", size=128)
    assert crouches(holden) and not crouches(random_spec)  # Holden's data: 7.5% crouched; zeros: none
    for spec, passed in ((holden, 1.0), (random_spec, 0.0)):
        w = World(spec, terr, [], [], players=1)
        w.sticks[0].crouch = 1.0
        assert w.controls_numpy()[4][0] == passed


def test_the_responsive_key_reaches_its_slots_control(holden):
    w = World(holden, procedural("flat", size=128), [], [], players=2, crowd=2)
    w.sticks[0].update({"responsive": 1.0})
    assert list(w.controls_numpy()[5]) == [1.0, 0.0, 0.0, 0.0]


def _world_walk(w, x, z, *, near=15.0, frames=1500):
    """Steer slot 0 of a World towards (x, z) until within ``near`` cm."""
    for _ in range(frames):
        d = np.array([x, z]) - w.root[0, [0, 2]]
        dist = float(np.linalg.norm(d))
        if dist < near:
            return
        w.sticks[0].move, w.sticks[0].camera = (0.0, float(np.clip(dist / 80, 0.3, 1.0))), tuple(d / dist)
        w.step()
    raise AssertionError(f"did not reach ({x}, {z}): at {w.root[0]}")


def test_in_reach_of_the_box_the_interact_key_starts_the_push_and_walking_on_pushes_it(holden):
    """Round the wall to the box's zone; standing there nothing starts; E starts
    ``push_box`` (its hands' IK weights rise); walking on moves the box forward, and the
    character walks on alone when the clip ends."""
    from experiments.demo_scene import rugged_terrain

    terr = rugged_terrain()
    objects, interactions = build_scene("demo", holden, terr)
    w = World(holden, terr, objects, interactions, players=1, crowd=0)
    push = [i.name for i in w.spec.interactions].index("push_box")
    box = [o.name for o in objects].index("box")
    for x, z in ((330.0, 150.0), (330.0, 700.0), (0.0, 760.0), (0.0, 825.0)):
        _world_walk(w, x, z)
    w.sticks[0].move, w.sticks[0].camera = (0.0, 0.0), (0.0, 1.0)
    for _ in range(40):
        out = w.step()
    assert out["reach"][0, push] and out["active"][0] == -1, (out["reach"][0], w.root[0])
    box0 = np.asarray(w.state.box_pos)[box].copy()
    w.sticks[0].interact = True
    out = w.step()
    assert out["active"][0] == push
    w.sticks[0].interact, w.sticks[0].move = False, (0.0, 0.6)
    hands = 0.0
    for _ in range(300):
        out = w.step()
        hands = max(hands, float(out["ik_weights"][0].max()))
        if out["active"][0] == -1:
            break
    assert out["active"][0] == -1, "the push did not end"
    moved = np.asarray(w.state.box_pos)[box] - box0
    assert hands > 0.9 and moved[2] > 30.0, (hands, moved)


# --- the server over a real socket ----------------------------------------------------

class Running:
    """A playground served on a free port in a thread of its own."""

    def __init__(self, pg):
        self.pg, self.port = pg, None
        ready = threading.Event()

        def go():
            self.loop = asyncio.new_event_loop()
            asyncio.set_event_loop(self.loop)
            self.loop.run_until_complete(playground.serve(
                pg, "127.0.0.1", 0, ready=lambda p: (setattr(self, "port", p), ready.set())))

        self.thread = threading.Thread(target=go, daemon=True)
        self.thread.start()
        assert ready.wait(120), "the playground did not start"

    def close(self):
        self.loop.call_soon_threadsafe(self.pg.stop.set)
        self.thread.join(30)


@pytest.fixture(scope="module")
def demo(holden):
    from experiments.demo_scene import rugged_terrain

    terr = rugged_terrain()
    objects, interactions = build_scene("demo", holden, terr)
    pg = server.Playground(World(holden, terr, objects, interactions, players=3, crowd=2),
                           model="network", rig_name="cmu31", log=lambda line: None)
    pg.world.step()  # compiled before the clock starts
    r = Running(pg)
    yield r
    r.close()


async def _client(port):
    import aiohttp

    session = aiohttp.ClientSession()
    ws = await session.ws_connect(f"http://127.0.0.1:{port}/ws", max_msg_size=1 << 24)
    hello = json.loads((await ws.receive()).data)
    return session, ws, hello


async def _frame(ws):
    while True:
        m = await asyncio.wait_for(ws.receive(), 10)
        d = json.loads(m.data)
        if d["type"] == "frame":
            return d


async def _drive(ws, seconds, **stick):
    """Answer every frame with this stick for ``seconds`` of server frames; the last frame."""
    f = await _frame(ws)
    end = f["frame"] + int(seconds * 60)
    while f["frame"] < end:
        await ws.send_str(json.dumps({"type": "input", **stick}))
        f = await _frame(ws)
    return f


def run(coro):
    return asyncio.new_event_loop().run_until_complete(coro)


def test_hello_then_frames_and_the_stick_moves_the_character(demo):
    async def go():
        session, ws, hello = await _client(demo.port)
        try:
            assert hello["type"] == "hello" and len(hello["parents"]) == 31
            assert "door" in hello["boxes"]["names"]
            assert hello["interactions"] == ["open_door", "sit_chair_a", "sit_chair_b", "push_box"]
            # away from the door (+z), which the door test needs closed
            start = await _drive(ws, 0.3, move=[0, 0], camera=[0, -1])
            walked = await _drive(ws, 2.0, move=[0, 1], camera=[0, -1])
            d = np.subtract(walked["root"], start["root"])
            assert -d[2] > 100.0 and abs(d[0]) < -0.5 * d[2], d  # > 1 m along the camera (-z)
            stopped = await _drive(ws, 1.0, move=[0, 0], camera=[0, -1])
            later = await _drive(ws, 0.25, move=[0, 0], camera=[0, -1])
            rest = np.linalg.norm(np.subtract(later["root"], stopped["root"])[[0, 2]]) / 0.25
            assert rest < 20.0, rest  # cm/s: at rest within a second of the release
            right = await _drive(ws, 1.5, move=[0, 1], camera=[1, 0])  # the camera turned to +x
            d = np.subtract(right["root"], later["root"])
            assert d[0] > 60.0 and abs(d[2]) < d[0], d
            assert walked["gait"] in ("walk", "jog")
            assert set(walked["chars"]["ids"]) >= {hello["you"], 3, 4}  # the crowd's slots 3, 4
        finally:
            await ws.close()
            await session.close()

    run(go())


def test_a_page_that_asks_for_10_fps_gets_every_sixth_frame_with_the_poses_in_mm(demo):
    async def go():
        session, ws, hello = await _client(demo.port)
        try:
            await ws.send_str(json.dumps({"type": "input", "fps": 10}))
            first = (await _frame(ws))["frame"]
            while (await _frame(ws))["frame"] < first + 12:  # those on their way before the ask
                await ws.send_str(json.dumps({"type": "input"}))
            await ws.send_str(json.dumps({"type": "input"}))
            numbers = []
            while len(numbers) < 4:
                f = await _frame(ws)
                numbers.append(f["frame"])
                await ws.send_str(json.dumps({"type": "input"}))
            assert np.all(np.diff(numbers) == 6) and all(n % 6 == 0 for n in numbers), numbers
            # the poses: integer millimetres of the world's joint positions (cm)
            w = demo.pg.last_world
            me = protocol.decode_chars(f["chars"])[f["you"]]
            assert me["gpos"].shape == (len(hello["parents"]), 3)
            hips = me["gpos"][0]  # cm
            assert np.abs(hips - np.asarray(f["root"]))[[0, 2]].max() < 30.0  # above the root
            assert 50.0 < hips[1] - f["root"][1] < 150.0
            await ws.send_str(json.dumps({"type": "input", "fps": 60}))
            await _frame(ws)
            a, b = await _frame(ws), await _frame(ws)
            assert b["frame"] - a["frame"] <= 2 and w is not None  # every frame again (one may be skipped
            # while the answer was on its way)
        finally:
            await ws.close()
            await session.close()

    run(go())


def test_chars_json_rounds_the_frames_poses_to_millimetres(demo):
    out = dict(demo.pg.world.last)  # the newest frame (the server steps on meanwhile)
    ids = [0, 3, 4]
    msg = json.loads(server.chars_json(out, ids))
    assert msg["ids"] == ids
    chars = protocol.decode_chars(msg)
    assert list(chars) == ids
    for i, c in chars.items():
        assert c["gpos"].shape == out["gpos"][i].shape
        assert np.abs(c["gpos"] - out["gpos"][i]).max() <= 0.05 + 1e-4
        assert np.allclose(c["contacts"], out["contacts"][i], atol=0.005)
        assert abs(c["phase"] - out["phase"][i]) <= 5e-4 + 1e-6


def test_the_interact_key_in_reach_of_the_door_opens_it(demo):
    async def go():
        session, ws, hello = await _client(demo.port)
        door = hello["boxes"]["names"].index("door")
        try:
            await ws.send_str(json.dumps({"type": "reset"}))
            f = await _drive(ws, 0.2, move=[0, 0], camera=[0, 1])
            steps = 0
            while "open_door" not in f["reach"] and steps < 60 * 8:  # walk up to the door
                dz = 225.0 - f["root"][2]
                f = await _drive(ws, 1 / 60, move=[0, float(np.clip(dz / 80.0, 0.25, 1.0))], camera=[0, 1])
                steps += 1
            assert "open_door" in f["reach"], f["root"]
            f = await _drive(ws, 0.5, move=[0, 0], camera=[0, 1])  # stand: nothing starts by itself
            assert f["active"] is None and abs(f["boxes"]["yaw"][door]) < 0.05
            f = await _drive(ws, 0.1, move=[0, 0], camera=[0, 1], interact=True)
            assert f["active"] == "open_door"
            f = await _drive(ws, 3.0, move=[0, 0], camera=[0, 1], interact=False)
            assert f["boxes"]["yaw"][door] < -1.0  # swung open
        finally:
            await ws.close()
            await session.close()

    run(go())


async def _walk_to(ws, x, z, f, *, near=20.0, seconds=20.0):
    """Steer towards (x, z) (the camera along the way, the stick forward) until within
    ``near`` cm; the last frame."""
    for _ in range(int(seconds * 60)):
        d = np.array([x, z]) - np.asarray(f["root"])[[0, 2]]
        dist = float(np.linalg.norm(d))
        if dist < near:
            return f
        f = await _drive(ws, 1 / 60, move=[0, float(np.clip(dist / 80.0, 0.3, 1.0))],
                         camera=(d / max(dist, 1e-6)).tolist())
    raise AssertionError(f"did not reach ({x}, {z}): at {f['root']}")


@pytest.mark.slow  # about 30 s of walking in real time: `make test-all` or `pytest -m slow`
def test_a_player_walks_round_the_wall_sits_on_a_chair_and_pushes_the_box(demo):
    """Round the wall (not through the door, which the door test needs closed) to chair_a;
    the sit starts when the interact key is pressed in reach, the hips go down onto the
    seat, and the character stands up again when the clip ends; then on to the box,
    whose push starts with the interact key and moves it as the character walks on."""
    async def go():
        session, ws, hello = await _client(demo.port)
        try:
            await ws.send_str(json.dumps({"type": "reset"}))
            f = await _drive(ws, 0.2, move=[0, 0], camera=[0, 1])
            for x, z in ((330.0, 150.0), (330.0, 470.0), (160.0, 550.0)):
                f = await _walk_to(ws, x, z, f)
            f = await _drive(ws, 0.4, move=[0, 0], camera=[0, 1])
            assert "sit_chair_a" in f["reach"] and f["active"] is None, (f["reach"], f["root"])
            f = await _drive(ws, 0.1, move=[0, 0], camera=[0, 1], interact=True)
            assert f["active"] == "sit_chair_a"
            low = 1e9
            for _ in range(90):
                f = await _drive(ws, 1 / 60, move=[0, 0], interact=False)
                me = protocol.decode_chars(f["chars"])[f["you"]]
                low = min(low, me["gpos"][0, 1])  # the hips' height (cm)
            assert low < 80.0, low  # the hips went down onto the seat
            for _ in range(60 * 8):  # the clip holds, then the character stands again
                f = await _drive(ws, 1 / 60, move=[0, 0])
                if f["active"] is None:
                    break
            assert f["active"] is None
            # on to the box: E in its zone starts the push, walking on pushes it
            for x, z in ((300.0, 700.0), (0.0, 760.0), (0.0, 825.0)):
                f = await _walk_to(ws, x, z, f, near=15.0)
            f = await _drive(ws, 0.5, move=[0, 0], camera=[0, 1])
            assert "push_box" in f["reach"] and f["active"] is None, (f["reach"], f["root"])
            box = hello["boxes"]["names"].index("box")
            z0 = f["boxes"]["pos"][3 * box + 2]
            f = await _drive(ws, 0.1, move=[0, 0], camera=[0, 1], interact=True)
            assert f["active"] == "push_box"
            f = await _drive(ws, 3.5, move=[0, 0.6], camera=[0, 1], interact=False)
            assert f["boxes"]["pos"][3 * box + 2] - z0 > 30.0, (z0, f["boxes"]["pos"][3 * box:3 * box + 3])
        finally:
            await ws.close()
            await session.close()

    run(go())


@pytest.fixture(scope="module")
def switching(holden, random_spec):
    """A playground offering two models (Holden's, a random one) and two terrains."""
    from experiments.playground.world import Choices

    terrains = [("flat", lambda: procedural("flat", size=128)),
                ("slope", lambda: procedural("slope", size=128))]
    choices = Choices([("network", holden), ("random", random_spec)], terrains, scene="flat", players=2)
    pg = server.Playground(choices.world(0, 0), model="network", rig_name="cmu31", log=lambda line: None,
                           choices=choices)
    pg.world.step()
    r = Running(pg)
    yield r
    r.close()


def test_a_page_switches_the_model_and_the_terrain_and_gets_a_new_hello(switching, random_spec):
    """Two models, two terrains: a switch builds the next world while this one steps,
    then every page gets a new hello (the world's number, the model, the terrain) and
    frames of the new world; a second page is switched too; an index out of range
    refuses the message."""
    r, pg = switching, switching.pg

    async def go():
        session, ws, hello = await _client(r.port)
        s2, other, hello2 = await _client(r.port)
        try:
            assert hello["models"] == ["network", "random"] and hello["terrains"] == ["flat", "slope"]
            assert hello["world"] == 0 and hello["choice"] == {"model": 0, "terrain": 0}
            await _drive(ws, 0.2, move=[0, 0])
            before = sum(pg.refused.values())
            await ws.send_str(json.dumps({"type": "switch", "model": 5}))
            await ws.send_str(json.dumps({"type": "switch", "model": 1, "terrain": 1}))
            stepped, new = 0, None
            while new is None:  # frames keep coming while the next world compiles
                m = json.loads((await asyncio.wait_for(ws.receive(), 120)).data)
                if m["type"] == "hello":
                    new = m
                elif m["type"] == "frame":
                    stepped += 1
                    await ws.send_str(json.dumps({"type": "input"}))
            assert stepped > 10 and sum(pg.refused.values()) == before + 1
            assert new["world"] == 1 and new["choice"] == {"model": 1, "terrain": 1}
            assert new["you"] == hello["you"]
            h = np.asarray(new["terrain"]["h"])
            assert h.max() - h.min() > 30.0  # the slope (10% over 5 m), not the flat ground
            f = await _frame(ws)
            while f.get("world") != 1:
                f = await _frame(ws)
            assert f["hud"]["model"] == "random" and pg.world.cspec is random_spec
            m = json.loads((await asyncio.wait_for(other.receive(), 60)).data)
            while m["type"] != "hello":
                m = json.loads((await asyncio.wait_for(other.receive(), 60)).data)
            assert m["world"] == 1 and m["you"] == hello2["you"]
        finally:
            await ws.close()
            await other.close()
            await session.close()
            await s2.close()

    run(go())


def test_a_server_with_one_model_refuses_a_switch(demo):
    async def go():
        session, ws, hello = await _client(demo.port)
        try:
            assert hello["models"] == ["network"] and hello["terrains"] == []
            before = demo.pg.refused["switch:"]
            await ws.send_str(json.dumps({"type": "switch", "model": 0, "terrain": 1}))
            f = await _drive(ws, 0.2, move=[0, 0])
            assert demo.pg.refused["switch:"] == before + 1 and f["world"] == 0
        finally:
            await ws.close()
            await session.close()

    run(go())


def test_bad_messages_are_refused_counted_and_the_server_keeps_stepping(demo):
    async def go():
        session, ws, _ = await _client(demo.port)
        s2, other, hello2 = await _client(demo.port)  # a second page: its own character
        try:
            before = sum(demo.pg.refused.values())
            for text in ("{", '{"type": "fly"}', '{"type": "input", "move": [NaN, 0]}', "x" * 5000,
                         '{"type": "input", "run": 7}'):
                await ws.send_str(text)
            await ws.send_bytes(b"\x00\x01")
            f0 = await _frame(ws)
            for _ in range(1000):  # a flood: a second's worth is refused past the rate
                await ws.send_str('{"type": "input"}')
            await asyncio.sleep(0.5)
            f1 = await _drive(ws, 0.5, move=[0, 0])
            assert f1["frame"] > f0["frame"]
            refused = sum(demo.pg.refused.values()) - before
            assert refused >= 6 + (1000 - server.RATE) - 5, dict(demo.pg.refused)
            assert hello2["you"] != f1["you"]
            await ws.send_str("y" * (server.MAX_FRAME_BYTES + 10))  # over the socket's limit: closed
            m = await asyncio.wait_for(ws.receive(), 10)
            while m.type.name == "TEXT":
                m = await asyncio.wait_for(ws.receive(), 10)
            assert m.type.name in ("CLOSE", "CLOSED", "CLOSING")
            g0 = await _drive(other, 0.1, move=[0, 0])  # the other page still runs
            g = await _drive(other, 0.5, move=[0, 0])
            assert g["frame"] >= g0["frame"] + 30 and g["you"] == hello2["you"]
            assert demo.pg.refused["closed:"] >= 1
        finally:
            await ws.close()
            await other.close()
            await session.close()
            await s2.close()

    run(go())


def test_the_record_message_writes_bvh_trace_and_metrics(demo, tmp_path):
    from pfnn_jax.io import bvh

    demo.pg.record_dir = tmp_path / "recordings"

    async def go():
        session, ws, hello = await _client(demo.port)
        try:
            await _drive(ws, 2.5, move=[0, 1], camera=[0, -1])
            await ws.send_str('{"type": "record"}')
            while True:
                m = json.loads((await asyncio.wait_for(ws.receive(), 30)).data)
                if m["type"] == "recorded":
                    return m
                await ws.send_str('{"type": "input", "move": [0, 0]}')
        finally:
            await ws.close()
            await session.close()

    m = run(go())
    assert "error" not in m and m["frames"] >= 150, m
    folder = tmp_path / "recordings" / m["path"].split("/")[-1]
    tr = np.load(folder / "trace.npz")
    assert tr["gpos"].shape == (m["frames"], 31, 3) and tr["root_pos"].shape == (m["frames"], 3)
    clip = bvh.read_bvh(folder / "motion.bvh")
    assert clip.num_frames == m["frames"]
    met = json.loads((folder / "metrics.json").read_text())
    assert met["frames"] == m["frames"] and met["non_finite_frames"] == 0
    assert "foot_skating_cm_per_frame" in met
    assert met["speed_tracking"]["along_target_cm_per_frame"] > 0.5  # it walked
    html = (folder / "viewer.html").read_text()  # the recorded viewer: the walk and the scene's boxes
    data = json.loads(html.split("const D = ")[1].split(";\n")[0])
    assert data["frames"] == m["frames"] and "door" in data["boxes"]["names"]
    assert len(data["boxes"]["yaw"]) == m["frames"] * len(data["boxes"]["names"])


def test_record_dir_is_written_when_the_server_stops_on_sigterm(tmp_path):
    import os
    import signal
    import subprocess
    import sys

    require_shared(NETWORK)
    if not server.three_installed():
        pytest.skip("needs three.js in experiments/playground/web/node_modules (make setup, with npm)")
    from tests.conftest import REPO

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "session"
    proc = subprocess.Popen([sys.executable, "-m", "experiments.playground", "--weights", str(NETWORK),
                             "--scene", "flat", "--port", str(port), "--record", str(out)], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        for line in proc.stdout:
            if "open http" in line:
                break

        async def go():
            session, ws, _ = await _client(port)
            await _drive(ws, 0.5, move=[0, 1], camera=[0, 1])
            await ws.close()
            await session.close()

        run(go())
        t0 = time.time()
        proc.send_signal(signal.SIGTERM)
        rest = proc.communicate(timeout=60)[0]
        assert proc.returncode == 0 and time.time() - t0 < 10, rest
    finally:
        proc.kill()
    assert sorted(p.name for p in (out / "slot0").iterdir() if not p.name.startswith(".")) == [
        "metrics.json", "motion.bvh", "trace.npz", "viewer.html"]
    assert "wrote" in rest and "slot0" in rest


# --- the command's errors ------------------------------------------------------------

def test_the_command_refuses_missing_weights_and_a_port_in_use(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(server, "three_installed", lambda: True)
    assert playground.main(["--weights", str(tmp_path / "nothing")]) == 2
    assert "no such network folder" in capsys.readouterr().err
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]

        async def go():
            pg = server.Playground.__new__(server.Playground)
            pg.stop = asyncio.Event()
            return await playground.serve(pg, "127.0.0.1", port)

        from pfnn_jax.base.errors import InputError
        with pytest.raises(InputError, match=f"--port {port}: cannot listen"):
            run(go())


# --- the page in a real browser --------------------------------------------------------

@pytest.fixture
def browser():
    from experiments.playground.browser import Browser, chromium_path

    if chromium_path() is None:
        pytest.skip("needs Chromium for the playground's page (Debian: apt-get install chromium)")
    if not server.three_installed():
        pytest.skip("needs three.js in experiments/playground/web/node_modules (make setup, with npm)")
    with Browser(width=800, height=450) as b:
        yield b


def test_the_page_draws_and_the_keyboard_drives_the_character(demo, browser, tmp_path):
    from PIL import Image

    b = browser
    b.open(f"http://127.0.0.1:{demo.port}/")
    b.wait_for("window.playground && window.playground.frame && window.playground.frame.root", 90)
    root = lambda: np.array(b.evaluate("window.playground.frame.root"))
    b.wait_for("window.playground.frames > 5", 30)
    # a draw of a frame after those (a page on a software renderer draws at most a quarter
    # of the time, so on a loaded machine the draws are seconds apart)
    seen = int(b.evaluate("window.playground.frame.frame"))
    b.wait_for(f"window.playground.drawnFrame >= {seen}", 60)
    shot = b.screenshot(tmp_path / "page.png")
    img = np.asarray(Image.open(shot).convert("RGB"), np.float64)
    assert img.std() > 10  # not blank
    near = lambda rgb: np.all(np.abs(img - rgb) < 40, axis=-1).sum()
    assert near([242, 184, 128]) > 30, near([242, 184, 128])  # the driven character (capsules)
    assert near([107, 75, 45]) > 500, near([107, 75, 45])  # the door, shaded
    time.sleep(1.0)
    # Times are counted in the server's frames (60 a second), not in wall-clock seconds: on a
    # loaded machine (CI runs the suite in parallel) the server may step slower than real time,
    # and 2 s of wall clock is then less than 2 s of the character's time.
    frame = lambda: int(b.evaluate("window.playground.frame.frame"))
    wait_frames = lambda f: b.wait_for(f"window.playground.frame.frame >= {f}", 30.0)
    r0 = root()
    # The page sends its stick once a frame; the frame message echoes the stick the server
    # stepped with (``stick``), so the 2 s and the 1 s start when the server has the key.
    held = "window.playground.frame.stick[1] < -0.5"
    b.key("KeyS", True)  # backwards, away from the door (the camera looks along +z)
    try:
        b.wait_for(held, 30.0)
        wait_frames(frame() + 120)  # held for 2 s
    finally:
        b.key("KeyS", False)
    b.wait_for(f"!({held})", 30.0)
    wait_frames(frame() + 60)  # 1 s after the server had the release
    r1 = root()
    assert r0[2] - r1[2] > 100.0, (r0, r1)  # more than 1 m against the camera's direction
    wait_frames(frame() + 30)
    assert np.linalg.norm((root() - r1)[[0, 2]]) < 15.0  # at rest
    hud = b.evaluate("document.getElementById('hud').textContent")
    assert "fps" in hud and "network (rig cmu31)" in hud


def test_in_the_page_t_switches_the_terrain_and_the_page_rebuilds_its_world(switching, browser, tmp_path):
    from PIL import Image

    b = browser
    b.open(f"http://127.0.0.1:{switching.port}/")
    b.wait_for("window.playground && window.playground.frame && window.playground.frame.root", 90)
    w0, t0 = b.evaluate("[window.playground.hello.world, window.playground.hello.choice.terrain]")
    assert "T terrain" in b.evaluate("document.getElementById('hud').textContent")
    relief = ("(g => { g.computeBoundingBox(); return g.boundingBox.max.y - g.boundingBox.min.y; })"
              "(window.playground.ground[0].geometry)")
    r0 = b.evaluate(relief)
    b.key("KeyT", True)
    b.key("KeyT", False)
    b.wait_for(f"window.playground.hello.world === {w0 + 1} && "
               f"window.playground.frame.world === {w0 + 1}", 120)
    assert b.evaluate("window.playground.hello.choice.terrain") == (t0 + 1) % 2
    b.wait_for("window.playground.chars.size >= 1", 10)
    r1 = b.evaluate(relief)
    assert abs(r1 - r0) > 30.0, (r0, r1)  # flat <-> the 10% slope: the ground mesh was rebuilt
    joints = b.evaluate("[...window.playground.chars.values()][0].joints.length")
    assert joints == len(b.evaluate("window.playground.hello.parents"))
    seen = int(b.evaluate("window.playground.frame.frame"))
    b.wait_for(f"window.playground.drawnFrame >= {seen}", 60)  # drawn since the switch
    img = np.asarray(Image.open(b.screenshot(tmp_path / "switched.png")).convert("RGB"), np.float64)
    assert img.std() > 10
