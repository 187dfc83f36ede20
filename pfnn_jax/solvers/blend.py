"""Pose blending and clip sampling (pure, batched).

Poses are local rotations ``lrot`` (..., J, 4) and local translations ``lpos`` (..., J, 3)
on one hierarchy (the root's lpos is its world position). Rotations are interpolated on
the shortest arc (slerp after flipping to the same hemisphere).
"""

from __future__ import annotations

import jax.numpy as jnp

from pfnn_jax.geometry import quat


def blend_poses(lrot_a, lpos_a, lrot_b, lpos_b, weight):
    """Per-joint blend from pose A (weight 0) to pose B (weight 1). ``weight`` () or (J,)
    (a mask times a crossfade: e.g. 1 on the upper body only)."""
    w = jnp.broadcast_to(jnp.asarray(weight, lrot_a.dtype), lrot_a.shape[:-1])
    return quat.quat_slerp(lrot_a, lrot_b, w), lpos_a + w[..., None] * (lpos_b - lpos_a)


def additive(lrot, delta, weight):
    """Layer rotation offsets ``delta`` (..., J, 4) onto ``lrot`` (applied in each joint's
    local frame, after it), scaled per joint by ``weight`` () or (J,) from the identity."""
    w = jnp.broadcast_to(jnp.asarray(weight, lrot.dtype), lrot.shape[:-1])
    return quat.quat_mul(lrot, quat.quat_slerp(quat.identity(delta.shape[:-1], delta.dtype), delta, w))


def _neighbours(frames, t, row):
    """The two frames around clamped normalised time t, and the fraction between them;
    with ``row``, frames is a table (N, T, ...) and only that row's two frames are
    gathered (``frames[row]`` first would copy the whole clip, per sample under vmap:
    15 MB a step for 256 scenes)."""
    n = frames.shape[0 if row is None else 1]
    s = jnp.clip(t, 0.0, 1.0) * (n - 1)
    i0 = jnp.clip(jnp.floor(s).astype(jnp.int32), 0, n - 1)
    i1 = jnp.minimum(i0 + 1, n - 1)
    if row is None:
        return frames[i0], frames[i1], s - i0
    return frames[row, i0], frames[row, i1], s - i0


def sample(frames, t, row=None):
    """Sample evenly spaced frames (T, ...) (T >= 1) at clamped normalised time ``t`` in
    [0, 1]: the linear interpolation of the two neighbouring frames (use
    :func:`sample_rotations` for quaternions). ``row``: frames is a table (N, T, ...)
    and its row ``row`` is sampled, the same as ``sample(frames[row], t)``."""
    f0, f1, a = _neighbours(frames, t, row)
    return f0 + a * (f1 - f0)


def sample_rotations(frames, t, row=None):
    """Quaternion frames (T, ..., 4) at clamped normalised time t, slerped (``row`` as in
    :func:`sample`)."""
    f0, f1, a = _neighbours(frames, t, row)
    return quat.quat_slerp(f0, f1, a)


def crossfade(t, start, end, fade):
    """Weight of a layer active on [start, end] (seconds) with linear fades of ``fade``
    seconds in and out (smoothstepped): 0 before start, 1 in the middle, 0 after end."""
    fin = jnp.clip((t - start) / jnp.maximum(fade, 1e-6), 0.0, 1.0)
    fout = jnp.clip((end - t) / jnp.maximum(fade, 1e-6), 0.0, 1.0)
    w = jnp.minimum(fin, fout)
    return w * w * (3.0 - 2.0 * w)


def ramp(current, target, rate, dt):
    """Move a weight towards ``target`` at ``rate`` per second (the seed's IK weights: 2.5/s)."""
    step = rate * dt
    return current + jnp.clip(target - current, -step, step)
