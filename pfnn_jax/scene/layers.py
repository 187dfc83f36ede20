"""The interactions at run time: triggers and stages, the clip as an additive layer
crossfaded on the locomotion pose, the anchor at the object, the IK targets and weights."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax.base.cond import cond
from pfnn_jax.body.rig import EFFECTORS
from pfnn_jax.body.skeleton import global_to_local
from pfnn_jax.geometry import quat
from pfnn_jax.geometry.vec import yaw_difference, yaw_quat
from pfnn_jax.scene.rigs import box_frame, limb_ik, pose_fk, spine_ik
from pfnn_jax.scene.spec import CURVE_SAMPLES
from pfnn_jax.solvers import blend


class LayerInput(NamedTuple):
    """One character's pose and interaction stage entering the layers (a pytree): the
    network's pose (``gpos`` (J, 3) cm, ``grot`` (J, 4)), the active interaction's row
    ``a`` and its progress ``u`` in [0, 1], the clip's fade weight, the IK weight, whether
    the interaction runs, the facing direction and the root position."""

    gpos: jax.Array
    grot: jax.Array
    a: jax.Array
    u: jax.Array
    fadew: jax.Array
    ik_w: jax.Array
    running: jax.Array
    facing: jax.Array
    root: jax.Array


def apply_layers(spec, state, x: LayerInput):
    """The active interaction's clip layer, anchor and IK rigs on one character's pose."""
    gpos, grot, a, u, fadew, ik_w, running, facing, root = x
    tb = spec.table
    rig = spec.ctrl.rig
    # each stage a jax.named_scope (nested in step's "3_5_..."), so a profile splits them
    with jax.named_scope("3_clip_layer"):  # the active interaction's clip (additive)
        lrot, bones = global_to_local(grot, gpos, rig.parents)
        delta = blend.sample_rotations(tb["clip_rot"], u, row=a)
        lrot = blend.additive(lrot, delta, fadew * tb["clip_mask"][a])
        cur_yaw = jnp.arctan2(facing[0], facing[2])
        off = blend.sample(tb["clip_root"], u, row=a)
        bones = bones.at[0].add(fadew * quat.quat_mul_vec(yaw_quat(cur_yaw), off))
    with jax.named_scope("3_anchor"):  # the clip's root placed at the object
        b = tb["obj"][a]
        f_pos, f_yaw = box_frame(spec, state, b, closed=jnp.bool_(True))
        an = tb["anchor"][a]
        a_pos = f_pos + quat.quat_mul_vec(yaw_quat(f_yaw), jnp.array([an[0], 0.0, an[1]]))
        dyaw = yaw_difference(f_yaw + an[2], cur_yaw)
        wa = fadew * tb["has_anchor"][a]
        lrot = lrot.at[0].set(quat.quat_mul(yaw_quat(wa * dyaw), lrot[0]))
        bones = bones.at[0].add((a_pos - root) * jnp.array([1.0, 0.0, 1.0]) * wa)
    with jax.named_scope("3_fk"):
        grot, gpos = pose_fk(rig, lrot, bones, bones[0])

    # 4. IK rigs: targets in the object's current frame; hips first, then the limbs
    with jax.named_scope("4_targets"):
        o_pos, o_yaw = state.box_pos[b], state.box_yaw[b]
        targets = o_pos + quat.quat_mul_vec(yaw_quat(o_yaw), tb["target"][a])  # (E, 3)
        k = jnp.clip(jnp.round(u * (CURVE_SAMPLES - 1)).astype(jnp.int32), 0, CURVE_SAMPLES - 1)
        tw = jnp.where(running, tb["curve"][a, :, k], 0.0)
        w = tw * ik_w
        hip_e = EFFECTORS.index("hips")
        gpos = gpos + w[hip_e] * (targets[hip_e] - gpos[0])
    with jax.named_scope("4_spine_ik"):
        head = EFFECTORS.index("head")
        gpos, grot = jax.lax.cond(w[head] > 0, lambda g, r: spine_ik(rig, g, r, targets[head], w[head]),
                                  lambda g, r: (g, r), gpos, grot)
    with jax.named_scope("4_limb_ik"):
        gpos, grot = limb_ik(rig, gpos, grot, targets, w, facing)
    return gpos, grot, targets, w


def character_layers(spec, state, c, pose):
    """Interaction trigger/stage, clip layer, anchor and IK for character ``c``.
    Returns (active, t, ik_w, done_row, gpos, grot, targets (E, 3), target weights (E,))."""
    tb = spec.table
    n_int = len(spec.interactions)
    gpos, grot = pose["gpos"], pose["grot"]
    active, t, ik_w, done = state.active[c], state.t[c], state.ik_w[c], state.done[c]
    root, facing = pose["root_pos"], pose["root_dir"]
    # 2. triggers (only when idle), all interactions at once
    if n_int:
        ob = tb["obj"][:n_int]
        q = yaw_quat(state.box_yaw[ob])
        zone = state.box_pos[ob] + quat.quat_mul_vec(q, jnp.concatenate(
            [tb["zone"][:n_int, :1], jnp.zeros((n_int, 1)), tb["zone"][:n_int, 1:]], -1))
        want = quat.quat_mul_vec(q, jnp.concatenate(
            [tb["facing"][:n_int, :1], jnp.zeros((n_int, 1)), tb["facing"][:n_int, 1:]], -1))
        inside = jnp.linalg.norm((root - zone)[:, np.array([0, 2])], axis=-1) < tb["radius"][:n_int]
        cosang = jnp.sum(facing * want, -1) / jnp.maximum(jnp.linalg.norm(want, axis=-1), 1e-6)
        ok = inside & (cosang >= tb["cos_max"][:n_int]) & ~done & (active < 0)
        start = jnp.where(jnp.any(ok), jnp.argmax(ok), -1)
    else:
        start = jnp.int32(-1)
    active = jnp.where(start >= 0, start, active)
    t = jnp.where(start >= 0, 0.0, t + spec.settings.dt)
    a = jnp.maximum(active, 0)
    length, fade = tb["length"][a], tb["fade"][a]
    finished = (active >= 0) & (t >= length)
    if n_int:
        done = done | ((jnp.arange(n_int) == a) & finished)
    running = (active >= 0) & ~finished
    u = jnp.clip(t / length, 0.0, 1.0)
    ik_w = blend.ramp(ik_w, jnp.where(running & (t < length - 1.0 / spec.settings.ik_rate), 1.0, 0.0),
                      spec.settings.ik_rate, spec.settings.dt)
    fadew = blend.crossfade(t, 0.0, length, fade) * running

    layer_args = LayerInput(gpos, grot, a, u, fadew, ik_w, running, facing, root)
    # skipped while no interaction runs and the IK weights are zero: most frames pay
    # nothing for the layer, and vmapped scenes skip it in frames where none of them
    # needs it (pfnn_jax.base.cond; a plain lax.cond would run both branches under vmap)
    def idle(spec, state, x):
        return x.gpos, x.grot, jnp.zeros((len(EFFECTORS), 3)), jnp.zeros(len(EFFECTORS))

    if n_int:
        gpos, grot, targets, w = cond(running | (ik_w > 0), apply_layers, idle, spec, state, layer_args,
                                      tiers=spec.settings.layer_tiers)
    else:  # no interactions declared: nothing to layer
        gpos, grot, targets, w = idle(spec, state, layer_args)
    active = jnp.where(finished, -1, active)
    return active, t, ik_w, done, gpos, grot, targets, w
