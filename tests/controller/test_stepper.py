"""The per-frame Stepper (pfnn_jax.controller.stepper) against the jitted step."""


import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax import controller
from pfnn_jax.base.compile_options import runtime_jit
from pfnn_jax.body import skeleton
from pfnn_jax.body.rig import CMU31
from pfnn_jax.geometry.terrain import Heightmap
from pfnn_jax.models import phase as phase_lib


def test_stepper_equals_step(random_net):
    spec = controller.make_spec(*random_net, rig=CMU31)
    st = controller.initial_state(spec)
    s = controller.Stepper(spec, st, Heightmap.flat())
    step = jax.jit(controller.step)
    c = controller.Control.make(move=(0.3, 1.0))
    for _ in range(5):  # each frame from the Stepper's own state (see the constant-mode test)
        st = s.state
        p1 = s(c)
        st, p2 = step(spec, st, c, Heightmap.flat())
    for k in p2:
        np.testing.assert_allclose(p1[k], np.asarray(p2[k]), atol=1e-5, err_msg=k)
    # local rotations: FK of lrot on the CMU hierarchy gives back the global rotations
    grot, _ = skeleton.fk(jnp.asarray(p1["lrot"]), jnp.zeros((31, 3)), skeleton.CMU31_PARENTS)
    np.testing.assert_allclose(np.abs(np.sum(np.asarray(grot) * p1["grot"], -1)), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(s.state.traj_pos), np.asarray(st.traj_pos), atol=1e-5)


def test_stepper_constant_mode_picks_the_table_entry_on_the_host(random_net):
    """In constant mode the Stepper passes the phase's table entry in itself. Every frame of
    a 90-frame run that crosses many entries: the entry it passes is the one the phase of
    its own state selects, and one jitted ``step`` from that same state gives the same pose
    and state within float32 rounding.

    Each frame starts both programs from ONE state, so the check does not depend on how
    the last bits of two differently compiled programs (which vary with the CPU's vector
    width) grow over many frames of a random network."""
    spec = controller.make_spec(*random_net, mode="constant", rig=CMU31)
    n_entries = jax.tree_util.tree_leaves(spec.table)[0].shape[0]
    s = controller.Stepper(spec, controller.initial_state(spec), Heightmap.flat())
    step = runtime_jit(controller.step)
    seen = set()
    for t in range(90):
        c = controller.Control.make(move=(0.3, 1.0) if t < 45 else (-0.5, 0.5), run=float(t > 60))
        before = s.state
        want_idx = int(phase_lib.table_interpolation(before.phase, "constant", n_entries)[0][0])
        assert s._idx == want_idx, f"frame {t}: the Stepper passes entry {s._idx}, the phase {want_idx}"
        seen.add(s._idx)
        p1 = s(c)
        st, p2 = step(spec, before, c, Heightmap.flat())
        for k in ("gpos", "root_pos", "phase"):
            np.testing.assert_allclose(p1[k], np.asarray(p2[k]), rtol=1e-5, atol=1e-4,
                                       err_msg=f"{k}, frame {t}")
        np.testing.assert_allclose(np.asarray(s.state.phase), np.asarray(st.phase), atol=1e-6,
                                   err_msg=f"phase state, frame {t}")
        np.testing.assert_allclose(np.asarray(s.state.traj_pos), np.asarray(st.traj_pos), rtol=1e-5,
                                   atol=1e-4, err_msg=f"trajectory state, frame {t}")
    assert len(seen) >= 10  # the phase moved through the table
