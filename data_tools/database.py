"""Clips to a PFNN database in Holden's layout (``generate_database.py``).

Per clip: read the BVH (scale and up axis from the profile), resample to 60 fps, trim
teleports and frozen head/tail frames, read Holden's labels (or fail clearly), compute
the per-frame features, then for every retained locomotion cycle (footstep line to the
next) align heights and append its rows, with the cycle's phase forced to run exactly
from 0.0 to 1.0. The normalisation follows Holden's ``train_pfnn.py`` (block means of the
per-dimension std, joint weights / 0.1 on the input joint blocks).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from data_tools import features, labels
from data_tools.profile import Profile, detect_profile
from pfnn_jax.base.errors import InputError
from pfnn_jax.body.layout import Layout
from pfnn_jax.body.skeleton import mirror_map, mirror_pose
from pfnn_jax.geometry import quat
from pfnn_jax.io import bvh

TELEPORT_CM = 30.0  # hips displacement per 60 fps frame (18 m/s) that counts as a teleport
FROZEN_CM = 1e-3  # max joint motion per frame of a frozen (placeholder) frame
FROZEN_MIN = 10  # frozen runs at least this long at the head or tail are trimmed
HIP_HEIGHT_RANGE = (40.0, 200.0)  # cm: plausible mean hips height after scaling
EXTEND_MODES = ("off", "short", "all")
EXTEND_STYLES = ("velocity", "rest", "both")


class ClipError(InputError):
    """A clip that cannot be built; the message names the file."""


@dataclasses.dataclass
class ClipResult:
    path: str
    X: np.ndarray
    Y: np.ndarray
    P: np.ndarray
    report: dict
    E: np.ndarray | None = None  # (N,) bool: the row's cycle has windows reaching past the clip
    F: np.ndarray | None = None  # (N,) int32: the row's frame of the clip at 60 fps


def _up_axis_fix(clip: bvh.BvhClip, up_axis: str) -> bvh.BvhClip:
    if up_axis == "y":
        return clip
    # z-up -> y-up: rotate by -90 degrees about x, (x, y, z) -> (x, z, -y)
    q = np.asarray(quat.quat_from_axis_angle(np.array([1.0, 0.0, 0.0], np.float32), -np.pi / 2))
    lrot = clip.lrot.copy()
    lpos = clip.lpos.copy()
    lrot[:, 0] = np.asarray(quat.quat_mul(q, lrot[:, 0]))
    lpos[:, 0] = np.asarray(quat.quat_mul_vec(q, lpos[:, 0]))
    return clip.replace(lrot=lrot, lpos=lpos)


def find_valid_range(gpos, hips):
    """(start, stop, notes): the longest run of frames without teleports, with frozen head
    and tail frames removed."""
    t = gpos.shape[0]
    notes = []
    step = np.linalg.norm(gpos[1:, hips] - gpos[:-1, hips], axis=-1)
    cuts = np.nonzero(step > TELEPORT_CM)[0]
    bounds = [0, *(cuts + 1).tolist(), t]
    segs = [(bounds[k], bounds[k + 1]) for k in range(len(bounds) - 1)]
    start, stop = max(segs, key=lambda s: s[1] - s[0])
    for c in cuts:
        notes.append(f"teleport of {step[c]:.0f} cm between frames {c} and {c + 1} (60 fps)")
    motion = np.max(np.linalg.norm(gpos[1:] - gpos[:-1], axis=-1), axis=-1)  # (T-1,)
    frozen = motion < FROZEN_CM
    tail = 0
    while stop - 1 - tail - 1 >= start and frozen[stop - 2 - tail]:
        tail += 1
    if tail + 1 >= FROZEN_MIN:
        notes.append(f"frozen tail of {tail + 1} frames trimmed")
        stop -= tail + 1
    head = 0
    while start + head < stop - 1 and frozen[start + head]:
        head += 1
    if head + 1 >= FROZEN_MIN:
        notes.append(f"frozen head of {head + 1} frames trimmed")
        start += head + 1
    return start, stop, notes


def reroot(clip: bvh.BvhClip, hips: str) -> bvh.BvhClip:
    """The clip with the joints above ``hips`` folded away: the hips' global transform
    becomes its local one (Bandai's static ``joint_Root`` at the world origin would
    otherwise enter Holden's root-relative features as a joint metres away, its
    position growing with the distance walked). ClipError if a joint is neither above
    nor below the hips."""
    names = list(clip.names)
    h = names.index(hips)
    if h == 0:
        return clip
    parents = clip.parents
    above, j = set(), parents[h]
    while j >= 0:
        above.add(j)
        j = parents[j]
    below = [h] + [k for k in range(h + 1, len(names)) if _is_below(parents, k, h)]
    stray = sorted(set(range(len(names))) - above - set(below))
    if stray:
        raise ClipError(f"{clip.path}: joints {[names[k] for k in stray]} hang neither above nor below "
                        f"the hips {hips!r}; the PFNN needs the hips as the root")
    grot, gpos = features.global_pose(clip.lrot, clip.lpos, clip.parents)
    remap = {old: new for new, old in enumerate(below)}
    lrot = clip.lrot[:, below].copy()
    lpos = clip.lpos[:, below].copy()
    lrot[:, 0] = grot[:, h]
    lpos[:, 0] = gpos[:, h]
    offsets = np.asarray(clip.offsets)[below].copy()
    offsets[0] = gpos[0, h]
    return clip.replace(names=tuple(names[k] for k in below),
                        parents=tuple(-1 if k == h else remap[parents[k]] for k in below),
                        offsets=offsets, channels=tuple(clip.channels[k] for k in below),
                        end_sites={remap[k]: v for k, v in clip.end_sites.items() if k in remap},
                        lrot=lrot, lpos=lpos)


def _is_below(parents, k, h):
    while k > h:
        k = parents[k]
    return k == h


def load_clip(path, profile: Profile | None = None, mirror: bool = False):
    """Read, rescale, fix the up axis, mirror if asked, resample to 60 fps.

    Returns (clip at 60 fps, profile, stride, native frame count) where stride is the
    native-to-60 fps frame ratio used for the label files (2 for Holden's 120 fps clips).
    """
    head = bvh.read_bvh(path, scale=1.0)
    if profile is None:
        try:
            profile = detect_profile(head.names)
        except KeyError as e:
            raise ClipError(f"{path}: {e.args[0]}") from None
    clip = bvh.read_bvh(path, scale=profile.scale) if profile.scale != 1.0 else head
    if profile.hips in clip.names:
        clip = reroot(clip, profile.hips)
    clip = _up_axis_fix(clip, profile.up_axis)
    if mirror:
        m = mirror_map(clip.names)
        lrot, lpos = mirror_pose(clip.lrot, clip.lpos, m)
        clip = clip.replace(lrot=np.asarray(lrot), lpos=np.asarray(lpos))
    ratio = clip.fps / 60.0
    stride = round(ratio) if abs(ratio - round(ratio)) < 1e-3 * ratio else None
    return bvh.resample(clip, 60.0), profile, stride, clip.num_frames


def _cycles_from_footsteps(steps, stride, mirror):
    """[(start, end)] 60 fps frames of retained cycles, Holden's rules: a cycle runs from
    a line's first frame to the next line's; it is skipped when either line is marked
    ``*`` or the next line has one number only; frames are ``int(a) // stride``.
    A mirrored clip swaps the feet, so its cycles run from each line's second frame to
    the next line's first (exactly Holden's ``_mirror_footsteps.txt``)."""
    if mirror:
        steps = [(b, steps[k + 1][0] if k + 1 < len(steps) else None, ex)
                 for k, (a, b, ex) in enumerate(steps) if b is not None]
    out = []
    for (a, _, ex), (na, nb, nex) in zip(steps[:-1], steps[1:], strict=True):
        if ex or nex or nb is None:
            continue
        out.append((a // stride, na // stride))
    return out


def foot_points(cf: features.ClipFrames, lo, hi, feet):
    """Foot-down and foot-up points (heel - 5 cm, toe - 4 cm) in frames [lo, hi) (clipped
    to the clip)."""
    lo = max(lo, 0)
    c = cf.contacts[lo:min(hi, len(cf.contacts))]
    g = cf.gpos[lo:lo + len(c)]
    off = np.array([features.HEEL_HEIGHT, features.TOE_HEIGHT] * 2)
    down, up = [], []
    for k in range(4):
        p = g[:, feet[k]] - np.array([0.0, off[k], 0.0])
        down.append(p[c[:, k] > 0])
        up.append(p[c[:, k] == 0])
    return np.concatenate(down), np.concatenate(up)


def flat_heights(cf: features.ClipFrames, lo, hi, feet):
    """Holden's flat-terrain height: mean foot-down height (heel - 5, toe - 4) in frames
    [lo, hi) of the padded cycle window; falls back to the lowest toe if no contact."""
    down, _ = foot_points(cf, lo, hi, feet)
    if len(down) == 0:
        g = cf.gpos[max(lo, 0):min(hi, len(cf.contacts))]
        return float(np.min(g[:, feet[1::2], 1]) - features.TOE_HEIGHT)
    return float(down[:, 1].mean())


def build_clip(path, profile: Profile | None = None, *, mirror: bool = False,
               terrain: str = "flat", heightmaps=None, n_patches: int = 400,
               patch_seed: int = 2, extend: str = "short",
               extend_style: str = "velocity", moving_gait: int | None = None) -> ClipResult:
    """Rows X, Y, P of one clip (see the module docstring). Raises ClipError.

    ``terrain``: ``flat`` (the ground under the feet: one copy of each cycle at the mean
    foot-down height) or ``fit`` (Holden's patch fitting: 10 copies of each cycle on the
    best of ``n_patches`` patches cut from the ``*.txt`` maps in ``heightmaps``, or from
    procedural maps when it is None; see :mod:`data_tools.terrain_fit`).

    ``extend`` (see :mod:`data_tools.features`): ``off`` is Holden exactly (a cycle needs
    60 frames of clip on both sides); ``short`` (default) extends the windows of a clip
    that would otherwise give no row at all; ``all`` gives every complete cycle of every
    clip its rows. Rows whose windows fit inside the clip are Holden's in every mode.
    ``extend_style``: how a window goes on past the clip (:func:`features.extended_trajectory`):
    ``velocity`` (at the end velocity), ``rest`` (standing still: a synthetic start / stop)
    or ``both`` (a cycle with extended rows appears once in each style).
    ``moving_gait``: for automatic labels, the gait of every moving frame (a
    :data:`labels.GAIT_NAMES6` index, from the file name: :mod:`data_tools.gait_names`);
    None: by speed.
    """
    path = Path(path)
    _check_modes(path, extend, extend_style, terrain)
    clip, profile, stride, n_native, idx, sl, report = _valid_clip(path, profile, mirror)
    lp = labels.label_paths(path)
    have_holden = lp["phase"].exists() and lp["gait"].exists() and lp["footsteps"].exists()
    clip_type = labels.holden_clip_type(path.name)
    if have_holden:
        phase, gait, cycles, report["labels"] = _holden_labels(path, lp, clip.fps, stride, n_native,
                                                               mirror, sl)
        report["holden_type"] = clip_type
    clip = clip.frames(sl)
    cf = features.clip_frames(clip.lrot, clip.lpos, clip.parents, idx, profile.contact_speed)
    if have_holden and clip_type == "flat":
        _crouch_from_head_height(gait, cf.gpos[:, idx["head"], 1])
    if not have_holden:
        phase, gait, cycles, report["labels"] = _automatic_labels(cf, clip.num_frames, lp, stride,
                                                                  n_native, sl, idx, moving_gait)
    W = features.WINDOW
    T = clip.num_frames
    inside = [(a, b) for a, b in cycles if a - W >= 0 and b + W + 1 <= T - 1]
    use_ext = extend == "all" or (extend == "short" and not inside)
    styles = ["velocity", "rest"] if extend_style == "both" else [extend_style]
    rows_by_style = {st: features.windows(cf, phase, gait, idx["hips"], extend=use_ext, style=st)
                     for st in styles}
    frames, _, X, Y, ext = rows_by_style[styles[0]]
    if X is None:
        raise ClipError(f"{path}: {T} valid frames at 60 fps; a PFNN window needs "
                        f"at least {2 * W + 2}" + ("" if extend != "off" else " (extend is off)"))
    lay = Layout(len(clip.names))
    xs, ys, ps, es_rows, fs, used = [], [], [], [], [], []
    n_ext = 0
    f0, f1 = int(frames[0]), int(frames[-1])
    for a, b in cycles:
        if a < f0 or b > f1:
            continue
        rows = slice(a - f0, b - f0 + 1)
        n = rows.stop - rows.start
        pc = phase[frames[rows]]
        pcycle = np.concatenate([[0.0], pc[1:-1], [1.0]])
        variants = _cycle_heights(cf, frames[rows], a, b, idx, terrain=terrain,
                                  holden_flat=have_holden and clip_type == "flat",
                                  jumpy=have_holden and clip_type == "jumpy", heightmaps=heightmaps,
                                  n_patches=n_patches, patch_seed=patch_seed)
        # a cycle whose windows fit is the same in every style: once; else once per style
        kinds = styles if ext[rows].any() else styles[:1]
        for st in kinds:
            _, _, Xs, Ys, es = rows_by_style[st]
            for hgt in variants:
                hmean = hgt[:, 12:24].mean(1)
                xh, yh = features.apply_heights(Xs[rows], Ys[rows], hgt, hmean, lay)
                ps.append(pcycle)
                xs.append(xh)
                ys.append(yh)
                es_rows.append(np.full(n, bool(es[rows].any())))  # the whole cycle
                fs.append(frames[rows] + sl.start)
                n_ext += int(es[rows].sum())
        used.append([int(a + sl.start), int(b + sl.start)])
    if not xs:
        raise ClipError(f"{path}: no complete locomotion cycle ({len(cycles)} found) lies inside "
                        f"frames [{f0}, {f1}] of the {T} valid frames (60 fps)"
                        + (": PFNN windows need 60 frames either side (extend is off)"
                           if not use_ext else ""))
    report.update(extended_windows=bool(use_ext), extend_style=extend_style, rows_extended=n_ext,
                  cycles=len(used), terrain=terrain, cycle_frames=used,
                  rows=int(sum(len(p) for p in ps)))
    return ClipResult(str(path), np.concatenate(xs).astype(np.float32),
                      np.concatenate(ys).astype(np.float32),
                      np.concatenate(ps).astype(np.float32), report, np.concatenate(es_rows),
                      np.concatenate(fs).astype(np.int32))


def _check_modes(path, extend, extend_style, terrain):
    if extend not in EXTEND_MODES:
        raise ClipError(f"{path}: unknown extend mode {extend!r} ({', '.join(EXTEND_MODES)})")
    if extend_style not in EXTEND_STYLES:
        raise ClipError(f"{path}: unknown extend style {extend_style!r} ({', '.join(EXTEND_STYLES)})")
    if terrain not in ("flat", "fit"):
        raise ClipError(f"{path}: unknown terrain {terrain!r} (flat or fit)")


def _valid_clip(path, profile, mirror):
    """The clip at 60 fps, its profile, the frame stride of the source (None for a
    non-integer ratio), its native frame count, the profile's joint indices, the valid
    frames (a slice) and the clip's report so far. Raises ClipError."""
    try:
        clip, profile, stride, n_native = load_clip(path, profile, mirror)
    except bvh.BvhError as e:
        raise ClipError(str(e)) from None
    try:
        idx = profile.indices(clip.names)
    except KeyError as e:
        raise ClipError(f"{path}: {e.args[0]}") from None
    _, gpos = features.global_pose(clip.lrot, clip.lpos, clip.parents)
    hip_h = float(gpos[:, idx["hips"], 1].mean())
    if not (HIP_HEIGHT_RANGE[0] <= hip_h <= HIP_HEIGHT_RANGE[1]):
        raise ClipError(f"{path}: mean hips height {hip_h:.2f} cm with scale {profile.scale} and "
                        f"up axis {profile.up_axis!r} is implausible; give a profile with the "
                        "right 'scale'/'up_axis'")
    start, stop, notes = find_valid_range(gpos, idx["hips"])
    report = {"path": str(path), "mirror": mirror, "profile": profile.name, "scale": profile.scale,
              "up_axis": profile.up_axis, "fps_in": round(clip.fps * stride, 4) if stride else None,
              "frames_60fps": clip.num_frames, "valid_range": [start, stop], "notes": notes}
    return clip, profile, stride, n_native, idx, slice(start, stop), report


