"""pfnn_jax.scene.spec: make_scene's checks of objects and interactions, the limb chains
of the rig, the initial state (objects resting on the terrain, characters at their starts)."""

import numpy as np
import pytest

from pfnn_jax import controller, scene
from pfnn_jax.body.rig import CMU31
from pfnn_jax.geometry.terrain import procedural
from pfnn_jax.scene.interactions import Interaction, Target
from pfnn_jax.scene.spec import limb_chains
from tests.scene.conftest import sit_like


def test_scene_validation_errors(standing):
    terr = procedural("flat", size=64)
    with pytest.raises(ValueError, match="no box named 'sofa'"):
        scene.make_scene(standing, terr, [scene.Box("a", (0, 0, 0), (1, 1, 1))], [sit_like("sofa")])
    with pytest.raises(ValueError, match="unique"):
        box = scene.Box("a", (0, 0, 0), (1, 1, 1))
        scene.make_scene(standing, terr, [box, box])
    with pytest.raises(ValueError, match="needs a duration or a clip"):
        scene.make_scene(standing, terr, [scene.Box("a", (0, 0, 0), (1, 1, 1))],
                         [Interaction("x", "a", zone=(0, 0), radius=1.0)])
    with pytest.raises(ValueError, match="target effector 'Nose': rig 'cmu31' has no effector"):
        scene.make_scene(standing, terr, [scene.Box("a", (0, 0, 0), (1, 1, 1))],
                         [sit_like("a", targets=(Target("Nose", (0, 0, 0)),))])
    with pytest.raises(ValueError, match="target effector"):
        Target("", (0, 0, 0))


def test_limb_chains_are_the_rigs_arms_and_legs_to_the_heel():
    chains = limb_chains(CMU31)
    n = CMU31.names
    assert [n[j] for j in chains["left_foot"]] == ["LeftUpLeg", "LeftLeg", "LeftFoot"]
    assert [n[j] for j in chains["right_hand"]] == [n[j] for j in CMU31.arms[1]]
    assert set(chains) == {"left_hand", "right_hand", "left_foot", "right_foot"}


def test_initial_state_puts_the_characters_at_their_starts_and_boxes_on_the_ground(standing):
    terr = procedural("slope", size=256)  # height 0.1 z
    objs = [scene.Box("crate", (0.0, 0.0, 100.0), (20.0, 30.0, 20.0), mass=5.0),
            scene.Box("wall", (0.0, 50.0, -100.0), (50.0, 50.0, 5.0))]
    spec, ost = scene.make_scene(standing, terr, objs)
    st = scene.initial_state(spec, ost, [[50.0, 0.0, 0.0], [-50.0, 0.0, 40.0]])
    assert spec.n_boxes == 2 and spec.names[:2] == ("crate", "wall")
    root = np.asarray(st.chars.traj_pos[:, controller.NOW])
    assert np.allclose(root[:, [0, 2]], [[50.0, 0.0], [-50.0, 40.0]])
    assert np.allclose(root[:, 1], [0.0, 4.0], atol=1e-3)  # on the slope
    # the movable crate rests on the highest ground under it; the static wall stays put
    assert float(st.box_pos[0, 1]) == pytest.approx(30.0 + 0.1 * 120.0, abs=1e-3)
    assert np.allclose(st.box_pos[1], [0.0, 50.0, -100.0])
    assert np.all(np.asarray(st.active) == -1)  # no interaction running
