"""The scene's declarations and state: objects (boxes, doors, spheres), the static
``SceneSpec`` built by ``make_scene`` (interaction tables, masses, the controller spec)
and the ``SceneState`` pytree stepped by :func:`pfnn_jax.scene.step`."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax import controller
from pfnn_jax.base import host
from pfnn_jax.base.errors import InputError
from pfnn_jax.body.rig import EFFECTORS, Rig
from pfnn_jax.geometry import quat
from pfnn_jax.geometry.terrain import Heightmap
from pfnn_jax.scene.interactions import effector_slot


@dataclasses.dataclass(frozen=True)
class SceneSettings:
    """The scene's runtime constants (static in the spec; ``make_scene(..., settings=)``)."""

    dt: float = 1.0 / 60.0  # seconds per frame (the controller's 60 fps)
    gravity: float = 981.0  # cm/s^2: friction decelerates sliding objects by friction * g
    ik_rate: float = 2.5  # IK target weights ramp at this rate per second (the seed paper's)
    character_mass: float = 70.0  # kg: a push splits between character and object by mass
    door_damping: float = 4.0  # 1/s: a door's angular velocity decays as exp(-damping t)
    # up to this many characters, each gets its own copy of the interaction layers; past
    # it they are vmapped over the characters (one copy: smaller and faster to compile)
    unroll_characters: int = 8
    # how many characters, the first ones, can take interactions (None: all). The others
    # walk past the objects: their triggers are not checked and the interaction layers
    # and IK rigs are not compiled or run for them (a crowd beside a few players)
    interacting: int | None = None
    # the interaction layers' batching tiers (pfnn_jax.base.cond): each tier compiles
    # the layers once more; () runs them over all the interacting characters whenever
    # one needs them, with one copy of the program (for a few players)
    layer_tiers: tuple[int, ...] = (2,)


DEFAULTS = SceneSettings()
DT = DEFAULTS.dt  # the default frame time (the controller's 60 fps)
# The character's parts come from the controller's rig (pfnn_jax.body.rig): the collision body
# (``Rig.body_spheres``: hips, chest, head and knees; hands and feet are left to the IK and
# the terrain), the limb chains of the four limb effectors (upper arm, elbow, wrist; up-leg,
# knee, heel) and the spine (the FABRIK chain of a head target).


def limb_chains(rig: Rig) -> dict[str, tuple[int, int, int]]:
    """The two-bone chain (root, middle, end) of each limb effector."""
    (lu, lk, lh, _), (ru, rk, rh, _) = rig.legs
    return {"left_hand": rig.arms[0], "right_hand": rig.arms[1],
            "left_foot": (lu, lk, lh), "right_foot": (ru, rk, rh)}


@dataclasses.dataclass(frozen=True)
class Box:
    """An oriented box: ``centre`` (cm, world, initial), ``half`` extents, ``yaw`` about +Y.
    ``mass`` 0 is static; ``hinge`` (x, z) world makes it a door turning about a vertical
    axis there, within ``limits`` (radians)."""

    name: str
    centre: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float = 0.0
    mass: float = 0.0
    friction: float = 0.6
    hinge: tuple[float, float] | None = None
    limits: tuple[float, float] = (-1.7, 1.7)


@dataclasses.dataclass(frozen=True)
class Sphere:
    name: str
    centre: tuple[float, float, float]
    radius: float
    mass: float = 0.0
    friction: float = 0.3


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """Static scene: the controller spec, terrain, object tables, interactions."""

    ctrl: controller.ControllerSpec
    terrain: Heightmap
    box_half: jax.Array  # (B, 3)
    box_mass: jax.Array  # (B,)
    box_friction: jax.Array
    box_hinge: jax.Array  # (B, 2) world x, z (unused where not hinged)
    box_hinge_offset: jax.Array  # (B, 3) centre - hinge at angle 0 (object frame)
    box_limits: jax.Array  # (B, 2)
    box_yaw0: jax.Array  # (B,) initial yaw (a door's closed angle: its anchors' frame)
    sph_radius: jax.Array  # (S,)
    sph_mass: jax.Array
    sph_friction: jax.Array
    table: dict  # interaction tables (arrays with a leading interaction axis), see _tables
    names: tuple = dataclasses.field(metadata={"static": True})
    box_is_door: tuple = dataclasses.field(metadata={"static": True})
    box_movable: tuple = dataclasses.field(metadata={"static": True})
    interactions: tuple = dataclasses.field(metadata={"static": True})
    n_boxes: int = dataclasses.field(metadata={"static": True})
    n_spheres: int = dataclasses.field(metadata={"static": True})
    settings: SceneSettings = dataclasses.field(default=DEFAULTS, metadata={"static": True})


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SceneState:
    """Objects: ``box_pos`` (B, 3), ``box_yaw`` (B,), ``box_vel`` (B, 3) cm/s, ``door_vel``
    (B,) rad/s, ``sph_pos`` (S, 3), ``sph_vel``; characters (leading axis C):
    ``chars`` (ControllerState), ``active`` (C,) interaction index or -1, ``t`` (C,)
    seconds in it, ``ik_w`` (C,) ramped IK weight, ``done`` (C, I) completed, ``anchor_w``
    (C,), ``frame`` () the frame number."""

    box_pos: jax.Array
    box_yaw: jax.Array
    box_vel: jax.Array
    door_vel: jax.Array
    sph_pos: jax.Array
    sph_vel: jax.Array
    chars: controller.ControllerState
    active: jax.Array
    t: jax.Array
    ik_w: jax.Array
    done: jax.Array
    frame: jax.Array


