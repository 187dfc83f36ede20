"""Scene objects (pfnn_jax.scene.objects, resolve): walls, crates, stacks, doors and a movable
sphere against the characters."""


import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax import controller, scene
from pfnn_jax.geometry.terrain import procedural
from tests.scene.conftest import run


def test_objects_walls_crates_stacks_doors(standing):
    """One scene (one compile), four setups far apart on a 10% slope: a character inside a
    wall, one inside a movable crate, one against a door, and two stacked boxes."""
    terr = procedural("slope", size=512)
    objs = [scene.Box("wall", (0, 100, 20), (100, 100, 10)),
            scene.Box("crate", (400, 0, 25), (20, 60, 20), mass=10.0),
            scene.Box("door", (-400, 100, 12), (45, 100, 3), hinge=(-445.0, 12.0), limits=(-1.5, 0.0)),
            scene.Box("a", (0, 0, -400), (20, 10, 20), mass=5.0),
            scene.Box("b", (5, 80, -400), (10, 10, 10), mass=1.0)]
    spec, ost = scene.make_scene(standing, terr, objs)
    st = scene.initial_state(spec, ost, [[0.0, 0.0, 0.0], [400.0, 0.0, 0.0], [-380.0, 0.0, 0.0]])
    h = lambda z: 0.1 * z  # the slope's height
    # no sinking: movable boxes rest on the highest terrain under their corners, b on a
    assert float(st.box_pos[1, 1]) == pytest.approx(60.0 + h(45.0), abs=1e-3)
    assert float(st.box_pos[3, 1]) == pytest.approx(10.0 + h(-380.0), abs=1e-3)
    assert float(st.box_pos[4, 1]) == pytest.approx(float(st.box_pos[3, 1]) + 20.0, abs=1e-3)
    st2, out = run(spec, st, 120, c=3)
    # the wall pushed character 0 straight back (-Z) and did not move
    root = np.asarray(st2.chars.traj_pos[0, controller.NOW])
    assert root[2] < -4.0 and abs(root[0]) < 1e-3
    assert np.abs(np.asarray(out["box_pos"][:, 0]) - np.asarray(st.box_pos[0])).max() < 1e-5
    # the crate was pushed away, slid (friction) and came to rest, riding the slope
    z = np.asarray(out["box_pos"][:, 1, 2])
    assert z[-1] > 30.0 and np.all(np.diff(z[60:]) >= -1e-4) and abs(z[-1] - z[-20]) < 1e-3
    np.testing.assert_allclose(np.asarray(out["box_pos"][:, 1, 1]), 60.0 + h(z + 20.0), atol=1e-3)
    # the stack stays put, no sinking, no jitter
    np.testing.assert_allclose(np.asarray(out["box_pos"][:, 4, 1]), float(st.box_pos[4, 1]), atol=1e-4)
    # the door swung away from character 2, within its limits
    yaw = np.asarray(out["box_yaw"][:, 2])
    assert yaw[-1] < -0.05 and np.all(yaw >= -1.5 - 1e-6)
    assert float(jnp.max(out["penetration"][5:])) < 1.0


def test_movable_sphere_is_pushed_and_rolls_to_rest_on_the_ground(standing):
    terr = procedural("slope", size=512)
    ball = scene.Sphere("ball", (0.0, 0.0, 35.0), 40.0, mass=5.0)  # the knees overlap it
    spec, ost = scene.make_scene(standing, terr, [ball])
    st = scene.initial_state(spec, ost, [[0.0, 0.0, 0.0]])
    assert float(st.sph_pos[0, 1]) == pytest.approx(40.0 + 0.1 * 35.0, abs=1e-3)  # on the ground
    _, out = run(spec, st, 180)  # a 9 cm shove sends it ~5 m (friction 0.3): it stops in ~2 s
    p = np.asarray(out["sph_pos"][:, 0])
    assert p[-1, 2] > 40.0 and abs(p[-1, 2] - p[-10, 2]) < 1e-3  # pushed, then at rest
    np.testing.assert_allclose(p[:, 1], 40.0 + 0.1 * p[:, 2], atol=1e-3)
    assert float(jnp.max(out["penetration"][5:])) < 1.0
