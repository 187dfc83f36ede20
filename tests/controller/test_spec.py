"""pfnn_jax.controller.spec: make_spec checks the weights against the rig and the mode
against the network; the state keeps the trajectory by axis; the controls."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax import controller
from pfnn_jax.body.rig import CMU31
from pfnn_jax.models import phase as phase_lib


def test_make_spec_refuses_weights_or_normalisation_that_do_not_fit_the_rig_and_unknown_modes(random_net):
    params, norm = random_net
    small = {**norm, "Xmean": norm["Xmean"][:-1]}
    with pytest.raises(ValueError, match="normalisation sizes"):
        controller.make_spec(params, small, rig=CMU31)
    with pytest.raises(ValueError, match="unknown phase mode 'quartic'"):
        controller.make_spec(params, norm, "quartic", rig=CMU31)
    with pytest.raises(ValueError, match="evaluated exactly"):
        controller.make_spec(params, norm, "constant", rig=CMU31, interpolation="linear")
    cut = {k: (v[..., :-1] if k == "W0" else v) for k, v in params.items()}  # one input too few
    with pytest.raises(Exception, match="controller"):
        controller.make_spec(cut, norm, rig=CMU31)


def test_table_modes_hold_holdens_fifty_phases_and_the_cubic_holds_none(random_net):
    params, norm = random_net
    assert controller.make_spec(params, norm, rig=CMU31).table is None
    spec = controller.make_spec(params, norm, "constant", rig=CMU31)
    assert spec.table["W0"].shape[0] == phase_lib.HOLDEN_TABLE_SIZE == 50
    # entry i is the phase function at phase 2 pi i / 50
    i = 7
    want = phase_lib.phase_function({"W0": params["W0"]}, 2 * np.pi * i / 50)["W0"]
    assert np.allclose(spec.table["W0"][i], want, atol=1e-5)
    assert spec.ik.hips == (2, 7)  # the rig's legs filled into the foot IK


def test_state_keeps_the_trajectory_by_axis_and_gives_it_conventionally(random_net):
    spec = controller.make_spec(*random_net, rig=CMU31)
    st = controller.initial_state(spec, (10.0, 2.0, -3.0))
    for axis in (st.traj_x, st.traj_y, st.traj_z, st.traj_dx, st.traj_dy, st.traj_dz):
        assert axis.shape == (controller.LENGTH,)
    assert st.traj_pos_by_axis.shape == (3, controller.LENGTH)
    assert st.traj_gait_by_kind.shape == (6, controller.LENGTH)
    np.testing.assert_array_equal(np.asarray(st.traj_pos), np.tile([10.0, 2.0, -3.0], (controller.LENGTH, 1)))
    np.testing.assert_array_equal(np.asarray(st.traj_dir)[:, 2], 1.0)
    np.testing.assert_array_equal(np.asarray(st.traj_gait)[:, 0], 1.0)
    many = jax.vmap(lambda p: controller.initial_state(spec, p))(jnp.zeros((4, 3)))
    assert many.traj_pos.shape == (4, controller.LENGTH, 3)  # the properties keep batch axes


def test_initial_state_stands_on_the_terrain_and_control_make_fills_the_defaults(random_net):
    from pfnn_jax.geometry.terrain import procedural

    spec = controller.make_spec(*random_net, rig=CMU31)
    terr = procedural("slope", size=256)
    st = controller.initial_state(spec, (0.0, 0.0, 100.0), terr)
    assert np.allclose(np.asarray(st.traj_pos)[:, 1], float(terr.sample(0.0, 100.0)), atol=1e-4)
    assert float(st.phase) == 0.0
    c = controller.Control.make(move=(0.0, 1.0))
    assert np.array_equal(c.camera_dir, [0.0, 0.0, 1.0]) and float(c.run) == 0.0 and c.style is None
