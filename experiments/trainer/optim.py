"""The optimisers: Holden's Adam and AI4Animation's AdamWR (cosine warm restarts)."""

from __future__ import annotations

import math

import numpy as np
import optax

from experiments.configs.base import Config
from pfnn_jax.io.errors import InputError


def make_optimizer(cfg: Config, steps_per_epoch: int):
    o = cfg.optim
    if o.name == "adam":
        return optax.adam(o.learning_rate, b1=o.b1, b2=o.b2, eps=o.eps)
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
