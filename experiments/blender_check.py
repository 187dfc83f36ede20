"""Import a ``motion.bvh`` of ``play`` / ``demo_scene`` into Blender and compare it with the
run's ``trace.npz`` (a real tool reading our file, not our own reader).

    blender -b --python experiments/blender_check.py -- runs/play-walk_forward/motion.bvh
    (Debian: apt-get install blender python3-numpy)

Prints the bone count, the frame range and the hips' world position (metres, Blender's
Z-up) at the first, middle and last frame; with ``trace.npz`` beside the BVH it also
prints the trace's hips at the same frames in the same axes, and the largest difference.
Debian's Blender 3.4 importer opens files with mode ``'rU'``, which Python 3.11 rejects:
the script strips the ``U`` around the import.
"""

import builtins
import sys
from pathlib import Path

import bpy

_open = builtins.open


def _open_no_u(f, mode="r", *a, **k):
    return _open(f, mode.replace("U", ""), *a, **k)


def main():
    path = Path(sys.argv[sys.argv.index("--") + 1])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    builtins.open = _open_no_u
    try:
        bpy.ops.import_anim.bvh(filepath=str(path), global_scale=0.01, frame_start=1, use_fps_scale=False)
    finally:
        builtins.open = _open
    arm = [o for o in bpy.data.objects if o.type == "ARMATURE"][0]
    lo, hi = (int(v) for v in arm.animation_data.action.frame_range)
    frames = (lo, (lo + hi) // 2, hi)
    got = []
    for f in frames:
        bpy.context.scene.frame_set(f)
        got.append(tuple(arm.matrix_world @ arm.pose.bones[0].head))
    print(f"blender: {path}: {len(arm.data.bones)} bones, frames {lo}..{hi}")
    print("blender: hips (m, Z up) at frames", frames, ":", [tuple(round(v, 3) for v in p) for p in got])
    trace = path.with_name("trace.npz")
    if trace.exists():
        import numpy as np

        g = np.load(trace)["gpos"][:, 0] / 100.0
        want = [(g[f - 1, 0], -g[f - 1, 2], g[f - 1, 1]) for f in frames]
        err = max(abs(a - b) for p, q in zip(got, want, strict=True) for a, b in zip(p, q, strict=True))
        print("blender: trace hips at the same frames:", [tuple(round(float(v), 3) for v in p) for p in want])
        print(f"blender: largest difference {err * 100:.2f} cm")


main()
