"""Suite ``data``: building databases from BVH."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def suite_data(quick=False):
    """BVH parse frames/s, database build rows/s (flat terrain) and the build's peak RSS,
    on Holden's clips in ../shared/mocap/pfnn (or, without them, the synthetic dataset)."""
    import resource

    from data_tools import build_database, synth
    from experiments.paths import REPO, shared_dir
    from pfnn_jax.io import bvh

    src = shared_dir() / "mocap" / "pfnn"
    tmpdir = Path(tempfile.mkdtemp(prefix="pfnn-bench-data-"))
    try:
        if src.exists():
            clips = sorted(str(p) for p in src.glob("*.bvh") if p.name != "rest.bvh")
            source = str(src)
        else:
            synth.write_dataset(tmpdir / "synth", minutes=1.0 if quick else 4.0, seed=0)
            clips = sorted(str(p) for p in (tmpdir / "synth").glob("*.bvh"))
            source = "data_tools.synth (../shared absent)"
        if quick:
            clips = clips[:2]
        for c in clips:  # warm up: compile the per-layout kernels once
            bvh.read_bvh(c)
        frames = 0
        t0 = time.perf_counter()
        for c in clips:
            frames += bvh.read_bvh(c).num_frames
        t_parse = time.perf_counter() - t0
        build_database.build(clips, tmpdir / "warm", progress=False)
        t0 = time.perf_counter()
        man = build_database.build(clips, tmpdir / "db", progress=False)
        t_build = time.perf_counter() - t0
        t0 = time.perf_counter()
        man_fit = build_database.build(clips, tmpdir / "fit", terrain="fit", progress=False)
        t_fit = time.perf_counter() - t0
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        subprocess.run([sys.executable, "-m", "data_tools.build_database", "--bvh", *clips, "--out",
                        str(tmpdir / "db2")], check=True, capture_output=True, cwd=REPO)
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        rows = [{"clips": len(clips), "frames": frames, "parse_frames_s": frames / t_parse,
                 "db_rows": man["rows"], "build_flat_rows_s": man["rows"] / t_build,
                 "build_fit_rows_s": man_fit["rows"] / t_fit, "build_fit_cycles_s":
                     sum(c["cycles"] for c in man_fit["clips"]) / t_fit,
                 "build_peak_rss_mb": max(peak, before) / 1024.0}]
    finally:  # the scratch folder goes, whatever happened
        shutil.rmtree(tmpdir, ignore_errors=True)
    return {"data": rows, "summary": {"source": source, **{k: v for k, v in rows[0].items()}}}
