"""The scene stepper: PFNN characters, objects and interactions (the Neuranimation layer).

``step(spec, state, controls) -> (state, out)`` advances one 60 fps frame, as a recipe:

1. the controller steps every character (:func:`pfnn_jax.controller.step`, vmapped);
2. interaction triggers and stage updates (a zone and a facing; time in the interaction);
3. clip sampling and pose blending: the interaction's clip is an additive layer on the
   locomotion pose, crossfaded in and out; an anchor places the pose at the object;
4. IK rigs: two-bone IK pulls hands and feet to the declared targets (weights ramp in and
   out at 2.5 per second, times each target's curve), the hips move to a hips target;
5. contact resolution: the character's collision spheres against every object; a static
   object pushes the character's root (its whole trajectory, not the pose), a movable
   one is pushed (shares split by mass), a hinged one (a door) turns;
6. movable objects integrate: they slide on the terrain with Coulomb friction and come
   to rest, standing on the terrain or on a box below them; doors turn with damping.

Shapes are fixed when the spec is built (``make_scene``), so everything jits and vmaps
over independent scenes. Units: cm, seconds, radians; Y up.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax import blend, contacts, controller, ik, quat
from pfnn_jax.interactions import effector_slot
from pfnn_jax.rig import EFFECTORS, Rig
from pfnn_jax.skeleton import fk, global_to_local
from pfnn_jax.terrain import Heightmap
from pfnn_jax.vec import with_y, yaw_quat

DT = 1.0 / 60.0
GRAVITY = 981.0  # cm/s^2
IK_RATE = 2.5  # per second (the seed paper's target weight rate)
CHARACTER_MASS = 70.0  # kg
# The character's parts come from the controller's rig (pfnn_jax.rig): the collision body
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
    return {k: jnp.asarray(v) for k, v in t.items()}


def make_scene(ctrl_spec, terrain, objects, interactions=()):
    """Build the static spec and the initial object state from ``Box``/``Sphere`` lists."""
    boxes = [o for o in objects if isinstance(o, Box)]
    spheres = [o for o in objects if isinstance(o, Sphere)]
    names = tuple(o.name for o in boxes) + tuple(o.name for o in spheres)
    if len(set(names)) != len(names):
        raise ValueError(f"object names must be unique: {names}")
    for it in interactions:
        if it.obj not in names[:len(boxes)]:
            raise ValueError(f"interaction {it.name!r}: no box named {it.obj!r} "
                             f"(boxes: {names[:len(boxes)]})")
        it.length  # noqa: B018  (validates duration / clip)
        rig = ctrl_spec.rig
        for tg in it.targets:
            effector_slot(rig, tg.effector, f"interaction {it.name!r}: target")
        if it.clip is not None and it.clip.rot.shape[1] != rig.n_joints:
            raise ValueError(f"interaction {it.name!r}: clip {it.clip.name!r} has {it.clip.rot.shape[1]} "
                             f"joints, rig {rig.name!r} {rig.n_joints}: load it with rig=")
    f = lambda v, shape: jnp.asarray(np.asarray(v, np.float32).reshape(shape))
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
        n_boxes=nb, n_spheres=ns)
    objects_state = dict(
        box_pos=f([b.centre for b in boxes], (nb, 3)), box_yaw=f([b.yaw for b in boxes], (nb,)),
        box_vel=jnp.zeros((nb, 3)), door_vel=jnp.zeros((nb,)),
        sph_pos=f([s.centre for s in spheres], (ns, 3)), sph_vel=jnp.zeros((ns, 3)))
    return spec, objects_state


def initial_state(spec: SceneSpec, objects_state: dict, starts) -> SceneState:
    """Characters at ``starts`` (C, 3) world positions (on the terrain), facing +Z."""
    starts = jnp.asarray(starts, jnp.float32).reshape(-1, 3)
    chars = jax.vmap(lambda p: controller.initial_state(spec.ctrl, p, spec.terrain))(starts)
    c, n_i = starts.shape[0], len(spec.interactions)
    st = SceneState(**objects_state, chars=chars, active=jnp.full((c,), -1, jnp.int32),
                    t=jnp.zeros(c), ik_w=jnp.zeros(c), done=jnp.zeros((c, n_i), bool),
                    frame=jnp.zeros((), jnp.int32))
    return _settle_objects(spec, st)


# --- objects ---------------------------------------------------------------------------


def _support_height(spec, state, b):
    """Height where box b's bottom rests: the highest terrain under its corners, or the
    top of a box below whose footprint overlaps its own (stacking; footprints compared
    as discs of 0.7 times their half-diagonals)."""
    half = spec.box_half[b]
    corners = contacts.box_corners(state.box_pos[b], yaw_quat(state.box_yaw[b]), half)
    h = jnp.max(spec.terrain.sample(corners[:, 0], corners[:, 2]))
    d = state.box_pos[b] - state.box_pos  # (B, 3)
    xz = np.array([0, 2])
    reach = 0.7 * (jnp.linalg.norm(half[xz]) + jnp.linalg.norm(spec.box_half[:, xz], axis=-1))
    below = (state.box_pos[:, 1] < state.box_pos[b, 1]) & (jnp.arange(spec.n_boxes) != b)
    overlap = (jnp.abs(d[:, 0]) < reach) & (jnp.abs(d[:, 2]) < reach) & below
    tops = jnp.where(overlap, state.box_pos[:, 1] + spec.box_half[:, 1], -jnp.inf)
    return jnp.maximum(h, jnp.max(tops))


def _settle_objects(spec, state):
    """Put movable boxes and spheres on their supports (no sinking, no hovering)."""
    pos = state.box_pos
    for b in range(spec.n_boxes):
        if spec.box_is_door[b] or not spec.box_movable[b]:
            continue
        y = _support_height(spec, dataclasses.replace(state, box_pos=pos), b) + spec.box_half[b, 1]
        pos = pos.at[b, 1].set(y)
    sp = state.sph_pos
    if spec.n_spheres:
        ground = spec.terrain.sample(sp[:, 0], sp[:, 2]) + spec.sph_radius
        sp = sp.at[:, 1].set(jnp.where(spec.sph_mass > 0, ground, sp[:, 1]))
    return dataclasses.replace(state, box_pos=pos, sph_pos=sp)


def _door_pose(spec, b, angle):
    """Centre of door b at hinge angle (about +Y)."""
    h = spec.box_hinge[b]
    off = quat.quat_mul_vec(yaw_quat(angle), spec.box_hinge_offset[b])
    return jnp.array([h[0], 0.0, h[1]]) + off


def _integrate_objects(spec, state):
    vel = state.box_vel
    pos = state.box_pos
    for b in range(spec.n_boxes):
        if not spec.box_movable[b]:
            continue
        v = vel[b] * jnp.array([1.0, 0.0, 1.0])
        speed = jnp.linalg.norm(v)
        dv = spec.box_friction[b] * GRAVITY * DT
        v = jnp.where(speed > dv, v * (1.0 - dv / jnp.maximum(speed, 1e-6)), 0.0)
        vel = vel.at[b].set(jnp.where(spec.box_mass[b] > 0, v, 0.0))
        pos = pos.at[b].set(pos[b] + vel[b] * DT)
    yaw, dvel = state.box_yaw, state.door_vel * jnp.exp(-4.0 * DT)  # door damping
    for b in range(spec.n_boxes):
        if not spec.box_is_door[b]:
            continue
        a = jnp.clip(yaw[b] + dvel[b] * DT, spec.box_limits[b, 0], spec.box_limits[b, 1])
        yaw = yaw.at[b].set(a)
        c = _door_pose(spec, b, a)
        pos = pos.at[b].set(jnp.array([c[0], pos[b, 1], c[2]]))
    sv, sp = state.sph_vel, state.sph_pos
    if spec.n_spheres:
        sv = sv * jnp.array([1.0, 0.0, 1.0])
        speed = jnp.linalg.norm(sv, axis=-1, keepdims=True)
        dv = (spec.sph_friction * GRAVITY * DT)[:, None]
        sv = jnp.where(speed > dv, sv * (1.0 - dv / jnp.maximum(speed, 1e-6)), 0.0)
        sv = jnp.where(spec.sph_mass[:, None] > 0, sv, 0.0)
        sp = sp + sv * DT
    st = dataclasses.replace(state, box_pos=pos, box_vel=vel, box_yaw=yaw, door_vel=dvel,
                             sph_pos=sp, sph_vel=sv)
    return _settle_objects(spec, st)


# --- characters: interactions, layers, IK ------------------------------------------------


def _pose_fk(rig, lrot, bones, root):
    """FK with per-frame bone vectors ``bones`` (J, 3) in parent frames; root (3,)."""
    return fk(lrot, bones.at[0].set(root), rig.parents)


def _spine_ik(rig, gpos, grot, target, w):
    """FABRIK on the rig's spine (the hips' child .. head, its root fixed) pulling the head
    to ``target`` with weight ``w``; every chain joint turns by the swing of its bone and
    carries the joints hanging off it (the arms on the chest) rigidly."""
    SPINE = rig.spine
    chain = gpos[np.array(SPINE)]
    goal = chain[-1] + w * (target - chain[-1])
    new, _ = ik.fabrik(chain, goal, iterations=16)
    old_dir = chain[1:] - chain[:-1]
    new_dir = new[1:] - new[:-1]
    d = quat.quat_between(old_dir, new_dir)  # (5, 4) world swing of each bone
    for k, j in enumerate(SPINE[:-1]):  # joint j owns bone k (j -> next joint)
        hang = np.array([x for x in range(rig.n_joints) if x not in SPINE and _owner(rig, x) == j],
                        np.int32)
        if hang.size:
            gpos = gpos.at[hang].set(new[k] + quat.quat_mul_vec(d[k], gpos[hang] - chain[k]))
            grot = grot.at[hang].set(quat.quat_mul(d[k], grot[hang]))
        grot = grot.at[j].set(quat.quat_mul(d[k], grot[j]))
    grot = grot.at[SPINE[-1]].set(quat.quat_mul(d[-1], grot[SPINE[-1]]))  # the head turns with the neck
    gpos = gpos.at[np.array(SPINE)].set(new)
    return gpos, grot


def _owner(rig, x):
    """The spine joint a non-spine joint hangs from (its nearest spine ancestor), or -1."""
    p = rig.parents[x]
    while p >= 0 and p not in rig.spine:
        p = rig.parents[p]
    return p


def _limb_ik(rig, gpos, grot, targets, w, facing):
    """Two-bone IK of the four limbs at once (one batched solve): hands bend their
    elbows down and back, feet their knees forwards. ``targets`` (E, 3), ``w`` (E,)."""
    chains = limb_chains(rig)
    names = list(chains)
    ch = np.array([chains[n] for n in names])  # (4, 3)
    e = np.array([EFFECTORS.index(n) for n in names])
    sign = np.array([25.0 if "foot" in n else -25.0 for n in names], np.float32)[:, None]
    down = np.array([[0.0, -20.0 if "hand" in n else 0.0, 0.0] for n in names], np.float32)
    a, b, c = gpos[ch[:, 0]], gpos[ch[:, 1]], gpos[ch[:, 2]]
    qa, qb, _ = ik.two_bone_ik_rotations(a, b, c, targets[e], b + sign * facing + down, weight=w[e])
    qb_w = quat.quat_mul(qa, quat.quat_mul(qb, quat.quat_inv(qa)))
    for k in range(len(names)):
        ja, jb = int(ch[k, 0]), int(ch[k, 1])
        below_a = np.array((jb,) + rig.descendants(jb))
        below_b = np.array(rig.descendants(jb))
        gpos = gpos.at[below_a].set(gpos[ja] + quat.quat_mul_vec(qa[k], gpos[below_a] - gpos[ja]))
        rot_a = np.array((ja,) + tuple(below_a))
        grot = grot.at[rot_a].set(quat.quat_mul(qa[k], grot[rot_a]))
        gpos = gpos.at[below_b].set(gpos[jb] + quat.quat_mul_vec(qb_w[k], gpos[below_b] - gpos[jb]))
        rot_b = np.array((jb,) + tuple(below_b))
        grot = grot.at[rot_b].set(quat.quat_mul(qb_w[k], grot[rot_b]))
    return gpos, grot


def _box_frame(spec, state, b, closed):
    """World position and yaw of box b's frame (a door's closed frame if ``closed``)."""
    door = jnp.array(spec.box_is_door or (False,))[b]
    yaw0 = spec.box_yaw0[b]
    closed_pos = with_y(_door_pose(spec, b, yaw0), state.box_pos[b, 1])
    use_closed = closed & door
    return (jnp.where(use_closed, closed_pos, state.box_pos[b]),
            jnp.where(use_closed, yaw0, state.box_yaw[b]))


def _layers(spec, state, gpos, grot, a, u, fadew, ik_w, running, facing, root):
    """The active interaction's clip layer, anchor and IK rigs on one character's pose."""
    tb = spec.table
    rig = spec.ctrl.rig
    # 3. the active interaction's clip layer (additive) and anchor
    lrot, bones = global_to_local(grot, gpos, rig.parents)
    delta = blend.sample_rotations(tb["clip_rot"][a], u)
    lrot = blend.additive(lrot, delta, fadew * tb["clip_mask"][a])
    cur_yaw = jnp.arctan2(facing[0], facing[2])
    off = blend.sample(tb["clip_root"][a], u)
    bones = bones.at[0].add(fadew * quat.quat_mul_vec(yaw_quat(cur_yaw), off))
    b = tb["obj"][a]
    f_pos, f_yaw = _box_frame(spec, state, b, closed=jnp.bool_(True))
    an = tb["anchor"][a]
    a_pos = f_pos + quat.quat_mul_vec(yaw_quat(f_yaw), jnp.array([an[0], 0.0, an[1]]))
    dyaw = jnp.mod(f_yaw + an[2] - cur_yaw + jnp.pi, 2 * jnp.pi) - jnp.pi
    wa = fadew * tb["has_anchor"][a]
    lrot = lrot.at[0].set(quat.quat_mul(yaw_quat(wa * dyaw), lrot[0]))
    bones = bones.at[0].add((a_pos - root) * jnp.array([1.0, 0.0, 1.0]) * wa)
    grot, gpos = _pose_fk(rig, lrot, bones, bones[0])

    # 4. IK rigs: targets in the object's current frame; hips first, then the limbs
    o_pos, o_yaw = state.box_pos[b], state.box_yaw[b]
    targets = o_pos + quat.quat_mul_vec(yaw_quat(o_yaw), tb["target"][a])  # (E, 3)
    k = jnp.clip(jnp.round(u * (CURVE_SAMPLES - 1)).astype(jnp.int32), 0, CURVE_SAMPLES - 1)
    tw = jnp.where(running, tb["curve"][a, :, k], 0.0)
    w = tw * ik_w
    hip_e = EFFECTORS.index("hips")
    gpos = gpos + w[hip_e] * (targets[hip_e] - gpos[0])
    head = EFFECTORS.index("head")
    gpos, grot = jax.lax.cond(w[head] > 0, lambda g, r: _spine_ik(rig, g, r, targets[head], w[head]),
                              lambda g, r: (g, r), gpos, grot)
    gpos, grot = _limb_ik(rig, gpos, grot, targets, w, facing)
    return gpos, grot, targets, w


def _character_layers(spec, state, c, pose):
    """Interaction trigger/stage, clip layer, anchor and IK for character ``c``.
    Returns (active, t, ik_w, done_row, gpos, grot, targets (E, 3), target weights (E,))."""
    tb = spec.table
    n_int = len(spec.interactions)
    gpos, grot = pose["gpos"], pose["grot"]
    active, t, ik_w, done = state.active[c], state.t[c], state.ik_w[c], state.done[c]
    root, facing = pose["root_pos"], pose["root_dir"]
    # 2. triggers (only when idle), all interactions at once
    if n_int:
        ob = tb["obj"][:n_int]
        q = yaw_quat(state.box_yaw[ob])
        zone = state.box_pos[ob] + quat.quat_mul_vec(q, jnp.concatenate(
            [tb["zone"][:n_int, :1], jnp.zeros((n_int, 1)), tb["zone"][:n_int, 1:]], -1))
        want = quat.quat_mul_vec(q, jnp.concatenate(
            [tb["facing"][:n_int, :1], jnp.zeros((n_int, 1)), tb["facing"][:n_int, 1:]], -1))
        inside = jnp.linalg.norm((root - zone)[:, np.array([0, 2])], axis=-1) < tb["radius"][:n_int]
        cosang = jnp.sum(facing * want, -1) / jnp.maximum(jnp.linalg.norm(want, axis=-1), 1e-6)
        ok = inside & (cosang >= tb["cos_max"][:n_int]) & ~done & (active < 0)
        start = jnp.where(jnp.any(ok), jnp.argmax(ok), -1)
    else:
        start = jnp.int32(-1)
    active = jnp.where(start >= 0, start, active)
    t = jnp.where(start >= 0, 0.0, t + DT)
    a = jnp.maximum(active, 0)
    length, fade = tb["length"][a], tb["fade"][a]
    finished = (active >= 0) & (t >= length)
    if n_int:
        done = done | ((jnp.arange(n_int) == a) & finished)
    running = (active >= 0) & ~finished
    u = jnp.clip(t / length, 0.0, 1.0)
    ik_w = blend.ramp(ik_w, jnp.where(running & (t < length - 1.0 / IK_RATE), 1.0, 0.0), IK_RATE, DT)
    fadew = blend.crossfade(t, 0.0, length, fade) * running

    layer_args = (gpos, grot, a, u, fadew, ik_w, running, facing, root)
    # skipped (lax.cond) while no interaction runs and the IK weights are zero: on one
    # scene most frames pay nothing for the layer (under vmap both branches run)
    def idle(x):
        return x[0], x[1], jnp.zeros((len(EFFECTORS), 3)), jnp.zeros(len(EFFECTORS))

    if n_int:
        gpos, grot, targets, w = jax.lax.cond(running | (ik_w > 0), lambda x: _layers(spec, state, *x),
                                              idle, layer_args)
    else:  # no interactions declared: nothing to layer
        gpos, grot, targets, w = idle(layer_args)
    active = jnp.where(finished, -1, active)
    return active, t, ik_w, done, gpos, grot, targets, w


def _body(spec):
    """(joint indices (N,), radii (N,)) of the collision spheres of the controller's rig."""
    body = spec.ctrl.rig.body_spheres()
    return np.array([j for j, _ in body]), jnp.array([r for _, r in body], jnp.float32)


