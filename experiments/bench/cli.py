"""``python -m experiments.bench --suite NAME [--quick] [--out DIR]``."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from experiments.bench.common import print_table
from experiments.bench.controller import suite_controller
from experiments.bench.data import suite_data
from experiments.bench.kernels import suite_kernels
from experiments.bench.playground import suite_playground
from experiments.bench.quality import suite_quality
from experiments.bench.scene import suite_scene
from experiments.bench.targets import suite_targets
from experiments.bench.train import suite_train
from pfnn_jax.base import atomic
from pfnn_jax.runtime import runinfo

SUITES = {"kernels": suite_kernels, "data": suite_data, "train": suite_train,
          "controller": suite_controller, "scene": suite_scene, "quality": suite_quality,
          "targets": suite_targets, "playground": suite_playground}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="kernels", choices=sorted(SUITES))
    ap.add_argument("--out", default="bench_results", help="folder for the JSON results")
    ap.add_argument("--quick", action="store_true", help="short timings, small sizes (for tests)")
    args = ap.parse_args(argv)
    info = runinfo.collect()
    print(f"pfnn-jax bench --suite {args.suite}: {info['devices']} | jax {info['versions']['jax']} | "
          f"git {info['git']['hash'][:10]}{' (dirty)' if info['git']['dirty'] else ''}")
    result = SUITES[args.suite](quick=args.quick)
    for name, rows in result.items():
        if isinstance(rows, list):
            print_table(name, rows)
    print_table("summary", [result["summary"]])
    if "targets" in result:
        print("\ntargets:", json.dumps(result["targets"]))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{args.suite}-{time.strftime('%Y%m%d-%H%M%S')}.json"
    atomic.write_json(path, {"suite": args.suite, "quick": args.quick, "run": info, **result})
    print(f"\nsaved {path}")
    return result
