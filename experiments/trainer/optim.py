"""The optimisers: Holden's Adam and AI4Animation's AdamWR (cosine warm restarts).

Adam is optax's; on a CPU, by default, each weight array is updated in one native pass
(``optim.one_pass``, :mod:`pfnn_jax.models.native.adam`), with the same arithmetic and state.
Its rate is constant (Holden's) or, with ``optim.schedule cosine``, warms up linearly and
decays on a cosine to a floor at the run's last step (:func:`learning_rate_schedule`).
"""

from __future__ import annotations

import math

import numpy as np
import optax

from experiments.configs.base import Config, one_pass_problem
from pfnn_jax.base.errors import InputError
from pfnn_jax.models.native import NativeUnavailable
from pfnn_jax.models.native.adam import one_pass_adam

SCHEDULES = ("constant", "cosine")


def run_steps(train_cfg, n_batches: int) -> int:
    """The steps a run trains: its epochs of ``n_batches`` batches, capped by
    ``train.max_steps`` when that is set. The training loop stops there, and the cosine
    schedule reaches its floor there."""
    full = int(train_cfg.epochs * n_batches)
    return min(full, train_cfg.max_steps) if train_cfg.max_steps > 0 else full


def total_steps(cfg: Config, steps_per_epoch: int) -> int:
    """The run's number of steps (:func:`run_steps`), at least 1."""
    return max(1, run_steps(cfg.train, steps_per_epoch))


def learning_rate_schedule(cfg: Config, steps_per_epoch: int):
    """Adam's rate: the float ``optim.learning_rate`` (``constant``), or for ``cosine`` a
    schedule (step -> rate) rising linearly from 0 over ``warmup_steps`` and falling on a
    cosine to ``lr_floor`` x the rate at the last step."""
    o = cfg.optim
    if o.schedule not in SCHEDULES:
        raise InputError(f"optim.schedule {o.schedule!r}: one of {', '.join(SCHEDULES)}")
    if not (0.0 <= o.lr_floor <= 1.0):
        raise InputError(f"optim.lr_floor {o.lr_floor}: a share of the rate, in [0, 1]")
    if o.warmup_steps < 0:
        raise InputError(f"optim.warmup_steps {o.warmup_steps}: at least 0")
    if o.schedule == "constant":
        return o.learning_rate
    n = total_steps(cfg, steps_per_epoch)
    if o.warmup_steps >= n:
        raise InputError(f"optim.warmup_steps {o.warmup_steps}: fewer than the run's {n} steps")
    return optax.warmup_cosine_decay_schedule(0.0, o.learning_rate, o.warmup_steps, n,
                                              end_value=o.learning_rate * o.lr_floor)


def make_optimizer(cfg: Config, steps_per_epoch: int):
    o = cfg.optim
    if o.name == "adam":
        if (problem := one_pass_problem(o.one_pass)) is not None:
            raise InputError(problem)
        lr = learning_rate_schedule(cfg, steps_per_epoch)
        if o.one_pass != "off":
            try:
                return one_pass_adam(lr, b1=o.b1, b2=o.b2, eps=o.eps)
            except NativeUnavailable as e:
                if o.one_pass == "on":
                    raise InputError(f"optim.one_pass on: {e}") from None
        return optax.adam(lr, b1=o.b1, b2=o.b2, eps=o.eps)
    if o.schedule != "constant":
        raise InputError(f"optim.schedule {o.schedule!r}: for adam (adamw_restarts has its own)")
    if o.name == "adamw_restarts":
        # AI4Animation's AdamWR: cosine warm restarts every Te epochs (x Tmult), weight decay
        # normalised by sqrt(batches * Te); periods are laid out up to restart_horizon epochs
        periods, t, te = [], 0, o.restart_period
        while t < o.restart_horizon:
            periods.append(te * steps_per_epoch)
            t += te
            te *= o.restart_mult
        sched = optax.join_schedules(
            [optax.cosine_decay_schedule(o.learning_rate, p, alpha=o.restart_floor) for p in periods],
            list(np.cumsum(periods)[:-1]))
        wd = o.weight_decay / math.sqrt(steps_per_epoch * o.restart_period)
        return optax.adamw(sched, b1=o.b1, b2=o.b2, eps=o.eps, weight_decay=wd)
    raise InputError(f"optim.name: unknown optimiser {o.name!r} (adam or adamw_restarts)")


def optimizer_description(cfg: Config, optimizer) -> str:
    """What ran, for run.json: the one-pass Adam, or optax's (and why, when it was asked)."""
    if hasattr(optimizer, "apply"):
        return "adam, one pass a weight array (pfnn_jax.models.native.adam)"
    if cfg.optim.name == "adam" and cfg.optim.one_pass == "auto":
        from pfnn_jax.models import native

        return f"optax.adam (one-pass kernel unavailable: {native.available()[1]})"
    return f"optax {cfg.optim.name}"
