"""A waypoint autopilot: stick input that walks a scene's first character from waypoint to
waypoint, standing at each for its wait (so that the interaction there triggers), pure
and jit-friendly, for scripted scene walks (``experiments.demo_scene``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax.controller import NOW, Control
from pfnn_jax.scene.spec import DT, SceneState
from pfnn_jax.scene.step import step


def follow(state: SceneState, leg, wait, waypoints, arrive=25.0):
    """Stick input towards the current waypoint; on arriving, stand for the waypoint's
    wait (``wait`` < 0 while walking, else the seconds left; the interaction there
    triggers by itself), then go on to the next. Pure (jit-friendly)."""
    wp = jnp.asarray(np.asarray(waypoints, np.float32))
    leg, wait = jnp.asarray(leg, jnp.int32), jnp.asarray(wait, jnp.float32)  # ~ of a Python bool is -2
    n = wp.shape[0]
    i = jnp.minimum(leg, n - 1)
    root = state.chars.traj_pos[:, NOW]  # (C, 3)
    d = (wp[i, jnp.array([0, 1])] - root[0, jnp.array([0, 2])])
    dist = jnp.linalg.norm(d)
    walking = wait < 0
    arrive_now = walking & (dist < arrive) & (leg < n)
    zero = wp[i, 2] <= 0
    leg = jnp.where(arrive_now & zero, leg + 1, leg)  # a pass-through waypoint
    wait = jnp.where(arrive_now & ~zero, wp[i, 2], wait)  # arrived: stand for its wait
    wait = jnp.where(~walking, wait - DT, wait)
    finished = ~walking & (wait <= 0)
    leg = jnp.where(finished, leg + 1, leg)
    wait = jnp.where(finished, -1.0, wait)
    speed = jnp.clip(dist / 60.0, 0.3, 1.0)
    move = jnp.where((wait >= 0) | (leg >= n), 0.0, speed * d / jnp.maximum(dist, 1e-6))
    ctrl = Control.make(move=jnp.stack([move[0], move[1]]))
    return jax.tree_util.tree_map(lambda a: a[None], ctrl), leg, wait


def walk_waypoints(spec, state, waypoints, frames):
    """Scan :func:`pfnn_jax.scene.step` over ``frames`` frames with the stick from
    :func:`follow`: (final state, waypoints reached, per-frame outputs)."""
    def body(carry, _):
        st, leg, wait = carry
        ctrl, leg, wait = follow(st, leg, wait, waypoints)
        st, out = step(spec, st, ctrl)
        return (st, leg, wait), out

    (st, leg, _), outs = jax.lax.scan(body, (state, jnp.int32(0), jnp.float32(-1.0)), None, length=frames)
    return st, leg, outs
