"""``step(spec, state, controls) -> (state, out)``: one 60 fps frame of the scene, as the
recipe in :mod:`pfnn_jax.scene`; ``rollout`` scans it."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from pfnn_jax import controller
from pfnn_jax.body.rig import EFFECTORS
from pfnn_jax.scene.layers import character_layers
from pfnn_jax.scene.objects import integrate_objects, settle_objects
from pfnn_jax.scene.resolve import penetration, resolve, shift_character
from pfnn_jax.scene.spec import CURVE_SAMPLES, SceneSpec, SceneState


def _release_held_sticks(spec, state, controls):
    """A running interaction with ``hold=True`` releases its character's stick."""
    a = jnp.maximum(state.active, 0)
    held = (state.active >= 0) & spec.table["hold"][a]
    return dataclasses.replace(controls, move=jnp.where(held[:, None], 0.0, controls.move))


def _drive_hinges(spec, state):
    """Hinged objects driven by a running interaction take the clip's angle (the last
    character's, if several) and lose their own angular velocity. One program whatever
    the number of characters (no loop over them)."""
    tb = spec.table
    a = jnp.maximum(state.active, 0)
    u = jnp.clip(state.t / tb["length"][a], 0.0, 1.0)
    k = jnp.clip(jnp.round(u * (CURVE_SAMPLES - 1)).astype(jnp.int32), 0, CURVE_SAMPLES - 1)
    drives = (state.active >= 0) & tb["has_drive"][a]  # (C,)
    hit = drives[:, None] & (tb["obj"][a][:, None] == jnp.arange(spec.n_boxes))  # (C, B)
    chars = jnp.arange(state.active.shape[0])
    last = jnp.max(jnp.where(hit, chars[:, None], -1), axis=0)  # (B,) the last character driving each
    driven = last >= 0
    angle = tb["drive"][a, k][jnp.maximum(last, 0)]
    return dataclasses.replace(state, box_yaw=jnp.where(driven, angle, state.box_yaw),
                               door_vel=jnp.where(driven, 0.0, state.door_vel))


def _interactions_and_ik(spec, state, poses):
    """Per character: trigger / stage, the clip layer and anchor, the IK rigs
    (:func:`_layers`). Only the first ``spec.settings.interacting`` characters (all by
    default) take interactions; the others keep their poses (:func:`_walking_past`)."""
    n = poses["gpos"].shape[0]
    k = n if spec.settings.interacting is None else min(max(spec.settings.interacting, 0), n)
    if k == n:
        return _layers(spec, state, poses)
    rest = _walking_past(spec, state, jax.tree_util.tree_map(lambda x: x[k:], poses), k)
    if k == 0:
        return rest
    head = _layers(spec, state, jax.tree_util.tree_map(lambda x: x[:k], poses))
    return tuple(jnp.concatenate(ab) for ab in zip(head, rest, strict=True))


def _layers(spec, state, poses):
    """:func:`character_layers` of the first characters, one per row of ``poses``. Each
    character's layers read the shared state and write only their own row, so past
    ``spec.settings.unroll_characters`` they are vmapped over the characters: one copy of
    the program instead of one a character (a crowd of 64 compiles in seconds, not
    minutes)."""
    n = poses["gpos"].shape[0]
    if n > spec.settings.unroll_characters:
        return jax.vmap(lambda c, pose: character_layers(spec, state, c, pose))(jnp.arange(n), poses)
    outs = [character_layers(spec, state, c, jax.tree_util.tree_map(lambda x, c=c: x[c], poses))
            for c in range(n)]
    return tuple(jnp.stack(z) for z in zip(*outs, strict=True))


def _walking_past(spec, state, poses, first):
    """What :func:`character_layers` gives characters ``first``.. that take no
    interaction: their stage clocks run on, nothing is layered on their poses and their
    IK targets weigh nothing."""
    m = poses["gpos"].shape[0]
    rows = slice(first, first + m)
    n_e = len(EFFECTORS)
    return (state.active[rows], state.t[rows] + spec.settings.dt, state.ik_w[rows], state.done[rows],
            poses["gpos"], poses["grot"], jnp.zeros((m, n_e, 3)), jnp.zeros((m, n_e)))


def _apply_pushes(spec, state, chars, gpos, pushes):
    """Move the pushed roots (whole trajectories) and give the pushed objects velocity."""
    root_fix, box_push, door_push, sph_push = pushes
    chars = jax.vmap(shift_character)(chars, root_fix)
    new = dataclasses.replace(
        state, chars=chars,
        box_pos=state.box_pos + box_push,
        box_vel=state.box_vel + box_push / spec.settings.dt * (spec.box_mass[:, None] > 0),
        door_vel=state.door_vel + door_push / spec.settings.dt,
        sph_pos=state.sph_pos + sph_push, sph_vel=state.sph_vel + sph_push / spec.settings.dt)
    return new, gpos + root_fix[:, None, :]


def step(spec: SceneSpec, state: SceneState, controls: controller.Control):
    """One frame of the scene, the recipe of :mod:`pfnn_jax.scene` (each stage a
    ``jax.named_scope``). ``controls`` has a leading character axis (C, ...). Returns (new
    state, out) with ``gpos``/``grot`` (C, J, ·) the final poses, ``ik_targets`` (C, E, 3)
    and ``ik_weights`` (C, E) of ``EFFECTORS``, ``contacts`` (C, 4), ``penetration`` ()
    deepest character-object overlap after resolution (cm), ``active`` (C,) interaction
    index or -1."""
    with jax.named_scope("1_controller"):
        controls = _release_held_sticks(spec, state, controls)
        chars, poses = jax.vmap(controller.step, in_axes=(None, 0, 0, None))(
            spec.ctrl, state.chars, controls, spec.terrain)
    with jax.named_scope("2_objects"):
        state = integrate_objects(spec, _drive_hinges(spec, state))
    with jax.named_scope("3_5_interactions_layers_ik"):
        active, t, ik_w, done, gpos, grot, targets, tws = _interactions_and_ik(spec, state, poses)
    with jax.named_scope("6_contacts"):
        a_new = jnp.maximum(active, 0)
        exempt = jnp.where((active >= 0) & ~spec.table["collide"][a_new], spec.table["obj"][a_new], -1)
        pushes = resolve(spec, state, gpos, exempt)
        new, gpos = _apply_pushes(spec, state, chars, gpos, pushes)
    with jax.named_scope("7_settle"):
        new = dataclasses.replace(new, active=active, t=t, ik_w=ik_w, done=done, frame=state.frame + 1)
        new = settle_objects(spec, new)
    out = {"gpos": gpos, "grot": grot, "ik_targets": targets, "ik_weights": tws,
           "contacts": poses["contacts"], "penetration": penetration(spec, new, gpos, exempt),
           "active": active, "root_pos": poses["root_pos"] + pushes[0], "box_pos": new.box_pos,
           "box_yaw": new.box_yaw, "sph_pos": new.sph_pos, "phase": poses["phase"]}
    return new, out


def rollout(spec, state, controls):
    """Scan ``step`` over T frames (controls with leading (T, C, ...) axes)."""
    return jax.lax.scan(lambda s, c: step(spec, s, c), state, controls)
