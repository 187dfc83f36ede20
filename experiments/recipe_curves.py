"""Validation MSE against training time for runs of ``train_pfnn`` side by side:

    python -m experiments.recipe_curves --run NAME=runs/bandai --run NAME2=runs/bandai-cosine \\
        --out docs/images/recipe-curves.png

Each run's ``metrics.jsonl`` gives the validation MSE at its evaluation steps and the
samples a second of each logged stretch; the training time at a step is the sum of the
stretches' batch samples over their speed (evaluation and compile time left out).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.trainer.runlog import read_config, read_metrics
from pfnn_jax.base.errors import InputError, guard


def curve(run: Path) -> tuple[list[float], list[float]]:
    """(training minutes, validation MSE) at each evaluation of ``run``."""
    rows = read_metrics(run)
    batch = read_config(run)["train"]["batch_size"]
    t, last_step, mins, mse = 0.0, 0, [], []
    for m in rows:
        if "samples_s" in m:
            t += (m["step"] - last_step) * batch / m["samples_s"]
            last_step = m["step"]
        if "valid_mse" in m:
            mins.append(t / 60.0)
            mse.append(m["valid_mse"])
    return mins, mse


def _main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m experiments.recipe_curves", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", action="append", required=True, metavar="NAME=DIR")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pfnn_jax.base import atomic

    fig, ax = plt.subplots(figsize=(7, 4))
    for spec in a.run:
        if "=" not in spec:
            raise InputError(f"--run {spec!r}: NAME=DIR")
        name, run = spec.split("=", 1)
        mins, mse = curve(Path(run))
        ax.plot(mins, mse, marker="o", ms=3, label=name)
    ax.set_xlabel("training time (minutes, evaluation left out)")
    ax.set_ylabel("validation MSE (normalised outputs)")
    ax.set_ylim(bottom=0.15, top=0.35)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    out = Path(a.out)
    with atomic.replacing(out) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    print(f"wrote {out}")
    return 0


def main(argv=None) -> int:
    return guard("recipe_curves", lambda: _main(argv))


if __name__ == "__main__":
    raise SystemExit(main())
