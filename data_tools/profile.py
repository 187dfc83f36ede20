"""Skeleton profiles: which joints mean what for PFNN features.

A profile names the hips (trajectory root), the two shoulders and two up-legs that
define the facing direction, the heel and toe joint of each foot (contacts), the head
(crouch detection), per-joint input weights (Holden masks 12 joints with 1e-10), the
unit scale that turns file units into centimetres, and the up axis of the file.

Profile file format (JSON; every key optional except the joint names)::

    {
      "name": "my-rig",
      "hips": "Hips",
      "shoulders": ["LeftArm", "RightArm"],      # left, right
      "up_legs": ["LeftUpLeg", "RightUpLeg"],    # left, right
      "feet": {"left": ["LeftFoot", "LeftToeBase"], "right": ["RightFoot", "RightToeBase"]},
      "head": "Head",
      "scale": 5.6444,                           # file units -> centimetres
      "up_axis": "y",                            # y or z (z-up files are rotated to y-up)
      "joint_weights": {"LHipJoint": 1e-10},     # default 1 for joints not listed
      "contact_speed": 0.1414                    # cm per 60 fps frame (Holden: sqrt(0.02))
    }

Built-in profiles are detected from joint names (:func:`detect_profile`); a profile
file given to the command line overrides detection. Unknown keys are rejected.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from pfnn_jax.base.errors import InputError, read_json
from pfnn_jax.body.rig import HOLDEN_MASKED


@dataclasses.dataclass(frozen=True)
class Profile:
    name: str
    hips: str
    shoulders: tuple[str, str]
    up_legs: tuple[str, str]
    feet_left: tuple[str, str]  # heel, toe
    feet_right: tuple[str, str]
    head: str
    scale: float = 1.0
    up_axis: str = "y"
    joint_weights: tuple[tuple[str, float], ...] = ()
    contact_speed: float = 0.02 ** 0.5  # cm per 60 fps frame: a slower heel/toe is in contact

    def weights_for(self, names) -> list[float]:
        w = dict(self.joint_weights)
        return [float(w.get(n, 1.0)) for n in names]

    def required_joints(self) -> list[str]:
        return [self.hips, *self.shoulders, *self.up_legs, *self.feet_left, *self.feet_right,
                self.head]

    def indices(self, names) -> dict:
        """Joint indices of the profile's roles in ``names``; KeyError names what is missing."""
        names = list(names)
        missing = [j for j in self.required_joints() if j not in names]
        if missing:
            raise KeyError(f"profile {self.name!r}: joints {missing} not in the skeleton "
                           f"({len(names)} joints: {names[:8]}...)")
        ix = names.index
        return {"hips": ix(self.hips), "shoulders": [ix(j) for j in self.shoulders],
                "up_legs": [ix(j) for j in self.up_legs],
                "feet": [ix(self.feet_left[0]), ix(self.feet_left[1]), ix(self.feet_right[0]),
                         ix(self.feet_right[1])],
                "head": ix(self.head)}

    def to_rig(self, names, parents, **proportions):
        """The :class:`pfnn_jax.body.rig.Rig` of this profile on a (rerooted) skeleton."""
        from pfnn_jax.body import rig

        return rig.from_roles(self.name, names, parents, hips=self.hips, shoulders=self.shoulders,
                              up_legs=self.up_legs, feet=(self.feet_left, self.feet_right),
                              head=self.head, joint_weights=dict(self.joint_weights), **proportions)

    def to_json(self) -> dict:
        return {"name": self.name, "hips": self.hips, "shoulders": list(self.shoulders),
                "up_legs": list(self.up_legs),
                "feet": {"left": list(self.feet_left), "right": list(self.feet_right)},
                "head": self.head, "scale": self.scale, "up_axis": self.up_axis,
                "joint_weights": dict(self.joint_weights), "contact_speed": self.contact_speed}


CMU_HOLDEN = Profile(
    name="cmu-holden", hips="Hips", shoulders=("LeftArm", "RightArm"),
    up_legs=("LeftUpLeg", "RightUpLeg"), feet_left=("LeftFoot", "LeftToeBase"),
    feet_right=("RightFoot", "RightToeBase"), head="Head", scale=5.6444,
    joint_weights=tuple((n, 1e-10) for n in HOLDEN_MASKED))

CMU_3DSMAX = Profile(
    name="cmu-3dsmax", hips="Hips", shoulders=("LeftShoulder", "RightShoulder"),
    up_legs=("LeftHip", "RightHip"), feet_left=("LeftAnkle", "LeftToe"),
    feet_right=("RightAnkle", "RightToe"), head="Head", scale=5.6444)

