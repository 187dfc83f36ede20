"""The playground's world: one scene (the demo's door, chairs and box, or flat ground)
with a slot for every driven character and every crowd character, stepped one 60 fps
frame at a time by the same :func:`pfnn_jax.scene.step` as the scripted runs (one
vmapped step for all of them).

The host side only turns inputs into the step's :class:`~pfnn_jax.controller.Control`
and keeps three things the step does not know: which slot a page drives, the
interactions a player has asked for (an interaction starts only while its player holds
the interact key in reach: the other interactions are marked done for that frame), and a
reset for a character whose state stops being finite (counted, never shown).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax import controller, scene
from pfnn_jax.base import host
from pfnn_jax.base.compile_options import runtime_jit
from pfnn_jax.base.errors import InputError

ARM_SECONDS = 1.0  # an interact press keeps the interactions in reach armed this long
CROUCH_GAIT = 3  # the layout's gaits: stand, walk, jog, crouch, jump, bump
CROUCH_SHARE = 0.005  # a network whose data crouched in fewer frames than this cannot crouch


def crouches(cspec) -> bool:
    """Whether the network's training data had crouching: its crouch label's mean (the
    share of crouched frames, Xmean at the current frame's crouch column) is at least
    ``CROUCH_SHARE``. Holden's data: 7.5%; data without crouching: 0."""
    lay = cspec.rig.layout
    return float(np.asarray(cspec.xmean)[lay.x_gait(CROUCH_GAIT)]) >= CROUCH_SHARE


@dataclasses.dataclass
class Stick:
    """One slot's latest input (the protocol's ``input`` fields)."""

    move: tuple = (0.0, 0.0)
    camera: tuple = (0.0, 1.0)
    run: float = 0.0
    strafe: float = 0.0
    crouch: float = 0.0
    responsive: float = 0.0
    interact: bool = False
    style: int = 0
    changed_at: float | None = None  # time.perf_counter() of the last change of move or camera

    def update(self, msg: dict) -> None:
        before = (self.move, self.camera)
        for k in ("move", "camera", "run", "strafe", "crouch", "responsive", "interact", "style"):
            if k in msg:
                setattr(self, k, tuple(msg[k]) if isinstance(msg[k], list) else msg[k])
        if (self.move, self.camera) != before:
            self.changed_at = time.perf_counter()


def build_scene(kind: str, cspec, terrain):
    """(objects, interactions) of a scene: ``demo`` (the door, two chairs and the box of
    ``demo_scene``), ``flat`` (no objects) or a scene file (:mod:`pfnn_jax.scene.file`),
    for the character's rig on ``terrain``."""
    from pathlib import Path

    from experiments.demo_scene import DEMO_SCENE
    from pfnn_jax.base.errors import MissingInput
    from pfnn_jax.scene.file import load_scene

    if kind == "flat":
        return [], []
    path = DEMO_SCENE if kind == "demo" else Path(kind)
    if not path.is_file():
        raise MissingInput(f"--scene {kind}: no such scene file (or demo, flat)")
    objects, interactions, _ = load_scene(path, terrain, cspec.rig)
    return objects, interactions


@dataclasses.dataclass
class Choices:
    """What the page may switch between: ``models`` [(name, controller spec)] (the
    ``--weights`` folders), ``terrains`` [(name, a function making the Heightmap)], the
    scene (``demo``, ``flat``
    or a scene file, placed on each terrain for each model's rig) and the slots. ``model``
    and ``terrain`` index the world being stepped."""

    models: list
    terrains: list
    scene: str = "demo"
    players: int = 4
    crowd: int = 0
    model: int = 0
    terrain: int = 0

    def world(self, model: int, terrain: int) -> World:
        """The world of the ``model``-th network on the ``terrain``-th terrain."""
        cspec, terr = self.models[model][1], self.terrains[terrain][1]()
        objects, interactions = build_scene(self.scene, cspec, terr)
        return World(cspec, terr, objects, interactions, players=self.players, crowd=self.crowd)

    def names(self) -> dict:
        return {"models": [n for n, _ in self.models], "terrains": [n for n, _ in self.terrains],
                "choice": {"model": self.model, "terrain": self.terrain}}


class World:
    """``World(cspec, terrain, objects, interactions, players=4, crowd=0)``; ``step()``
    advances one frame and returns the frame's arrays (numpy). The crowd walks circles of
    1.5 to 3.3 m around ``centre`` (cm), beside the demo's objects (it leaves the box
    and the doors to the players)."""

    def __init__(self, cspec, terrain, objects, interactions, *, players: int = 4, crowd: int = 0,
                 centre=(-650.0, 600.0)):
        if players < 1 or crowd < 0 or players + crowd > 1024:
            raise InputError(f"--crowd {crowd}: 0 to {1024 - players}")
        self.cspec, self.terrain = cspec, terrain
        self.can_crouch = crouches(cspec)  # else the crouch input is ignored
        # the layers vmapped whatever the number of slots: one copy compiles and steps
        # faster than one a slot; only the player slots take interactions (the crowd walks
        # past), and the layers run over all of them when one needs them, so the program
        # holds one copy of the layers and IK rigs instead of two, and loads in a third
        # less memory (docs/playground.md)
        settings = scene.SceneSettings(unroll_characters=0, interacting=players, layer_tiers=())
        self.spec, ost = scene.make_scene(cspec, terrain, objects, interactions, settings=settings)
        self.players, self.crowd = players, crowd
        self.n = players + crowd
        self.centre = np.asarray(centre, np.float64)
        ring = [(self.centre[0] + r * math.sin(a), self.centre[1] + r * math.cos(a))
                for r, a in self._crowd_paths()]
        self.starts = np.array([[45.0 + 120.0 * i, 0.0, 0.0] for i in range(players)]
                               + [[x, 0.0, z] for x, z in ring], np.float32).reshape(-1, 3)
        self.state = scene.initial_state(self.spec, ost, self.starts)
        self._fresh = self.state
        self.sticks = [Stick() for _ in range(self.n)]
        n_i = len(self.spec.interactions)
        self.armed_until = np.zeros((self.n, n_i))
        self.time = 0.0
        self.resets = 0
        self.root = self.starts.copy()  # each slot's root (the trajectory's now point), cm
        self.last = None  # the newest frame's outputs
        self.stepped_at = 0.0  # time.perf_counter() when the newest frame's step ended
        self._reset = jax.jit(_reset_slots)
        paths = self._crowd_paths()
        self._crowd_radius = np.array([r for r, _ in paths], np.float64).reshape(-1, 1)
        self._done = np.ones((self.n, n_i), bool)
        n_styles = len(cspec.rig.styles)
        shapes = jax.eval_shape(functools.partial(_outputs, n_styles=n_styles), self.spec, self.state,
                                self._packed_controls(self._done))[1]
        self._layout = [(k, v.shape, int(np.prod(v.shape))) for k, v in sorted(shapes.items())]
        self._step = runtime_jit(functools.partial(_packed_step, layout=tuple(k for k, _, _ in self._layout),
                                                   n_styles=n_styles))

        self._zones = _zones(self.spec)
        self.last_gpos = np.broadcast_to(self.starts[:, None, :], (self.n, cspec.rig.n_joints, 3)).copy()

    def _crowd_paths(self):
        """(radius, start angle) of each crowd character's circle around the centre."""
        return [(150.0 + 60.0 * (k % 4), 2 * math.pi * k / max(self.crowd, 1)) for k in range(self.crowd)]

    def _packed_controls(self, done) -> jax.Array:
        """The controls as one (slots, 9 + S + I) array: move 2, camera 3, run, strafe,
        crouch, responsive, a network with S styles the style weights asked for, and 1
        where each of the I interactions counts as done (one transfer a frame instead of
        eight)."""
        c = self.controls_numpy()
        return host.to_device(np.concatenate([c[0], c[1], np.stack(c[2:6], 1), self.styles_numpy(), done],
                                             1, dtype=np.float32))

    def styles_numpy(self) -> np.ndarray:
        """(slots, S) the style each character is asked for: a page's choice, and for the
        crowd every style in turn (S = 0 without styles)."""
        n_styles = len(self.cspec.rig.styles)
        which = [min(s.style, n_styles - 1) for s in self.sticks[:self.players]]
        which += [k % max(n_styles, 1) for k in range(self.crowd)]
        return np.eye(n_styles, dtype=np.float32)[which] if n_styles else np.zeros((self.n, 0), np.float32)

    def controls_numpy(self):
        """(move, camera, run, strafe, crouch, responsive) numpy arrays, one row a slot."""
        move = np.zeros((self.n, 2), np.float32)
        cam = np.zeros((self.n, 3), np.float32)
        run, strafe, crouch, responsive = (np.zeros(self.n, np.float32) for _ in range(4))
        for i, s in enumerate(self.sticks[:self.players]):
            move[i], cam[i] = s.move, (s.camera[0], 0.0, s.camera[1])
            run[i], strafe[i], crouch[i] = s.run, s.strafe, s.crouch if self.can_crouch else 0.0
            responsive[i] = s.responsive
        if self.crowd:
            root = self.root[self.players:]
            d = root[:, [0, 2]] - self.centre
            r = np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-3)
            want = self._crowd_radius
            tangent = np.stack([d[:, 1], -d[:, 0]], 1) / r
            heading = tangent + 0.01 * (want - r) * d / r  # along the circle, back onto it
            heading /= np.linalg.norm(heading, axis=1, keepdims=True)
            cam[self.players:] = np.stack([heading[:, 0], np.zeros(self.crowd), heading[:, 1]], 1)
            move[self.players:] = (0.0, 0.6)
        return move, cam, run, strafe, crouch, responsive

    def in_reach(self, out_root) -> np.ndarray:
        """(slots, interactions) whether each character stands in each interaction's zone."""
        if not len(self._zones["radius"]):
            return np.zeros((self.n, 0), bool)
        # the boxes of the newest frame (none yet: of the state)
        src = self.last or {"box_pos": self.state.box_pos, "box_yaw": self.state.box_yaw}
        box_pos, box_yaw = np.asarray(src["box_pos"]), np.asarray(src["box_yaw"])
        ob = self._zones["obj"]
        c, s = np.cos(box_yaw[ob]), np.sin(box_yaw[ob])
        zx, zz = self._zones["zone"][:, 0], self._zones["zone"][:, 1]
        centre = box_pos[ob][:, [0, 2]] + np.stack([c * zx + s * zz, -s * zx + c * zz], 1)
        dist = np.linalg.norm(out_root[:, None, [0, 2]] - centre[None], axis=-1)
        return dist < self._zones["radius"][None]

    def step(self) -> dict:
        """One frame for every slot; returns the frame's outputs as numpy arrays, with
        ``reach`` (slots, interactions) and ``reset`` (slots,) the characters reset."""
        reach = self.in_reach(self.root)
        for i, s in enumerate(self.sticks[:self.players]):
            if s.interact:
                self.armed_until[i][reach[i]] = self.time + ARM_SECONDS
        armed = self.armed_until > self.time
        armed[self.players:] = False
        np.logical_not(armed, out=self._done)
        new, flat = self._step(self.spec, self.state, self._packed_controls(self._done))
        flat = np.asarray(flat)
        self.stepped_at = time.perf_counter()
        out, o = {}, 0
        for k, shape, size in self._layout:
            out[k] = flat[o:o + size].reshape(shape)
            o += size
        out["active"] = out["active"].astype(np.int32)
        active = np.asarray(out["active"])
        self.armed_until[active >= 0] = 0.0  # started (or running): armed no longer
        bad = ~np.all(np.isfinite(out["gpos"].reshape(self.n, -1)), axis=1)
        if bad.any():  # never shown: the frame keeps the slot's last finite pose
            self.resets += int(bad.sum())
            new = self._reset(new, self._fresh, jnp.asarray(bad))
            out["gpos"] = np.array(out["gpos"])
            out["gpos"][bad] = self.last_gpos[bad]
        self.last_gpos = np.array(out["gpos"])
        self.root = np.where(bad[:, None], self.starts, out["root_now"])
        self.last = out
        self.state = new
        self.time += scene.DT
        out["reach"], out["reset"] = reach, bad
        return out

    def reset(self, slot: int) -> None:
        mask = np.zeros(self.n, bool)
        mask[slot] = True
        self.state = self._reset(self.state, self._fresh, jnp.asarray(mask))
        self.sticks[slot] = Stick()

    def trajectory(self, slot: int) -> dict:
        """Slot's trajectory as the network sees it (after the last step): every 10th
        point, past and future."""
        return {"pos": self.last["traj_pos"][slot], "dir": self.last["traj_dir"][slot]}

    def input_ms(self, slot: int) -> float | None:
        """Milliseconds from the arrival of slot's last change of move or camera to the end
        of the newest frame's step (negative: it arrived after that step; None: never)."""
        t = self.sticks[slot].changed_at
        return None if t is None else round(1000.0 * (self.stepped_at - t), 1)

    def gait(self, slot: int) -> np.ndarray:
        """Slot's gait weights now (stand, walk, jog, crouch, jump, bump)."""
        return self.last["gait_now"][slot]


