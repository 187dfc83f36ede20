"""Scene files: objects, interactions and an optional waypoint walk declared in JSON, so
a new scene needs no code. ``load_scene(path, terrain, rig) -> (objects, interactions,
waypoints)``; ``demo_scene``, the playground (``--scene FILE``) and the tests read them.

Format (cm, degrees where the field says so, radians for hinge limits and drive angles;
the object frame is the object's centre turned by its yaw; x right, z forward)::

    {"objects": [
       {"name": "wall", "box": {"centre": [-160, 110, 300], "half": [110, 110, 8]}},
       {"name": "door", "box": {"centre": [0, 100, 300], "half": [48, 100, 3],
                                "hinge": [-50, 300], "limits": [-1.6, 0.0]}},
       {"name": "chair", "box": {"centre": [160, 22, 600], "half": [24, 22, 24],
                                 "ground": [160, 600, 25, 25]}},
       {"name": "crate", "box": {"centre": [0, 50, 900], "half": [30, 50, 30],
                                 "mass": 25, "friction": 0.6, "yaw": 0.0}},
       {"name": "ball", "sphere": {"centre": [200, 20, 200], "radius": 20, "mass": 2}}],
     "interactions": [
       {"name": "sit", "object": "chair", "zone": [0, -50], "radius": 40,
        "clip": "clips/sit.json", "hold": true, "anchor": [0, -8, 180], "fade": 0.6,
        "collide": false, "facing": [0, 1], "max_angle": 180, "duration": 0,
        "drive": [[0, 0], [1, -1.5]],
        "targets": [{"effector": "hips", "position": [0, 38, 2], "height_scale": 55,
                     "curve": [[0, 0], [0.25, 1], [0.75, 1], [1, 0]]}]}],
     "waypoints": [[45, 225, 3.5], [0, 330, 0]]}

* An object's ``centre[1]`` is its height above the ground: the terrain under its
  centre, or the highest terrain under the four corners of ``ground`` (x, z, half x,
  half z: a chair's legs; a chair's back names its seat's). The scene thus sits on any
  terrain.
* ``clip`` is a keyframe clip file (:func:`pfnn_jax.scene.interactions.load_clip`), relative to
  the scene file; its joints are mapped to the character's rig.
* A target's ``position[1]`` grows by ``height_scale`` x (rig hips height / 93 cm - 1):
  the heights scale with a character taller or shorter than Holden's (93 cm hips).
* ``anchor`` is (x, z, yaw degrees); ``waypoints`` (x, z, seconds to wait on arriving)
  are the scripted walk ``demo_scene`` follows.

Every mistake is one :class:`~pfnn_jax.base.errors.InputError` naming the file and field
(``scene.json: interactions[1].radius: ...``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pfnn_jax.base.errors import InputError, read_json
from pfnn_jax.body.rig import REFERENCE_HIP_HEIGHT, Rig
from pfnn_jax.scene.interactions import Interaction, Target, load_clip
from pfnn_jax.scene.spec import Box, Sphere

MAX_OBJECTS = 256
MAX_INTERACTIONS = 64

_BOX = {"centre", "half", "yaw", "mass", "friction", "hinge", "limits", "ground"}
_REQUIRED = object()
_SPHERE = {"centre", "radius", "mass", "friction"}
_INTERACTION = {"name", "object", "zone", "radius", "facing", "max_angle", "duration", "clip",
                "targets", "hold", "drive", "anchor", "fade", "collide"}
_TARGET = {"effector", "position", "curve", "height_scale"}


class _Fields:
    """Typed reads of one JSON object, each failure naming ``where.field``."""

    def __init__(self, d, where, allowed):
        if not isinstance(d, dict):
            raise InputError(f"{where}: an object ({{...}}), got {type(d).__name__}")
        extra = sorted(set(d) - allowed)
        if extra:
            raise InputError(f"{where}: unknown field {extra[0]!r} (fields: {', '.join(sorted(allowed))})")
        self.d, self.where = d, where

    def has(self, k):
        return k in self.d

    def number(self, k, default=None, lo=-math.inf, hi=math.inf):
        if k not in self.d:
            if default is None:
                raise InputError(f"{self.where}.{k}: missing")
            return default
        v = self.d[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"{self.where}.{k}: a finite number, got {v!r}")
        if not (lo <= v <= hi):
            raise InputError(f"{self.where}.{k}: {v} is outside [{lo}, {hi}]")
        return float(v)

    def vector(self, k, n, default=_REQUIRED, lo=-1e5, hi=1e5):
        if k not in self.d:
            if default is _REQUIRED:
                raise InputError(f"{self.where}.{k}: missing")
            return default
        v = self.d[k]
        if (not isinstance(v, list) or len(v) != n or any(
                isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in v)):
            raise InputError(f"{self.where}.{k}: a list of {n} finite numbers, got {v!r}")
        if any(not (lo <= x <= hi) for x in v):
            raise InputError(f"{self.where}.{k}: values outside [{lo}, {hi}]: {v}")
        return tuple(float(x) for x in v)

    def curve(self, k, lo=-1e3, hi=1e3):
        """((normalised time, value), ...), times in [0, 1] increasing."""
        if k not in self.d:
            return None
        v = self.d[k]
        ok = isinstance(v, list) and 2 <= len(v) <= 64 and all(
            isinstance(p, list) and len(p) == 2 and all(
                not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x) for x in p)
            for p in v)
        if not ok:
            raise InputError(f"{self.where}.{k}: a list of 2 to 64 [time, value] pairs, got {v!r}")
        ts = [p[0] for p in v]
        if ts[0] < 0 or ts[-1] > 1 or any(b < a for a, b in zip(ts, ts[1:], strict=False)):
            raise InputError(f"{self.where}.{k}: times must rise from 0 to 1, got {ts}")
        if any(not (lo <= p[1] <= hi) for p in v):
            raise InputError(f"{self.where}.{k}: values outside [{lo}, {hi}]")
        return tuple((float(a), float(b)) for a, b in v)

    def flag(self, k, default):
        v = self.d.get(k, default)
        if not isinstance(v, bool):
            raise InputError(f"{self.where}.{k}: true or false, got {v!r}")
        return v

    def name(self, k):
        v = self.d.get(k)
        if not isinstance(v, str) or not v or len(v) > 64 or not v.isprintable():
            raise InputError(f"{self.where}.{k}: a name (1 to 64 printable characters), got {v!r}")
        return v


def _ground(terrain, x, z, ground):
    """The highest terrain under (x, z), or under the four corners of ``ground`` (x, z,
    half x, half z)."""
    pts = [(x, z)] if ground is None else [(ground[0] + dx, ground[1] + dz) for dx in (-ground[2], ground[2])
                                           for dz in (-ground[3], ground[3])]
    return max(float(terrain.sample(np.asarray(px, np.float32), np.asarray(pz, np.float32)))
               for px, pz in pts)


def _object(d, where, terrain):
    f = _Fields(d, where, {"name", "box", "sphere"})
    name = f.name("name")
    if f.has("box") == f.has("sphere"):
        raise InputError(f"{where}: give one of \"box\" or \"sphere\"")
    if f.has("box"):
        b = _Fields(d["box"], where + ".box", _BOX)
        x, y, z = b.vector("centre", 3)
        half = b.vector("half", 3, lo=0.5, hi=5000.0)
        fp = b.vector("ground", 4, None)
        if fp is not None and min(fp[2:]) < 0:
            raise InputError(f"{where}.box.ground: the half extents must be >= 0, got {list(fp)}")
        hinge = b.vector("hinge", 2, None)
        lim = b.vector("limits", 2, default=(-1.7, 1.7), lo=-math.pi, hi=math.pi)
        if lim[0] > lim[1]:
            raise InputError(f"{where}.box.limits: the first must not exceed the second, got {list(lim)}")
        return Box(name, (x, _ground(terrain, x, z, fp) + y, z), half,
                   yaw=b.number("yaw", 0.0, -2 * math.pi, 2 * math.pi),
                   mass=b.number("mass", 0.0, 0.0, 1e5), friction=b.number("friction", 0.6, 0.0, 10.0),
                   hinge=hinge, limits=lim)
    s = _Fields(d["sphere"], where + ".sphere", _SPHERE)
    x, y, z = s.vector("centre", 3)
    return Sphere(name, (x, _ground(terrain, x, z, None) + y, z), s.number("radius", None, 0.5, 5000.0),
                  mass=s.number("mass", 0.0, 0.0, 1e5), friction=s.number("friction", 0.3, 0.0, 10.0))


def _interaction(d, where, folder, names, rig):
    f = _Fields(d, where, _INTERACTION)
    name, obj = f.name("name"), f.name("object")
    if obj not in names:
        raise InputError(f"{where}.object: {obj!r} is not an object of the scene ({', '.join(names)})")
    clip = None
    if f.has("clip"):
        c = d["clip"]
        if not isinstance(c, str) or not c:
            raise InputError(f"{where}.clip: a clip file path, got {c!r}")
        try:
            clip = load_clip(folder / c, rig=rig)
        except InputError as e:
            raise InputError(f"{where}.clip: {e}") from None
    k = rig.hip_height / REFERENCE_HIP_HEIGHT
    targets = []
    raw = d.get("targets", [])
    if not isinstance(raw, list) or len(raw) > 8:
        raise InputError(f"{where}.targets: a list of at most 8 targets")
    for j, t in enumerate(raw):
        tw = f"{where}.targets[{j}]"
        tf = _Fields(t, tw, _TARGET)
        px, py, pz = tf.vector("position", 3)
        py += tf.number("height_scale", 0.0, -1e3, 1e3) * (k - 1.0)
        curve = tf.curve("curve", lo=0.0, hi=1.0) or ((0.0, 1.0), (1.0, 1.0))
        targets.append(Target(tf.name("effector"), (px, py, pz), curve))
    anchor = f.vector("anchor", 3, None)
    if anchor is not None:
        anchor = (anchor[0], anchor[1], math.radians(anchor[2]))
    duration = f.number("duration", 0.0, 0.0, 600.0)
    if clip is None and duration <= 0:
        raise InputError(f"{where}: an interaction without a clip needs a duration > 0")
    return Interaction(name, obj, zone=f.vector("zone", 2), radius=f.number("radius", None, 1.0, 5000.0),
                       facing=f.vector("facing", 2, default=(0.0, 1.0)),
                       max_angle=f.number("max_angle", 180.0, 0.0, 180.0), duration=duration, clip=clip,
                       targets=tuple(targets), hold=f.flag("hold", False),
                       drive=f.curve("drive", lo=-math.pi, hi=math.pi), anchor=anchor,
                       fade=f.number("fade", 0.4, 0.0, 10.0), collide=f.flag("collide", True))


def load_scene(path, terrain, rig: Rig):
    """(objects, interactions, waypoints) declared in the scene file ``path`` (format in
    the module docstring), placed on ``terrain``, clips and targets for ``rig``."""
    path = Path(path)
    where = path.name
    d = read_json(path, "the scene file")
    _Fields(d, where, {"objects", "interactions", "waypoints", "description"})
    objs = d.get("objects", [])
    if not isinstance(objs, list) or len(objs) > MAX_OBJECTS:
        raise InputError(f"{where}.objects: a list of at most {MAX_OBJECTS} objects")
    objects = [_object(o, f"{where}: objects[{i}]", terrain) for i, o in enumerate(objs)]
    names = [o.name for o in objects]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        raise InputError(f"{where}: objects: the name {dup!r} is used twice")
    ints = d.get("interactions", [])
    if not isinstance(ints, list) or len(ints) > MAX_INTERACTIONS:
        raise InputError(f"{where}.interactions: a list of at most {MAX_INTERACTIONS} interactions")
    interactions = [_interaction(x, f"{where}: interactions[{i}]", path.parent, names, rig)
                    for i, x in enumerate(ints)]
    inames = [i.name for i in interactions]
    dup = next((n for n in inames if inames.count(n) > 1), None)
    if dup is not None:
        raise InputError(f"{where}: interactions: the name {dup!r} is used twice")
    wps = d.get("waypoints", [])
    if not isinstance(wps, list) or len(wps) > 10000:
        raise InputError(f"{where}.waypoints: a list of [x, z, wait seconds]")
    waypoints = []
    for i, w in enumerate(wps):
        x, z, wait = _Fields({"w": w}, f"{where}: waypoints[{i}]", {"w"}).vector("w", 3)
        if wait < 0:
            raise InputError(f"{where}: waypoints[{i}]: the wait must be >= 0 seconds, got {wait}")
        waypoints.append((x, z, wait))
    return objects, interactions, waypoints