def _body_box_contacts(spec, state, centres):
    """Collision spheres (N, 3) against every box: a Contact with (B, N) leaves."""
    _, rad = _body(spec)
    return contacts.sphere_box(centres[None], rad[None], state.box_pos[:, None],
                               yaw_quat(state.box_yaw)[:, None], spec.box_half[:, None])


def _largest_push(depth, normal):
    """Per object (leading axis): the largest horizontal push each way over its spheres,
    summed (so two spheres in one wall push once, not twice). depth (B, N), normal (B, N, 3).
    Pushes are horizontal: characters and boxes move on the ground, never up or down."""
    n = normal * jnp.array([1.0, 0.0, 1.0])
    # a horizontal move of depth / |n_h|^2 along n_h separates the pair along n (capped
    # at 10x the depth for steep normals: a knee on a seat top is not thrown sideways)
    v = depth[..., None] * n / jnp.maximum(jnp.sum(n * n, -1, keepdims=True), 0.1)
    return jnp.max(v, axis=-2) + jnp.min(v, axis=-2)


def _resolve(spec, state, gpos_all, exempt):
    """Character spheres vs objects. Returns (root corrections (C, 3), box pushes (B, 3),
    door angular pushes (B,), sphere pushes (S, 3)). ``exempt`` (C,): a box each
    character is interacting with without collisions (``Interaction.collide=False``), or
    -1: its contact is the clip and the IK targets, so it is not resolved."""
    idx, rad = _body(spec)
    flat = jnp.array([1.0, 0.0, 1.0])
    door = jnp.array(spec.box_is_door or (False,))[:spec.n_boxes]
    movable = jnp.array(spec.box_movable or (False,))[:spec.n_boxes]
    share = CHARACTER_MASS / (CHARACTER_MASS + jnp.maximum(spec.box_mass, 1e-6))  # to the object
    root_fix, box_push = [], jnp.zeros((spec.n_boxes, 3))
    door_push = jnp.zeros((spec.n_boxes,))
    sph_push = jnp.zeros((spec.n_spheres, 3))
    for c in range(gpos_all.shape[0]):
        centres = gpos_all[c, idx]
        fix = jnp.zeros(3)
        if spec.n_boxes:
            ct = _body_box_contacts(spec, state, centres)
            depth = jnp.maximum(-ct.distance, 0.0)  # (B, N)
            depth = jnp.where((jnp.arange(spec.n_boxes) == exempt[c])[:, None], 0.0, depth)
            push = _largest_push(depth, ct.normal)  # (B, 3)
            # doors: half the overlap turns the door (an angular impulse about the hinge), half
            # pushes the character (all of it once the door is at a limit)
            hinge = jnp.stack([spec.box_hinge[:, 0], jnp.zeros(spec.n_boxes), spec.box_hinge[:, 1]], -1)
            r = (ct.point - hinge[:, None]) * flat
            torque = jnp.sum(jnp.cross(r, -depth[..., None] * ct.normal * flat)[..., 1], -1)
            lever = jnp.maximum(jnp.max(jnp.sum(r * r, -1), -1), 1.0)
            door_push = door_push + jnp.where(door, 0.5 * torque / lever, 0.0)
            at_limit = ((state.box_yaw <= spec.box_limits[:, 0] + 1e-3)
                        | (state.box_yaw >= spec.box_limits[:, 1] - 1e-3))
            to_char = jnp.where(door, jnp.where(at_limit, 1.0, 0.5), jnp.where(movable, 1.0 - share, 1.0))
            box_push = box_push + jnp.where(movable[:, None], -share[:, None] * push, 0.0)
            fix = fix + jnp.sum(to_char[:, None] * push, 0)
        for s in range(spec.n_spheres):
            ct = contacts.sphere_sphere(centres, rad, state.sph_pos[s], spec.sph_radius[s])
            depth = jnp.maximum(-ct.distance, 0.0)
            push = _largest_push(depth, ct.normal)
            mov = spec.sph_mass[s] > 0
            sh = CHARACTER_MASS / (CHARACTER_MASS + jnp.maximum(spec.sph_mass[s], 1e-6))
            sph_push = sph_push.at[s].add(jnp.where(mov, -sh * push, 0.0))
            fix = fix + jnp.where(mov, (1.0 - sh) * push, push)
        root_fix.append(fix)
    return jnp.stack(root_fix), box_push, door_push, sph_push


