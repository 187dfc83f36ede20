"""``model.kind matching``: a "run" of motion matching (:mod:`pfnn_jax.models.matching`).
Nothing is trained: the training rows become the searched database, exported with the
run's normalisation, and the one-step error of a search on held-out rows stands in for
the validation MSE, so the sweeps and ``evaluate_run`` judge it like a network."""

from __future__ import annotations

import json
import time

import numpy as np

from experiments.configs.base import to_dict
from experiments.trainer.data import rig_of_database
from pfnn_jax.base import atomic
from pfnn_jax.base.errors import MissingInput
from pfnn_jax.io import export
from pfnn_jax.models import matching
from pfnn_jax.runtime import runinfo

EXPORT = export.MATCHING
VALID_EVERY = 8  # the one-step error reads every 8th held-out row (a search is costly)


def valid_rows(valid_idx):
    """The held-out rows a motion-matching one-step error reads."""
    return np.asarray(valid_idx)[::VALID_EVERY]


def one_step_mse(params, rig, X, Y, rows, norms, batch: int = 2048):
    """Per normalisation of ``norms``: the mean squared error, normalised, of the nearest
    row's Y against the true Y of ``rows``."""
    import jax
    import jax.numpy as jnp

    p = jax.tree_util.tree_map(jnp.asarray, params)
    # the database is an argument, not a constant compiled into the executable (a copy of
    # its hundreds of MB per compile)
    pred = jax.jit(lambda p, x: matching.predict(p, x, rig))
    sums = np.zeros(len(norms))
    for a in range(0, len(rows), batch):
        r = rows[a:a + batch]
        y_hat = np.asarray(pred(p, jnp.asarray(X[r])), np.float64)
        y = np.asarray(Y[r], np.float64)
        for k, n in enumerate(norms):
            sums[k] += np.sum(np.mean(((y_hat - y) / n["Ystd"]) ** 2, -1))
    return [float(s / max(len(rows), 1)) for s in sums]


def build_matching(cfg, out, data, t_start, say=print):
    """Write the run folder of a motion-matching model; returns the trainer's summary."""
    db = data.db
    if not (db / "F.npy").is_file():
        raise MissingInput(f"--data {db}: motion matching needs the rows' clip frames (F.npy); "
                           "build the database again with python -m data_tools.build_database")
    rig = rig_of_database(db)
    F = np.load(db / "F.npy", mmap_mode="r")
    say(f"{cfg.preset}: motion matching over {len(data.train_idx):,} training rows "
        f"(search every {cfg.model.search_every} frames, half-life {cfg.model.halflife:g} s)", flush=True)
    params = matching.build(data.X, data.Y, data.train_idx, F, data.ranges, rig,
                            search_every=cfg.model.search_every, halflife=cfg.model.halflife)
    rows = valid_rows(data.valid_idx)
    mse, mse_db = one_step_mse(params, rig, data.X, data.Y, rows, [data.norm, data.norm_db])
    info = runinfo.collect()
    atomic.write_json(out / "run.json", {**info, "seed": cfg.train.seed, "data": str(db),
                                         "data_sha256": data.digest, "rows": int(len(data.X)),
                                         "train_rows": int(len(data.train_idx)),
                                         "valid_rows": int(len(data.valid_idx)), "total_steps": 0,
                                         "steps_per_epoch": data.n_batches, "devices_used": 1,
                                         "optimizer": "none (motion matching)"})
    metrics = [{"step": 0, "epoch": 0.0, "valid_mse": mse, "valid_rows_read": int(len(rows))}]
    atomic.write_text(out / "metrics.jsonl", "".join(json.dumps(m) + "\n" for m in metrics))
    (out / "export").mkdir(exist_ok=True)
    with atomic.replacing(out / "export" / EXPORT) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **params, **{f"norm_{k}": v for k, v in data.norm.items()})
    rig.save(out / "export" / "rig.json")
    atomic.write_json(out / "export" / "manifest.json", {
        "format": "pfnn-jax motion matching v1", "rows": int(len(params["Y"])),
        "features": int(params["features"].shape[1]), "feature_groups": [g for g, _ in matching.GROUPS],
        "search_every": cfg.model.search_every, "halflife_s": cfg.model.halflife,
        "memory_bytes": matching.memory_bytes(params), "config": to_dict(cfg), "git": info["git"]["hash"]})
    total = time.perf_counter() - t_start
    say(f"done: motion matching, one-step valid MSE {mse:.4f} (every {VALID_EVERY}th held-out row); "
        f"{matching.memory_bytes(params) / 1e6:,.0f} MB kept; {total:.0f} s; wrote {out}/", flush=True)
    return {"valid_start": mse, "valid_end": mse, "steps": 0, "seconds": total, "params": params,
            "n_params": int(params["features"].size + params["Y"].size), "samples_s": None,
            "valid_mse_holden_norm": mse_db,
            "export_bytes": sum(f.stat().st_size for f in (out / "export").iterdir())}

