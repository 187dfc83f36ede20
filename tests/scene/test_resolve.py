"""pfnn_jax.scene.resolve on one frame of hand-placed collision spheres: a static wall
pushes the character out by the overlap, a movable crate shares the push by mass, the
object a character interacts with is exempt; largest_push against a numpy loop. Walls,
crates, doors and stacks over many frames: tests/scene/test_objects.py."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax import controller, scene
from pfnn_jax.geometry.terrain import Heightmap
from pfnn_jax.scene import resolve

RNG = np.random.default_rng(0)


def test_largest_push_sums_the_largest_push_each_way_over_the_spheres():
    depth = np.maximum(RNG.normal(size=(3, 5)), 0.0)
    nx, nz = RNG.normal(size=(2, 3, 5))
    got = np.asarray(resolve.largest_push(jnp.asarray(depth), jnp.asarray(nx), jnp.asarray(nz)))
    want = np.zeros((3, 3))
    for b in range(3):
        s = np.maximum(nx[b] ** 2 + nz[b] ** 2, 0.1)
        for axis, n in ((0, nx[b]), (2, nz[b])):
            p = depth[b] * n / s
            want[b, axis] = max(p.max(), 0.0) * (p.max() > 0) + min(p.min(), 0.0) * (p.min() < 0)
    assert np.allclose(got, want, atol=1e-6)
    # two spheres in one wall push once, not twice
    two = resolve.largest_push(jnp.array([[2.0, 2.0]]), jnp.array([[1.0, 1.0]]), jnp.zeros((1, 2)))
    assert np.allclose(two, [[2.0, 0.0, 0.0]])


@pytest.fixture(scope="module")
def wall_and_crate(standing):
    objs = [scene.Box("wall", (0.0, 100.0, 20.0), (100.0, 100.0, 10.0)),  # its front face at z = 10
            scene.Box("crate", (1000.0, 60.0, 20.0), (20.0, 60.0, 10.0), mass=30.0)]  # front at z = 10
    spec, ost = scene.make_scene(standing, Heightmap.flat(), objs)
    st = scene.initial_state(spec, ost, [[0.0, 0.0, -100.0], [1000.0, 0.0, -100.0]])
    return spec, st


def _pose(spec, x, depth):
    """(1, J, 3) joints far behind the objects but the hips' sphere, which overlaps the
    face at z = 10 by ``depth`` cm at x."""
    idx, rad = resolve.body_spheres(spec)
    hips = int(idx[0])
    g = np.tile(np.array([x, 100.0, -500.0], np.float32), (1, spec.ctrl.rig.n_joints, 1))
    g[0, hips] = (x, 60.0, 10.0 - float(rad[0]) + depth)
    return jnp.asarray(g)


def test_a_static_wall_pushes_the_root_out_by_the_overlap_and_does_not_move(wall_and_crate):
    spec, st = wall_and_crate
    fix, box_push, door_push, _ = resolve.resolve(spec, st, _pose(spec, 0.0, 4.0), jnp.array([-1]))
    assert np.allclose(fix, [[0.0, 0.0, -4.0]], atol=1e-4)
    assert np.allclose(box_push, 0.0) and np.allclose(door_push, 0.0)
    deepest = resolve.penetration(spec, st, _pose(spec, 0.0, 4.0), jnp.array([-1]))
    assert float(deepest) == pytest.approx(4.0, abs=1e-4)
    fix, *_ = resolve.resolve(spec, st, _pose(spec, 0.0, -1.0), jnp.array([-1]))  # 1 cm clear
    assert np.allclose(fix, 0.0)


def test_a_movable_crate_shares_the_push_by_mass_unless_the_character_uses_it(wall_and_crate):
    spec, st = wall_and_crate
    m_c, m = spec.settings.character_mass, 30.0
    share = m_c / (m_c + m)  # to the crate
    g = _pose(spec, 1000.0, 5.0)
    fix, box_push, *_ = resolve.resolve(spec, st, g, jnp.array([-1]))
    assert np.allclose(fix, [[0.0, 0.0, -5.0 * (1 - share)]], atol=1e-4)
    assert np.allclose(box_push[1], [0.0, 0.0, 5.0 * share], atol=1e-4) and np.allclose(box_push[0], 0.0)
    fix, box_push, *_ = resolve.resolve(spec, st, g, jnp.array([1]))  # interacting with the crate
    assert np.allclose(fix, 0.0) and np.allclose(box_push, 0.0)
    assert float(resolve.penetration(spec, st, g, jnp.array([1]))) == 0.0


def test_shift_character_moves_the_trajectory_joints_and_foot_locks(standing):
    cs = controller.initial_state(standing, (10.0, 0.0, 20.0))
    d = jnp.array([3.0, -1.0, 2.0])
    moved = resolve.shift_character(cs, d)
    assert np.allclose(moved.traj_pos, np.asarray(cs.traj_pos) + np.asarray(d))
    assert np.allclose(moved.joint_pos, np.asarray(cs.joint_pos) + np.asarray(d))
    assert np.allclose(moved.foot.heel_pos, np.asarray(cs.foot.heel_pos) + np.asarray(d))
    assert np.allclose(moved.foot.toe_pos, np.asarray(cs.foot.toe_pos) + np.asarray(d))
    same = dataclasses.replace(moved, traj_x=cs.traj_x, traj_y=cs.traj_y, traj_z=cs.traj_z,
                               joint_pos=cs.joint_pos, foot=cs.foot)
    assert np.array_equal(same.phase, cs.phase) and np.array_equal(same.traj_dir, cs.traj_dir)