def penetration(spec, state, gpos_all, exempt):
    """Deepest character-object overlap (cm, >= 0) of the collision spheres, but for the
    object each character is interacting with (``exempt``, see :func:`_resolve`)."""
    idx, rad = _body(spec)
    deepest = jnp.zeros(())
    for c in range(gpos_all.shape[0]):
        if spec.n_boxes:
            ct = _body_box_contacts(spec, state, gpos_all[c, idx])
            d = jnp.where((jnp.arange(spec.n_boxes) == exempt[c])[:, None], -jnp.inf, -ct.distance)
            deepest = jnp.maximum(deepest, jnp.max(d))
        for s in range(spec.n_spheres):
            ct = contacts.sphere_sphere(gpos_all[c, idx], rad, state.sph_pos[s], spec.sph_radius[s])
            deepest = jnp.maximum(deepest, jnp.max(-ct.distance))
    return jnp.maximum(deepest, 0.0)


def _shift_character(cs: controller.ControllerState, d):
    """Move a character's whole state (trajectory, joints, foot locks) by d (3,)."""
    foot = dataclasses.replace(cs.foot, heel_pos=cs.foot.heel_pos + d, toe_pos=cs.foot.toe_pos + d)
    return dataclasses.replace(cs, traj_pos=cs.traj_pos + d, joint_pos=cs.joint_pos + d, foot=foot)


