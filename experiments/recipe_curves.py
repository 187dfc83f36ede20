"""Validation MSE against training time for runs of ``train_pfnn`` side by side:

    python -m experiments.recipe_curves --run NAME=runs/bandai --run NAME2=runs/bandai-cosine \\
        --out docs/images/recipe-curves.png

Each run's ``metrics.jsonl`` gives the validation MSE at its evaluation steps and the
training loop's wall time there (``train_s``; for older runs, from the mean samples a
second since the start, :func:`experiments.trainer.runlog.training_minutes`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.trainer.runlog import read_metrics, training_minutes
from pfnn_jax.base.errors import InputError, guard


def curve(run: Path) -> tuple[list[float], list[float]]:
    """(training minutes, validation MSE) at each evaluation of ``run``
    (:func:`experiments.trainer.runlog.training_minutes`)."""
    minutes = training_minutes(run)
    rows = [m for m in read_metrics(run) if "valid_mse" in m and m["step"] in minutes]
    return [minutes[m["step"]] for m in rows], [m["valid_mse"] for m in rows]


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