CURVE_SAMPLES = 65


def _sampled(keys, n=CURVE_SAMPLES):
    k = np.asarray(keys, np.float32)
    return np.interp(np.linspace(0, 1, n), k[:, 0], k[:, 1]).astype(np.float32)


def _tables(interactions, box_names, rig: Rig):
    """Every interaction as rows of fixed-shape arrays (the pair table of the spec), so a
    step costs the same for 1 or 50 interactions: only the active row is gathered.
    Curves are resampled at CURVE_SAMPLES points; clips at their own frames (padded),
    their rotations turned from the character frame into each joint's frame of the rig
    (``Rig.frames``; identity for Holden's)."""
    n = max(len(interactions), 1)
    j, e = rig.n_joints, len(EFFECTORS)
    frames_q = rig.joint_frames()
    frames = max([it.clip.rot.shape[0] for it in interactions if it.clip is not None] or [2])
    t = {"obj": np.zeros(n, np.int32), "zone": np.zeros((n, 2), np.float32),
         "radius": np.zeros(n, np.float32),
         "facing": np.tile(np.float32([0, 1]), (n, 1)), "cos_max": np.full(n, -1.0, np.float32),
         "length": np.ones(n, np.float32), "fade": np.full(n, 0.4, np.float32), "hold": np.zeros(n, bool),
         "collide": np.ones(n, bool),
         "clip_rot": np.tile(np.float32([1, 0, 0, 0]), (n, frames, j, 1)),
         "clip_root": np.zeros((n, frames, 3), np.float32), "clip_mask": np.zeros((n, j), np.float32),
         "anchor": np.zeros((n, 3), np.float32), "has_anchor": np.zeros(n, bool),
         "target": np.zeros((n, e, 3), np.float32), "curve": np.zeros((n, e, CURVE_SAMPLES), np.float32),
         "drive": np.zeros((n, CURVE_SAMPLES), np.float32), "has_drive": np.zeros(n, bool)}
    for i, it in enumerate(interactions):
        t["obj"][i] = box_names.index(it.obj)
        t["zone"][i], t["radius"][i], t["facing"][i] = it.zone, it.radius, it.facing
        t["cos_max"][i] = np.cos(np.deg2rad(it.max_angle))
        t["length"][i], t["fade"][i], t["hold"][i] = it.length, it.fade, it.hold
        t["collide"][i] = it.collide
        if it.clip is not None:
            src = np.linspace(0, 1, it.clip.rot.shape[0])
            idx = np.clip(np.searchsorted(src, np.linspace(0, 1, frames)), 0, len(src) - 1)
            rot = it.clip.rot[idx]
            if rig.frames is not None:  # B^-1 D B: the character-frame rotation D in joint frames
                b = np.broadcast_to(frames_q, rot.shape)
                rot = np.asarray(quat.quat_mul(quat.quat_inv(b), quat.quat_mul(rot, b)))
            t["clip_rot"][i] = rot
            t["clip_root"][i] = it.clip.root[idx]
            t["clip_mask"][i] = it.clip.mask
        if it.anchor is not None:
            t["anchor"][i], t["has_anchor"][i] = it.anchor, True
        for tg in it.targets:
            k = effector_slot(rig, tg.effector, f"interaction {it.name!r}: target")
            t["target"][i, k] = tg.position
            t["curve"][i, k] = _sampled(tg.curve)
        if it.drive is not None:
            t["drive"][i], t["has_drive"][i] = _sampled(it.drive), True
    return {k: host.to_device(v, None) for k, v in t.items()}