def _holden_labels(path, lp, fps, stride, n_native, mirror, sl):
    """Holden's phase, gait and footstep cycles of a clip with his label files, over the
    valid frames ``sl`` (cycles in frames from ``sl.start``): (phase, gait, cycles, report)."""
    if stride is None:
        raise ClipError(f"{path}: label files need an integer ratio of the clip's "
                        f"{fps:.3f} fps to 60 fps")
    phase = labels.read_phase(lp["phase"], n_native)[::stride]
    gait = labels.merge_gait(labels.read_gait8(lp["gait"], n_native))[::stride]
    steps = labels.read_footsteps(lp["footsteps"])
    if mirror:  # swapped feet: half a cycle later, inside the labelled footstep range
        lo, hi = (steps[0][0] - 1) // stride, (steps[-1][0] - 1) // stride
        inside = (np.arange(len(phase)) >= lo) & (np.arange(len(phase)) <= hi)
        phase = np.where(inside, np.mod(phase + 0.5, 1.0), phase)
    cycles = [(a - sl.start, b - sl.start) for a, b in _cycles_from_footsteps(steps, stride, mirror)]
    report = {"source": "holden", **{k: str(v) for k, v in lp.items() if v.exists()}}
    return phase[sl].copy(), gait[sl].copy(), cycles, report


