"""Skeletons, forward kinematics and name-based mirroring.

A :class:`Skeleton` is static topology (numpy / Python values, hashable, safe to close
over or pass as a static argument under ``jit``); poses are jax arrays with joints on
axis -2: ``lrot (..., J, 4)`` local rotations (w, x, y, z), ``lpos (..., J, 3)`` local
translations (the parent-space offset of each joint; the root's is its world position),
``grot``/``gpos`` the same in world space. Joints are in depth-first order, so every
parent index is smaller than its child's (checked in ``Skeleton.__post_init__``).
"""

from __future__ import annotations

import dataclasses
import re

import jax.numpy as jnp
import numpy as np

from pfnn_jax.base.errors import InputError
from pfnn_jax.geometry import quat


@dataclasses.dataclass(frozen=True, eq=False)
class Skeleton:
    """Static skeleton description.

    Attributes:
      names: joint names, length J.
      parents: parent index per joint, -1 for the root, parents[j] < j.
      offsets: (J, 3) rest offsets of each joint in its parent's frame (the root's is
        its rest position), in the units of the data (centimetres for Holden's data).
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "parents", tuple(int(p) for p in self.parents))
        off = np.asarray(self.offsets, dtype=np.float32)
        object.__setattr__(self, "offsets", off)
        j = len(self.names)
        if len(self.parents) != j or off.shape != (j, 3):
            raise InputError(
                f"skeleton: {j} names, {len(self.parents)} parents, offsets {off.shape}; "
                f"expected parents of length {j} and offsets ({j}, 3)"
            )
        if len(set(self.names)) != j:
            dup = sorted({n for n in self.names if self.names.count(n) > 1})
            raise InputError(f"skeleton: duplicate joint names {dup}")
        for i, p in enumerate(self.parents):
            if not (-1 <= p < i) or (p == -1) != (i == 0):
                raise InputError(
                    f"skeleton: joint {i} ({self.names[i]!r}) has parent {p}; joints must be "
                    "depth-first with a single root at index 0 (parent -1)"
                )

    def __hash__(self):
        return hash((self.names, self.parents, self.offsets.tobytes()))

    def __eq__(self, other):
        return (
            isinstance(other, Skeleton)
            and self.names == other.names
            and self.parents == other.parents
            and np.array_equal(self.offsets, other.offsets)
        )

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"joint {name!r} not in skeleton ({len(self.names)} joints)") from None

    def children(self, j: int) -> tuple[int, ...]:
        return tuple(i for i, p in enumerate(self.parents) if p == j)

    def bone_lengths(self) -> np.ndarray:
        """(J,) rest length of the bone from each joint's parent to it (root: 0)."""
        lengths = np.linalg.norm(self.offsets, axis=-1)
        lengths[0] = 0.0
        return lengths

    def rest_pose(self):
        """Identity local rotations (J, 4) and the rest offsets (J, 3) as jax arrays."""
        return quat.identity((self.num_joints,)), jnp.asarray(self.offsets)

    def mirror_map(self) -> np.ndarray:
        """(J,) index of each joint's left/right twin (itself when it has none)."""
        return mirror_map(self.names)


def _depth_levels(parents):
    """Joints grouped by depth: [(indices (n,), their parents (n,)), ...] from depth 1."""
    depth = [0] * len(parents)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    levels = []
    for d in range(1, max(depth, default=0) + 1):
        idx = np.array([j for j in range(len(parents)) if depth[j] == d])
        levels.append((idx, np.array([parents[j] for j in idx])))
    return levels


def fk(lrot, lpos, parents):
    """Forward kinematics: local to global rotations and positions.

    Args:
      lrot: (..., J, 4) local rotations.
      lpos: (..., J, 3) local translations (root: world position).
      parents: length-J sequence of parent indices (static), depth-first.
    Returns:
      grot (..., J, 4), gpos (..., J, 3):
      ``grot[j] = grot[p] * lrot[j]``, ``gpos[j] = gpos[p] + grot[p] * lpos[j]``.
    Joints of equal depth are processed together (one gather and scatter per level),
    which keeps the traced graph small for deep skeletons.
    """
    parents = tuple(int(p) for p in parents)
    grot, gpos = lrot, lpos
    for idx, par in _depth_levels(parents):
        prot = grot[..., par, :]
        gpos = gpos.at[..., idx, :].set(quat.quat_mul_vec(prot, lpos[..., idx, :]) + gpos[..., par, :])
        grot = grot.at[..., idx, :].set(quat.quat_mul(prot, lrot[..., idx, :]))
    return grot, gpos


def fk_positions(lrot, lpos, parents):
    """Global positions only (see :func:`fk`)."""
    return fk(lrot, lpos, parents)[1]


