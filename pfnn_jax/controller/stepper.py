"""One character stepped one frame per call, with the state and the pose packed into one
array each (:class:`Stepper`), for interactive loops."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax.base.compile_options import runtime_jit
from pfnn_jax.controller.frame import step
from pfnn_jax.controller.spec import Control, ControllerSpec, ControllerState
from pfnn_jax.geometry.terrain import Heightmap
from pfnn_jax.models import phase as phase_lib


class Stepper:
    """One character stepped one frame per call, for an interactive loop.

    Equivalent to calling the jitted :func:`step` each frame, but the state and the pose
    cross the jit boundary as ONE packed float32 array each: every output array of a jitted
    call costs several microseconds on a CPU, and ``step`` returns 29 of them, which
    would double the frame time. ``stepper(control)`` returns the pose as a dict of
    numpy arrays (views of one host array); ``stepper.state`` unpacks the state.

    In an interactive loop, call :func:`pfnn_jax.base.dispatch.inline_dispatch` before the
    process's first JAX computation: each call then runs on the calling thread instead of
    waking one of JAX's, which is faster for a frame this small on a CPU
    (:mod:`pfnn_jax.base.dispatch`).
    """

    def __init__(self, spec: ControllerSpec, state: ControllerState, terrain: Heightmap):
        from jax.flatten_util import ravel_pytree

        self.spec, self.terrain = spec, terrain
        self._flat, self._unravel = ravel_pytree(state)
        shapes = jax.eval_shape(step, spec, state, Control.make(), terrain)[1]
        self._pose_layout = [(k, v.shape, int(np.prod(v.shape))) for k, v in sorted(shapes.items())]
        unravel = self._unravel
        # Holden's constant mode: the host picks the phase's table entry (the call returns
        # the next frame's index) and passes it in as a one-entry table, so the network
        # multiplies by it in place instead of first copying it out of the 50-entry table
        # (2.4 MB a frame). The Stepper keeps one device array per entry.
        self._entries = None
        if spec.mode == "constant" and spec.table is not None:
            n = jax.tree_util.tree_leaves(spec.table)[0].shape[0]
            self._entries = [{k: a[i:i + 1] for k, a in spec.table.items() if k != "coefficients"}
                             for i in range(n)]
            self._idx = int(phase_lib.table_interpolation(state.phase, "constant", n)[0][0])
            self._call_spec = dataclasses.replace(spec, table=None)
        else:
            n, self._call_spec = None, spec

        def packed(spec, flat, control, terrain, entry=None):
            if entry is not None:
                spec = dataclasses.replace(spec, table=entry)
            st, pose = step(spec, unravel(flat), control, terrain)
            flat_pose = [jnp.ravel(pose[k]).astype(jnp.float32) for k, _, _ in self._pose_layout]
            if entry is not None:
                nxt = phase_lib.table_interpolation(st.phase, "constant", n)[0]
                flat_pose.append(nxt.astype(jnp.float32))
            return ravel_pytree(st)[0], jnp.concatenate(flat_pose)

        self._fn = runtime_jit(packed)

    def __call__(self, control: Control) -> dict:
        if self._entries is None:
            self._flat, pose = self._fn(self.spec, self._flat, control, self.terrain)
        else:
            self._flat, pose = self._fn(self._call_spec, self._flat, control, self.terrain,
                                        self._entries[self._idx])
        pose = np.asarray(pose)
        if self._entries is not None:
            self._idx = int(pose[-1])
        out, o = {}, 0
        for k, shape, n in self._pose_layout:
            out[k] = pose[o:o + n].reshape(shape)
            o += n
        return out

    @property
    def state(self) -> ControllerState:
        return self._unravel(self._flat)

    @property
    def n_entries(self) -> int:
        """Phase-table entries the Stepper holds (constant mode), else 0."""
        return 0 if self._entries is None else len(self._entries)

    def step_with_entry(self, control: Control, entry: int) -> np.ndarray:
        """One frame in constant mode through the table's entry ``entry`` whatever the phase
        (the packed pose, unparsed): what reading one entry costs is measured with it
        (``bench --suite controller``)."""
        if self._entries is None:
            raise ValueError("step_with_entry: the Stepper is not in constant mode")
        self._flat, pose = self._fn(self._call_spec, self._flat, control, self.terrain,
                                    self._entries[entry])
        return np.asarray(pose)
