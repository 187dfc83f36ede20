"""Scripted stick input: named control scripts and JSON files of timed stick values.

Each script returns a :class:`pfnn_jax.controller.Control` whose leaves have a leading
frame axis (T, ...), at 60 fps, for :func:`pfnn_jax.controller.rollout`. The camera looks
along +Z unless a JSON key sets it, so ``move`` = (x, y) asks for the world direction
(+X, +Z) (the character's left is +X when it faces +Z).

JSON format (``from_json``)::

    {"fps": 60,                       # optional, frames per second of "t" (default 60)
     "interpolate": "step",           # "step" (hold each key) or "linear"
     "keys": [{"t": 0.0, "move": [0, 1]},
              {"t": 2.0, "move": [1, 0], "run": 1},
              {"t": 4.0, "move": [0, 0]}]}

Key fields: ``t`` seconds (increasing, the first at 0), ``move`` [x, y] in [-1, 1],
``run``, ``strafe``, ``crouch``, ``responsive`` in [0, 1], ``camera`` [x, z], and for a
network trained with styles ``style``, one of its rig's style names (held until the next
key that names one; the frames before the first such key take that first style; the
controller blends a switch over 0.5 s); a field a key leaves out keeps its previous
value. Unknown fields are errors naming the key.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from pfnn_jax.base.errors import InputError, read_json
from pfnn_jax.controller.spec import Control

FPS = 60
FIELDS = ("move", "run", "strafe", "crouch", "responsive", "camera")


def _control(move, run=0.0, strafe=0.0, crouch=0.0, responsive=0.0, camera=None, style=None):
    move = np.asarray(move, np.float32)
    t = move.shape[0]
    full = lambda v: np.broadcast_to(np.asarray(v, np.float32), (t,)).copy()
    cam = np.zeros((t, 3), np.float32)
    if camera is None:
        cam[:, 2] = 1.0
    else:
        camera = np.asarray(camera, np.float32)
        cam[:, 0], cam[:, 2] = camera[:, 0], camera[:, 1]
    control = Control.make(move, cam, full(run), full(strafe), full(crouch), full(responsive))
    return control if style is None else with_style(control, style)


def with_style(control: Control, style) -> Control:
    """``control`` (leaves (T, ...)) asking for the style weights ``style``: (S,) for every
    frame, or (T, S) frame by frame."""
    t = np.shape(control.move)[0]
    style = np.broadcast_to(np.asarray(style, np.float32), (t, np.shape(style)[-1])).copy()
    return dataclasses.replace(control, style=Control.make(style=style).style)


def walk_forward(frames):
    return _control(np.tile([0.0, 1.0], (frames, 1)))


def jog_forward(frames):
    return _control(np.tile([0.0, 1.0], (frames, 1)), run=1.0)


def circle(frames, period_s=12.0):
    """Walk a circle: the stick turns at a constant rate (one turn per ``period_s``)."""
    a = 2 * np.pi * np.arange(frames) / (period_s * FPS)
    return _control(np.stack([np.sin(a), np.cos(a)], -1))


def zigzag(frames, leg_s=2.0, angle_deg=45.0):
    """Alternate between +-``angle_deg`` from +Z every ``leg_s`` seconds."""
    side = np.where((np.arange(frames) // int(leg_s * FPS)) % 2 == 0, 1.0, -1.0)
    a = np.deg2rad(angle_deg) * side
    return _control(np.stack([np.sin(a), np.cos(a)], -1))


def stop_and_go(frames, go_s=5.0, stop_s=5.0):
    """Walk forwards ``go_s`` seconds, stand ``stop_s`` seconds, repeat."""
    period = int((go_s + stop_s) * FPS)
    on = (np.arange(frames) % period) < int(go_s * FPS)
    return _control(np.stack([np.zeros(frames), on.astype(np.float32)], -1))


def crouch_walk(frames):
    return _control(np.tile([0.0, 1.0], (frames, 1)), crouch=1.0)


def strafe(frames, leg_s=3.0):
    """Face the camera (+Z) while moving left and right, ``leg_s`` seconds each way."""
    side = np.where((np.arange(frames) // int(leg_s * FPS)) % 2 == 0, 1.0, -1.0)
    return _control(np.stack([side, np.zeros(frames)], -1), strafe=1.0)


SCRIPTS = {f.__name__: f for f in (walk_forward, jog_forward, circle, zigzag, stop_and_go,
                                   crouch_walk, strafe)}


RANGES = {"move": (-1.0, 1.0), "run": (0.0, 1.0), "strafe": (0.0, 1.0), "crouch": (0.0, 1.0),
          "responsive": (0.0, 1.0), "camera": (-1e6, 1e6)}  # the stick's own ranges


def from_json(path, frames, styles: tuple[str, ...] = ()):
    """Timed stick values from a JSON file (format in the module docstring); ``styles``:
    the network's style names (its rig's ``styles``), which a key's ``style`` must be one of."""
    path = Path(path)
    spec = read_json(path, "the control file")
    if not isinstance(spec, dict) or not isinstance(spec.get("keys"), list) or not spec["keys"]:
        raise InputError(f"{path}: expected an object with a non-empty list 'keys'")
    unknown = set(spec) - {"fps", "interpolate", "keys"}
    if unknown:
        raise InputError(f"{path}: unknown top-level field(s) {sorted(unknown)}")
    fps = spec.get("fps", FPS)
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (0 < fps <= 10_000):
        raise InputError(f"{path}: 'fps' must be a number in (0, 10000], got {fps!r}")
    fps = float(fps)
    interp = spec.get("interpolate", "step")
    if interp not in ("step", "linear"):
        raise InputError(f"{path}: 'interpolate' must be 'step' or 'linear', got {interp!r}")
    dims = {"move": 2, "camera": 2}
    cur = {"move": [0.0, 0.0], "run": 0.0, "strafe": 0.0, "crouch": 0.0, "responsive": 0.0,
           "camera": [0.0, 1.0]}
    times, rows, style_keys = [], [], []
    for i, key in enumerate(spec["keys"]):
        where = f"{path}: keys[{i}]"
        if not isinstance(key, dict) or "t" not in key:
            raise InputError(f"{where}: each key is an object with a time 't'")
        bad = set(key) - set(FIELDS) - {"t", "style"}
        if bad:
            raise InputError(f"{where}: unknown field(s) {sorted(bad)}; known: t, {', '.join(FIELDS)}, style")
        t = key["t"]
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not np.isfinite(t):
            raise InputError(f"{where}: 't' must be a finite number of seconds, got {t!r}")
        t = float(t)
        if (i == 0 and t != 0.0) or (times and t <= times[-1]):
            raise InputError(f"{where}: times must start at 0 and increase (t={t})")
        if "style" in key:
            if key["style"] not in styles:
                have = ", ".join(styles) if styles else "none: the network was trained without styles"
                raise InputError(f"{where}: style {key['style']!r} is not one of the network's "
                                 f"styles ({have})")
            style_keys.append((t, styles.index(key["style"])))
        for name, value in key.items():
            if name in ("t", "style"):
                continue
            lo, hi = RANGES[name]
            want = f"a list of {dims[name]} numbers" if name in dims else "a number"
            want += f" in [{lo:g}, {hi:g}]"
            try:
                arr = np.asarray(value, np.float64)
            except (TypeError, ValueError):
                raise InputError(f"{where}: field {name!r} must be {want}, got {value!r}") from None
            ok = (arr.shape == ((dims[name],) if name in dims else ()) and np.all(np.isfinite(arr))
                  and np.all((arr >= lo) & (arr <= hi)) and not isinstance(value, (bool, str)))
            if ok and name == "camera":
                ok = bool(np.linalg.norm(arr) > 1e-6)
                want = "a non-zero horizontal direction [x, z]"
            if not ok:
                raise InputError(f"{where}: field {name!r} must be {want}, got {value!r}")
            cur[name] = arr.tolist() if name in dims else float(arr)
        times.append(t)
        rows.append(np.concatenate([np.atleast_1d(cur[f]) for f in FIELDS]))
    times, rows = np.asarray(times), np.asarray(rows)
    ft = np.arange(frames) / fps
    if interp == "linear":
        vals = np.stack([np.interp(ft, times, rows[:, k]) for k in range(rows.shape[1])], -1)
    else:
        vals = rows[np.clip(np.searchsorted(times, ft, side="right") - 1, 0, len(times) - 1)]
    move, run, strf, crouch, resp, cam = (vals[:, 0:2], vals[:, 2], vals[:, 3], vals[:, 4],
                                          vals[:, 5], vals[:, 6:8])
    style = None
    if style_keys:
        st, si = np.asarray([k[0] for k in style_keys]), np.asarray([k[1] for k in style_keys])
        which = si[np.clip(np.searchsorted(st, ft, side="right") - 1, 0, len(si) - 1)]
        style = np.eye(len(styles), dtype=np.float32)[which]
    return _control(np.clip(move, -1, 1), run, strf, crouch, resp, cam, style)


def get(name_or_path, frames, styles: tuple[str, ...] = ()):
    """A named script (see ``SCRIPTS``) or a JSON file path (``styles``: the network's
    style names, for a file whose keys name styles)."""
    if name_or_path in SCRIPTS:
        return SCRIPTS[name_or_path](frames)
    if str(name_or_path).endswith(".json"):
        return from_json(name_or_path, frames, styles)
    raise InputError(f"unknown control {name_or_path!r}: one of {', '.join(SCRIPTS)} or a .json file")
