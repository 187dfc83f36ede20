"""The Rig: one skeleton with the roles and proportions the features and the runtime need.

A :class:`Rig` is static (hashable tuples), carried in the controller's and the scene's
spec, saved beside a database (``rig.json``) and an export, and read back by
:func:`pfnn_jax.io.export.load_network`. Nothing outside a rig's own definition names a
joint, counts joints or indexes one: the database builder, the controller, the foot IK,
the scene's IK rigs and collision body, the metrics, the viewer and the BVH writer all
ask the rig.

Roles (joint indices): ``hips`` (the trajectory root, joint 0), per side ``legs``
(up-leg, knee, heel, toe) and ``arms`` (upper arm, elbow, wrist), ``spine`` (the path
from the hips' child to the head: the FABRIK chain of a head target), ``chest`` (where
the arms hang), ``head``; the facing joints are the upper arms and up-legs; the contact
order is (left heel, left toe, right heel, right toe).

Proportions, measured from the clips by :func:`data_tools.rig_measure.measure`
(``data_tools.build_database`` does it) or, for Holden's CMU rig, his runtime constants:
the in-contact heel and toe heights (``heel_stance``/``toe_stance``, cm above the
ground), the foot length, the hips height, the data's walk and jog speeds (cm per 60 fps
frame; the stick's run button goes from one to the other, Holden's 2.5 + 5 run), the
source clips' frame rate, and ``frames``: per joint, the root-space rotation of the
data's mean pose (additive clip layers written in the character frame are turned into
each joint's own frame with it; identity for rigs whose rest frames are the character
frame, like Holden's CMU).

Styles: a network trained with styles (``build_database --style-pattern``) carries their
names in ``styles``, the order of the style weights at the end of X (the layout's style
block), and in ``style_speeds`` each style's (walk, jog) speed measured from its rows:
the stick's speeds while that style is asked for. A rig without styles is Holden's layout.

Learned phase channels: a database whose X and Y carry the phase manifold of a Periodic
Autoencoder's ``phase_channels`` channels (``experiments.train_phase --manifold``), and a
network trained on it, have the layout's manifold blocks (:mod:`pfnn_jax.body.layout`);
the controller carries the manifold from frame to frame. 0: none, Holden's layout.

Units: centimetres, per 60 fps frame; quaternions (w, x, y, z); Y up, facing +Z.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from pfnn_jax.base.errors import InputError, read_json
from pfnn_jax.body.layout import Layout

SIDES = ("left", "right")
EFFECTORS = ("left_hand", "right_hand", "left_foot", "right_foot", "hips", "head")
# collision body of the scene: (role, radius cm at Holden's 93 cm hips height)
BODY_ROLES = (("hips", 16.0), ("chest", 16.0), ("head", 11.0), ("left_knee", 7.0), ("right_knee", 7.0))
REFERENCE_HIP_HEIGHT = 93.0  # cm, Holden's data (the body radii above are for it)
PROPORTIONS = ("heel_stance", "toe_stance", "foot_length", "hip_height", "walk_speed", "jog_speed",
               "source_fps")  # the measured scalar fields of a Rig


class RigError(InputError):
    """A rig that does not fit: the message names the file or field."""


def _path(parents, a, b):
    """Joint indices from a (exclusive) down to b (inclusive); RigError if b is not below a."""
    out, j = [], b
    while j != a:
        if j < 0:
            raise RigError(f"joint {b} is not below joint {a}")
        out.append(j)
        j = parents[j]
    return tuple(reversed(out))


def _children(parents, j):
    return [c for c, p in enumerate(parents) if p == j]


@dataclasses.dataclass(frozen=True)
class Rig:
    """Static skeleton + roles + measured proportions (see the module docstring)."""

    name: str
    names: tuple[str, ...]
    parents: tuple[int, ...]
    legs: tuple[tuple[int, int, int, int], tuple[int, int, int, int]]  # up-leg, knee, heel, toe
    arms: tuple[tuple[int, int, int], tuple[int, int, int]]  # upper arm, elbow, wrist
    spine: tuple[int, ...]  # hips' child .. head
    chest: int
    joint_weights: tuple[float, ...]  # Holden's input joint weights (1e-10 masks a joint)
    heel_stance: float = 8.0
    toe_stance: float = 4.0
    foot_length: float = 15.0
    hip_height: float = 93.0
    walk_speed: float = 2.5  # cm per 60 fps frame: the stick at full tilt
    jog_speed: float = 7.5  # ... with the run button held
    source_fps: float = 60.0
    frames: tuple[tuple[float, float, float, float], ...] | None = None
    styles: tuple[str, ...] = ()  # the style block of X, in order (none: Holden's layout)
    style_speeds: tuple[tuple[float, float], ...] | None = None  # (walk, jog) per style
    phase_channels: int = 0  # learned phase channels in X / Y (the layout's manifold blocks)

    def __post_init__(self):
        from pfnn_jax.body.skeleton import Skeleton

        j = len(self.names)
        if len(self.joint_weights) != j:
            raise RigError(f"rig {self.name!r}: {j} names, {len(self.joint_weights)} joint weights")
        try:  # names unique, parents depth-first with one root: the Skeleton's own checks
            Skeleton(self.names, self.parents, np.zeros((j, 3)) if len(self.parents) == j else np.zeros(0))
        except ValueError as e:
            raise RigError(f"rig {self.name!r}: {e}") from None
        idx = [*sum(self.legs, ()), *sum(self.arms, ()), *self.spine, self.chest]
        if any(not (0 <= k < j) for k in idx):
            raise RigError(f"rig {self.name!r}: a role names a joint index outside 0..{j - 1}")
        if self.frames is not None and len(self.frames) != j:
            raise RigError(f"rig {self.name!r}: {len(self.frames)} joint frames for {j} joints")
        for f in PROPORTIONS:
            v = getattr(self, f)
            if not (np.isfinite(v) and (v >= 0 if f.endswith("stance") else v > 0)):
                raise RigError(f"rig {self.name!r}: {f} must be a finite positive number, got {v!r}")
        named = all(isinstance(n, str) and n for n in self.styles)
        if len(set(self.styles)) != len(self.styles) or not named:
            raise RigError(f"rig {self.name!r}: styles must be distinct non-empty names, got {self.styles!r}")
        if isinstance(self.phase_channels, bool) or not isinstance(self.phase_channels, int) \
                or self.phase_channels < 0:
            raise RigError(f"rig {self.name!r}: phase_channels must be a non-negative integer, "
                           f"got {self.phase_channels!r}")
        if self.style_speeds is not None:
            ok = len(self.style_speeds) == len(self.styles) and all(
                len(v) == 2 and all(np.isfinite(x) and x > 0 for x in v) for v in self.style_speeds)
            if not ok:
                raise RigError(f"rig {self.name!r}: style_speeds must be one (walk, jog) pair of "
                               f"positive speeds per style ({len(self.styles)}), got {self.style_speeds!r}")

    # --- roles -----------------------------------------------------------------------
    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def layout(self) -> Layout:
        return Layout(self.n_joints, len(self.styles), self.phase_channels)

    def style_index(self, name: str, where: str = "style") -> int:
        """The column of style ``name`` in the style block; RigError listing the styles."""
        if name not in self.styles:
            have = ", ".join(self.styles) if self.styles else "none: it was trained without styles"
            raise RigError(f"{where}: rig {self.name!r} has no style {name!r} (styles: {have})")
        return self.styles.index(name)

    def speeds_of_styles(self) -> np.ndarray:
        """(S, 2) walk and jog speed of each style (the rig's own where not measured)."""
        if self.style_speeds is not None:
            return np.asarray(self.style_speeds, np.float32).reshape(len(self.styles), 2)
        return np.tile(np.float32([self.walk_speed, self.jog_speed]), (len(self.styles), 1))

    @property
    def hips(self) -> int:
        return 0

    @property
    def head(self) -> int:
        return self.spine[-1]

    @property
    def contact_joints(self) -> tuple[int, int, int, int]:
        """(left heel, left toe, right heel, right toe): the order of Y's 4 contacts."""
        (_, _, lh, lt), (_, _, rh, rt) = self.legs
        return (lh, lt, rh, rt)

    @property
    def facing_joints(self) -> tuple[int, int, int, int]:
        """(left upper arm, right upper arm, left up-leg, right up-leg)."""
        return (self.arms[0][0], self.arms[1][0], self.legs[0][0], self.legs[1][0])

    @property
    def contact_stance(self) -> tuple[float, float, float, float]:
        return (self.heel_stance, self.toe_stance, self.heel_stance, self.toe_stance)

    def roles(self) -> dict[str, int]:
        """Every named role -> joint index."""
        r = {"hips": 0, "chest": self.chest, "head": self.head}
        for s, side in enumerate(SIDES):
            up, knee, heel, toe = self.legs[s]
            sh, el, wr = self.arms[s]
            r.update(
                {
                    f"{side}_up_leg": up,
                    f"{side}_knee": knee,
                    f"{side}_heel": heel,
                    f"{side}_foot": heel,
                    f"{side}_toe": toe,
                    f"{side}_shoulder": sh,
                    f"{side}_elbow": el,
                    f"{side}_wrist": wr,
                    f"{side}_hand": wr,
                }
            )
        r["spine_base"] = self.spine[0]
        return r

    def joint(self, name: str, where: str = "rig") -> int:
        """A joint by role (``left_hand``) or by joint name; RigError naming both lists."""
        roles = self.roles()
        if name in roles:
            return roles[name]
        if name in self.names:
            return self.names.index(name)
        raise RigError(
            f"{where}: rig {self.name!r} has no joint or role {name!r} "
            f"(roles: {sorted(roles)}; joints: {list(self.names)})"
        )

    def body_spheres(self) -> tuple[tuple[int, float], ...]:
        """The scene's collision body: (joint, radius cm), radii scaled to this rig's height."""
        s = self.hip_height / REFERENCE_HIP_HEIGHT
        roles = self.roles()
        return tuple((roles[r], rad * s) for r, rad in BODY_ROLES)

    def descendants(self, j: int) -> tuple[int, ...]:
        out, frontier = [], [j]
        while frontier:
            k = frontier.pop()
            kids = _children(self.parents, k)
            out += kids
            frontier += kids
        return tuple(sorted(out))

    def joint_frames(self) -> np.ndarray:
        """(J, 4) per-joint root-space frame rotations (identity when not measured)."""
        if self.frames is None:
            q = np.zeros((self.n_joints, 4), np.float32)
            q[:, 0] = 1.0
            return q
        return np.asarray(self.frames, np.float32)

    def replace(self, **kw) -> Rig:
        return dataclasses.replace(self, **kw)

    def check_dims(self, x_dim: int, y_dim: int, where: str) -> None:
        lay = self.layout
        if (x_dim, y_dim) != (lay.x_dim, lay.y_dim):
            raise RigError(
                f"{where}: rig {self.name!r} ({self.n_joints} joints, {len(self.styles)} styles"
                + (f", {self.phase_channels} phase channels" if self.phase_channels else "") + ") "
                f"needs X {lay.x_dim} / "
                f"Y {lay.y_dim}, but the network has X {x_dim} / Y {y_dim}"
            )

    # --- files -----------------------------------------------------------------------
    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["format"] = "pfnn-jax rig v1"
        d["roles"] = {k: self.names[v] for k, v in self.roles().items()}  # for people to read
        return d

    @staticmethod
    def from_json(d: dict, where: str = "rig.json") -> Rig:
        if not isinstance(d, dict) or d.get("format") != "pfnn-jax rig v1":
            raise RigError(f'{where}: not a pfnn-jax rig (expected "format": "pfnn-jax rig v1")')
        fields = {f.name for f in dataclasses.fields(Rig)}
        kw = {k: v for k, v in d.items() if k in fields}
        missing = sorted(
            fields
            - set(kw)
            - {f.name for f in dataclasses.fields(Rig) if f.default is not dataclasses.MISSING}
        )
        if missing:
            raise RigError(f"{where}: missing field(s) {missing}")
        try:
            kw["names"] = tuple(str(n) for n in kw["names"])
            kw["parents"] = tuple(int(p) for p in kw["parents"])
            kw["legs"] = tuple(tuple(int(x) for x in leg) for leg in kw["legs"])
            kw["arms"] = tuple(tuple(int(x) for x in arm) for arm in kw["arms"])
            kw["spine"] = tuple(int(x) for x in kw["spine"])
            kw["chest"] = int(kw["chest"])
            kw["joint_weights"] = tuple(float(w) for w in kw["joint_weights"])
            if kw.get("frames") is not None:
                kw["frames"] = tuple(tuple(float(x) for x in q) for q in kw["frames"])
            if "styles" in kw:
                if not isinstance(kw["styles"], list):
                    raise RigError(f"{where}: 'styles' must be a list of names")
                kw["styles"] = tuple(str(n) for n in kw["styles"])
            if "phase_channels" in kw:
                v = kw["phase_channels"]
                if isinstance(v, bool) or not isinstance(v, int):
                    raise RigError(f"{where}: 'phase_channels' must be a whole number, got {v!r}")
            if kw.get("style_speeds") is not None:
                kw["style_speeds"] = tuple(tuple(float(x) for x in v) for v in kw["style_speeds"])
            for f in PROPORTIONS:
                if f in kw:
                    kw[f] = float(kw[f])
            if len(kw["legs"]) != 2 or any(len(x) != 4 for x in kw["legs"]):
                raise RigError(f"{where}: 'legs' must be two [up_leg, knee, heel, toe] lists")
            if len(kw["arms"]) != 2 or any(len(x) != 3 for x in kw["arms"]):
                raise RigError(f"{where}: 'arms' must be two [upper_arm, elbow, wrist] lists")
        except (TypeError, ValueError, KeyError) as e:
            if isinstance(e, RigError):
                raise
            raise RigError(f"{where}: malformed rig field: {e}") from None
        return Rig(**kw)

    def save(self, path) -> Path:
        from pfnn_jax.base.atomic import write_text

        return write_text(Path(path), json.dumps(self.to_json(), indent=1))

    @staticmethod
    def load(path) -> Rig:
        return Rig.from_json(read_json(path, "the rig", RigError), str(path))


def from_roles(
    name, names, parents, *, hips, shoulders, up_legs, feet, head, joint_weights=None, **proportions
) -> Rig:
    """A Rig from joint NAMES of its roles (a profile's view): ``shoulders`` and
    ``up_legs`` (left, right), ``feet`` ((left heel, left toe), (right heel, right toe)).
    Knees are the heels' parents, elbows and wrists the first joints below the upper arms,
    the chest the lowest common ancestor of both upper arms. ``hips`` must be joint 0."""
    names = tuple(names)
    parents = tuple(int(p) for p in parents)
    where = f"rig {name!r}"

    def ix(n):
        if n not in names:
            raise RigError(f"{where}: joint {n!r} not in the skeleton ({list(names)})")
        return names.index(n)

    if ix(hips) != 0:
        raise RigError(
            f"{where}: the hips {hips!r} must be the root (joint 0); "
            "fold the joints above them away first (data_tools.database.reroot)"
        )
    legs, arms = [], []
    for s in range(2):
        up, heel, toe = ix(up_legs[s]), ix(feet[s][0]), ix(feet[s][1])
        knee = parents[heel]
        if knee <= 0 or up not in (parents[knee], *(_path(parents, 0, knee))):
            raise RigError(
                f"{where}: the {SIDES[s]} heel {feet[s][0]!r} does not hang from "
                f"the up-leg {up_legs[s]!r} through a knee"
            )
        if parents[knee] != up:  # a leg with extra joints: the IK's hip is the knee's parent
            up = parents[knee]
        if toe not in _path(parents, heel, toe):
            raise RigError(f"{where}: the {SIDES[s]} toe {feet[s][1]!r} is not below the heel")
        legs.append((up, knee, heel, toe))
        sh = ix(shoulders[s])
        kids = _children(parents, sh)
        if not kids or not _children(parents, kids[0]):
            raise RigError(
                f"{where}: the {SIDES[s]} upper arm {shoulders[s]!r} needs an elbow and a wrist below it"
            )
        el = kids[0]
        arms.append((sh, el, _children(parents, el)[0]))
    spine = _path(parents, 0, ix(head))
    a = set(_path(parents, 0, arms[0][0]))
    common = [j for j in _path(parents, 0, arms[1][0]) if j in a]
    chest = common[-1] if common else spine[0]
    w = dict(joint_weights or {})
    return Rig(
        name=name,
        names=names,
        parents=parents,
        legs=tuple(legs),
        arms=tuple(arms),
        spine=spine,
        chest=chest,
        joint_weights=tuple(float(w.get(n, 1.0)) for n in names),
        **proportions,
    )


# --- Holden's CMU rig -------------------------------------------------------------------

HOLDEN_MASKED = (
    "LHipJoint",
    "RHipJoint",
    "LowerBack",
    "Neck",
    "LeftShoulder",
    "LeftFingerBase",
    "LeftHandIndex1",
    "LThumb",
    "RightShoulder",
    "RightFingerBase",
    "RightHandIndex1",
    "RThumb",
)


def cmu31() -> Rig:
    """Holden's 31-joint CMU rig with his runtime constants (stance heights 8 / 4 cm
    measured from his data, walk 2.5 and jog 7.5 cm/frame: ``2.5 + 5 run``)."""
    from pfnn_jax.body.skeleton import CMU31_NAMES, CMU31_PARENTS

    return from_roles(
        "cmu31",
        CMU31_NAMES,
        CMU31_PARENTS,
        hips="Hips",
        shoulders=("LeftArm", "RightArm"),
        up_legs=("LeftUpLeg", "RightUpLeg"),
        feet=(("LeftFoot", "LeftToeBase"), ("RightFoot", "RightToeBase")),
        head="Head",
        joint_weights={n: 1e-10 for n in HOLDEN_MASKED},
        source_fps=120.0,
    )


CMU31 = cmu31()