def _unpack_controls(c, n_styles: int):
    """(the step's Control, the interactions done (slots, I) bool) of the packed array."""
    style = c[:, 9:9 + n_styles] if n_styles else None
    control = controller.Control(c[:, 0:2], c[:, 2:5], c[:, 5], c[:, 6], c[:, 7], c[:, 8], style)
    return control, c[:, 9 + n_styles:] > 0.5


def _outputs(spec, state, controls, *, n_styles: int):
    """One scene step and what the server shows of it: (new state, {name: array})."""
    control, done = _unpack_controls(controls, n_styles)
    new, out = scene.step(spec, dataclasses.replace(state, done=done), control)
    chars = new.chars
    out = {**out, "traj_pos": chars.traj_pos[:, ::10], "traj_dir": chars.traj_dir[:, ::10],
           "gait_now": chars.traj_gait[:, controller.NOW], "root_now": chars.traj_pos[:, controller.NOW],
           "facing": chars.traj_dir[:, controller.NOW], "target_vel": chars.target_vel}
    return new, out


def _packed_step(spec, state, controls, *, layout, n_styles: int):
    """:func:`_outputs` with the outputs as ONE float32 array (in ``layout``'s order):
    every output array of a jitted call crosses to the host on its own."""
    new, out = _outputs(spec, state, controls, n_styles=n_styles)
    return new, jnp.concatenate([jnp.ravel(out[k]).astype(jnp.float32) for k in layout])


def _reset_slots(state, fresh, mask):
    """``state`` with the characters under ``mask`` (C,) put back to ``fresh``'s."""
    def pick(a, b):
        m = mask.reshape((-1,) + (1,) * (a.ndim - 1))
        return jnp.where(m, b, a)

    chars = jax.tree_util.tree_map(pick, state.chars, fresh.chars)
    return dataclasses.replace(state, chars=chars, active=jnp.where(mask, -1, state.active),
                               t=jnp.where(mask, 0.0, state.t), ik_w=jnp.where(mask, 0.0, state.ik_w))


def _zones(spec) -> dict:
    n = len(spec.interactions)
    tb = spec.table
    return {"obj": np.asarray(tb["obj"])[:n], "zone": np.asarray(tb["zone"])[:n],
            "radius": np.asarray(tb["radius"])[:n]}
