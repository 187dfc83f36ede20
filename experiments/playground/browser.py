"""A headless Chromium driven over its DevTools protocol (the playground's tests and its
screenshots): ``with Browser() as b: b.open(url); b.key_down("KeyW"); b.screenshot(p)``.

Chromium comes from Debian (``apt-get install chromium``); nothing is downloaded at run
time. WebGL runs on SwiftShader (``--use-angle=swiftshader``), so the page draws without
a GPU. The protocol's WebSocket is spoken with aiohttp.
"""

from __future__ import annotations

import asyncio
import base64
import json
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

KEYS = {"KeyW": ("w", 87), "KeyA": ("a", 65), "KeyS": ("s", 83), "KeyD": ("d", 68), "KeyE": ("e", 69),
        "KeyQ": ("q", 81), "KeyR": ("r", 82), "KeyC": ("c", 67), "KeyM": ("m", 77), "KeyT": ("t", 84),
        "ShiftLeft": ("Shift", 16), "ArrowUp": ("ArrowUp", 38)}


def chromium_path() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Browser:
    """One headless Chromium with one page, driven synchronously."""

    def __init__(self, width: int = 1280, height: int = 720):
        exe = chromium_path()
        if exe is None:
            raise FileNotFoundError("chromium not found (Debian: apt-get install chromium)")
        self.port = _free_port()
        self.profile = tempfile.mkdtemp(prefix="pfnn-jax-chromium-")
        self.proc = subprocess.Popen(
            [exe, "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
             "--enable-unsafe-swiftshader", "--no-first-run", "--disable-quic",
             "--disable-background-networking", "--disable-background-timer-throttling",
             "--disable-renderer-backgrounding", "--disable-backgrounding-occluded-windows",
             f"--user-data-dir={self.profile}", f"--window-size={width},{height}",
             f"--remote-debugging-port={self.port}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.loop = asyncio.new_event_loop()
        self._id = 0
        self.ws = self.session = None
        self.console: list[str] = []
        try:
            self.loop.run_until_complete(self._connect())
        except BaseException:
            self.close()
            raise

    async def _connect(self):
        import aiohttp

        deadline = time.time() + 30
        targets = None
        while time.time() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json/list", timeout=2) as r:
                    targets = [t for t in json.loads(r.read()) if t.get("type") == "page"]
                if targets:
                    break
            except OSError:
                pass
            await asyncio.sleep(0.2)
        if not targets:
            raise RuntimeError("chromium's DevTools did not answer within 30 s")
        self.session = aiohttp.ClientSession()
        self.ws = await self.session.ws_connect(targets[0]["webSocketDebuggerUrl"], max_msg_size=1 << 28)
        await self._call("Page.enable")
        await self._call("Runtime.enable")

    async def _call(self, method, **params):
        self._id += 1
        me = self._id
        await self.ws.send_str(json.dumps({"id": me, "method": method, "params": params}))
        while True:
            msg = json.loads((await self.ws.receive()).data)
            if msg.get("method") == "Runtime.consoleAPICalled":
                self.console.append(" ".join(str(a.get("value", a.get("description", "")))
                                             for a in msg["params"]["args"]))
            if msg.get("method") == "Runtime.exceptionThrown":
                self.console.append("exception: " + json.dumps(msg["params"]["exceptionDetails"])[:500])
            if msg.get("id") == me:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def call(self, method, **params):
        return self.loop.run_until_complete(self._call(method, **params))

    def open(self, url: str) -> None:
        self.call("Page.navigate", url=url)

    def evaluate(self, expression: str):
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression}: {r['exceptionDetails'].get('text')}")
        return r.get("result", {}).get("value")

    def wait_for(self, expression: str, timeout: float = 30.0):
        """Poll ``expression`` until it is truthy; returns its value."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            try:
                v = self.evaluate(expression)
            except RuntimeError:  # the page is still loading
                v = None
            if v:
                return v
            time.sleep(0.1)
        raise TimeoutError(f"{expression!r} not true within {timeout} s; console: {self.console[-5:]}")

    def key(self, code: str, down: bool) -> None:
        name, vk = KEYS[code]
        self.call("Input.dispatchKeyEvent", type="keyDown" if down else "keyUp", code=code, key=name,
                  windowsVirtualKeyCode=vk)

    def screenshot(self, path) -> Path:
        data = self.call("Page.captureScreenshot", format="png")["data"]
        path = Path(path)
        path.write_bytes(base64.b64decode(data))
        return path

    def new_page(self) -> str:
        """Open a second tab (its target id); the first stays the one driven."""
        return self.call("Target.createTarget", url="about:blank")["targetId"]

    def close(self) -> None:
        try:
            if self.ws is not None:
                self.loop.run_until_complete(self.ws.close())
            if self.session is not None:
                self.loop.run_until_complete(self.session.close())
        finally:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
            self.loop.close()
            shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