def step(spec: SceneSpec, state: SceneState, controls: controller.Control):
    """One frame of the scene (the module docstring's recipe). ``controls`` has a leading
    character axis (C, ...). Returns (new state, out) with ``gpos``/``grot`` (C, J, ·) the
    final poses, ``ik_targets`` (C, E, 3) and ``ik_weights`` (C, E) of ``EFFECTORS``,
    ``contacts`` (C, 4), ``penetration`` () deepest character-object overlap after
    resolution (cm), ``active`` (C,) interaction index or -1."""
    tb = spec.table
    a = jnp.maximum(state.active, 0)  # (C,)
    # hold: a running interaction with hold=True releases the stick
    held = (state.active >= 0) & tb["hold"][a]
    controls = dataclasses.replace(controls, move=jnp.where(held[:, None], 0.0, controls.move))
    # 1. controller
    chars, poses = jax.vmap(controller.step, in_axes=(None, 0, 0, None))(spec.ctrl, state.chars, controls,
                                                                        spec.terrain)
    # hinged objects driven by a running interaction (the last character's, if several)
    u = jnp.clip(state.t / tb["length"][a], 0.0, 1.0)
    k = jnp.clip(jnp.round(u * (CURVE_SAMPLES - 1)).astype(jnp.int32), 0, CURVE_SAMPLES - 1)
    yaw, dvel = state.box_yaw, state.door_vel
    for c in range(state.active.shape[0]):
        drives = (state.active[c] >= 0) & tb["has_drive"][a[c]]
        b = tb["obj"][a[c]]
        yaw = jnp.where(drives & (jnp.arange(spec.n_boxes) == b), tb["drive"][a[c], k[c]], yaw)
        dvel = jnp.where(drives & (jnp.arange(spec.n_boxes) == b), 0.0, dvel)
    state = _integrate_objects(spec, dataclasses.replace(state, box_yaw=yaw, door_vel=dvel))
    # 2-4. interactions, layers and IK per character
    outs = [_character_layers(spec, state, c, jax.tree_util.tree_map(lambda x, c=c: x[c], poses))
            for c in range(poses["gpos"].shape[0])]
    active, t, ik_w, done, gpos, grot, targets, tws = (jnp.stack(z) for z in zip(*outs, strict=True))
    # 5. contacts: push roots and objects, then integrate
    a_new = jnp.maximum(active, 0)
    exempt = jnp.where((active >= 0) & ~spec.table["collide"][a_new], spec.table["obj"][a_new], -1)
    root_fix, box_push, door_push, sph_push = _resolve(spec, state, gpos, exempt)
    chars = jax.vmap(_shift_character)(chars, root_fix)
    gpos = gpos + root_fix[:, None, :]
    box_vel = state.box_vel + box_push / DT * (spec.box_mass[:, None] > 0)
    box_pos = state.box_pos + box_push
    door_vel = state.door_vel + door_push / DT
    sph_vel = state.sph_vel + sph_push / DT
    sph_pos = state.sph_pos + sph_push
    new = dataclasses.replace(state, box_pos=box_pos, box_vel=box_vel, door_vel=door_vel, sph_pos=sph_pos,
                              sph_vel=sph_vel, chars=chars, active=active, t=t, ik_w=ik_w, done=done,
                              frame=state.frame + 1)
    new = _settle_objects(spec, new)
    out = {"gpos": gpos, "grot": grot, "ik_targets": targets, "ik_weights": tws,
           "contacts": poses["contacts"], "penetration": penetration(spec, new, gpos, exempt),
           "active": active,
           "root_pos": poses["root_pos"] + root_fix, "box_pos": new.box_pos, "box_yaw": new.box_yaw,
           "sph_pos": new.sph_pos, "phase": poses["phase"]}
    return new, out


def rollout(spec, state, controls):
    """Scan ``step`` over T frames (controls with leading (T, C, ...) axes)."""
    return jax.lax.scan(lambda s, c: step(spec, s, c), state, controls)
