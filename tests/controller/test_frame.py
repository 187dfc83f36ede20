"""The controller step (pfnn_jax.controller.frame) against the independent numpy version of
Holden's demo loop (controller.reference), with a freshly initialised network (no ../shared
needed): the trajectory, vmapped rollouts, baseline models. The spec and the state:
tests/controller/test_spec.py."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax import controller
from pfnn_jax.body.rig import CMU31
from pfnn_jax.controller import frame, reference, stick
from pfnn_jax.geometry.terrain import Heightmap, procedural
from pfnn_jax.models import network


def test_step_matches_numpy_reference(random_net):
    params, norm = random_net
    spec = controller.make_spec(params, norm, use_foot_ik=False, rig=CMU31)
    st = controller.initial_state(spec)
    net = {**{k: np.asarray(v, np.float64) for k, v in params.items()},
           **{k: np.asarray(v, np.float64) for k, v in norm.items()}}
    terr = procedural("slope", size=256)
    step = jax.jit(controller.step)
    # Every frame starts the reference from the jitted step's own state: the two agree
    # within one frame's float32 rounding, and the check does not depend on how that
    # rounding (which varies with the CPU's vector width) grows over frames of a random net.
    for t in range(40):
        move = (0.0, 1.0) if t < 20 else (0.7, -0.7)
        run = 1.0 if t >= 30 else 0.0
        ns = reference.controller_state_numpy(st)
        st, pose = step(spec, st, controller.Control.make(move=move, run=run), terr)
        gp, _ = reference.controller_step_numpy(net, ns, move, run=run,
                                                heights=lambda x, z: 0.1 * z, rig=CMU31)
        np.testing.assert_allclose(np.asarray(pose["gpos"]), gp, atol=2e-3, err_msg=f"frame {t}")
        np.testing.assert_allclose(np.asarray(st.traj_pos), ns["pos"], atol=2e-3, err_msg=f"frame {t}")
        np.testing.assert_allclose(np.asarray(st.traj_dir), ns["dir"], atol=1e-4, err_msg=f"frame {t}")
        np.testing.assert_allclose(np.asarray(st.joint_pos), ns["joint_pos"], atol=2e-3, err_msg=f"frame {t}")
        assert float(st.phase) == pytest.approx(ns["phase"], abs=1e-4), f"frame {t}"


def test_trajectory_constants_are_running_sums_and_holdens_interpolation():
    b = np.random.default_rng(0).normal(size=(2, controller.LENGTH - controller.NOW - 1))
    np.testing.assert_allclose(b @ frame.CUMSUM, np.cumsum(b, -1), atol=1e-12)
    # post_render's future: frame i between Y's points floor((i - NOW) / 10) and the next
    y = np.random.default_rng(1).normal(size=controller.NOW // 10 + 1)
    want = []
    for i in range(controller.NOW + 1, controller.LENGTH):
        m, k = ((i - controller.NOW) / 10.0) % 1.0, i // 10 - controller.NOW // 10
        want.append((1 - m) * y[k] + m * y[k + 1])
    np.testing.assert_allclose(y @ frame.FUTURE_FROM_Y, want, atol=1e-6)


@pytest.mark.parametrize("mode", ["cubic", "constant", "linear"])
def test_rollout_vmaps_over_characters_with_own_controls(random_net, mode):
    """Vmapped characters each move as they would alone; in the table modes the batch goes
    through the entries' coefficients (network.table_forward), one character reads entries."""
    spec = controller.make_spec(*random_net, mode=mode, rig=CMU31)
    starts = jnp.array([[0.0, 0, 0], [300.0, 0, 0]])
    states = jax.vmap(lambda p: controller.initial_state(spec, p))(starts)
    ctrls = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), stick.walk_forward(20), stick.strafe(20))
    f = jax.jit(jax.vmap(controller.rollout, in_axes=(None, 0, 0, None)))
    _, poses = f(spec, states, ctrls, Heightmap.flat())
    one = jax.jit(controller.rollout)(spec, controller.initial_state(spec, starts[1]),
                                      stick.strafe(20), Heightmap.flat())[1]
    np.testing.assert_allclose(np.asarray(poses["gpos"][1]), np.asarray(one["gpos"]), atol=1e-3)
















def test_controller_drives_baseline_models_through_their_own_forward(random_net):
    """An MLP (one control point) driven as kind "mlp" moves exactly like a PFNN whose 4
    control points are that MLP's weights (the cubic through 4 equal points is the point):
    the two evaluation routes of the controller agree. MANN and linear PFNNs run finite."""
    from pfnn_jax.models import baselines

    _, norm = random_net
    sizes = (342, 64, 64, 311)
    mlp = jax.tree_util.tree_map(np.asarray, baselines.init("mlp", jax.random.PRNGKey(5), sizes))
    tiled = {k: np.repeat(v, 4, axis=0) for k, v in mlp.items()}
    terr = Heightmap.flat()
    ctl = stick.get("circle", 90)
    roll = jax.jit(controller.rollout)

    def run(spec):
        return np.asarray(roll(spec, controller.initial_state(spec), ctl, terr)[1]["gpos"])

    a = run(controller.make_spec(mlp, norm, kind="mlp", rig=CMU31))
    b = run(controller.make_spec(tiled, norm, rig=CMU31))
    np.testing.assert_allclose(a, b, atol=2e-3)
    assert np.ptp(a[:, 0, 2]) > 10  # it moved
    gating = baselines.gating_indices(CMU31)
    mann = jax.tree_util.tree_map(np.asarray, baselines.init("mann", jax.random.PRNGKey(6), sizes,
                                                             n_gating_in=len(gating)))
    spec = controller.make_spec(mann, norm, kind="mann", gating_idx=gating, rig=CMU31)
    assert np.isfinite(run(spec)).all()
    lin = jax.tree_util.tree_map(np.asarray, network.init_pfnn(jax.random.PRNGKey(7), sizes))
    assert np.isfinite(run(controller.make_spec(lin, norm, interpolation="linear", rig=CMU31))).all()
    with pytest.raises(ValueError, match="evaluated exactly"):
        controller.make_spec(lin, norm, mode="constant", interpolation="linear", rig=CMU31)
