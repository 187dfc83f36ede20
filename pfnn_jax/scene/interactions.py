"""Interaction declarations and keyframe clips (the Neuranimation layer's data).

An interaction is data, not training: a trigger (a zone in the object's frame and the
facing it needs), optionally a clip, named contact targets in the object's frame with
weight curves over the interaction, an optional drive of a hinged object (a door's
angle over time) and an optional anchor that places the character's pose relative to
the object (a seat). Adding one never touches the network (its input stays 342 wide).

Keyframe clip files (JSON; ``load_clip``), additive layers on the running locomotion
pose, in the character's frame (x left, y up, z forward), degrees and centimetres::

    {"name": "sit", "duration": 4.0, "interpolation": "cubic",
     "mask": ["LeftUpLeg", "LeftLeg", ...],      # optional: joints the layer may move
     "keys": [{"t": 0.0},
              {"t": 0.3, "root": [0, -42, -18], "rotations": {"LeftUpLeg": [-85, 0, 0]}},
              {"t": 1.0}]}

``t`` is normalised time (first 0, last 1, increasing); ``root`` offsets the hips,
``rotations`` are per-joint XYZ Euler angles (extrinsic X then Y then Z) applied after
the joint's own rotation; a key's missing joints are at zero. ``interpolation`` is
``linear`` or ``cubic`` (a monotone cubic through the keys, PCHIP: smooth, and like an
animation tool's clamped tangents it never overshoots a held pose between equal keys).
Any BVH clip can be used too (``clip_from_bvh``: its rotations relative to its first
frame become the layer).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax.base.errors import InputError, read_json
from pfnn_jax.body.rig import CMU31, EFFECTORS, Rig, RigError
from pfnn_jax.geometry import quat

# effector names of earlier releases (Holden's CMU joint names) -> the rig roles
EFFECTOR_ALIASES = {"LeftHand": "left_hand", "RightHand": "right_hand", "LeftFoot": "left_foot",
                    "RightFoot": "right_foot", "Hips": "hips", "Head": "head"}


def effector_slot(rig: Rig, name: str, where: str = "target") -> int:
    """Index in ``EFFECTORS`` of a target named by role (``left_hand``), by an earlier
    release's name (``LeftHand``) or by the rig's joint that plays the role (``Hand_L``
    on Bandai's rig). RigError naming the rig and the choices otherwise."""
    role = EFFECTOR_ALIASES.get(name, name)
    if role in EFFECTORS:
        return EFFECTORS.index(role)
    roles = rig.roles()
    if name in rig.names:
        j = rig.names.index(name)
        for k, e in enumerate(EFFECTORS):
            if roles[e] == j:
                return k
    raise RigError(f"{where} effector {name!r}: rig {rig.name!r} has no effector of that name; "
                   f"name a role {list(EFFECTORS)} or its joint "
                   f"{[rig.names[roles[e]] for e in EFFECTORS]}")


def clip_joint(rig: Rig, name: str, where: str = "clip") -> int:
    """A clip channel's joint: a joint of ``rig`` or a role (``left_knee``); a joint name
    of Holden's CMU rig (the clips in experiments/clips are written on it) maps through
    its role to the rig's joint, and a CMU spine joint (LowerBack .. Head) to the rig's
    spine joint at the same relative place along the spine (several CMU joints can land
    on one: their rotations add). RigError otherwise."""
    try:
        return rig.joint(name, where)
    except RigError:
        if rig != CMU31 and name in CMU31.names:
            j = CMU31.names.index(name)
            for role, k in CMU31.roles().items():
                if k == j:
                    return rig.roles()[role]
            if j in CMU31.spine:
                i = CMU31.spine.index(j)
                return rig.spine[round(i * (len(rig.spine) - 1) / (len(CMU31.spine) - 1))]
        raise


@dataclasses.dataclass(frozen=True)
class Clip:
    """A sampled additive layer: ``rot`` (F, J, 4) local rotation offsets, ``root``
    (F, 3) hips offset in the character frame (cm), ``mask`` (J,) in [0, 1], over
    ``duration`` seconds (F frames evenly spaced in normalised time)."""

    name: str
    duration: float
    rot: np.ndarray
    root: np.ndarray
    mask: np.ndarray

    def __hash__(self):
        return hash((self.name, self.duration, self.rot.shape))

    def __eq__(self, other):
        return self is other


def _number(v) -> float:
    """A JSON number as a float; anything else (null, text, a list) is NaN."""
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else float("nan")


def _finite3(v) -> bool:
    """A JSON list of 3 finite numbers."""
    return isinstance(v, list) and len(v) == 3 and all(np.isfinite(_number(x)) for x in v)


def _pchip_edge(h0, h1, m0, m1):
    """One-sided three-point end slope, kept monotone (Fritsch and Carlson's rule)."""
    d = ((2.0 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    d = np.where(np.sign(d) != np.sign(m0), 0.0, d)
    return np.where((np.sign(m0) != np.sign(m1)) & (np.abs(d) > 3.0 * np.abs(m0)), 3.0 * m0, d)


def pchip(x, y, xq):
    """Monotone piecewise-cubic Hermite interpolation (PCHIP, Fritsch and Carlson 1980),
    the interpolant of ``scipy.interpolate.PchipInterpolator(x, y, axis=0)(xq)``: x (n,)
    strictly increasing, y (n, ...), xq (m,) -> (m, ...); outside [x0, x_n-1] the end
    cubics extrapolate. Slopes: 0 at a local extremum or flat segment, else the weighted
    harmonic mean of the neighbouring secants; one-sided at the ends (linear for n = 2).
    In numpy because importing scipy.interpolate would add to every command's memory.
    """
    x, y, xq = np.asarray(x, np.float64), np.asarray(y, np.float64), np.asarray(xq, np.float64)
    column = (-1,) + (1,) * (y.ndim - 1)  # x-like values broadcast against y's rows
    h = np.diff(x).reshape(column)
    m = np.diff(y, axis=0) / h
    d = np.empty_like(y)
    if len(x) == 2:
        d[:] = m
    else:
        w1, w2 = 2.0 * h[1:] + h[:-1], h[1:] + 2.0 * h[:-1]
        flat = (np.sign(m[1:]) != np.sign(m[:-1])) | (m[1:] == 0) | (m[:-1] == 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            d[1:-1] = np.where(flat, 0.0, (w1 + w2) / (w1 / m[:-1] + w2 / m[1:]))
        d[0] = _pchip_edge(h[0], h[1], m[0], m[1])
        d[-1] = _pchip_edge(h[-1], h[-2], m[-1], m[-2])
    k = np.clip(np.searchsorted(x, xq, side="right") - 1, 0, len(x) - 2)
    hk = h[k]
    s = (xq - x[k]).reshape(column) / hk
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * y[k] + (s3 - 2 * s2 + s) * hk * d[k]
            + (3 * s2 - 2 * s3) * y[k + 1] + (s3 - s2) * hk * d[k + 1])


@jax.jit
def _xyz_radians_to_quat(eul):
    """Euler angles (..., 3) in radians, applied x then y then z (R = Rz Ry Rx), as
    quaternions; one compiled computation (eagerly, each operation would compile and
    stay cached)."""
    return quat.quat_from_euler(eul[..., ::-1], "zyx")


def clip_from_keys(spec: dict, *, rig: Rig, frames: int = 121, where: str = "clip") -> Clip:
    """Build a :class:`Clip` on ``rig`` from a keyframe dict (the JSON format above); joints
    are named as :func:`clip_joint` resolves them."""
    if not isinstance(spec, dict):
        raise InputError(f"{where}: a clip is a JSON object with 'duration' and 'keys'")
    unknown = set(spec) - {"name", "duration", "interpolation", "mask", "keys"}
    if unknown:
        raise InputError(f"{where}: unknown field(s) {sorted(unknown)}")
    keys = spec.get("keys")
    if not isinstance(keys, list) or len(keys) < 2:
        raise InputError(f"{where}: 'keys' must list at least 2 keys (an empty clip has no motion)")
    duration = _number(spec.get("duration", 0))
    if not duration > 0:
        raise InputError(f"{where}: 'duration' must be > 0 seconds, got {spec.get('duration')!r}")
    interp = spec.get("interpolation", "cubic")
    if interp not in ("linear", "cubic"):
        raise InputError(f"{where}: 'interpolation' must be 'linear' or 'cubic', got {interp!r}")
    j = rig.n_joints

    def jidx(name, kw):
        try:
            return clip_joint(rig, name, kw)
        except RigError as e:
            raise InputError(f"{kw}: unknown joint {name!r} ({e})") from None

    times, vals = [], []
    for i, key in enumerate(keys):
        kw = f"{where}: keys[{i}]"
        if not isinstance(key, dict):
            raise InputError(f"{kw}: each key is an object with a time 't'")
        bad = set(key) - {"t", "root", "rotations"}
        if bad:
            raise InputError(f"{kw}: unknown field(s) {sorted(bad)}")
        t = _number(key.get("t"))
        if not np.isfinite(t):
            raise InputError(f"{kw}: 't' must be a number in [0, 1], got {key.get('t')!r}")
        if (i == 0 and t != 0.0) or (i == len(keys) - 1 and t != 1.0) or (times and t <= times[-1]):
            raise InputError(f"{kw}: normalised times must run 0 .. 1, increasing (t={t})")
        v = np.zeros(3 + 3 * j)
        root = key.get("root", [0, 0, 0])
        if not _finite3(root):
            raise InputError(f"{kw}: 'root' must be [x, y, z] cm")
        v[:3] = root
        rotations = key.get("rotations", {})
        if not isinstance(rotations, dict):
            raise InputError(f"{kw}: 'rotations' must map joint names to [x, y, z] degrees")
        for name, eul in rotations.items():
            ji = jidx(name, kw)
            if not _finite3(eul):
                raise InputError(f"{kw}: rotation of {name!r} must be [x, y, z] degrees")
            v[3 + 3 * ji:6 + 3 * ji] += eul
        times.append(t)
        vals.append(v)
    times, vals = np.asarray(times), np.asarray(vals)
    ft = np.linspace(0.0, 1.0, frames)
    if interp == "linear":
        dense = np.stack([np.interp(ft, times, vals[:, d]) for d in range(vals.shape[1])], -1)
    else:
        dense = pchip(times, vals, ft)
    eul = np.deg2rad(dense[:, 3:].reshape(frames, j, 3))
    rot = np.asarray(_xyz_radians_to_quat(eul.astype(np.float32)))
    mask = np.ones(j, np.float32)
    if "mask" in spec:
        if not (isinstance(spec["mask"], list) and all(isinstance(n, str) for n in spec["mask"])):
            raise InputError(f"{where}: 'mask' must list joint names")
        mask = np.zeros(j, np.float32)
        mask[[jidx(n, f"{where}: mask") for n in spec["mask"]]] = 1.0
    return Clip(str(spec.get("name", where)), duration, rot.astype(np.float32),
                dense[:, :3].astype(np.float32), mask)


def load_clip(path, **kw) -> Clip:  # kw: rig, frames
    """A keyframe clip file (JSON, format in the module docstring)."""
    path = Path(path)
    spec = read_json(path, "the clip file")
    return clip_from_keys(spec, where=str(path), **kw)


def clip_from_bvh(path, rig: Rig, frames: int = 121) -> Clip:
    """A BVH clip as an additive layer: each joint's rotation relative to its first frame
    (joints matched by name; the others stay still), root motion in its first frame's
    heading frame."""
    from pfnn_jax.io import bvh

    c = bvh.read_bvh(path)
    if c.num_frames < 2:
        raise InputError(f"{path}: a clip needs at least 2 frames, has {c.num_frames}")
    src = {n: i for i, n in enumerate(c.names)}
    idx = np.linspace(0, c.num_frames - 1, frames).round().astype(int)
    names = rig.names
    rot = np.tile(np.array([1.0, 0, 0, 0], np.float32), (frames, len(names), 1))
    for j, n in enumerate(names):
        if n in src:
            q = jnp.asarray(c.lrot[idx, src[n]])
            rot[:, j] = np.asarray(quat.quat_inv_mul(jnp.broadcast_to(q[:1], q.shape), q))
    root = (c.lpos[idx, 0] - c.lpos[0, 0]).astype(np.float32)
    duration = (c.num_frames - 1) * c.frame_time
    return Clip(Path(path).stem, duration, rot, root, np.ones(len(names), np.float32))


@dataclasses.dataclass(frozen=True)
class Target:
    """An effector pulled to ``position`` (object frame, cm) with a weight curve
    ((normalised time, weight), ...) interpolated linearly. The effector is a role of
    ``EFFECTORS`` (``left_hand``, ..., ``hips``, ``head``) or the rig's joint playing it;
    it is resolved against the character's rig when the scene is built
    (:func:`effector_slot`: a name the rig lacks is an error there)."""

    effector: str
    position: tuple[float, float, float]
    curve: tuple[tuple[float, float], ...] = ((0.0, 1.0), (1.0, 1.0))

    def __post_init__(self):
        if not (isinstance(self.effector, str) and self.effector):
            raise InputError(f"target effector {self.effector!r}: a role or joint name")


@dataclasses.dataclass(frozen=True)
class Interaction:
    """One interaction with one object (see the module docstring).

    ``zone`` (x, z) and ``radius`` (cm) in the object's frame; ``facing`` (x, z) the
    direction (object frame) the character must face within ``max_angle`` degrees;
    ``duration`` seconds (a clip's own duration when a clip is given and this is 0);
    ``hold``: the character's stick is released while it runs (it stands); ``drive``:
    ((normalised time, hinge angle radians), ...) for a hinged object; ``anchor``:
    (x, z, yaw) in the object's frame where the pose is placed (blended in and out);
    ``collide=False`` exempts the object from the character's collision spheres while the
    interaction runs (a seat under a sitting character's knees: its contact is the clip
    and the targets).
    """

    name: str
    obj: str
    zone: tuple[float, float]
    radius: float
    facing: tuple[float, float] = (0.0, 1.0)
    max_angle: float = 180.0
    duration: float = 0.0
    clip: Clip | None = None
    targets: tuple[Target, ...] = ()
    hold: bool = False
    drive: tuple[tuple[float, float], ...] | None = None
    anchor: tuple[float, float, float] | None = None
    fade: float = 0.4
    collide: bool = True

    @property
    def length(self) -> float:
        if self.duration > 0:
            return self.duration
        if self.clip is not None:
            return self.clip.duration
        raise InputError(f"interaction {self.name!r}: needs a duration or a clip")