MIXAMO = Profile(
    name="mixamo", hips="mixamorig:Hips", shoulders=("mixamorig:LeftArm", "mixamorig:RightArm"),
    up_legs=("mixamorig:LeftUpLeg", "mixamorig:RightUpLeg"),
    feet_left=("mixamorig:LeftFoot", "mixamorig:LeftToeBase"),
    feet_right=("mixamorig:RightFoot", "mixamorig:RightToeBase"), head="mixamorig:Head",
    scale=1.0)

BANDAI = Profile(
    name="bandai", hips="Hips", shoulders=("UpperArm_L", "UpperArm_R"),
    up_legs=("UpperLeg_L", "UpperLeg_R"), feet_left=("Foot_L", "Toes_L"),
    feet_right=("Foot_R", "Toes_R"), head="Head", scale=1.0, contact_speed=0.4)
# Bandai's contact speed: its running feet never slow below 0.15 cm/frame (30 fps capture
# upsampled to 60), so Holden's 0.14 finds no running stance at all; at 0.4 the run clips
# get 5-13% stance frames per joint and walks 40-48% (Holden's 0.14: 26-43%).

LAFAN1 = Profile(
    name="lafan1", hips="Hips", shoulders=("LeftArm", "RightArm"),
    up_legs=("LeftUpLeg", "RightUpLeg"), feet_left=("LeftFoot", "LeftToe"),
    feet_right=("RightFoot", "RightToe"), head="Head", scale=1.0)

BUILTIN = (CMU_HOLDEN, CMU_3DSMAX, MIXAMO, BANDAI, LAFAN1)


def detect_profile(names) -> Profile:
    """The first built-in profile whose joints are all present in ``names``."""
    names = set(names)
    for p in BUILTIN:
        if all(j in names for j in p.required_joints()):
            return p
    raise KeyError(f"no built-in profile matches these joint names (tried "
                   f"{[p.name for p in BUILTIN]}); write a profile file (see data_tools/profile.py)")


_KEYS = {"name", "hips", "shoulders", "up_legs", "feet", "head", "scale", "up_axis",
         "joint_weights", "contact_speed"}


def load_profile(path) -> Profile:
    """Read a JSON profile file; unknown keys and bad values are errors naming the field."""
    path = Path(path)
    d = read_json(path, "profile")
    if not isinstance(d, dict):
        raise InputError(f"{path}: a profile is a JSON object")
    unknown = sorted(set(d) - _KEYS)
    if unknown:
        raise InputError(f"{path}: unknown profile key(s) {unknown}; allowed {sorted(_KEYS)}")

    def pair(key):
        v = d.get(key)
        if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, str) for x in v)):
            raise InputError(f"{path}: '{key}' must be [left, right] joint names, got {v!r}")
        return tuple(v)

    feet = d.get("feet")
    if not (isinstance(feet, dict) and set(feet) == {"left", "right"}):
        raise InputError(f"{path}: 'feet' must be {{\"left\": [heel, toe], \"right\": [heel, toe]}}")
    for k in ("hips", "head"):
        if not isinstance(d.get(k), str):
            raise InputError(f"{path}: '{k}' must be a joint name")
    scale = d.get("scale", 1.0)
    if not (isinstance(scale, (int, float)) and not isinstance(scale, bool) and 0 < scale < 1e6):
        raise InputError(f"{path}: 'scale' must be a positive number, got {scale!r}")
    up = d.get("up_axis", "y")
    if up not in ("y", "z"):
        raise InputError(f"{path}: 'up_axis' must be 'y' or 'z', got {up!r}")
    jw = d.get("joint_weights", {})
    if not isinstance(jw, dict) or not all(isinstance(v, (int, float)) and 0 <= v < 1e6 for v in jw.values()):
        raise InputError(f"{path}: 'joint_weights' must map joint names to non-negative numbers")
    cs = d.get("contact_speed", 0.02 ** 0.5)
    if not (isinstance(cs, (int, float)) and 0 < cs < 1e3):
        raise InputError(f"{path}: 'contact_speed' must be a positive number of cm per 60 fps frame, "
                         f"got {cs!r}")
    d2 = {"feet": {"left": feet["left"], "right": feet["right"]}}
    for side in ("left", "right"):
        v = d2["feet"][side]
        if not (isinstance(v, list) and len(v) == 2):
            raise InputError(f"{path}: feet.{side} must be [heel, toe]")
    return Profile(name=d.get("name", path.stem), hips=d["hips"], shoulders=pair("shoulders"),
                   up_legs=pair("up_legs"), feet_left=tuple(feet["left"]),
                   feet_right=tuple(feet["right"]), head=d["head"], scale=float(scale),
                   up_axis=up, joint_weights=tuple(sorted((k, float(v)) for k, v in jw.items())),
                   contact_speed=float(cs))
