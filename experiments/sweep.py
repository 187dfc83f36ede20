"""Reproducible ablation sweeps: ``python -m experiments.sweep --sweep NAME --out DIR
[--seeds 3] [--preset smoke|default|paper|bandai] [--data DB] [--max-steps N] [--frames 3000]
[--variants I,J]``.

Sweeps are defined in ``experiments/configs/sweeps.py`` (phase_function, recipe, data,
bandai_levers, phase_source, matching, normalisation, baselines); ``--variants`` runs only
the variants at those places in the list (from 0). Every (variant, seed) is one
``experiments.train_pfnn`` run in ``DIR/runs/``, held out on ONE split of whole clips for
every seed and variant (the preset's ``data.split_seed``, or 0), then judged two ways
(:mod:`experiments.evaluate_run`): the one-step error per output block on the held-out
clips (database normalisation, and cm for positions), and rollouts through the controller
on the network's Rig (skating before IK, speed error, cadence, time to stop, jitter,
diverged rollouts). A finished run (``runs/*/eval.json`` with the same command) is not
redone, so an interrupted sweep continues where it stopped. The sweep writes
``results.csv`` (every run), ``results.md`` (mean +- std over seeds, an automatic reading
that calls a lead smaller than the spread over seeds a tie, and the command that
reproduces each row) and ``results.png`` (bars with error bars).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import shlex
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from experiments import train_pfnn, trainer
from experiments.configs.sweeps import SWEEPS
from pfnn_jax.base import atomic, outputs
from pfnn_jax.base.atomic import write_text
from pfnn_jax.base.errors import InputError, guard


def inference_ms(kind, params, n_in, interpolation="cubic", reps=200, rig=None):
    """ms per frame of one character's forward pass (batch 1, jitted). MANN and motion
    matching need ``rig`` (MANN's gating columns; matching's features): matching's is a
    search's time and a played frame's, averaged over the frames between searches."""
    import jax
    import jax.numpy as jnp

    from pfnn_jax.models import baselines

    if kind == "matching":
        return matching_frame_ms(params, rig, n_in, reps)

    gi = baselines.condition_indices(kind, rig)
    f = jax.jit(lambda p, x, ph: baselines.forward(kind, p, x, ph, interpolation=interpolation,
                                                   gating_idx=gi))
    p = jax.tree_util.tree_map(jnp.asarray, params)
    x = jnp.zeros((1, n_in))
    ph = jnp.zeros((1,))
    f(p, x, ph).block_until_ready()
    t0 = time.perf_counter()
    for _ in range(reps):
        f(p, x, ph).block_until_ready()
    return (time.perf_counter() - t0) / reps * 1e3


def _matching_bytes(params):
    from pfnn_jax.models import matching

    return matching.memory_bytes(params)


def matching_frame_ms(params, rig, n_in, reps=50):
    """ms per frame of motion matching: (search + (N - 1) played frames) / N, each timed
    as a jitted call of :func:`pfnn_jax.models.matching.output`."""
    import jax
    import jax.numpy as jnp

    from pfnn_jax.models import matching

    p = jax.tree_util.tree_map(jnp.asarray, params)
    f = jax.jit(lambda p, s, x: matching.output(p, x, s, rig))  # p an argument, not a constant
    x = jnp.zeros((n_in,))
    s0 = matching.initial_state(rig)

    def timed(state):
        jax.block_until_ready(f(p, state, x))
        t0 = time.perf_counter()
        for _ in range(reps):
            jax.block_until_ready(f(p, state, x))
        return (time.perf_counter() - t0) / reps * 1e3

    searching = timed(s0)  # row -1: every call searches
    _, s1 = f(p, s0, x)
    playing = timed({**s1, "since": jnp.int32(0), "row": jnp.int32(int(np.argmax(params["next"] >= 0)))})
    n = int(params["search_every"])
    return (searching + (n - 1) * playing) / n


def run_sweep(name, out, seeds=3, preset="smoke", cache=None, extra=(), *, rollouts=True,
              frames=3000, progress=None, estimate=True, phase_db=None, manifold_db=None,
              variants=None):
    """Train and judge every (variant, seed) of sweep ``name`` into ``out``; returns the rows.
    Finished runs (``runs/*/eval.json``) are not redone, so an interrupted sweep continues.
    ``variants``: indices into the sweep's variant list to run (None: all); a run keeps its
    folder ``runs/v{index}-s{seed}``, so a later call with more variants reuses it.
    ``phase_db``: the database with a learned phase that ``{phase_db}`` in a variant names;
    ``manifold_db``: the one that also carries its phase manifold (``train_phase
    --manifold``), ``{manifold_db}``."""
    if name not in SWEEPS:
        raise InputError(f"unknown sweep {name!r}; available: {', '.join(SWEEPS)}")
    n_var = len(SWEEPS[name])
    if variants is not None:
        bad = [v for v in variants if not 0 <= v < n_var]
        if bad or not variants:
            listed = "; ".join(f"{i} {lab}" for i, (lab, _) in enumerate(SWEEPS[name]))
            raise InputError(f"--variants {','.join(map(str, variants))}: sweep {name} has variants "
                             f"0-{n_var - 1}: {listed}")
    values = {"phase_db": None if phase_db is None else str(check_phase_db(phase_db)),
              "manifold_db": None if manifold_db is None else str(check_phase_db(manifold_db, manifold=True))}
    out = Path(out)
    outputs.claim(out, "sweep", recognise=lambda p: (p / "runs").is_dir() or (p / "results.md").is_file())
    with outputs.FolderLock(out, "sweep"):
        return _run_locked(name, out, seeds, preset, cache, list(extra), rollouts, frames, progress,
                           estimate, values, variants)


def check_phase_db(folder, manifold=False) -> Path:
    """``folder`` as a database with a learned phase (``train_phase``'s output; with
    ``manifold``, written with ``--manifold``), or one clear error naming it."""
    folder = Path(folder)
    flag = "--manifold-db" if manifold else "--phase-db"
    man = folder / "manifest.json"
    if not man.is_file():
        raise InputError(f"{flag} {folder}: no manifest.json there (the output of "
                         "python -m experiments.train_phase --data DB --out DIR)")
    try:
        source = json.loads(man.read_text()).get("phase_source")
    except (OSError, ValueError) as e:
        raise InputError(f"{flag} {man}: unreadable ({e})") from None
    if not source:
        raise InputError(f"{flag} {folder}: its manifest has no phase_source, so its phase is "
                         "the labelled one (write one with python -m experiments.train_phase)")
    if manifold and not source.get("manifold"):
        raise InputError(f"{flag} {folder}: its X and Y carry no phase manifold (write it with "
                         "python -m experiments.train_phase --manifold)")
    return folder


def _fill(name, key, value, values):
    """A variant's override value with ``{phase_db}`` replaced, or one clear error."""
    value = str(value)
    for k, v in values.items():
        token = "{" + k + "}"
        if token in value:
            if v is None:
                raise InputError(f"sweep {name}: its variants' {key} needs --{k.replace('_', '-')} DIR")
            value = value.replace(token, v)
    return value


def _held_out(db, split_seed, valid_fraction=0.1):
    from experiments import trainer

    X, Y, Pr, norm, ranges, _, groups = trainer.load_database(db)
    _, valid_idx = trainer.split_by_clip(ranges, valid_fraction, split_seed, groups)
    return X, Y, Pr, norm, valid_idx


def _plan(name, out, seeds, preset, cache, extra, values=None, variants=None):
    """(label, seed, run folder, train_pfnn argv, the command that reproduces it) per run
    (of the ``variants`` indices only, when given)."""
    values = values or {}
    plan = []
    for v, (label, overrides) in enumerate(SWEEPS[name]):
        if variants is not None and v not in variants:
            continue
        for seed in range(seeds):
            run_dir = out / "runs" / f"v{v}-s{seed}"
            argv = ["--preset", preset, "--seed", str(seed), *extra]
            if not any(a.startswith("--data.split_seed") for a in extra) and preset != "bandai":
                argv += ["--data.split_seed", "0"]  # one held-out set for every seed and variant
            for k, val in overrides.items():
                argv += [f"--{k}", _fill(name, k, val, values)]
            if cache:
                argv += ["--cache", str(cache)]
            command = "python -m experiments.train_pfnn " + " ".join(shlex.quote(a) for a in argv)
            plan.append((label, seed, run_dir, argv, command))
    return plan


def _finished(run_dir, command):
    done = run_dir / "eval.json"
    if done.exists():
        row = json.loads(done.read_text())
        if row.get("command") == command:
            return row
    return None


def _train_and_judge(name, label, seed, run_dir, argv, command, held_out, rollouts, frames):
    from experiments import evaluate_run

    t0 = time.perf_counter()
    res = train_pfnn.main([*argv, "--out", str(run_dir)])
    cfg = trainer.read_config(run_dir)
    kind = cfg["model"]["kind"]
    rig = trainer.rig_of_database(Path(cfg["resolved_data"]))
    n_in = rig.layout.x_dim if kind == "matching" else (
        res["params"]["W0"].shape[-1] - (2 if kind == "mlp_phase" else 0))
    row = {
        "sweep": name, "variant": label, "seed": seed,
        "valid_mse": res["valid_end"], "valid_mse_holden_norm": res["valid_mse_holden_norm"],
        "params": res["n_params"], "export_mb": res["export_bytes"] / 1e6,
        "train_samples_s": res["samples_s"], "train_seconds": res["seconds"],
        "train_steps": res["steps"], "batch_size": cfg["train"]["batch_size"],
        "inference_ms": inference_ms(kind, res["params"], n_in, cfg["model"]["interpolation"], rig=rig),
        "model_mb": (_matching_bytes(res["params"]) if kind == "matching" else res["n_params"] * 4) / 1e6,
    }
    if rollouts:
        db = cfg["resolved_data"]
        if db not in held_out:
            held_out[db] = _held_out(Path(db), cfg["data"]["split_seed"] if cfg["data"]["split_seed"] >= 0
                                     else seed, cfg["data"]["valid_fraction"])
        ev = evaluate_run.evaluate(run_dir, held_out[db], frames=frames)
        write_text(run_dir / "rollouts.json", json.dumps(ev.pop("rows"), indent=1, default=float))
        row.update(ev)
    row["command"] = command
    row["wall_seconds"] = time.perf_counter() - t0
    return row


PILOT_STEPS = 300


def _steady_steps_per_s(metrics, batch):
    """Training steps per second after the first logged chunk (so without the compile),
    from the cumulative samples/s the trainer logs; None with fewer than two records."""
    recs = [(m["step"], m["step"] * batch / m["samples_s"]) for m in metrics if m.get("samples_s")]
    if len(recs) < 2 or recs[-1][1] <= recs[0][1]:
        return None
    (s0, t0), (s1, t1) = recs[0], recs[-1]
    return (s1 - s0) / (t1 - t0)


def planned_steps(argv, train_rows) -> int:
    """The steps a run of ``train_pfnn argv`` on ``train_rows`` rows takes, as the trainer
    resolves them: its epochs, capped by its train.max_steps (the preset's or --max-steps')."""
    cfg, _ = train_pfnn.parse(argv)
    return trainer.run_steps(cfg.train, train_rows // cfg.train.batch_size)


def estimate_seconds(name, out, pending, done_rows, max_steps, held_out, rollouts, frames):
    """Seconds per run and how it was measured: the mean wall time of this sweep's finished
    runs, or else a pilot run (the first pending variant, ``PILOT_STEPS`` steps, judged in
    full) scaled to the run's steps at the pilot's training speed."""
    timed = [r["wall_seconds"] for r in done_rows if "wall_seconds" in r]
    if timed:
        return float(np.mean(timed)), f"the mean of {len(timed)} finished run(s)"
    label, seed, _, argv, command = pending[0]
    pilot = out / ".pilot"  # ours: inside the locked sweep folder, never a user's
    shutil.rmtree(pilot, ignore_errors=True)  # a killed sweep's pilot: restart it cold
    steps = PILOT_STEPS if max_steps is None else min(PILOT_STEPS, max_steps)
    with contextlib.redirect_stdout(io.StringIO()):
        # (no warm-up: a preset's warm-up may be longer than the pilot; speed is unchanged)
        row = _train_and_judge(name, label, seed, pilot, [*argv, "--max-steps", str(steps),
                                                          "--train.log_every", "50",
                                                          "--optim.warmup_steps", "0"],
                               command, held_out, rollouts, frames)
    run, metrics = trainer.read_run_info(pilot), trainer.read_metrics(pilot)
    shutil.rmtree(pilot)
    full = planned_steps(argv, run["train_rows"])  # (the pilot's config has the pilot's cap)
    steps_s = _steady_steps_per_s(metrics, row["batch_size"]) or row["train_samples_s"] / row["batch_size"]
    per_run = row["wall_seconds"] + max(0, full - row["train_steps"]) / steps_s
    return per_run, (f"a {row['train_steps']}-step pilot of {label!r} ({row['wall_seconds']:.0f} s) "
                     f"scaled to {full:,} steps at {steps_s:,.0f} steps/s; variants differ")


def _run_locked(name, out, seeds, preset, cache, extra, rollouts, frames, progress, estimate=True,
                values=None, variants=None):
    from tqdm import tqdm

    plan = _plan(name, out, seeds, preset, cache, extra, values, variants)
    finished = {k: _finished(p[2], p[4]) for k, p in enumerate(plan)}
    pending = [p for k, p in enumerate(plan) if finished[k] is None]
    held_out, t0 = {}, time.perf_counter()
    max_steps = int(extra[extra.index("--max-steps") + 1]) if "--max-steps" in extra else None
    if pending and estimate:
        per_run, basis = estimate_seconds(name, out, pending, [r for r in finished.values() if r],
                                          max_steps, held_out, rollouts, frames)
        print(f"[{name}] {len(pending)} of {len(plan)} runs to do: about "
              f"{per_run * len(pending) / 60:.0f} min on this machine ({per_run:.0f} s per run, from "
              f"{basis})", flush=True)
    tty = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(total=len(plan), unit="run", desc=f"sweep {name}", disable=not tty, file=sys.stderr)
    rows, trained = [], 0
    for k, (label, seed, run_dir, argv, command) in enumerate(plan):
        if finished[k] is not None:
            rows.append(finished[k])
            bar.update()
            continue
        print(f"[{name}] {label} (seed {seed})", flush=True)
        row = _train_and_judge(name, label, seed, run_dir, argv, command, held_out, rollouts, frames)
        write_text(run_dir / "eval.json", json.dumps(row, indent=1, default=float))
        rows.append(row)
        trained += 1
        bar.update()
        left = len(plan) - len(rows)
        if left:
            eta = (time.perf_counter() - t0) / trained * left
            print(f"[{name}] {len(rows)}/{len(plan)} runs done; about {eta / 60:.0f} min left", flush=True)
    bar.close()
    write_results(out, rows)
    return rows


ONE_STEP = [("mse", "valid MSE"), ("mse_root_vel", "root vel"), ("mse_root_angvel", "root turn"),
            ("mse_dphase", "phase"), ("mse_contacts", "contacts"), ("mse_future_pos", "future pos"),
            ("mse_future_dir", "future dir"), ("mse_joint_pos", "joint pos"), ("mse_joint_vel", "joint vel"),
            ("mse_joint_rot", "joint rot"), ("joint_pos_cm", "joint pos (cm)"),
            ("future_pos_cm", "future pos (cm)")]
ROLLOUT = [("skating", "skating before IK (cm/frame)"), ("skating_after_ik", "after IK"),
           ("speed_error", "speed error"),
           ("cadence_hz", "cadence (Hz)"), ("time_to_stop_s", "time to stop (s)"),
           ("time_to_turn_s", "time to turn 90% (s)"),
           ("jitter", "jitter (cm/frame^2)"), ("diverged", "diverged rollouts")]
LOWER_IS_BETTER = {"mse", "skating", "skating_after_ik", "speed_error", "time_to_stop_s", "time_to_turn_s",
                   "jitter", "diverged", "joint_pos_cm", "future_pos_cm"}


def model_mb(row) -> float:
    """MB the model keeps at run time: its float32 parameters, or motion matching's
    database (features, poses, tables)."""
    return row["model_mb"] if "model_mb" in row else row["params"] * 4 / 1e6


def _ms(rs, k):
    v = np.array([r[k] for r in rs if k in r and r[k] is not None], float)
    v = v[np.isfinite(v)]
    return (float(v.mean()), float(v.std())) if len(v) else (float("nan"), float("nan"))


def reading(rows, variants, metrics):
    """One sentence per metric: the best variant, and whether its lead over the next is
    larger than the spread over seeds (else a tie)."""
    out = []
    if len({r["seed"] for r in rows}) < 2:
        return ["one seed: no spread over seeds, so no lead can be told from noise (use --seeds 3)."]
    for k, label in metrics:
        stats = [(v, *_ms([r for r in rows if r["variant"] == v], k)) for v in variants]
        stats = [s for s in stats if np.isfinite(s[1])]
        if len(stats) < 2:
            continue
        stats.sort(key=lambda s: s[1], reverse=k not in LOWER_IS_BETTER)
        if k == "cadence_hz":
            continue  # no better direction: compared with the data's in the README
        (b, bm, bs), (n, nm, ns) = stats[0], stats[1]
        sure = abs(bm - nm) > bs + ns
        out.append(f"{label}: **{b}** {'leads' if sure else 'ties with'} {n} ({bm:.4g} +- {bs:.2g} vs "
                   f"{nm:.4g} +- {ns:.2g}){'' if sure else ', a difference within the spread over seeds'}.")
    return out


def write_results(out, rows):
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with atomic.replacing(out / "results.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    n_seeds = len({r["seed"] for r in rows})
    have_roll = any("skating" in r for r in rows)
    one = [m for m in ONE_STEP if any(m[0] in r for r in rows)] or [("valid_mse", "valid MSE")]
    lines = [f"# Sweep `{rows[0]['sweep']}` ({n_seeds} seed(s); mean +- std over seeds)", ""]
    lines += ["One-step error on the held-out clips (database normalisation; positions also in cm):", "",
              "| variant | " + " | ".join(lb for _, lb in one)
              + " | parameters | model MB | train samples/s | inference ms/frame |",
              "|" + "---|" * (len(one) + 5)]
    for v in variants:
        rs = [r for r in rows if r["variant"] == v]
        cells = [f"{m:.4f} +- {s:.4f}" for m, s in (_ms(rs, k) for k, _ in one)]
        sps = _ms(rs, "train_samples_s")[0]
        lines.append(f"| {v} | " + " | ".join(cells) + f" | {rs[0]['params']:,} | {model_mb(rs[0]):,.1f} | "
                     + ("none" if not np.isfinite(sps) else f"{sps:,.0f}")
                     + f" | {_ms(rs, 'inference_ms')[0]:.3f} |")
    if have_roll:
        lines += ["", "Rollouts through the controller (walk_forward, circle, stop_and_go, jog_forward "
                  "on flat and noise terrain):", "",
                  "| variant | " + " | ".join(lb for _, lb in ROLLOUT) + " |",
                  "|" + "---|" * (len(ROLLOUT) + 1)]
        for v in variants:
            rs = [r for r in rows if r["variant"] == v]
            cells = []
            for k, _ in ROLLOUT:
                m, s = _ms(rs, k)
                if k == "diverged":
                    cells.append(f"{sum(r['diverged'] for r in rs)} / {sum(r['rollouts'] for r in rs)}")
                else:
                    cells.append(f"{m:.3f} +- {s:.3f}")
            lines.append(f"| {v} | " + " | ".join(cells) + " |")
    lines += ["", "Reading (automatic; a lead smaller than the two spreads over seeds is a tie):", ""]
    lines += [f"- {x}" for x in reading(rows, variants, one[:1] + (ROLLOUT if have_roll else []))]
    lines += ["", "Reproduce a row (add `--out DIR`):", ""]
    lines += [f"- {v}: `{next(r for r in rows if r['variant'] == v)['command']}`" for v in variants]
    text = "\n".join(lines) + "\n"
    write_text(out / "results.md", text)
    _plot(out, rows, variants, one[:1] + (ROLLOUT[:3] if have_roll else []))
    print(text)


def _plot(out, rows, variants, metrics):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 0.5 * len(variants) + 1.8),
                             sharey=True, squeeze=False)
    for ax, (k, label) in zip(axes[0], metrics, strict=True):
        st = [_ms([r for r in rows if r["variant"] == v], k) for v in variants]
        ax.barh(variants, [m for m, _ in st], xerr=[s for _, s in st], color="C0", alpha=0.8, capsize=3)
        ax.set_xlabel(label)
    axes[0][0].invert_yaxis()
    fig.suptitle(f"sweep {rows[0]['sweep']} (mean +- std over seeds)")
    fig.tight_layout()
    with atomic.replacing(out / "results.png") as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweep", required=True, choices=sorted(SWEEPS))
    ap.add_argument("--out", required=True)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--preset", default="smoke", choices=["smoke", "default", "paper", "bandai"])
    ap.add_argument("--data", default=None, help="a build_database folder to use instead of the preset's")
    ap.add_argument("--cache", default=None)
    ap.add_argument("--max-steps", type=int, default=None, help="cap every run's steps")
    ap.add_argument("--frames", type=int, default=3000, help="frames per rollout")
    ap.add_argument("--no-rollouts", action="store_true", help="one-step errors only")
    ap.add_argument("--phase-db", default=None,
                    help="a database with a learned phase (experiments.train_phase), for phase_source")
    ap.add_argument("--manifold-db", default=None,
                    help="a database with a learned phase and its manifold (experiments.train_phase "
                         "--manifold), for phase_source")
    ap.add_argument("--variants", default=None, metavar="I,J",
                    help="run only these variants (indices into the sweep's list, from 0)")
    a = ap.parse_args(argv)
    if a.seeds < 1:
        ap.error("--seeds must be >= 1")
    if a.max_steps is not None and a.max_steps < 1:
        ap.error(f"--max-steps must be >= 1, got {a.max_steps}")
    if a.frames < 200:
        ap.error(f"--frames must be at least 200, got {a.frames}")
    try:
        variants = None if a.variants is None else [int(v) for v in a.variants.split(",")]
    except ValueError:
        ap.error(f"--variants takes comma-separated indices such as 0,3; got {a.variants!r}")
    extra = ["--max-steps", str(a.max_steps)] if a.max_steps else []
    if a.data:
        extra += ["--data", a.data]
    return guard("sweep", lambda: run_sweep(a.sweep, a.out, a.seeds, a.preset, a.cache, extra,
                                            rollouts=not a.no_rollouts, frames=a.frames,
                                            phase_db=a.phase_db, manifold_db=a.manifold_db,
                                            variants=variants))


if __name__ == "__main__":
    sys.exit(main())
