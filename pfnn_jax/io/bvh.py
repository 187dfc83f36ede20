"""BVH motion-capture reader and writer.

Keeps each joint's own channel list (real files mix rotation orders within one file and
put root channels in any order), accepts CRLF, tabs, ``Frame Time: .0083333``,
End Sites, and joints with 3, 6 or 9 channels (scale channels are read and ignored).
Position channels of a joint *replace* its OFFSET (the Bandai convention where every
joint repeats its offset as constant position channels; adding them would double
every bone).

Conventions of the returned :class:`BvhClip`: ``lrot (T, J, 4)`` local rotations
(w, x, y, z), ``lpos (T, J, 3)`` local translations (the root's is its world
position), multiplied by ``scale`` (e.g. 5.6444 to turn CMU units into centimetres, as
Holden's ``to_meters`` does). A joint's rotation is the product of its rotation
channels in the listed order (``Zrotation Yrotation Xrotation`` -> R = Rz Ry Rx).

Errors name the file and line: truncated files, rows with the wrong number of values,
non-numeric or NaN values, zero frames, malformed hierarchy.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax.base import atomic
from pfnn_jax.base.compile_options import runtime_jit
from pfnn_jax.base.errors import InputError
from pfnn_jax.body.skeleton import Skeleton, global_to_local
from pfnn_jax.geometry import quat

_POS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}
_ROT = {"Xrotation": "x", "Yrotation": "y", "Zrotation": "z"}
_SCALE = {"Xscale", "Yscale", "Zscale"}


MIN_FRAME_TIME, MAX_FRAME_TIME = 1e-4, 1.0  # seconds: 1 to 10,000 fps
MAX_VALUE = 1e6  # |channel value| in cm or degrees; beyond it float32 loses the motion


class BvhError(InputError):
    """A malformed BVH file; the message names the file and line."""

    def __init__(self, path, line, msg):
        super().__init__(f"{path}:{line}: {msg}")
        self.path, self.line = str(path), line


@dataclasses.dataclass(frozen=True, eq=False)
class BvhClip:
    """A parsed BVH clip (see the module docstring for conventions)."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray  # (J, 3) rest offsets, scaled
    channels: tuple[tuple[str, ...], ...]  # per joint channel names, as in the file
    end_sites: dict  # joint index -> (3,) End Site offset, scaled
    frame_time: float
    lrot: np.ndarray  # (T, J, 4)
    lpos: np.ndarray  # (T, J, 3)
    path: str = ""

    @property
    def num_frames(self) -> int:
        return self.lrot.shape[0]

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def skeleton(self) -> Skeleton:
        return Skeleton(self.names, self.parents, self.offsets)

    def replace(self, **kw) -> BvhClip:
        return dataclasses.replace(self, **kw)

    def frames(self, sl: slice) -> BvhClip:
        return self.replace(lrot=self.lrot[sl], lpos=self.lpos[sl])


