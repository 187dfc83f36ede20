"""The scene tests' shared network (a T-pose standing still) and helpers."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from data_tools import synth
from pfnn_jax import controller, scene
from pfnn_jax.body.rig import CMU31
from pfnn_jax.body.skeleton import CMU31_PARENTS, fk
from pfnn_jax.geometry import quat
from pfnn_jax.models import network
from pfnn_jax.scene.interactions import Interaction, clip_from_keys


@pytest.fixture(scope="module")
def standing():
    """A controller spec whose network outputs ~Ymean: a T-pose standing still."""
    params = jax.tree_util.tree_map(lambda a: np.asarray(a) * 1e-3, network.init_pfnn(jax.random.PRNGKey(0)))
    off = synth.rest_offsets()
    _, gpos = fk(quat.identity((31,)), jnp.asarray(off), CMU31_PARENTS)
    norm = {"Xmean": np.zeros(342, np.float32), "Xstd": np.full(342, 100.0, np.float32),
            "Ymean": np.zeros(311, np.float32), "Ystd": np.ones(311, np.float32)}
    norm["Ymean"][32:32 + 93] = np.asarray(gpos).ravel()
    return controller.make_spec(params, norm, use_foot_ik=False, rig=CMU31)


def still(c=1):
    return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (c,) + a.shape), controller.Control.make())


def run(spec, st, frames, c=1):
    ctrl = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (frames,) + a.shape), still(c))
    return jax.jit(scene.rollout)(spec, st, ctrl)


def sit_like(obj="seat", **kw):
    clip = clip_from_keys({"name": "dip", "duration": 2.0, "keys": [
        {"t": 0}, {"t": 0.5, "root": [0, -20, 0], "rotations": {"LeftLeg": [60, 0, 0]}}, {"t": 1}]},
        rig=CMU31)
    return Interaction("use_" + obj, obj, zone=(0.0, -60.0), radius=30.0, clip=clip, hold=True, **kw)
