"""The run's record: the loss plot and the config fields that differ between runs."""

from __future__ import annotations

from pfnn_jax.base import atomic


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