def _parse_hierarchy(lines, path):
    """Returns (names, parents, offsets, channels, end_sites, index of the MOTION line)."""
    names, parents, offsets, channels, end_sites = [], [], [], [], {}
    stack = []  # joint index or "end" markers
    pending = None  # ("joint", name) or ("end",)
    i = 0
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines) or lines[i].strip().upper() != "HIERARCHY":
        raise BvhError(path, i + 1, "expected 'HIERARCHY' as the first line")
    i += 1
    in_end = False
    while i < len(lines):
        raw = lines[i].strip()
        lineno = i + 1
        i += 1
        if not raw:
            continue
        tok = raw.split()
        key = tok[0].upper()
        if key in ("ROOT", "JOINT"):
            if key == "ROOT" and names:
                raise BvhError(path, lineno, "only one ROOT is supported")
            if key == "JOINT" and not stack:
                raise BvhError(path, lineno, "JOINT outside of the ROOT")
            if len(tok) < 2:
                raise BvhError(path, lineno, f"{key} without a name")
            pending = ("joint", raw.split(None, 1)[1].strip())
        elif key == "END":
            if not stack:
                raise BvhError(path, lineno, "End Site outside of a joint")
            pending = ("end",)
        elif key == "{":
            if pending is None:
                raise BvhError(path, lineno, "'{' without a ROOT, JOINT or End Site")
            if pending[0] == "joint":
                if pending[1] in names:
                    raise BvhError(path, lineno - 1, f"joint name {pending[1]!r} appears twice "
                                                     "(joint names must be unique)")
                names.append(pending[1])
                parents.append(stack[-1] if stack else -1)
                offsets.append(None)
                channels.append(())
                stack.append(len(names) - 1)
            else:
                stack.append("end")
                in_end = True
            pending = None
        elif key == "}":
            if not stack:
                raise BvhError(path, lineno, "unbalanced '}'")
            top = stack.pop()
            in_end = False if top == "end" else in_end
            if not stack:
                # end of the hierarchy; find MOTION
                while i < len(lines) and not lines[i].strip():
                    i += 1
                if i >= len(lines) or lines[i].strip().upper() != "MOTION":
                    raise BvhError(path, i + 1, "expected 'MOTION' after the hierarchy")
                return names, parents, offsets, channels, end_sites, i
        elif key == "OFFSET":
            try:
                vals = [float(v) for v in tok[1:4]]
            except ValueError:
                raise BvhError(path, lineno, f"non-numeric OFFSET {raw!r}") from None
            if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
                raise BvhError(path, lineno, f"OFFSET needs 3 finite numbers, got {raw!r}")
            if not stack:
                raise BvhError(path, lineno, "OFFSET outside of a joint")
            if stack[-1] == "end":
                end_sites[stack[-2]] = np.array(vals, np.float64)
            else:
                offsets[stack[-1]] = vals
        elif key == "CHANNELS":
            if not stack or stack[-1] == "end":
                raise BvhError(path, lineno, "CHANNELS outside of a joint")
            try:
                n = int(tok[1])
            except (IndexError, ValueError):
                raise BvhError(path, lineno, f"bad CHANNELS line {raw!r}") from None
            ch = tuple(tok[2:])
            if len(ch) != n:
                raise BvhError(path, lineno, f"CHANNELS says {n} but lists {len(ch)}")
            bad = [c for c in ch if c not in _POS and c not in _ROT and c not in _SCALE]
            if bad:
                raise BvhError(path, lineno, f"unknown channel(s) {bad}")
            channels[stack[-1]] = ch
        else:
            raise BvhError(path, lineno, f"unexpected {tok[0]!r} in the hierarchy")
    raise BvhError(path, len(lines), "file ends inside the hierarchy (truncated)")


def _layout(channels):
    """Static description of the channel columns: per joint (pos cols, rot cols, order)."""
    out, col = [], 0
    for ch in channels:
        pos = [-1, -1, -1]
        rot_cols, order = [], ""
        for c in ch:
            if c in _POS:
                pos[_POS[c]] = col
            elif c in _ROT:
                rot_cols.append(col)
                order += _ROT[c]
            col += 1
        out.append((tuple(pos), tuple(rot_cols), order))
    return tuple(out), col


@functools.partial(jax.jit, static_argnums=(2,))
def _values_to_pose(values, offsets, layout):
    """(T, C) channel values (degrees / units) -> lrot (T, J, 4), lpos (T, J, 3).

    Vectorised over joints: each joint's (up to 3) rotation channels are gathered into
    (T, J, 3) angles with per-joint axes, missing channels padded with zero angles.
    """
    j = len(layout)
    cols = np.zeros((j, 3), np.int32)
    axes = np.zeros((j, 3, 3), np.float32)
    used = np.zeros((j, 3), bool)
    pos_cols = np.zeros((j, 3), np.int32)
    has_pos = np.zeros((j, 3), bool)
    for k, (pos, rot_cols, order) in enumerate(layout):
        if len(rot_cols) > 3:
            raise ValueError("at most 3 rotation channels per joint")
        for r, (c, a) in enumerate(zip(rot_cols, order, strict=True)):
            cols[k, r] = c
            axes[k, r, "xyz".index(a)] = 1.0
            used[k, r] = True
        for d, c in enumerate(pos):
            pos_cols[k, d] = max(c, 0)
            has_pos[k, d] = c >= 0
    ang = jnp.where(used, jnp.deg2rad(values[:, cols]), 0.0)  # (T, J, 3)
    q = quat.quat_from_axis_angle(jnp.asarray(axes), ang)  # (T, J, 3, 4)
    lrot = quat.quat_mul(quat.quat_mul(q[:, :, 0], q[:, :, 1]), q[:, :, 2])
    lpos = jnp.where(has_pos, values[:, pos_cols], offsets)
    return lrot, lpos


def bucket(n, size=256):
    """Pad lengths to a power of two (>= size) so jitted per-clip kernels compile rarely."""
    return max(size, 1 << (int(n) - 1).bit_length())