def _crouch_from_head_height(gait, head_y):
    """Holden's crouch override of his flat clips, in place: crouch = 1 with the head at
    80 cm, 0 at 130 cm and above."""
    gait[:-1, 3] = 1 - np.clip((head_y[:-1] - 80.0) / (130.0 - 80.0), 0, 1)
    gait[-1, 3] = gait[-2, 3]


def _automatic_labels(cf: features.ClipFrames, n_frames, lp, stride, n_native, sl, idx, moving_gait=None):
    """Phase and cycles from the detected footsteps; gait from a gait keyframe file when
    there is one, else from speed and head height (the moving frames' gait ``moving_gait``
    when given): (phase, gait, cycles, report)."""
    contacts = np.concatenate([cf.contacts, cf.contacts[-1:]])
    steps = labels.auto_footsteps(contacts)
    phase = labels.phase_from_footsteps(steps, n_frames)
    cycles = [(a, na) for (a, b), (na, _) in zip(steps[:-1], steps[1:], strict=True)
              if b is not None and a < b < na]
    phase = np.nan_to_num(phase, nan=0.0)
    if lp["gait_keys"].exists() and stride is not None:
        keys = labels.read_gait_keys(lp["gait_keys"])
        gait = labels.merge_gait(labels.gait_from_keys(keys, n_native))[::stride][sl]
        src = "auto phase, gait keyframes"
    else:
        speed = np.linalg.norm(cf.root_vel[:, [0, 2]], axis=-1)
        speed = np.concatenate([speed, speed[-1:]])
        lowest = np.min(cf.gpos[:, idx["feet"], 1], axis=1)
        head = cf.gpos[:, idx["head"], 1] - np.percentile(lowest, 5)
        gait = labels.auto_gait(speed, head, lowest, moving=moving_gait)
        src = "auto" if moving_gait is None else (
            f"auto, moving gait {labels.GAIT_NAMES6[moving_gait]} from the file name")
    return phase, gait, cycles, {"source": src, "footsteps": len(steps)}


