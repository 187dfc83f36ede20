"""The run's record: the run folder's files read back (``config.json``, ``run.json``,
``metrics.jsonl``), the loss plot and the config fields that differ between runs."""

from __future__ import annotations

import json
from pathlib import Path

from pfnn_jax.base import atomic
from pfnn_jax.base.errors import MissingInput


def _read_json(run, name):
    path = Path(run) / name
    if not path.is_file():
        raise MissingInput(f"{run}: no {name} (not a train_pfnn run folder)")
    return json.loads(path.read_text())


def read_config(run) -> dict:
    """The run's ``config.json``: every config field, and ``resolved_data``, the database."""
    return _read_json(run, "config.json")


def read_run_info(run) -> dict:
    """The run's ``run.json``: seed, data, rows, steps, devices, versions, git hash."""
    return _read_json(run, "run.json")


def read_metrics(run, up_to_step: int | None = None) -> list[dict]:
    """The run's ``metrics.jsonl``, one dict per logged step (up to ``up_to_step``)."""
    path = Path(run) / "metrics.jsonl"
    if not path.is_file():
        raise MissingInput(f"{run}: no metrics.jsonl (not a train_pfnn run folder)")
    rows = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    return rows if up_to_step is None else [m for m in rows if m["step"] <= up_to_step]


def training_minutes(run) -> dict[int, float]:
    """Minutes of the training loop's wall time (evaluations and checkpoints included,
    start-up and compilation before the loop left out) at each logged step of ``run``.

    From each row's ``train_s`` (the loop's seconds over every process of the run, resumes
    included); for rows logged before that field existed, from ``samples_s``, the rows a
    second since the process began: the steps since step 0 times the batch's rows
    (``train.batch_size`` x ``train.unroll``) over that speed, exact for a run that was
    never resumed. Step 0 is at 0."""
    metrics = read_metrics(run)
    t = read_config(run).get("train", {})
    rows_a_step = t.get("batch_size", 32) * t.get("unroll", 1)
    out = {}
    for m in metrics:
        if m["step"] == 0:
            out[0] = 0.0
        elif "train_s" in m:
            out[m["step"]] = m["train_s"] / 60.0
        elif m.get("samples_s"):
            out[m["step"]] = m["step"] * rows_a_step / m["samples_s"] / 60.0
    return out


def database_of(run) -> Path | None:
    """The database folder a run trained on, or None when the folder is not a run."""
    path = Path(run) / "config.json"
    if not path.is_file():
        return None
    return Path(json.loads(path.read_text()).get("resolved_data", ""))


def plot_loss(metrics, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    tr = [(m["step"], m["train_mse"]) for m in metrics if "train_mse" in m]
    va = [(m["step"], m["valid_mse"]) for m in metrics if "valid_mse" in m]
    fig, ax = plt.subplots(figsize=(7, 4))
    if tr:
        ax.plot(*zip(*tr, strict=True), label="train MSE (with dropout)", alpha=0.7)
    if va:
        ax.plot(*zip(*va, strict=True), "o-", label="validation MSE")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("MSE on normalised outputs")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic.replacing(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
    return path


def config_differences(old: dict, new: dict, prefix: str = "", defaults: dict | None = None) -> list[str]:
    """The dotted keys whose values differ between two config dicts. With ``defaults`` (the
    base config's dict), a field the old config does not have (written before the field
    existed) is no difference while the new value is its default."""
    diffs = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "<absent>"), new.get(k, "<absent>")
        d = defaults.get(k, "<absent>") if isinstance(defaults, dict) else "<absent>"
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += config_differences(a, b, f"{prefix}{k}.", d if isinstance(d, dict) else None)
        elif a == "<absent>" and defaults is not None and b == d:
            continue
        elif a != b:
            diffs.append(f"{prefix}{k} {a!r} -> {b!r}")
    return diffs