def read_hierarchy(path) -> tuple[tuple[str, ...], tuple[int, ...]]:
    """The joint names and parents of a BVH file, reading only its HIERARCHY block (fast
    on a long clip). Raises :class:`BvhError` as :func:`read_bvh` does."""
    path = Path(path)
    head = bytearray()
    try:
        with open(path, "rb") as f:
            while True:
                chunk = f.read(1 << 16)
                head += chunk
                at = head.upper().find(b"MOTION")
                if at >= 0 or not chunk:
                    break
    except OSError as e:
        raise BvhError(path, 0, f"cannot read: {e}") from None
    if at >= 0:
        head = head[:at + len("MOTION")]
    names, parents, *_ = _parse_hierarchy(_text(bytes(head), path).splitlines(), path)
    return tuple(names), tuple(parents)


def _text(data: bytes, path) -> str:
    """BVH bytes as text: UTF-8, with or without a byte-order mark (some Windows exporters)."""
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise BvhError(path, line, f"byte 0x{data[e.start]:02x} is not UTF-8 text "
                                   "(re-save the file as UTF-8)") from None


def read_bvh(path, *, scale: float = 1.0) -> BvhClip:
    """Parse a BVH file. ``scale`` multiplies offsets and positions (CMU units -> cm: 5.6444)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise BvhError(path, 0, f"cannot read: {e}") from None
    lines = _text(data, path).splitlines()
    names, parents, offsets, channels, end_sites, m = _parse_hierarchy(lines, path)
    for j, off in enumerate(offsets):
        if off is None:
            raise BvhError(path, m, f"joint {names[j]!r} has no OFFSET")
    offsets = np.asarray(offsets, np.float64)
    layout, n_ch = _layout(channels)
    if n_ch == 0:
        raise BvhError(path, m + 1, "no channels in the hierarchy")
    # MOTION header
    i = m + 1
    hdr = {}
    for key in ("frames", "frame time"):
        while i < len(lines) and not lines[i].strip():
            i += 1
        if i >= len(lines):
            raise BvhError(path, i + 1, f"file ends before '{key.title()}:' (truncated)")
        k, _, v = lines[i].partition(":")
        if k.strip().lower() != key:
            raise BvhError(path, i + 1, f"expected '{key.title()}:', got {lines[i].strip()!r}")
        try:
            hdr[key] = float(v.strip())
        except ValueError:
            raise BvhError(path, i + 1, f"bad value {v.strip()!r} for '{key.title()}:'") from None
        i += 1
    n_frames = int(hdr["frames"])
    frame_time = hdr["frame time"]
    if n_frames != hdr["frames"] or n_frames < 0:
        raise BvhError(path, i - 1, f"Frames must be a non-negative integer, got {hdr['frames']}")
    if n_frames == 0:
        raise BvhError(path, i - 1, "the clip has zero frames")
    if not (frame_time > 0 and math.isfinite(frame_time)):
        raise BvhError(path, i, f"Frame Time must be positive, got {frame_time}")
    if not (MIN_FRAME_TIME <= frame_time <= MAX_FRAME_TIME):
        raise BvhError(path, i, f"Frame Time {frame_time:g} s is outside [{MIN_FRAME_TIME:g}, "
                                f"{MAX_FRAME_TIME:g}] ({1 / MAX_FRAME_TIME:g} to {1 / MIN_FRAME_TIME:g} fps)")
    rows = []
    first_row_line = i + 1
    for k in range(i, len(lines)):
        s = lines[k].strip()
        if not s:
            continue
        parts = s.split()
        if len(parts) != n_ch:
            raise BvhError(path, k + 1, f"frame {len(rows) + 1} has {len(parts)} values, "
                                        f"expected {n_ch} (the sum of all CHANNELS)")
        try:
            row = [float(p) for p in parts]
        except ValueError:
            bad = next(p for p in parts if not _is_float(p))
            raise BvhError(path, k + 1, f"non-numeric value {bad!r} in frame {len(rows) + 1}") from None
        if not all(abs(v) <= MAX_VALUE for v in row):  # NaN fails too
            bad = next(v for v in row if not abs(v) <= MAX_VALUE)
            raise BvhError(path, k + 1, f"value {bad:g} in frame {len(rows) + 1} is NaN, infinite "
                                        f"or beyond +-{MAX_VALUE:g} (cm or degrees)")
        rows.append(row)
    if len(rows) < n_frames:
        raise BvhError(path, len(lines), f"truncated: 'Frames: {n_frames}' but only {len(rows)} "
                                          f"frame rows (from line {first_row_line})")
    if len(rows) > n_frames:
        raise BvhError(path, len(lines), f"'Frames: {n_frames}' but {len(rows)} frame rows")
    values = np.asarray(rows, np.float32)
    # positions (columns) and offsets are scaled; degrees are not
    pos_cols = [c for pos, _, _ in layout for c in pos if c >= 0]
    values[:, pos_cols] *= scale
    offsets = offsets * scale
    padded = np.zeros((bucket(n_frames), n_ch), np.float32)
    padded[:n_frames] = values
    lrot, lpos = _values_to_pose(jnp.asarray(padded), jnp.asarray(offsets, jnp.float32), layout)
    return BvhClip(names=tuple(names), parents=tuple(parents),
                   offsets=offsets.astype(np.float32), channels=tuple(channels),
                   end_sites={j: v * scale for j, v in end_sites.items()},
                   frame_time=float(frame_time), lrot=np.asarray(lrot)[:n_frames],
                   lpos=np.asarray(lpos)[:n_frames], path=str(path))


def _is_float(s):
    try:
        float(s)
        return True
    except ValueError:
        return False


@functools.partial(jax.jit, static_argnums=(1,))
def _euler_degrees(lrot, orders):
    """(T, J, 4) -> (T, J, 3) Euler angles in degrees in each joint's channel order
    (joints grouped by order, one vectorised conversion per distinct order)."""
    out = jnp.zeros(lrot.shape[:2] + (3,))
    for o in sorted(set(orders) - {""}):
        idx = np.array([j for j, oj in enumerate(orders) if oj == o])
        out = out.at[:, idx].set(jnp.rad2deg(quat.quat_to_euler(lrot[:, idx], o)))
    return out


def write_bvh(path, clip: BvhClip, *, scale: float = 1.0, precision: int = 6):
    """Write ``clip`` as BVH, keeping every joint's channel list and order.

    Offsets and positions are divided by ``scale`` (so ``read_bvh(write_bvh(c, s), s)``
    round-trips). Joints must have 0 or 3 rotation channels. Written to a temporary
    file and renamed, so a failed write never leaves a partial file.
    """
    path = Path(path)
    layout, n_ch = _layout(clip.channels)
    for j, (_, _cols, order) in enumerate(layout):
        if len(order) not in (0, 3) or (len(order) == 3 and sorted(order) != ["x", "y", "z"]):
            raise ValueError(f"joint {clip.names[j]!r}: can only write 0 or 3 distinct rotation "
                             f"channels, has {clip.channels[j]}")
    children = {j: [] for j in range(len(clip.names))}
    for j, p in enumerate(clip.parents):
        if p >= 0:
            children[p].append(j)
    fmt = f"{{:.{precision}f}}"
    out = ["HIERARCHY"]

    def emit(j, depth):
        ind = "\t" * depth
        out.append(f"{ind}{'ROOT' if clip.parents[j] < 0 else 'JOINT'} {clip.names[j]}")
        out.append(f"{ind}{{")
        off = clip.offsets[j] / scale
        out.append(f"{ind}\tOFFSET {' '.join(fmt.format(v) for v in off)}")
        out.append(f"{ind}\tCHANNELS {len(clip.channels[j])} {' '.join(clip.channels[j])}")
        for c in children[j]:
            emit(c, depth + 1)
        if j in clip.end_sites:
            e = clip.end_sites[j] / scale
            out.append(f"{ind}\tEnd Site")
            out.append(f"{ind}\t{{")
            out.append(f"{ind}\t\tOFFSET {' '.join(fmt.format(v) for v in e)}")
            out.append(f"{ind}\t}}")
        out.append(f"{ind}}}")

    emit(0, 0)
    t = clip.num_frames
    out += ["MOTION", f"Frames: {t}", f"Frame Time: {clip.frame_time:.7g}"]
    values = np.zeros((t, n_ch), np.float64)
    orders = tuple(order for _, _, order in layout)
    padded = np.zeros((bucket(t), len(orders), 4), np.float32)
    padded[..., 0] = 1.0
    padded[:t] = clip.lrot
    euler = np.asarray(_euler_degrees(padded, orders), np.float64)[:t]
    for j, (pos, rot_cols, _order) in enumerate(layout):
        for k, c in enumerate(rot_cols):
            values[:, c] = euler[:, j, k]
        for k, c in enumerate(pos):
            if c >= 0:
                values[:, c] = clip.lpos[:, j, k] / scale
    body = "\n".join(" ".join(fmt.format(v) for v in row) for row in values)
    text = "\n".join(out) + "\n" + body + "\n"
    return atomic.write_text(path, text)


def resample(clip: BvhClip, fps: float = 60.0) -> BvhClip:
    """Resample to ``fps``: integer ratios keep every k-th frame exactly (Holden's
    ``anim[::2]`` for 120 fps); otherwise positions are linearly and rotations
    spherically interpolated at the new frame times."""
    ratio = clip.fps / fps
    k = round(ratio)
    if abs(ratio - k) < 1e-3 * ratio and k >= 1:
        return clip.replace(lrot=clip.lrot[::k], lpos=clip.lpos[::k], frame_time=clip.frame_time * k)
    dur = (clip.num_frames - 1) * clip.frame_time
    n = int(math.floor(dur * fps + 1e-6)) + 1
    src = np.arange(n) / fps / clip.frame_time
    i0 = np.clip(np.floor(src).astype(int), 0, clip.num_frames - 1)
    i1 = np.clip(i0 + 1, 0, clip.num_frames - 1)
    w = (src - i0).astype(np.float32)
    lpos = clip.lpos[i0] * (1 - w)[:, None, None] + clip.lpos[i1] * w[:, None, None]
    # one compiled slerp per length bucket (each clip length compiling its own, eagerly
    # op by op, was most of a database build's time), with XLA's classic emitters: its
    # MLIR fusion emitters (jax 0.10.2's default) get the w component of this slerp wrong
    # for near-equal pairs (0.13 off for a dot of 1 - 9.5e-7; tests/io/test_bvh.py)
    pad = bucket(n)
    a = np.zeros((pad, *clip.lrot.shape[1:]), np.float32)
    a[..., 0] = 1.0
    b = a.copy()
    a[:n], b[:n] = clip.lrot[i0], clip.lrot[i1]
    wp = np.zeros((pad, 1), np.float32)
    wp[:n, 0] = w
    lrot = np.asarray(_slerp(a, b, wp))[:n]
    return clip.replace(lrot=lrot, lpos=lpos.astype(np.float32), frame_time=1.0 / fps)


_slerp = runtime_jit(lambda a, b, w: quat.quat_slerp(a, b, w))


# one compiled computation (eagerly, each of its operations would compile and stay cached)
_global_to_local = jax.jit(global_to_local, static_argnums=(2,))


def clip_from_global(names, parents, gpos, grot, *, fps: float = 60.0, order: str = "zyx") -> BvhClip:
    """A BVH clip of a global pose sequence (``gpos`` (T, J, 3), ``grot`` (T, J, 4)).

    Rest offsets are the median over frames of each joint's position in its parent's
    frame (a network's poses stretch bones a little; the BVH keeps one skeleton), local
    rotations are ``inv(grot[parent]) grot[joint]``; the root carries the translation.
    Leaf joints get an End Site continuing their bone (for importers' display). Channel
    order is CMU's (``Zrotation Yrotation Xrotation``) by default.
    """
    gpos = np.asarray(gpos, np.float32)
    grot = np.asarray(grot, np.float32)
    if gpos.ndim != 3 or gpos.shape[-1] != 3 or grot.shape != gpos.shape[:2] + (4,):
        raise ValueError(f"gpos (T, J, 3) and grot (T, J, 4) expected, got {gpos.shape}, {grot.shape}")
    if not (np.isfinite(gpos).all() and np.isfinite(grot).all()):
        raise ValueError("pose has non-finite values; refusing to write a BVH of it")
    t = gpos.shape[0]
    pad = bucket(t)
    gp = np.zeros((pad,) + gpos.shape[1:], np.float32)
    gr = np.zeros((pad,) + grot.shape[1:], np.float32)
    gr[..., 0] = 1.0
    gp[:t], gr[:t] = gpos, grot
    lrot, lpos = (np.asarray(a)[:t] for a in _global_to_local(gr, gp,
                                                               tuple(int(p) for p in parents)))
    offsets = np.median(lpos, axis=0)
    offsets[0] = 0.0
    rot_ch = tuple(f"{a.upper()}rotation" for a in order)
    channels = tuple((("Xposition", "Yposition", "Zposition") + rot_ch) if p < 0 else rot_ch
                     for p in parents)
    has_child = {p for p in parents if p >= 0}
    end_sites = {j: 0.5 * offsets[j] for j in range(len(parents)) if j not in has_child}
    lpos = np.broadcast_to(offsets, lpos.shape).copy()
    lpos[:, 0] = gpos[:, 0]
    return BvhClip(tuple(names), tuple(int(p) for p in parents), offsets, channels, end_sites,
                   1.0 / fps, lrot.astype(np.float32), lpos.astype(np.float32))
