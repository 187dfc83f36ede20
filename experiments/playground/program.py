"""One compiled scene program of the playground: a scene's spec and state for a group
of character slots, stepped by :func:`pfnn_jax.scene.step` (one vmapped step for the
group) with its controls packed into one array and its outputs flattened into one, so
that each frame crosses to and from the device once.

The world (:mod:`experiments.playground.world`) runs one for the driven characters and,
with a crowd, a second for the crowd (:mod:`experiments.playground.crowd`)."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax import controller, scene
from pfnn_jax.base import host
from pfnn_jax.base.compile_options import runtime_jit

OBJECT_FIELDS = ("box_pos", "box_yaw", "box_vel", "door_vel", "sph_pos", "sph_vel")


class Program:
    """``Program(cspec, terrain, objects, interactions, starts, settings)``: the slots
    start at ``starts`` (slots, 3) cm. ``advance(controls, last_gpos)`` steps them one
    frame: ``controls`` is the (slots, 9 + S + I) array of :func:`pack_controls`;
    returns (outputs as numpy arrays, bad (slots,)) where ``bad`` marks the slots whose
    pose stopped being finite: they are put back to their start, and their ``gpos`` is
    ``last_gpos``'s (a non-finite pose is never shown)."""

    def __init__(self, cspec, terrain, objects, interactions, starts, settings):
        self.spec, ost = scene.make_scene(cspec, terrain, objects, interactions, settings=settings)
        self.starts = np.asarray(starts, np.float32).reshape(-1, 3)
        self.n = len(self.starts)
        self.state = scene.initial_state(self.spec, ost, self.starts)
        self.fresh = self.state
        self.n_styles = len(cspec.rig.styles)
        self.n_interactions = len(self.spec.interactions)
        probe = np.zeros((self.n, 9 + self.n_styles + self.n_interactions), np.float32)
        shapes = jax.eval_shape(functools.partial(_outputs, n_styles=self.n_styles), self.spec,
                                self.state, probe)[1]
        self.layout = [(k, v.shape, int(np.prod(v.shape))) for k, v in sorted(shapes.items())]
        self._step = runtime_jit(functools.partial(_packed_step, layout=tuple(k for k, _, _ in self.layout),
                                                   n_styles=self.n_styles))
        self._reset = jax.jit(_reset_slots)

    def advance(self, controls: np.ndarray, last_gpos: np.ndarray):
        new, flat = self._step(self.spec, self.state, host.to_device(controls))
        flat = np.asarray(flat)
        out, o = {}, 0
        for k, shape, size in self.layout:
            out[k] = flat[o:o + size].reshape(shape)
            o += size
        out["active"] = out["active"].astype(np.int32)
        bad = ~np.all(np.isfinite(out["gpos"].reshape(self.n, -1)), axis=1)
        if bad.any():
            new = self._reset(new, self.fresh, jnp.asarray(bad))
            out["gpos"] = np.array(out["gpos"])
            out["gpos"][bad] = last_gpos[bad]
        self.state = new
        return out, bad

    def reset(self, mask: np.ndarray) -> None:
        """Put the slots under ``mask`` (slots,) back to their start."""
        self.state = self._reset(self.state, self.fresh, jnp.asarray(mask))

    def set_objects(self, objects: dict) -> None:
        """Take the objects' state (the :data:`OBJECT_FIELDS` of another program's state of
        the same scene) for the next step."""
        self.state = dataclasses.replace(self.state, **objects)


def objects_of(state) -> dict:
    """The objects' part of a scene state (:data:`OBJECT_FIELDS`)."""
    return {k: getattr(state, k) for k in OBJECT_FIELDS}


def pack_controls(move, camera, run, strafe, crouch, responsive, styles, done) -> np.ndarray:
    """The controls as one (slots, 9 + S + I) float32 array: move 2, camera 3, run,
    strafe, crouch, responsive, the S style weights asked for, and 1 where each of the I
    interactions counts as done (one transfer a frame instead of eight)."""
    return np.concatenate([move, camera, np.stack([run, strafe, crouch, responsive], 1), styles, done],
                          1, dtype=np.float32)


def _unpack_controls(c, n_styles: int):
    """(the step's Control, the interactions done (slots, I) bool) of the packed array."""
    style = c[:, 9:9 + n_styles] if n_styles else None
    control = controller.Control(c[:, 0:2], c[:, 2:5], c[:, 5], c[:, 6], c[:, 7], c[:, 8], style)
    return control, c[:, 9 + n_styles:] > 0.5


def _outputs(spec, state, controls, *, n_styles: int):
    """One scene step and what the server shows of it: (new state, {name: array})."""
    control, done = _unpack_controls(controls, n_styles)
    new, out = scene.step(spec, dataclasses.replace(state, done=done), control)
    chars = new.chars
    out = {**out, "traj_pos": chars.traj_pos[:, ::10], "traj_dir": chars.traj_dir[:, ::10],
           "gait_now": chars.traj_gait[:, controller.NOW], "root_now": chars.traj_pos[:, controller.NOW],
           "facing": chars.traj_dir[:, controller.NOW], "target_vel": chars.target_vel}
    return new, out


def _packed_step(spec, state, controls, *, layout, n_styles: int):
    """:func:`_outputs` with the outputs as ONE float32 array (in ``layout``'s order):
    every output array of a jitted call crosses to the host on its own."""
    new, out = _outputs(spec, state, controls, n_styles=n_styles)
    return new, jnp.concatenate([jnp.ravel(out[k]).astype(jnp.float32) for k in layout])


def _reset_slots(state, fresh, mask):
    """``state`` with the characters under ``mask`` (C,) put back to ``fresh``'s."""
    def pick(a, b):
        m = mask.reshape((-1,) + (1,) * (a.ndim - 1))
        return jnp.where(m, b, a)

    chars = jax.tree_util.tree_map(pick, state.chars, fresh.chars)
    return dataclasses.replace(state, chars=chars, active=jnp.where(mask, -1, state.active),
                               t=jnp.where(mask, 0.0, state.t), ik_w=jnp.where(mask, 0.0, state.ik_w))
