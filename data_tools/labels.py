"""Phase, gait and footstep labels: Holden's files, and the rules that derive them.

Holden's label files beside ``clip.bvh`` (all at the BVH's frame rate, 120 fps):

* ``clip.phase``: one phase value in cycles [0, 1) per frame, 0 where unlabelled;
* ``clip.gait``: 8 columns per frame (stand, walk, jog, run, crouch, jump, crawl,
  unknown), merged to Holden's 6 gaits as [c0, c1, c2 + c3, c4 + c6, c5, c7];
* ``clip_footsteps.txt``: lines ``a b`` (1-based frames): the phase rises 0 -> 0.5 from
  ``a`` to ``b`` and 0.5 -> 1 from ``b`` to the next line's ``a``; a line ending in ``*``
  excludes its cycle; a line with one number only ends the list;
* ``clip_gait.txt``: keyframes ``frame name`` cross-faded linearly into ``.gait``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

GAIT_NAMES8 = ("stand", "walk", "jog", "run", "crouch", "jump", "crawl", "unknown")
GAIT_NAMES6 = ("stand", "walk", "jog", "crouch", "jump", "bump")


@dataclasses.dataclass(frozen=True)
class Footstep:
    start: int  # 0-based frame (file frame - 1 ... see read_footsteps)
    mid: int | None
    excluded: bool


def label_paths(bvh_path) -> dict:
    p = Path(bvh_path)
    stem = p.with_suffix("")
    return {"phase": stem.with_suffix(".phase"), "gait": stem.with_suffix(".gait"),
            "footsteps": Path(f"{stem}_footsteps.txt"), "gait_keys": Path(f"{stem}_gait.txt")}


def _loadtxt(path, ncols=None):
    rows = []
    for lineno, line in enumerate(Path(path).read_text().splitlines(), 1):
        s = line.strip()
        if not s:
            continue
        try:
            vals = [float(v) for v in s.split()]
        except ValueError:
            raise ValueError(f"{path}:{lineno}: non-numeric label {s!r}") from None
        if ncols is not None and len(vals) != ncols:
            raise ValueError(f"{path}:{lineno}: {len(vals)} values, expected {ncols}")
        if not np.all(np.isfinite(vals)):
            raise ValueError(f"{path}:{lineno}: NaN or infinite label")
        rows.append(vals)
    return np.asarray(rows, np.float64)


def read_phase(path, n_frames):
    p = _loadtxt(path, 1)[:, 0]
    if len(p) != n_frames:
        raise ValueError(f"{path}: {len(p)} phase values for a clip of {n_frames} frames")
    return p


def read_gait8(path, n_frames):
    g = _loadtxt(path, 8)
    if len(g) != n_frames:
        raise ValueError(f"{path}: {len(g)} gait rows for a clip of {n_frames} frames")
    return g


def merge_gait(g8):
    """Holden's 8 -> 6 gait merge: [stand, walk, jog + run, crouch + crawl, jump, unknown]."""
    return np.stack([g8[:, 0], g8[:, 1], g8[:, 2] + g8[:, 3], g8[:, 4] + g8[:, 6], g8[:, 5],
                     g8[:, 7]], axis=1)


def read_footsteps(path):
    """Footstep lines as (a, b, excluded) in the file's (1-based, native-rate) frames.

    The list stops at the first line without two numbers (Holden's ``len(next) < 2``).
    """
    out = []
    for lineno, line in enumerate(Path(path).read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        excluded = parts[-1].endswith("*")
        nums = [p.rstrip("*") for p in parts[:2]]
        try:
            vals = [int(float(v)) for v in nums if v]
        except ValueError:
            raise ValueError(f"{path}:{lineno}: bad footstep line {line.strip()!r}") from None
        out.append((vals[0], vals[1] if len(vals) > 1 else None, excluded))
    return out


def read_gait_keys(path):
    """``frame name`` keyframes of a ``_gait.txt`` file -> [(frame, name)]."""
    keys = []
    for lineno, line in enumerate(Path(path).read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) < 2 or parts[1] not in GAIT_NAMES8 or not parts[0].isdigit():
            raise ValueError(f"{path}:{lineno}: expected 'frame gait' with gait in {GAIT_NAMES8}")
        keys.append((int(parts[0]), parts[1]))
    return keys


def gait_from_keys(keys, n_frames):
    """Linear cross-fade between successive keyframe labels (8 columns), 1-based frames."""
    g = np.zeros((n_frames, 8))
    if not keys:
        return g
    frames = np.array([k for k, _ in keys]) - 1
    cols = [GAIT_NAMES8.index(n) for _, n in keys]
    t = np.arange(n_frames)
    for i in range(len(keys)):
        onehot = np.zeros(8)
        onehot[cols[i]] = 1.0
        if i + 1 < len(keys):
            a, b = frames[i], frames[i + 1]
            w = np.clip((t - a) / max(b - a - 1, 1), 0, 1)[:, None]
            seg = (t >= a) & (t < b)
            nxt = np.zeros(8)
            nxt[cols[i + 1]] = 1.0
            g[seg] = ((1 - w) * onehot + w * nxt)[seg]
        else:
            g[t >= frames[i]] = onehot
    g[t < frames[0]] = np.eye(8)[cols[0]]
    return g


def holden_clip_type(name: str) -> str:
    """Holden's terrain type of a clip by name (flat, jumpy, beam or rocky)."""
    n = Path(name).stem.replace("_mirror", "")
    if n.startswith("LocomotionFlat12_000"):
        return "jumpy"
    if n.startswith(("NewCaptures01", "NewCaptures02")):
        return "flat"
    if n.startswith(("NewCaptures03_000", "NewCaptures03_001", "NewCaptures03_002",
                     "NewCaptures04_000")):
        return "jumpy"
    if n.startswith("WalkingUpSteps06_000"):
        return "beam"
    if n.startswith(("WalkingUpSteps09", "WalkingUpSteps10", "WalkingUpSteps11")):
        return "flat"
    if "Flat" in n:
        return "flat"
    return "rocky"
