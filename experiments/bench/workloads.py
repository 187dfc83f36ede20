"""The benchmarks' workloads, shared by the suites and the stage profiler
(:mod:`experiments.bench.stages`): n walking characters, alone or in the demo scene."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from experiments.bench.common import controller_network


def batch_workload(spec, n, frames):
    """The batched rows' workload: n characters from random starts (seeded by n), each
    walking its own random direction for ``frames`` frames: (states, controls)."""
    from pfnn_jax import controller

    rng = np.random.default_rng(n)
    starts = jnp.asarray(np.c_[rng.uniform(-500, 500, n), np.zeros(n), rng.uniform(-500, 500, n)],
                         jnp.float32)
    states = jax.vmap(lambda p: controller.initial_state(spec, p))(starts)
    ang = jnp.asarray(rng.uniform(0, 2 * np.pi, n), jnp.float32)
    moves = jnp.stack([jnp.sin(ang), jnp.cos(ang)], -1)

    def script(m):
        return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (frames, *a.shape)),
                                      controller.Control.make(move=m))

    return states, jax.vmap(script)(moves)



def scene_workload(n, frames, network=None):
    """The suite's workload: the demo playground (door, two chairs, a box, rough ground),
    n characters walking forwards from a row of starts, as n vmapped one-character scenes
    and as n vmapped controllers on the same terrain (states and ``frames`` controls).
    ``network``: (params, norm, source) already loaded, else :func:`controller_network`."""
    from experiments import demo_scene
    from pfnn_jax import controller, scene
    from pfnn_jax.body.rig import CMU31

    params, norm, source = network or controller_network()
    terrain = demo_scene.rugged_terrain()
    objects, interactions, _ = demo_scene.playground(terrain, CMU31)  # controller_network's rig
    cspec = controller.make_spec(params, norm, rig=CMU31)
    spec, ost = scene.make_scene(cspec, terrain, objects, interactions)
    walk = controller.Control.make(move=(0.0, 1.0))

    def per_frame(*lead):
        return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (*lead, *a.shape)), walk)

    starts = jnp.asarray(np.c_[np.linspace(-40, 40, n), np.zeros(n), np.zeros(n)], jnp.float32)
    return {
        "network": source, "params": params, "norm": norm, "terrain": terrain, "spec": spec,
        "cspec": cspec,
        "scene_states": jax.vmap(lambda p: scene.initial_state(spec, ost, p[None]))(starts),
        "ctrl_states": jax.vmap(lambda p: controller.initial_state(cspec, p, terrain))(starts),
        "scene_controls": per_frame(n, frames, 1), "ctrl_controls": per_frame(n, frames),
    }