def make_scene(ctrl_spec, terrain, objects, interactions=(), settings: SceneSettings = DEFAULTS):
    """Build the static spec and the initial object state from ``Box``/``Sphere`` lists;
    ``settings`` the runtime constants (:class:`SceneSettings`)."""
    boxes = [o for o in objects if isinstance(o, Box)]
    spheres = [o for o in objects if isinstance(o, Sphere)]
    names = tuple(o.name for o in boxes) + tuple(o.name for o in spheres)
    if len(set(names)) != len(names):
        raise InputError(f"object names must be unique: {names}")
    for it in interactions:
        if it.obj not in names[:len(boxes)]:
            raise InputError(f"interaction {it.name!r}: no box named {it.obj!r} "
                             f"(boxes: {names[:len(boxes)]})")
        it.length  # noqa: B018  (validates duration / clip)
        rig = ctrl_spec.rig
        for tg in it.targets:
            effector_slot(rig, tg.effector, f"interaction {it.name!r}: target")
        if it.clip is not None and it.clip.rot.shape[1] != rig.n_joints:
            raise InputError(f"interaction {it.name!r}: clip {it.clip.name!r} has {it.clip.rot.shape[1]} "
                             f"joints, rig {rig.name!r} {rig.n_joints}: load it with rig=")
    f = lambda v, shape: host.to_device(np.asarray(v, np.float32).reshape(shape))
    nb, ns = len(boxes), len(spheres)
    table = _tables(interactions, [o.name for o in boxes], ctrl_spec.rig)
    hinge = [(b.hinge if b.hinge is not None else (0.0, 0.0)) for b in boxes]
    offs = []
    for b, h in zip(boxes, hinge, strict=True):
        d = np.array([b.centre[0] - h[0], 0.0, b.centre[2] - h[1]])
        c, s = np.cos(-b.yaw), np.sin(-b.yaw)
        offs.append([c * d[0] + s * d[2], 0.0, -s * d[0] + c * d[2]])
    spec = SceneSpec(
        ctrl=ctrl_spec, terrain=terrain, table=table,
        box_half=f([b.half for b in boxes], (nb, 3)), box_mass=f([b.mass for b in boxes], (nb,)),
        box_friction=f([b.friction for b in boxes], (nb,)), box_hinge=f(hinge, (nb, 2)),
        box_hinge_offset=f(offs, (nb, 3)), box_limits=f([b.limits for b in boxes], (nb, 2)),
        box_yaw0=f([b.yaw for b in boxes], (nb,)),
        sph_radius=f([s.radius for s in spheres], (ns,)), sph_mass=f([s.mass for s in spheres], (ns,)),
        sph_friction=f([s.friction for s in spheres], (ns,)), names=names,
        box_is_door=tuple(b.hinge is not None for b in boxes),
        box_movable=tuple(b.mass > 0 and b.hinge is None for b in boxes), interactions=tuple(interactions),
        n_boxes=nb, n_spheres=ns, settings=settings)
    objects_state = dict(
        box_pos=f([b.centre for b in boxes], (nb, 3)), box_yaw=f([b.yaw for b in boxes], (nb,)),
        box_vel=host.zeros((nb, 3)), door_vel=host.zeros((nb,)),
        sph_pos=f([s.centre for s in spheres], (ns, 3)), sph_vel=host.zeros((ns, 3)))
    return spec, objects_state


def initial_state(spec: SceneSpec, objects_state: dict, starts, style: int = 0) -> SceneState:
    """Characters at ``starts`` (C, 3) world positions (on the terrain), facing +Z, in style
    number ``style`` of a network with styles. One jitted computation (eagerly, each of its
    operations would compile and stay cached)."""
    return _initial_state(spec, objects_state, host.to_device(np.reshape(starts, (-1, 3))),
                          host.to_device(style, np.int32))


@jax.jit
def _initial_state(spec, objects_state, starts, style):
    chars = jax.vmap(lambda p: controller.initial_state(spec.ctrl, p, spec.terrain, style))(starts)
    c, n_i = starts.shape[0], len(spec.interactions)
    st = SceneState(**objects_state, chars=chars, active=jnp.full((c,), -1, jnp.int32),
                    t=jnp.zeros(c), ik_w=jnp.zeros(c), done=jnp.zeros((c, n_i), bool),
                    frame=jnp.zeros((), jnp.int32))
    from pfnn_jax.scene.objects import settle_objects  # objects build on this module

    return settle_objects(spec, st)