def global_to_local(grot, gpos, parents):
    """Inverse of :func:`fk`: ``lrot[j] = inv(grot[p]) grot[j]``,
    ``lpos[j] = inv(grot[p]) (gpos[j] - gpos[p])``; the root keeps its global values."""
    parents = np.asarray(tuple(int(p) for p in parents))
    p = np.where(parents < 0, 0, parents)
    prot = grot[..., p, :]
    ppos = gpos[..., p, :]
    lrot = quat.quat_inv_mul(prot, grot)
    lpos = quat.quat_inv_mul_vec(prot, gpos - ppos)
    is_root = jnp.asarray(parents < 0)[:, None]
    lrot = jnp.where(is_root, grot, lrot)
    lpos = jnp.where(is_root, gpos, lpos)
    return lrot, lpos


# --- mirroring -------------------------------------------------------------------------

# (left, right) regex pairs, tried in order; the first that matches swaps its side token.
_SIDE_RULES = [
    (r"Left", r"Right"),
    (r"left", r"right"),
    (r"LEFT", r"RIGHT"),
    (r"^L(?=[A-Z_])", r"^R(?=[A-Z_])"),  # LHipJoint, RThumb, L_Foot
    (r"^l(?=[A-Z_])", r"^r(?=[A-Z_])"),  # lFoot, l_foot
    (r"(?<=[_.: ])L$", r"(?<=[_.: ])R$"),  # Foot_L, Foot.L
    (r"(?<=[_.: ])l$", r"(?<=[_.: ])r$"),  # foot_l
    (r"(?<=[_.: ])L(?=[_.: ])", r"(?<=[_.: ])R(?=[_.: ])"),  # Bip01_L_Foot
]


def _swap_side(name: str) -> str | None:
    """Name of the other side's twin, or None when ``name`` carries no side marker."""
    for left, right in _SIDE_RULES:
        for pat, other in ((left, right), (right, left)):
            if re.search(pat, name):
                # the replacement is the other side's literal token
                lit = re.sub(r"\(\?<?[=!][^)]*\)|[\^$]", "", other)
                return re.sub(pat, lit, name, count=1)
    return None


def mirror_map(names) -> np.ndarray:
    """(J,) permutation sending each joint to its left/right twin, found by name.

    Recognises ``Left``/``Right`` anywhere (CMU, Mixamo ``mixamorig:LeftArm``, LAFAN1),
    ``L``/``R`` prefixes before a capital or underscore (``LHipJoint``, ``RThumb``) and
    ``_L``/``.L``/``_l`` suffixes. Joints without a side marker (or whose twin is
    missing) map to themselves. Raises if the map would not be a permutation.
    """
    names = list(names)
    index = {n: i for i, n in enumerate(names)}
    out = np.arange(len(names))
    for i, n in enumerate(names):
        twin = _swap_side(n)
        if twin is not None and twin in index:
            out[i] = index[twin]
    if sorted(out.tolist()) != list(range(len(names))):
        raise InputError(f"mirror map is not a permutation for joint names {names}")
    if not np.array_equal(out[out], np.arange(len(names))):
        raise InputError(f"mirror map is not an involution for joint names {names}")
    return out


def mirror_vectors(v, axis: int = 0):
    """Reflect vectors (..., 3) across the plane normal to ``axis`` (default x = 0). A
    numpy array stays numpy (a sign flip is exact either way; a jnp multiply would
    compile once per shape, once per clip of a database build)."""
    s = np.ones(3, np.float32)
    s[axis] = -1.0
    return v * s if isinstance(v, np.ndarray) else v * jnp.asarray(s)


def mirror_quats(q, axis: int = 0):
    """Conjugate rotations (..., 4) by the reflection across the plane normal to ``axis``.

    For the x = 0 plane, (w, x, y, z) -> (w, x, -y, -z): the rotation axis is reflected
    as a pseudo-vector. A numpy array stays numpy (as :func:`mirror_vectors`).
    """
    s = -np.ones(4, np.float32)
    s[0] = 1.0
    s[1 + axis] = 1.0
    return q * s if isinstance(q, np.ndarray) else q * jnp.asarray(s)


def mirror_pose(lrot, lpos, mirror_index, axis: int = 0):
    """Mirror a local pose (..., J, 4), (..., J, 3) left/right.

    Joints are swapped by ``mirror_index`` (see :func:`mirror_map`) and every local
    rotation and translation is reflected across the plane normal to ``axis``. Because
    reflection commutes with FK, the global pose of the result is the reflected,
    swapped global pose of the input (requires mirror-symmetric rest offsets for the
    swapped local offsets to equal the twin's; translations are swapped with the joints).
    """
    idx = np.asarray(mirror_index)
    return mirror_quats(lrot[..., idx, :], axis), mirror_vectors(lpos[..., idx, :], axis)


# --- Holden's 31-joint CMU skeleton ----------------------------------------------------

CMU31_NAMES = (
    "Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
    "RHipJoint", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
    "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftFingerBase",
    "LeftHandIndex1", "LThumb",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightFingerBase",
    "RightHandIndex1", "RThumb",
)
CMU31_PARENTS = (-1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 9, 0, 11, 12, 13, 14, 15, 13, 17, 18, 19, 20,
                 21, 20, 13, 24, 25, 26, 27, 28, 27)
