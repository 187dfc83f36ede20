"""pfnn_jax.solvers.blend against independent numpy formulas: slerp by angles, Hamilton products,
linear sampling, the smoothstep crossfade and the rate-limited ramp."""

import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax.geometry import quat
from pfnn_jax.solvers import blend


def _axis_angle(axis, angle):
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def _hamilton(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _same(q, r, atol=1e-5):
    q, r = np.asarray(q, np.float64), np.asarray(r, np.float64)
    return np.allclose(q, r, atol=atol) or np.allclose(q, -r, atol=atol)


def test_blend_poses_moves_along_the_arc_per_joint():
    # joint 0 turns 0 -> 90 degrees about y, joint 1 0 -> 60 about x; weight per joint
    qa = np.stack([_axis_angle([0, 1, 0], 0.0), _axis_angle([1, 0, 0], 0.0)]).astype(np.float32)
    qb = np.stack([_axis_angle([0, 1, 0], np.pi / 2), _axis_angle([1, 0, 0], np.pi / 3)]).astype(np.float32)
    pa = np.zeros((2, 3), np.float32)
    pb = np.array([[2.0, 0, 0], [0, 4.0, 0]], np.float32)
    for w in (0.0, 0.25, 0.5, 1.0):
        r, p = blend.blend_poses(qa, pa, qb, pb, w)
        assert _same(r[0], _axis_angle([0, 1, 0], w * np.pi / 2))
        assert _same(r[1], _axis_angle([1, 0, 0], w * np.pi / 3))
        np.testing.assert_allclose(p, w * pb, atol=1e-6)
    r, p = blend.blend_poses(qa, pa, qb, pb, np.array([1.0, 0.0]))  # a mask: joint 0 only
    assert _same(r[0], qb[0]) and _same(r[1], qa[1])
    np.testing.assert_allclose(p, [[2.0, 0, 0], [0, 0, 0]], atol=1e-6)
    # the shortest arc: B given in the other hemisphere blends the same way
    r2, _ = blend.blend_poses(qa, pa, -qb, pb, 0.5)
    assert _same(r2[0], _axis_angle([0, 1, 0], np.pi / 4))


def test_additive_applies_the_scaled_offset_after_the_joint():
    base = _axis_angle([0, 0, 1], 0.7).astype(np.float32)[None]
    delta = _axis_angle([1, 0, 0], 0.8).astype(np.float32)[None]
    assert _same(blend.additive(base, delta, 0.0)[0], base[0])
    assert _same(blend.additive(base, delta, 1.0)[0], _hamilton(base[0], delta[0]))
    assert _same(blend.additive(base, delta, 0.5)[0], _hamilton(base[0], _axis_angle([1, 0, 0], 0.4)))


def test_sample_interpolates_neighbours_and_clamps():
    frames = np.array([[0.0, 0.0], [10.0, 2.0], [20.0, 8.0]], np.float32)
    np.testing.assert_allclose(blend.sample(frames, 0.0), frames[0])
    np.testing.assert_allclose(blend.sample(frames, 1.0), frames[2])
    np.testing.assert_allclose(blend.sample(frames, 0.25), [5.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(blend.sample(frames, 0.75), [15.0, 5.0], atol=1e-5)
    np.testing.assert_allclose(blend.sample(frames, -3.0), frames[0])
    np.testing.assert_allclose(blend.sample(frames, 7.0), frames[2])
    np.testing.assert_allclose(blend.sample(frames[:1], 0.6), frames[0])  # one frame


def test_sample_rotations_slerps_between_frames():
    frames = np.stack([_axis_angle([0, 1, 0], a) for a in (0.0, 1.0, 3.0)]).astype(np.float32)
    assert _same(blend.sample_rotations(frames, 0.5), frames[1])
    assert _same(blend.sample_rotations(frames, 0.25), _axis_angle([0, 1, 0], 0.5))
    assert _same(blend.sample_rotations(frames, 0.75), _axis_angle([0, 1, 0], 2.0))
    assert np.linalg.norm(blend.sample_rotations(frames, 0.6)) == pytest.approx(1.0, abs=1e-6)


def test_sampling_a_row_of_a_table_equals_sampling_that_row_vmapped():
    import jax
    import jax.numpy as jnp

    rng = np.random.default_rng(4)
    table = rng.standard_normal((5, 7, 3, 4)).astype(np.float32)
    table /= np.linalg.norm(table, axis=-1, keepdims=True)
    rows = jnp.asarray([0, 3, 4, 3])
    ts = jnp.asarray([0.0, 0.41, 1.0, 0.93])
    for f in (blend.sample, blend.sample_rotations):
        got = jax.vmap(lambda r, t, f=f: f(jnp.asarray(table), t, row=r))(rows, ts)
        want = np.stack([f(table[int(r)], t) for r, t in zip(rows, ts, strict=True)])
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)


def test_crossfade_is_a_smoothstep_in_and_out():
    t = np.array([0.0, 1.0, 1.25, 1.5, 3.0, 4.75, 5.0, 6.0], np.float32)
    w = np.asarray(blend.crossfade(t, 1.0, 5.0, 0.5))
    smooth = lambda u: u * u * (3 - 2 * u)  # noqa: E731
    np.testing.assert_allclose(w, [0, 0, smooth(0.5), 1, 1, smooth(0.5), 0, 0], atol=1e-6)
    assert float(blend.crossfade(3.0, 1.0, 5.0, 0.0)) == 1.0  # no fade: a step


def test_ramp_is_rate_limited_and_stops_at_the_target():
    w = 0.0
    seen = []
    for _ in range(30):
        w = float(blend.ramp(w, 1.0, 2.5, 1 / 60))
        seen.append(w)
    np.testing.assert_allclose(np.diff([0.0] + seen)[:20], 2.5 / 60, rtol=1e-5)
    assert seen[-1] == pytest.approx(1.0) and seen[22] < 1.0  # 24 steps of 2.5/60 reach it
    assert float(blend.ramp(0.99, 1.0, 2.5, 1 / 60)) == pytest.approx(1.0)
    assert float(blend.ramp(0.5, 0.0, 2.5, 1.0)) == 0.0


def test_blend_helpers():
    a = quat.identity((3,))
    b = -quat.quat_from_axis_angle(jnp.array([0.0, 1.0, 0.0]), jnp.full(3, 0.5))  # other hemisphere
    r, _ = blend.blend_poses(a, jnp.zeros((3, 3)), b, jnp.ones((3, 3)), jnp.array([0.0, 0.5, 1.0]))
    ang = 2 * np.arccos(np.clip(np.abs(np.asarray(r[:, 0])), 0, 1))
    np.testing.assert_allclose(ang, [0.0, 0.25, 0.5], atol=1e-5)  # shortest arc, not the long way
    frames = jnp.arange(5.0)[:, None]
    assert float(blend.sample(frames, 0.5)[0]) == 2.0 and float(blend.sample(frames, 7.0)[0]) == 4.0
    assert float(blend.sample(frames, -1.0)[0]) == 0.0 and float(blend.sample(frames[:1], 0.3)[0]) == 0.0
    w = blend.crossfade(jnp.array([0.0, 0.2, 1.0, 1.9, 2.0]), 0.0, 2.0, 0.4)
    np.testing.assert_allclose(np.asarray(w), [0.0, 0.5, 1.0, 0.156, 0.0], atol=1e-3)
    assert float(blend.ramp(0.0, 1.0, 2.5, 0.1)) == pytest.approx(0.25)
    np.testing.assert_allclose(np.asarray(blend.additive(a, b, 0.0)), np.asarray(a), atol=1e-6)