def _cycle_heights(cf: features.ClipFrames, cycle_frames, a, b, idx, *, terrain, holden_flat, jumpy,
                   heightmaps, n_patches, patch_seed):
    """The terrain heights (n, 36) of each copy of the cycle [a, b]: one copy at the mean
    foot-down height (``flat``), else 10 copies on the best-fitting patches (``fit``; Holden
    fits no terrain to his flat clips, which get 10 flat copies)."""
    W = features.WINDOW
    n = len(cycle_frames)
    if terrain == "flat" or holden_flat:
        h = flat_heights(cf, a - W, b + W + 2, idx["feet"])
        return [np.full((n, 36), h)] * (1 if terrain == "flat" else 10)
    from data_tools import terrain_fit

    patches = terrain_fit.patches_for(heightmaps, n_patches, patch_seed)
    down, up = foot_points(cf, a - W, b + W + 2, idx["feet"])
    probes = features.probe_points(cf, cycle_frames, idx["hips"])  # (n, 3, 12, 2)
    hs, _ = terrain_fit.fit_cycle(patches, down, up, probes.reshape(n, 36, 2), jumpy=jumpy)
    return list(hs)


def normalisation(X, Y, joint_weights, layout: Layout):
    """Holden's Xmean/Xstd/Ymean/Ystd (train_pfnn.py).

    Means are per dimension. Stds are per dimension, then replaced by block means; the X
    joint position and velocity blocks are further divided by (joint weight * 0.1). A
    style block and a phase-manifold block (not Holden's) are one block each, like the
    gaits.
    Works on memory-mapped arrays in chunks (float64 accumulation).
    """
    xm, xs = mean_std(X)
    ym, ys = mean_std(Y)
    xb, yb = layout.x_blocks(), layout.y_blocks()
    w = np.repeat(np.asarray(joint_weights, np.float64), 3)
    for name, (a, b) in xb.items():
        if a == b:  # no styles
            continue
        if name in ("traj_pos_x", "traj_pos_z", "traj_dir_x", "traj_dir_z", "gaits", "terrain", "style",
                    "phase_manifold"):
            xs[a:b] = xs[a:b].mean()
        else:
            xs[a:b] = xs[a:b].mean() / (w * 0.1)
    for _name, (a, b) in yb.items():
        if a < b:
            ys[a:b] = ys[a:b].mean()
    # A block with no variation (e.g. terrain heights of flat-only data) would divide by
    # zero: such stds become 1, as AI4Animation does (Holden's data never has this case).
    xs[~(xs > 1e-8)] = 1.0
    ys[~(ys > 1e-8)] = 1.0
    return {"Xmean": xm.astype(np.float32), "Xstd": xs.astype(np.float32),
            "Ymean": ym.astype(np.float32), "Ystd": ys.astype(np.float32)}


def mean_std(A, chunk=65536):
    n = A.shape[0]
    s = np.zeros(A.shape[1])
    s2 = np.zeros(A.shape[1])
    for i in range(0, n, chunk):
        a = np.asarray(A[i:i + chunk], np.float64)
        s += a.sum(0)
    mean = s / n
    for i in range(0, n, chunk):
        a = np.asarray(A[i:i + chunk], np.float64) - mean
        s2 += (a * a).sum(0)
    std = np.sqrt(s2 / n)
    return mean, std


def check_finite(result: ClipResult):
    for name in ("X", "Y", "P"):
        a = getattr(result, name)
        if not np.all(np.isfinite(a)):
            bad = int(np.argwhere(~np.isfinite(a))[0][0])
            raise ClipError(f"{result.path}: non-finite {name} in row {bad}")
