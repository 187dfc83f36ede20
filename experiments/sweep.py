"""Reproducible ablation sweeps: ``python -m experiments.sweep --sweep NAME --out DIR
[--seeds N] [--preset smoke|default|paper]``.

Sweeps are defined in ``experiments/configs/sweeps.py`` (phase_function, recipe,
normalisation, baselines). Every (variant, seed) is one ``experiments.train_pfnn`` run in
``DIR/runs/`` (so an interrupted sweep resumes where it stopped); the sweep writes
``results.csv`` (one row per run), ``results.md`` (mean and std over seeds of the final
validation MSE - also measured with the database's Holden normalisation, so runs with
another normalisation compare on one scale - parameters, export size, train samples/s,
inference ms per frame, and the command that reproduces each row) and ``results.png``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from experiments import train_pfnn
from experiments.configs.sweeps import SWEEPS
from pfnn_jax.io import outputs


def inference_ms(kind, params, n_in, interpolation="cubic", reps=200):
    """ms per frame of one character's forward pass (batch 1, jitted)."""
    import jax
    import jax.numpy as jnp

    from pfnn_jax import baselines

    f = jax.jit(lambda p, x, ph: baselines.forward(kind, p, x, ph, interpolation=interpolation))
    p = jax.tree_util.tree_map(jnp.asarray, params)
    x = jnp.zeros((1, n_in))
    ph = jnp.zeros((1,))
    f(p, x, ph).block_until_ready()
    t0 = time.perf_counter()
    for _ in range(reps):
        f(p, x, ph).block_until_ready()
    return (time.perf_counter() - t0) / reps * 1e3


def run_sweep(name, out, seeds=1, preset="smoke", cache=None, extra=()):
    if name not in SWEEPS:
        raise ValueError(f"unknown sweep {name!r}; available: {', '.join(SWEEPS)}")
    out = Path(out)
    outputs.claim(out, "sweep", recognise=lambda p: (p / "runs").is_dir() or (p / "results.md").is_file())
    with outputs.FolderLock(out, "sweep"):
        return _run_locked(name, out, seeds, preset, cache, extra)


def _run_locked(name, out, seeds, preset, cache, extra):
    rows = []
    for v, (label, overrides) in enumerate(SWEEPS[name]):
        for seed in range(seeds):
            run_dir = out / "runs" / f"v{v}-s{seed}"
            argv = ["--preset", preset, "--seed", str(seed), "--out", str(run_dir), *extra]
            for k, val in overrides.items():
                argv += [f"--{k}", str(val)]
            if cache:
                argv += ["--cache", str(cache)]
            print(f"[{name}] {label} (seed {seed})", flush=True)
            res = train_pfnn.main(argv)
            cfg = json.loads((run_dir / "config.json").read_text())
            n_in = res["params"]["W0"].shape[-1] - (2 if cfg["model"]["kind"] == "mlp_phase" else 0)
            rows.append({
                "sweep": name, "variant": label, "seed": seed,
                "valid_mse": res["valid_end"], "valid_mse_holden_norm": res["valid_mse_holden_norm"],
                "params": res["n_params"], "export_mb": res["export_bytes"] / 1e6,
                "train_samples_s": res["samples_s"],
                "inference_ms": inference_ms(cfg["model"]["kind"], res["params"], n_in,
                                             cfg["model"]["interpolation"]),
                "command": "python -m experiments.train_pfnn " + " ".join(
                    shlex.quote(a) for a in argv if a not in ("--out", str(run_dir))),
            })
    write_results(out, rows)
    return rows


def write_results(out, rows):
    keys = list(rows[0])
    tmp = out / "results.csv.tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, out / "results.csv")
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    lines = ["| variant | valid MSE | valid MSE (Holden norm.) | parameters | export MB | "
             "train samples/s | inference ms/frame | reproduce |", "|" + "---|" * 8]
    summary = []
    for v in variants:
        rs = [r for r in rows if r["variant"] == v]

        def ms(key, rs=rs):
            a = np.array([r[key] for r in rs], float)
            return a.mean(), a.std()

        vm, vs = ms("valid_mse")
        hm, hs = ms("valid_mse_holden_norm")
        summary.append((v, hm, hs))
        lines.append(f"| {v} | {vm:.4f} +- {vs:.4f} | {hm:.4f} +- {hs:.4f} | {rs[0]['params']:,} | "
                     f"{rs[0]['export_mb']:.1f} | {ms('train_samples_s')[0]:,.0f} | "
                     f"{ms('inference_ms')[0]:.3f} | `{rs[0]['command']}` |")
    n_seeds = len({r["seed"] for r in rows})
    text = (f"# Sweep `{rows[0]['sweep']}` ({n_seeds} seed(s); mean +- std over seeds)\n\n"
            + "\n".join(lines) + "\n")
    (out / "results.md.tmp").write_text(text)
    os.replace(out / "results.md.tmp", out / "results.md")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(8, 0.6 * len(summary) + 1.5))
        ax.barh([s[0] for s in summary], [s[1] for s in summary], xerr=[s[2] for s in summary],
                color="C0", alpha=0.8)
        ax.invert_yaxis()
        ax.set_xlabel("final validation MSE (database's Holden normalisation)")
        ax.set_title(f"sweep {rows[0]['sweep']}")
        fig.tight_layout()
        fig.savefig(out / "results.png", dpi=90)
        plt.close(fig)
    except ImportError:
        pass
    print(text)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweep", required=True, choices=sorted(SWEEPS))
    ap.add_argument("--out", required=True)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--preset", default="smoke", choices=["smoke", "default", "paper"])
    ap.add_argument("--cache", default=None)
    ap.add_argument("--max-steps", type=int, default=None, help="cap every run's steps")
    a = ap.parse_args(argv)
    if a.seeds < 1:
        ap.error("--seeds must be >= 1")
    if a.max_steps is not None and a.max_steps < 1:
        ap.error(f"--max-steps must be >= 1, got {a.max_steps}")
    extra = ["--max-steps", str(a.max_steps)] if a.max_steps else []
    try:
        run_sweep(a.sweep, a.out, a.seeds, a.preset, a.cache, extra)
    except outputs.OutputError as e:
        print(f"sweep: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
