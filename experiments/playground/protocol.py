"""The playground's socket messages: what a page may send, checked before it reaches the
step. Anything else is refused (and counted by the server), never raised past it.

A page sends JSON text messages, each one object with a ``type``:

* ``{"type": "input", "move": [x, y], "camera": [x, z], "run": r, "strafe": s,
  "crouch": c, "responsive": r, "interact": bool}``: the stick of this page's character. ``move`` in
  [-1, 1] each (x right, y forward, in the camera's frame; its length is the speed, at
  most 1), ``camera`` the camera's horizontal forward direction (non-zero, any length),
  ``run`` / ``strafe`` / ``crouch`` / ``responsive`` in [0, 1] (``responsive`` above 0.5:
  Holden's responsive mode, the future trajectory bent towards the stick faster);
  ``style``, for a network trained with styles, the index of one of the hello's
  ``styles`` (the character blends to it over 0.5 s; an index the network does not have
  is refused); ``fps`` in [1, 60], the frames a
  second the page wants (default 60: a page that draws fewer, on a software renderer,
  asks for fewer and the server sends every ``round(60 / fps)``-th). Every field but
  ``type`` may be left out (it keeps its last value).
* ``{"type": "reset"}``: put this page's character back at its start.
* ``{"type": "record"}``: write what this page's character did since it connected (or
  since its last ``record``, at most the last 10 minutes) into a new folder; the server
  answers ``{"type": "recorded", "path": ...}`` (or ``"error"``).
* ``{"type": "switch", "model": i}`` or ``{"type": "switch", "terrain": i}`` (or both):
  the scene goes on with the ``i``-th of the hello's ``models`` (the ``--weights``
  folders) or ``terrains``, for every page (one shared scene). The server builds it
  while the old one keeps stepping, then sends every page a new hello and resets the
  characters to their starts; an index out of range is refused.

The server sends ``{"type": "hello", ...}`` once (the character id, the scene's objects,
the terrain, the rig's bones) and then ``{"type": "frame", ...}`` every frame: ``chars``
(``{"ids", "joints", "gpos_mm", "contacts", "phase"}``, every character on screen: its
id, its joint positions as integer millimetres, (ids, joints, 3) little-endian int32 in
base 64 (:func:`decode_chars`), its 4 foot contacts and its phase), ``boxes``, ``hud`` and,
for the page's own character, ``root``, ``traj``, ``reach``, ``active``, ``gait``,
``stick`` and ``input_ms`` (the milliseconds from the server's receipt of its last change
of ``move`` or ``camera`` to the end of this frame's step; cm where not said otherwise).
"""

from __future__ import annotations

import json
import math

MAX_BYTES = 4096  # a valid message is under 200 bytes
FIELDS = {"type", "move", "camera", "run", "strafe", "crouch", "responsive", "interact", "style", "fps"}


def decode_chars(chars: dict) -> dict:
    """A frame's ``chars`` as {id: {"gpos": (joints, 3) float cm, "contacts", "phase"}}."""
    import base64

    import numpy as np

    n, joints = len(chars["ids"]), chars["joints"]
    mm = np.frombuffer(base64.b64decode(chars["gpos_mm"]), "<i4").reshape(n, joints, 3)
    return {i: {"gpos": mm[k] / 10.0, "contacts": chars["contacts"][k], "phase": chars["phase"][k]}
            for k, i in enumerate(chars["ids"])}


class ProtocolError(ValueError):
    """A message the server does not take (one line saying why)."""


def _number(v, name, lo, hi):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        raise ProtocolError(f"{name} must be a finite number in [{lo:g}, {hi:g}], got {v!r}"[:200])
    return float(v)


def _pair(v, name, lo, hi):
    if not (isinstance(v, list) and len(v) == 2):
        raise ProtocolError(f"{name} must be a list of 2 numbers, got {v!r}"[:200])
    return [_number(x, name, lo, hi) for x in v]


MAX_CHOICES = 64  # models or terrains a server may offer


def _switch(msg) -> dict:
    keys = set(msg) - {"type"}
    if not keys or keys - {"model", "terrain"}:
        raise ProtocolError("switch takes a model and / or a terrain index"[:200])
    out = {"type": "switch"}
    for k in sorted(keys):
        v = msg[k]
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < MAX_CHOICES:
            raise ProtocolError(f"switch {k} must be an index in [0, {MAX_CHOICES}), got {v!r}"[:200])
        out[k] = v
    return out


def parse(text) -> dict:
    """The checked message as a dict (``type`` and the fields it gave), or ProtocolError."""
    if not isinstance(text, str):
        raise ProtocolError("messages are JSON text")
    if len(text) > MAX_BYTES:
        raise ProtocolError(f"{len(text):,} bytes: a message is at most {MAX_BYTES:,}")
    try:
        msg = json.loads(text)
    except (ValueError, RecursionError) as e:
        raise ProtocolError(f"not JSON ({type(e).__name__})") from None
    if not isinstance(msg, dict):
        raise ProtocolError("a message is a JSON object")
    kind = msg.get("type")
    if kind in ("reset", "record"):
        if set(msg) != {"type"}:
            raise ProtocolError(f"{kind} takes no fields")
        return {"type": kind}
    if kind == "switch":
        return _switch(msg)
    if kind != "input":
        raise ProtocolError(f"unknown message type {kind!r}"[:100])
    unknown = set(msg) - FIELDS
    if unknown:
        raise ProtocolError(f"unknown field(s) {sorted(unknown)[:5]}"[:200])
    out = {"type": "input"}
    if "move" in msg:
        move = _pair(msg["move"], "move", -1.0, 1.0)
        n = math.hypot(*move)
        out["move"] = [m / n for m in move] if n > 1.0 else move
    if "camera" in msg:
        cam = _pair(msg["camera"], "camera", -1e6, 1e6)
        n = math.hypot(*cam)
        if n < 1e-6:
            raise ProtocolError("camera must be a non-zero direction [x, z]")
        out["camera"] = [cam[0] / n, cam[1] / n]
    for k in ("run", "strafe", "crouch", "responsive"):
        if k in msg:
            out[k] = _number(msg[k], k, 0.0, 1.0)
    if "fps" in msg:
        out["fps"] = _number(msg["fps"], "fps", 1.0, 60.0)
    if "interact" in msg:
        if not isinstance(msg["interact"], bool):
            raise ProtocolError("interact must be true or false")
        out["interact"] = msg["interact"]
    if "style" in msg:
        v = msg["style"]
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < MAX_CHOICES:
            raise ProtocolError(f"style must be an index in [0, {MAX_CHOICES}), got {v!r}"[:200])
        out["style"] = v
    return out
