"""The playground's world: one scene (the demo's door, chairs and box, or flat ground)
with a slot for every driven character and every crowd character, stepped one 60 fps
frame at a time by the same :func:`pfnn_jax.scene.step` as the scripted runs: one
vmapped step for the driven characters, and one for the crowd, computed a few frames
ahead in a thread of its own (:mod:`experiments.playground.crowd`), so that the frame
the pages wait for costs only the driven characters' step.

The host side only turns inputs into the step's :class:`~pfnn_jax.controller.Control`
and keeps three things the step does not know: which slot a page drives, the
interactions a player has asked for (an interaction starts only while its player holds
the interact key in reach: the other interactions are marked done for that frame), and a
reset for a character whose state stops being finite (counted, never shown).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from experiments.playground import crowd as crowd_lib
from experiments.playground.program import Program, pack_controls
from pfnn_jax import scene
from pfnn_jax.base.errors import InputError

ARM_SECONDS = 1.0  # an interact press keeps the interactions in reach armed this long
CROUCH_GAIT = 3  # the layout's gaits: stand, walk, jog, crouch, jump, bump
CROUCH_SHARE = 0.005  # a network whose data crouched in fewer frames than this cannot crouch
OBJECT_OUTPUTS = ("box_pos", "box_yaw", "sph_pos")  # a frame's outputs that are the objects'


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
    advances one frame and returns the frame's arrays (numpy), one row a slot: the
    players' slots first, then the crowd's. The players are one vmapped step
    (:class:`~experiments.playground.program.Program`); the crowd walks circles of 1.5
    to 3.3 m around ``centre`` (cm), beside the demo's objects (it leaves the box and
    the doors to the players), stepped ahead in a thread of its own
    (:class:`~experiments.playground.crowd.Crowd`). :meth:`close` stops that thread."""

    def __init__(self, cspec, terrain, objects, interactions, *, players: int = 4, crowd: int = 0,
                 centre=(-650.0, 600.0), crowd_lag: int = crowd_lib.LAG):
        if players < 1 or crowd < 0 or players + crowd > 1024:
            raise InputError(f"--crowd {crowd}: 0 to {1024 - players}")
        self.cspec, self.terrain = cspec, terrain
        self.can_crouch = crouches(cspec)  # else the crouch input is ignored
        # the layers vmapped whatever the number of slots: one copy compiles and steps
        # faster than one a slot; the layers run over all the players when one needs
        # them, so the program holds one copy of the layers and IK rigs (docs/playground.md)
        settings = scene.SceneSettings(unroll_characters=0, layer_tiers=())
        player_starts = np.array([[45.0 + 120.0 * i, 0.0, 0.0] for i in range(players)], np.float32)
        self.program = Program(cspec, terrain, objects, interactions, player_starts, settings)
        self.spec = self.program.spec
        self.players, self.crowd = players, crowd
        self.n = players + crowd
        self.centre = np.asarray(centre, np.float64)
        self.crowd_part = (crowd_lib.Crowd(cspec, terrain, objects, crowd, self.centre, lag=crowd_lag)
                           if crowd else None)
        self.starts = player_starts if not crowd else np.concatenate([player_starts, self.crowd_part.starts])
        self.sticks = [Stick() for _ in range(self.n)]
        n_i = len(self.spec.interactions)
        self.armed_until = np.zeros((players, n_i))
        self.time = 0.0
        self.frame = 0  # frames stepped
        self._resets = 0
        self.root = self.starts.copy()  # each slot's root (the trajectory's now point), cm
        self.last = None  # the newest frame's outputs
        self.stepped_at = 0.0  # time.perf_counter() when the newest frame's step ended
        self._done = np.ones((players, n_i), bool)
        self._zones = _zones(self.spec)
        self.last_gpos = np.broadcast_to(self.starts[:, None, :], (self.n, cspec.rig.n_joints, 3)).copy()

    @property
    def state(self):
        """The players' scene state (the crowd's is its own, in ``crowd_part``)."""
        return self.program.state

    @state.setter
    def state(self, value):
        self.program.state = value

    @property
    def resets(self) -> int:
        """Characters reset so far because their state stopped being finite."""
        return self._resets + (self.crowd_part.resets if self.crowd_part else 0)

    def styles_numpy(self) -> np.ndarray:
        """(slots, S) the style each character is asked for: a page's choice, and for the
        crowd every style in turn (S = 0 without styles)."""
        n_styles = len(self.cspec.rig.styles)
        which = [min(s.style, n_styles - 1) for s in self.sticks[:self.players]]
        mine = crowd_lib.one_hot(which, n_styles)
        return np.concatenate([mine, crowd_lib.styles(self.crowd, n_styles)])

    def controls_numpy(self):
        """(move, camera, run, strafe, crouch, responsive) numpy arrays, one row a slot
        (the crowd's rows as its thread computes them, here from the crowd's roots of the
        newest frame)."""
        move = np.zeros((self.players, 2), np.float32)
        cam = np.zeros((self.players, 3), np.float32)
        run, strafe, crouch, responsive = (np.zeros(self.players, np.float32) for _ in range(4))
        for i, s in enumerate(self.sticks[:self.players]):
            move[i], cam[i] = s.move, (s.camera[0], 0.0, s.camera[1])
            run[i], strafe[i], crouch[i] = s.run, s.strafe, s.crouch if self.can_crouch else 0.0
            responsive[i] = s.responsive
        mine = (move, cam, run, strafe, crouch, responsive)
        if not self.crowd:
            return mine
        theirs = crowd_lib.controls(self.root[self.players:], self.centre, self.crowd_part.radius, 0)[:6]
        return tuple(np.concatenate([a, b]) for a, b in zip(mine, theirs, strict=True))

    def in_reach(self, out_root) -> np.ndarray:
        """(characters, interactions) whether each character (``out_root`` (n, 3) cm)
        stands in each interaction's zone."""
        if not len(self._zones["radius"]):
            return np.zeros((len(out_root), 0), bool)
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
        ``reach`` (slots, interactions; the crowd is never in reach) and ``reset``
        (slots,) the characters reset."""
        P = self.players
        reach = self.in_reach(self.root[:P])
        for i, s in enumerate(self.sticks[:P]):
            if s.interact:
                self.armed_until[i][reach[i]] = self.time + ARM_SECONDS
        np.logical_not(self.armed_until > self.time, out=self._done)
        mine = (a[:P] for a in self.controls_numpy())
        out, bad = self.program.advance(pack_controls(*mine, self.styles_numpy()[:P], self._done),
                                        self.last_gpos[:P])
        self.stepped_at = time.perf_counter()
        self.armed_until[out["active"] >= 0] = 0.0  # started (or running): armed no longer
        self._resets += int(bad.sum())
        if self.crowd:
            self.crowd_part.players_done(self.frame, self.program.state)
            theirs, their_bad = self.crowd_part.take(self.frame)
            out = _join(out, theirs, P)
            bad = np.concatenate([bad, their_bad])
            reach = np.concatenate([reach, np.zeros((self.crowd, reach.shape[1]), bool)])
        self.last_gpos = np.array(out["gpos"])
        self.root = np.where(bad[:, None], self.starts, out["root_now"])
        self.last = out
        self.time += scene.DT
        self.frame += 1
        out["reach"], out["reset"] = reach, bad
        return out

    def reset(self, slot: int) -> None:
        """Put a player's slot back to its start, with a fresh stick."""
        if not 0 <= slot < self.players:
            raise IndexError(f"slot {slot}: the players' slots are 0 to {self.players - 1}")
        mask = np.zeros(self.players, bool)
        mask[slot] = True
        self.program.reset(mask)
        self.sticks[slot] = Stick()

    def close(self) -> None:
        """Stop the crowd's thread (a world that is no longer stepped)."""
        if self.crowd_part is not None:
            self.crowd_part.close()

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


def _join(players: dict, crowd: dict, n_players: int) -> dict:
    """One frame's outputs of the players and of the crowd, one row a slot (players
    first). The objects are the players' (the crowd does not move them); the deepest
    penetration is the deeper of the two."""
    out = {}
    for k, a in players.items():
        if k == "penetration":
            out[k] = np.maximum(a, crowd[k])
        elif k in OBJECT_OUTPUTS:
            out[k] = a
        else:
            out[k] = np.concatenate([a, crowd[k]])
    return out


def _zones(spec) -> dict:
    n = len(spec.interactions)
    tb = spec.table
    return {"obj": np.asarray(tb["obj"])[:n], "zone": np.asarray(tb["zone"])[:n],
            "radius": np.asarray(tb["radius"])[:n]}
