"""Look at a clip: ``python -m data_tools.preview CLIP.bvh --out preview.png``.

Draws a filmstrip of stick-figure poses (side view, every ``--every`` frames from
``--start``), the top-down root path, and the foot heights over time, so a person can
judge a clip (real or generated) without a 3D package. Needs matplotlib.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from data_tools import features
from data_tools.profile import detect_profile
from pfnn_jax.base.errors import guard
from pfnn_jax.geometry.vec import rotate_yaw
from pfnn_jax.io import bvh


def render(path, out, start=0, every=10, count=12, scale=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    head = bvh.read_bvh(path)
    prof = detect_profile(head.names)
    clip = bvh.resample(bvh.read_bvh(path, scale=scale or prof.scale), 60.0)
    _, g = features.global_pose(clip.lrot, clip.lpos, clip.parents)
    idx = prof.indices(clip.names)
    cf = features.clip_frames(clip.lrot, clip.lpos, clip.parents, idx)
    yaw = cf.yaw
    fig = plt.figure(figsize=(16, 9))
    ax = fig.add_subplot(2, 1, 1)
    frames = [f for f in range(start, clip.num_frames, every)][:count]
    for k, f in enumerate(frames):
        p = g[f].copy()
        p[:, [0, 2]] -= g[f, idx["hips"]][[0, 2]]
        p = rotate_yaw(yaw[f], p)  # into the character's frame: a sagittal view
        off = k * 70.0
        for j, par in enumerate(clip.parents):
            if par >= 0:
                ax.plot([p[par, 2] + off, p[j, 2] + off], [p[par, 1], p[j, 1]],
                        color="C0" if "Left" in clip.names[j] or clip.names[j].startswith("L")
                        else "C3" if "Right" in clip.names[j] or clip.names[j].startswith("R")
                        else "k", lw=2)
        ax.text(off, -10, str(f), ha="center")
    ax.set_aspect("equal")
    ax.set_title(f"{Path(path).name}: side view in the character frame (forward right, cm), "
                 f"every {every} frames")
    ax2 = fig.add_subplot(2, 2, 3)
    ax2.plot(g[:, idx["hips"], 0], g[:, idx["hips"], 2])
    ax2.set_aspect("equal")
    ax2.set_title("root path, top view (cm)")
    ax3 = fig.add_subplot(2, 2, 4)
    t = np.arange(clip.num_frames) / 60.0
    for k, name in zip(idx["feet"], ("L heel", "L toe", "R heel", "R toe"), strict=True):
        ax3.plot(t, g[:, k, 1], label=name, lw=1)
    ax3.set_xlim(start / 60, (start + every * count) / 60)
    ax3.legend()
    ax3.set_title("foot joint heights (cm) over time (s)")
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def _main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("bvh")
    ap.add_argument("--out", default="preview.png")
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--count", type=int, default=12)
    a = ap.parse_args(argv)
    print(render(a.bvh, a.out, a.start, a.every, a.count))


def main(argv=None) -> int:
    """The command: bad input is one line on stderr and exit code 2 (:func:`guard`)."""
    return guard("preview", lambda: _main(argv))


if __name__ == "__main__":
    raise SystemExit(main())
