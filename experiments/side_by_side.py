"""Models side by side on one control: ``play`` for each, its recorded viewer screenshotted
in headless Chromium at the same frame, the shots in one labelled picture.

    python -m experiments.side_by_side --weights DIR [--weights DIR ...] [--label NAME ...]
        [--control walk_forward] [--frames 240] --out PICTURE.png

Each ``--weights`` is anything ``play`` loads (an export, Holden's folder, a motion-matching
export); ``--label`` names them in order (default: the folder's name). Needs Chromium
(``make setup`` installs it).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from pfnn_jax.base.errors import InputError, guard


def side_by_side(entries, path, frames=240, control="walk_forward", size=(480, 540)):
    """``entries``: (label, weights folder, extra ``play`` arguments) each; writes ``path``
    (atomically) with one shot per entry at frame ``frames - 30``."""
    from PIL import Image, ImageDraw, ImageFont

    from experiments import play
    from experiments.playground.browser import Browser

    shots = []
    with tempfile.TemporaryDirectory() as tmp, Browser(width=size[0], height=size[1]) as b:
        for k, (label, weights, extra) in enumerate(entries):
            out = Path(tmp) / f"run{k}"
            rc = play.main(["--weights", str(weights), "--control", control, "--frames", str(frames),
                            *extra, "--out", str(out), "--quiet"])
            if rc:
                raise InputError(f"play --weights {weights} failed (exit {rc})")
            b.open(f"file://{out / 'viewer.html'}#f={frames - 30}")
            b.wait_for("Number(document.body.dataset.framesDrawn || 0) >= 1", 60)
            time.sleep(0.5)
            shot = Image.open(b.screenshot(Path(tmp) / f"{k}.png")).convert("RGB")
            img = Image.new("RGB", (shot.width, shot.height + 36), (32, 36, 44))
            img.paste(shot, (0, 0))
            try:
                font = ImageFont.load_default(size=24)
            except TypeError:  # Pillow < 10.1
                font = ImageFont.load_default()
            ImageDraw.Draw(img).text((12, shot.height + 4), label, fill=(255, 255, 255), font=font)
            shots.append(img)
    w, h = shots[0].size
    canvas = Image.new("RGB", (w * len(shots), h))
    for i, im in enumerate(shots):
        canvas.paste(im, (i * w, 0))
    path = Path(path)
    tmp_png = path.with_name(path.name + ".tmp.png")
    canvas.save(tmp_png)
    tmp_png.replace(path)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.side_by_side",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", action="append", required=True)
    ap.add_argument("--label", action="append", default=None)
    ap.add_argument("--control", default="walk_forward")
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)

    def run():
        labels = a.label or [Path(w).name for w in a.weights]
        if len(labels) != len(a.weights):
            raise InputError(f"--label: {len(labels)} labels for {len(a.weights)} --weights")
        if a.frames < 60:
            raise InputError(f"--frames {a.frames}: at least 60")
        entries = [(lb, w, []) for lb, w in zip(labels, a.weights, strict=True)]
        side_by_side(entries, a.out, a.frames, a.control)
        print(f"wrote {a.out}")

    return guard("side_by_side", run)


if __name__ == "__main__":
    sys.exit(main())
