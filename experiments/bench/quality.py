"""Suite ``quality``: the motion-quality table of ``experiments.quality``."""

from __future__ import annotations


def suite_quality(quick=False):
    """How the character moves: :mod:`experiments.quality` on its default models (Holden's
    released network and ``runs/bandai/export``); also writes runs/quality/quality.md."""
    from experiments import quality

    results, md = quality.run(quality.default_models(), frames=600 if quick else 3000)
    print(md)
    rows = [{"model": name, **{k: v for k, v in r.items() if not isinstance(v, (dict, list))}}
            for name, res in results.items() for r in res["rows"]]
    met = quality.targets(results)
    return {"quality": rows, "summary": {"models": len(results),
                                         "bandai_targets_met": f"{sum(ok for _, ok in met)}/{len(met)}"},
            "floors": {name: res["floor"] for name, res in results.items()}}
