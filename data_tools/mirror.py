"""Write a left/right mirrored clip and its labels: ``python -m data_tools.mirror IN.bvh OUT.bvh``.

The answer to "how were Holden's ``_mirror.bvh`` files made?" (sreyafrancis/PFNN#13):
joints are swapped by name (``Left``/``Right``, ``L``/``R`` prefixes, ``_L``/``.L``
suffixes), every local rotation and translation is reflected across the x = 0 plane,
and the labels follow: ``.gait`` is copied (Holden's mirror gait files are identical to
the originals), the phase moves by half a cycle inside the labelled range and the
footstep lines become (b, next a), which is exactly how his ``_mirror_footsteps.txt``
relate to the originals. The mirrored skeleton keeps the file's joint order and offsets
(mirrored offsets must match for a symmetric skeleton; ``--check`` verifies it).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

from data_tools import labels
from pfnn_jax.base import atomic
from pfnn_jax.base.errors import InputError, guard
from pfnn_jax.body.skeleton import mirror_map, mirror_pose
from pfnn_jax.io import bvh


def mirror_clip(clip: bvh.BvhClip) -> bvh.BvhClip:
    m = mirror_map(clip.names)
    lrot, lpos = mirror_pose(clip.lrot, clip.lpos, m)
    return clip.replace(lrot=np.asarray(lrot), lpos=np.asarray(lpos))


def asymmetry(clip: bvh.BvhClip) -> float:
    """Largest difference (file units) between a joint's offset and its mirrored twin's."""
    m = mirror_map(clip.names)
    return float(np.max(np.abs(clip.offsets[m] * np.array([-1, 1, 1]) - clip.offsets)))


def mirror_files(src, dst):
    """Mirror ``src`` into ``dst`` (BVH) and its label files when they exist."""
    src, dst = Path(src), Path(dst)
    clip = bvh.read_bvh(src)
    bvh.write_bvh(dst, mirror_clip(clip))
    lp_in, lp_out = labels.label_paths(src), labels.label_paths(dst)
    written = [dst]
    if lp_in["gait"].exists():
        shutil.copyfile(lp_in["gait"], lp_out["gait"])
        written.append(lp_out["gait"])
    if lp_in["gait_keys"].exists():
        shutil.copyfile(lp_in["gait_keys"], lp_out["gait_keys"])
        written.append(lp_out["gait_keys"])
    if lp_in["footsteps"].exists():
        steps = labels.read_footsteps(lp_in["footsteps"])
        out = []
        for k, (_, b, ex) in enumerate(steps):
            if b is None:
                continue
            if k + 1 < len(steps):  # (b, next a): a cycle of the mirrored clip
                out.append(f"{b} {steps[k + 1][0]}{' *' if ex else ''}")
        atomic.write_text(lp_out["footsteps"], "\n".join(out) + "\n")
        written.append(lp_out["footsteps"])
        if lp_in["phase"].exists():
            phase = labels.read_phase(lp_in["phase"], clip.num_frames)
            lo, hi = steps[0][0] - 1, steps[-1][0] - 1
            t = np.arange(len(phase))
            inside = (t >= lo) & (t <= hi)
            first_b = steps[0][1] - 1 if steps[0][1] is not None else lo
            new = np.where(inside, np.mod(phase + 0.5, 1.0), 0.0)
            new[t < first_b] = 0.0  # the mirrored labels start at the first mid event
            atomic.write_text(lp_out["phase"], "".join(f"{v:.5f}\n" for v in new))
            written.append(lp_out["phase"])
    return written


def _main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("src")
    ap.add_argument("dst")
    ap.add_argument("--check", action="store_true", help="fail if the skeleton is not symmetric")
    ap.add_argument("--overwrite", action="store_true",
                    help="replace an existing DST (and its label files); refused without it")
    a = ap.parse_args(argv)
    src, dst = Path(a.src), Path(a.dst)
    if dst.exists() and src.exists() and dst.resolve() == src.resolve():
        print(f"mirror: error: {dst}: the output is the input; choose another DST", file=sys.stderr)
        return 2
    if dst.is_dir():
        print(f"mirror: error: {dst}: a folder; DST is the mirrored .bvh file", file=sys.stderr)
        return 2
    ins = {p.resolve() for p in (src, *labels.label_paths(src).values())}
    outs = [dst, *labels.label_paths(dst).values()]
    clash = next((p for p in outs if p.resolve() in ins), None)
    if clash is not None:
        print(f"mirror: error: {clash}: an output would replace the input's own file; choose "
              f"another DST", file=sys.stderr)
        return 2
    if not a.overwrite:
        existing = [p for p in (dst, *labels.label_paths(dst).values()) if p.exists()]
        if existing:
            print(f"mirror: error: {existing[0]} exists; pass --overwrite to replace it",
                  file=sys.stderr)
            return 2
    clip = bvh.read_bvh(a.src)
    asym = asymmetry(clip)
    if a.check and asym > 1e-3:
        raise InputError(f"{a.src}: skeleton offsets are not left/right symmetric "
                         f"(max difference {asym:.4f})")
    for p in mirror_files(a.src, a.dst):
        print(f"wrote {p}")
    return 0


def main(argv=None) -> int:
    """The command: bad input is one line on stderr and exit code 2 (:func:`guard`)."""
    return guard("mirror", lambda: _main(argv))


if __name__ == "__main__":
    raise SystemExit(main())
