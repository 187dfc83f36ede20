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

from pfnn_jax.base.errors import InputError, read_text

GAIT_NAMES8 = ("stand", "walk", "jog", "run", "crouch", "jump", "crawl", "unknown")
GAIT_NAMES6 = ("stand", "walk", "jog", "crouch", "jump", "bump")


@dataclasses.dataclass(frozen=True)
class Footstep:
    start: int  # 0-based frame (file frame - 1 ... see read_footsteps)
    mid: int | None
    excluded: bool


def label_paths(bvh_path) -> dict:
    """The hand-label files beside a clip: ``walk.001.bvh`` -> ``walk.001.phase``,
    ``walk.001.gait``, ``walk.001_footsteps.txt``, ``walk.001_gait.txt`` (only the last
    suffix, ``.bvh``, is dropped: a take name may hold dots)."""
    p = Path(bvh_path)
    stem = str(p.with_suffix(""))
    return {"phase": Path(stem + ".phase"), "gait": Path(stem + ".gait"),
            "footsteps": Path(f"{stem}_footsteps.txt"), "gait_keys": Path(f"{stem}_gait.txt")}


def _loadtxt(path, ncols=None):
    rows = []
    for lineno, line in enumerate(read_text(path, "the label file").splitlines(), 1):
        s = line.strip()
        if not s:
            continue
        try:
            vals = [float(v) for v in s.split()]
        except ValueError:
            raise InputError(f"{path}:{lineno}: non-numeric label {s!r}") from None
        if ncols is not None and len(vals) != ncols:
            raise InputError(f"{path}:{lineno}: {len(vals)} values, expected {ncols}")
        if not np.all(np.isfinite(vals)):
            raise InputError(f"{path}:{lineno}: NaN or infinite label")
        rows.append(vals)
    return np.asarray(rows, np.float64).reshape(len(rows), -1 if rows else (ncols or 0))


def read_phase(path, n_frames):
    p = _loadtxt(path, 1)[:, 0]
    if len(p) != n_frames:
        raise InputError(f"{path}: {len(p)} phase values for a clip of {n_frames} frames")
    return p


