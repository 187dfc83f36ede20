"""Holden's demo loop with his released weights (skipped without ../shared)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax import controller
from pfnn_jax.body.rig import CMU31
from pfnn_jax.controller import metrics, stick
from pfnn_jax.geometry.terrain import Heightmap
from pfnn_jax.io import export
from tests.conftest import NETWORK, RELEASE, require_shared


@pytest.fixture(scope="module")
def released():
    require_shared(NETWORK)
    params, norm, _ = export.load_network(NETWORK)
    return params, norm


def run(spec, controls, terrain=None, state=None):
    terrain = terrain or Heightmap.flat()
    state = state or controller.initial_state(spec)
    return jax.jit(controller.rollout)(spec, state, controls, terrain)


def constant(ctrl, t):
    return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (t,) + a.shape), ctrl)


def test_walk_forward_speed_cadence_contacts_finite(released):
    spec = controller.make_spec(*released, rig=CMU31)
    _, poses = run(spec, constant(controller.Control.make(move=(0.0, 1.0)), 3000))
    g = np.asarray(poses["gpos"])
    assert np.all(np.isfinite(g))
    root = np.asarray(poses["root_pos"])
    speed = np.linalg.norm(np.diff(root[:, [0, 2]], axis=0), axis=-1)[60:].mean()
    assert abs(speed - 2.5) < 0.3 * 2.5, speed  # target speed 2.5 cm/frame after settling
    assert np.all(np.diff(root[60:, 2]) > 0)  # forwards (+Z)
    ph = np.unwrap(np.asarray(poses["phase"]))
    hz = (ph[-1] - ph[60]) / (2 * np.pi) / ((len(ph) - 61) / 60)
    assert 0.6 < hz < 1.6, hz
    c = np.asarray(poses["contacts"])[60:]
    left, right = c[:, 1] > 0.5, c[:, 3] > 0.5  # toe contacts alternate
    assert 0.2 < left.mean() < 0.8 and 0.2 < right.mean() < 0.8
    assert np.corrcoef(c[:, 1], c[:, 3])[0, 1] < 0
    assert 80 < g[-1, 0, 1] < 110  # hips at standing height


def test_stop_and_go(released):
    spec = controller.make_spec(*released, rig=CMU31)
    _, poses = run(spec, stick.stop_and_go(1200))  # walk 5 s, stand 5 s, walk, stand
    root = np.asarray(poses["root_pos"])
    speed = np.linalg.norm(np.diff(root[:, [0, 2]], axis=0), axis=-1)
    assert speed[200:300].mean() > 1.5 and speed[500:600].mean() < 0.2
    assert speed[800:900].mean() > 1.5 and speed[1100:].mean() < 0.2
    ph = np.unwrap(np.asarray(poses["phase"]))
    standing = (ph[599] - ph[450]) / (2 * np.pi) / (149 / 60)
    walking = (ph[299] - ph[150]) / (2 * np.pi) / (149 / 60)
    assert standing < 0.5 * walking  # the phase slows to ~10% while standing


@pytest.mark.slow
def test_gaits_jog_crouch_strafe(released):
    spec = controller.make_spec(*released, rig=CMU31)
    out = {}
    for name in ("walk_forward", "jog_forward", "crouch_walk", "strafe"):
        _, p = run(spec, stick.get(name, 600))
        out[name] = jax.tree_util.tree_map(np.asarray, p)
    speed = {k: np.linalg.norm(np.diff(v["root_pos"][:, [0, 2]], axis=0), axis=-1)[120:].mean()
             for k, v in out.items()}
    assert speed["jog_forward"] > 1.4 * speed["walk_forward"], speed
    hips = {k: v["gpos"][120:, 0, 1].mean() for k, v in out.items()}
    assert hips["crouch_walk"] < hips["walk_forward"] - 10, hips
    face = out["strafe"]["root_dir"][120:]
    assert np.all(face[:, 2] > 0.8)  # keeps facing the camera (+Z) ...
    x = out["strafe"]["root_pos"][:, 0]
    assert abs(x[179] - x[120]) > 30  # ... while moving sideways


def test_feet_stay_on_holdens_terrain(released):
    """hmap_001_smooth: heels/toes in contact stay within 2 cm of the surface (their stance
    height above it), with the foot IK; the network's own feet do not."""
    path = require_shared(RELEASE / "heightmaps" / "hmap_001_smooth.txt")
    terr = Heightmap.from_holden_text(path)
    spec = controller.make_spec(*released, rig=CMU31)
    _, poses = run(spec, stick.circle(1200, period_s=20.0), terr,
                   controller.initial_state(spec, terrain=terr))
    p = jax.tree_util.tree_map(np.asarray, poses)
    assert np.all(np.isfinite(p["gpos"]))
    err = metrics.contact_heights(p["gpos"], p["contacts"], terr, CMU31.contact_joints, CMU31.contact_stance)
    raw = metrics.contact_heights(p["gpos_raw"], p["contacts"], terr, CMU31.contact_joints,
                                  CMU31.contact_stance)
    assert (err <= 2.0).mean() >= 0.97 and np.median(err) < 0.5, (np.percentile(err, [50, 95, 99]))
    assert (raw <= 2.0).mean() < 0.8  # the IK is what keeps them there
    pen = metrics.penetration(p["gpos"], terr, CMU31.contact_joints, CMU31.contact_stance)
    assert (pen > 2.0).mean() < 0.01


@pytest.mark.slow
def test_modes_agree(released):
    """Holden's table modes (50 precomputed phases) agree with the exact cubic (slow: the
    120 MB table is gathered every frame)."""
    ctrl = constant(controller.Control.make(move=(0.0, 1.0)), 600)
    speeds = {}
    for mode in ("cubic", "holden_cubic", "linear", "constant"):
        _, poses = run(controller.make_spec(*released, mode=mode, rig=CMU31), ctrl)
        root = np.asarray(poses["root_pos"])
        speeds[mode] = np.linalg.norm(np.diff(root[:, [0, 2]], axis=0), axis=-1)[120:].mean()
    for v in speeds.values():
        assert abs(v - speeds["cubic"]) < 0.1 * speeds["cubic"], speeds


@pytest.mark.slow
def test_vmap_over_characters(released):
    spec = controller.make_spec(*released, rig=CMU31)
    states = jax.vmap(lambda p: controller.initial_state(spec, p))(
        jnp.array([[0.0, 0, 0], [500.0, 0, 0], [0, 0, 500.0]]))
    moves = jnp.array([[0.0, 1.0], [1.0, 0.0], [0.0, 0.0]])
    ctrls = jax.vmap(lambda m: constant(controller.Control.make(move=m), 300))(moves)
    f = jax.jit(jax.vmap(controller.rollout, in_axes=(None, 0, 0, None)))
    _, poses = f(spec, states, ctrls, Heightmap.flat())
    root = np.asarray(poses["root_pos"])  # (3, T, 3)
    assert root[0, -1, 2] > 200 and root[1, -1, 0] > 600 and np.abs(root[2, -1] - [0, 0, 500]).max() < 30