def read_gait8(path, n_frames):
    g = _loadtxt(path, 8)
    if len(g) != n_frames:
        raise InputError(f"{path}: {len(g)} gait rows for a clip of {n_frames} frames")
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
    for lineno, line in enumerate(read_text(path, "the label file").splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        excluded = parts[-1].endswith("*")
        nums = [p.rstrip("*") for p in parts[:2]]
        try:
            vals = [int(float(v)) for v in nums if v]
        except (ValueError, OverflowError):
            vals = []
        if not vals:
            raise InputError(f"{path}:{lineno}: bad footstep line {line.strip()!r} (expected "
                             "'first_frame [second_frame] [*]')")
        out.append((vals[0], vals[1] if len(vals) > 1 else None, excluded))
    return out


def read_gait_keys(path):
    """``frame name`` keyframes of a ``_gait.txt`` file -> [(frame, name)]."""
    keys = []
    for lineno, line in enumerate(read_text(path, "the label file").splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) < 2 or parts[1] not in GAIT_NAMES8 or not parts[0].isdigit():
            raise InputError(f"{path}:{lineno}: expected 'frame gait' with gait in {GAIT_NAMES8}")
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


# --- automatic labels (no label files beside the BVH) -------------------------------

MIN_CONTACT = 3  # frames (60 fps): shorter contacts or gaps are flicker
STANDING_CYCLE = 60  # frames: virtual footstep spacing through standing (Holden: about 1 s)
MAX_GAP = 90  # frames without a footstep before virtual ones are inserted
STAND_SPEED, JOG_SPEED = 0.6, 3.0  # cm per 60 fps frame (0.36 and 1.8 m/s)
JUMP_MIN_FLIGHT = 12  # frames with both feet off the ground
JUMP_CLEARANCE = 10.0  # cm above the clip's usual foot height


def _clean(mask, n=MIN_CONTACT):
    """Close short gaps then open short blips of a boolean series (1-D morphology)."""
    from scipy.ndimage import binary_closing, binary_opening

    st = np.ones(n, bool)
    return binary_opening(binary_closing(mask, st), st)


def foot_down_events(contacts):
    """[(frame, foot)] touch-down events, foot 'R' or 'L', from (T, 4) heel/toe contacts
    (left heel, left toe, right heel, right toe), sorted by frame."""
    events = []
    for foot, cols in (("L", (0, 1)), ("R", (2, 3))):
        down = _clean(np.max(contacts[:, cols], axis=1) > 0)
        rise = np.nonzero(down[1:] & ~down[:-1])[0] + 1
        if down[0]:
            rise = np.concatenate([[0], rise])
        events += [(int(f), foot) for f in rise]
    return sorted(events)


def auto_footsteps(contacts):
    """Holden-style footstep lines [(a, b)] in 60 fps frames from foot contacts.

    ``a`` is a right-foot touch-down (phase 0, as in Holden's ``_footsteps.txt`` files,
    checked on his clips) and ``b`` the next left-foot touch-down (phase 0.5). Repeated
    touch-downs of one foot keep the first; gaps longer than 1.5 s (standing) get
    alternating virtual footsteps about 1 s apart, so the phase keeps cycling slowly as
    in Holden's labels, and so does standing of more than 1.5 s after the last
    touch-down or before the first one (a clip of standing only, with both feet down
    throughout, is all virtual footsteps). The last line has ``b = None`` (it only closes
    the last cycle).
    """
    n = len(contacts)
    ev = []
    for f, foot in foot_down_events(contacts):
        if ev and ev[-1][1] == foot:
            continue
        ev.append((f, foot))
    other = {"L": "R", "R": "L"}
    if ev and n - 1 - ev[-1][0] > MAX_GAP:  # standing at the end: steps on to the last frame
        f, side = ev[-1]
        while f + STANDING_CYCLE <= n - 1:
            f, side = f + STANDING_CYCLE, other[side]
            ev.append((f, side))
    if ev and ev[0][0] > MAX_GAP:  # standing at the start: steps back to the first frame
        f, side = ev[0]
        head = []
        while f - STANDING_CYCLE >= 0:
            f, side = f - STANDING_CYCLE, other[side]
            head.append((f, side))
        ev = head[::-1] + ev
    filled = []
    for (f1, s1), (f2, _) in zip(ev[:-1], ev[1:], strict=True):
        filled.append((f1, s1))
        gap = f2 - f1
        if gap > MAX_GAP:
            m = max(1, round(gap / STANDING_CYCLE))
            m += (m % 2 == 0)  # alternation between two different feet needs an odd count
            side = s1
            for k in range(1, m):
                side = other[side]
                filled.append((f1 + round(k * gap / m), side))
    if ev:
        filled.append(ev[-1])
    while filled and filled[0][1] != "R":
        filled.pop(0)
    steps = []
    for k in range(0, len(filled), 2):
        a = filled[k][0]
        b = filled[k + 1][0] if k + 1 < len(filled) else None
        steps.append((a, b))
    return steps


def phase_from_footsteps(steps, n_frames):
    """Phase in cycles: 0 at each ``a``, 0.5 at its ``b``, 1 at the next ``a``, linear
    between; the last cycle's rate continues for one cycle after the last ``a`` (so the
    phase change of the last labelled frame is defined); NaN elsewhere.
    steps [(a, b)] with 0-based frames."""
    phase = np.full(n_frames, np.nan)
    last = None
    for (a, b), (na, _) in zip(steps[:-1], steps[1:], strict=True):
        if b is None or not (a < b < na):
            continue
        t = np.arange(a, min(na, n_frames))
        phase[t] = np.where(t < b, 0.5 * (t - a) / (b - a), 0.5 + 0.5 * (t - b) / (na - b))
        last = (na, na - a)
    if last is not None:
        na, length = last
        t = np.arange(na, min(na + length, n_frames))
        phase[t] = (t - na) / length
    return phase


def auto_gait(speed, head_height, foot_height, smooth=15, moving=None):
    """Six soft gait weights (T, 6) from root speed (cm/frame), head height and lowest
    foot joint height above the ground (cm), with crossfades of ``smooth`` frames.

    stand/walk/jog by speed thresholds (0.6 and 3.0 cm/frame; with ``moving``, a gait
    index, every frame at or above 0.6 gets that gait instead: the clip's own, from its
    file name, :mod:`data_tools.gait_names`), crouch from the head
    height relative to the clip's standing head height (Holden's 80..130 cm ramp scaled
    to a 160 cm head height), jump where both feet stay more than 10 cm above their
    usual ground level for 12+ frames.
    """
    from scipy.ndimage import uniform_filter1d

    t = len(speed)
    s = uniform_filter1d(speed, 31, mode="nearest")
    g = np.zeros((t, 6))
    g[s < STAND_SPEED, 0] = 1.0
    if moving is None:
        g[(s >= STAND_SPEED) & (s < JOG_SPEED), 1] = 1.0
        g[s >= JOG_SPEED, 2] = 1.0
    else:
        g[s >= STAND_SPEED, int(moving)] = 1.0
    standing_head = np.percentile(head_height, 95)
    ratio = head_height / max(standing_head, 1e-6)
    crouch = 1.0 - np.clip((ratio - 0.5) / (0.81 - 0.5), 0.0, 1.0)
    g = g * (1.0 - crouch[:, None])
    g[:, 3] += crouch
    air = _clean(foot_height - np.percentile(foot_height, 5) > JUMP_CLEARANCE, 2)
    jump = np.zeros(t, bool)
    start = None
    for i, a in enumerate(np.append(air, False)):
        if a and start is None:
            start = i
        elif not a and start is not None:
            if i - start >= JUMP_MIN_FLIGHT:
                jump[max(0, start - 5):min(t, i + 5)] = True
            start = None
    g[jump] = 0.0
    g[jump, 4] = 1.0
    g = uniform_filter1d(g, smooth, axis=0, mode="nearest")
    return g / np.maximum(g.sum(1, keepdims=True), 1e-8)
