"""Pairwise contacts against brute-force numpy references and analytic cases."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax.geometry import quat, vec
from pfnn_jax.geometry.terrain import procedural
from pfnn_jax.solvers import contacts


def rand_rot(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def box_surface_samples(centre, rot, half, n=40):
    """Dense points on the box surface (numpy), for brute-force distances."""
    g = np.linspace(-1, 1, n)
    pts = []
    for ax in range(3):
        for s in (-1.0, 1.0):
            a, b = np.meshgrid(g, g)
            p = np.zeros((n * n, 3))
            o = [i for i in range(3) if i != ax]
            p[:, ax] = s
            p[:, o[0]], p[:, o[1]] = a.ravel(), b.ravel()
            pts.append(p * half)
    pts = np.concatenate(pts)
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    return centre + np.asarray(quat.quat_mul_vec(f32(rot), f32(pts)))


def inside_box(x, centre, rot, half):
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    local = np.asarray(quat.quat_inv_mul_vec(f32(rot), f32(x - centre)))
    return np.all(np.abs(local) <= half, axis=-1)


f_sphere_box = jax.jit(contacts.sphere_box)
f_capsule_box = jax.jit(contacts.capsule_box)


@pytest.mark.parametrize("seed", range(8))
def test_sphere_box_against_brute_force(seed):
    rng = np.random.default_rng(seed)
    centre, rot, half = (a.astype(np.float32) for a in (rng.normal(size=3) * 10, rand_rot(rng),
                                                        rng.uniform(5, 30, 3)))
    c = centre + rng.normal(size=3) * 30
    r = rng.uniform(1, 10)
    ct = f_sphere_box(*(jnp.asarray(v, jnp.float32) for v in (c, r, centre, rot, half)))
    surf = box_surface_samples(centre, rot, half)
    dsurf = np.linalg.norm(surf - c, axis=-1).min()
    sign = -1.0 if inside_box(c[None], centre, rot, half)[0] else 1.0
    assert float(ct.distance) == pytest.approx(sign * dsurf - r, abs=float(0.02 * half.max()) + 1e-3)
    # the point is on the surface, and moving A along the normal by -distance separates it
    assert abs(float(contacts.point_box(ct.point, centre, rot, half).distance)) < 1e-3
    moved = c + np.asarray(ct.normal) * (-float(ct.distance) + 1e-3)
    after = f_sphere_box(jnp.asarray(moved, jnp.float32), r, centre, rot, half)
    assert float(after.distance) >= -1e-3
    assert float(jnp.linalg.norm(ct.normal)) == pytest.approx(1.0, abs=1e-5)


def test_sphere_box_analytic_and_degenerate():
    I = quat.identity(())
    half = jnp.array([10.0, 20.0, 30.0])
    ct = contacts.sphere_box(jnp.array([15.0, 0, 0]), 2.0, jnp.zeros(3), I, half)
    assert float(ct.distance) == pytest.approx(3.0) and np.allclose(ct.normal, [1, 0, 0])
    ct = contacts.sphere_box(jnp.array([9.0, 0, 0]), 2.0, jnp.zeros(3), I, half)  # 1 cm inside
    assert float(ct.distance) == pytest.approx(-3.0) and np.allclose(ct.normal, [1, 0, 0])
    ct = contacts.sphere_box(jnp.zeros(3), 1.0, jnp.zeros(3), I, half)  # centre at the centre
    assert np.all(np.isfinite(np.asarray(ct.normal))) and float(ct.distance) == pytest.approx(-11.0)
    ct = contacts.sphere_box(jnp.array([10.0, 0, 0]), 0.0, jnp.zeros(3), I, half)  # on the face
    assert float(ct.distance) == pytest.approx(0.0, abs=1e-6) and np.all(np.isfinite(np.asarray(ct.normal)))


f_sphere_yaw_box = jax.jit(contacts.sphere_yaw_box)


@pytest.mark.parametrize("seed", range(3))
def test_sphere_yaw_box_equals_sphere_box_turned_by_the_yaw(seed):
    """The components' yaw-only box against the quaternion one, on random spheres and
    boxes, spheres at box centres, on faces, edges and corners (the point on the surface,
    where the faces tie) and just inside a face; then the inside ties exactly."""
    rng = np.random.default_rng(40 + seed)
    n = 4096
    centre = (rng.normal(size=(n, 3)) * 10).astype(np.float32)
    half = rng.uniform(2, 30, (n, 3)).astype(np.float32)
    yaw = rng.uniform(-4, 4, n).astype(np.float32)
    yaw[:64] = np.float32(0.0)
    q = np.asarray(vec.yaw_quat(jnp.asarray(yaw)))
    local = (rng.normal(size=(n, 3)) * 25).astype(np.float32)
    local[:200] = 0.0  # at the centre
    corner = np.sign(rng.normal(size=(200, 3))) * half[200:400]
    local[200:400] = corner * (rng.integers(0, 2, (200, 3)) | (np.arange(200) % 3 == 0)[:, None])
    local[400:600] = half[400:600] * np.array([0.0, 0.0, 0.999], np.float32)  # just inside +z
    c = centre + np.asarray(quat.quat_mul_vec(jnp.asarray(q), jnp.asarray(local)))
    r = rng.uniform(0, 5, n).astype(np.float32)
    want = f_sphere_box(*(jnp.asarray(v) for v in (c, r, centre, q, half)))
    split = lambda v: tuple(jnp.asarray(v[:, i]) for i in range(3))  # noqa: E731
    got = f_sphere_yaw_box(split(c), jnp.asarray(r), split(centre), jnp.cos(jnp.asarray(yaw)),
                           jnp.sin(jnp.asarray(yaw)), split(half))
    tol = 2e-5 * (1 + np.abs(c).max())
    np.testing.assert_allclose(np.asarray(got.distance), np.asarray(want.distance), atol=tol)
    np.testing.assert_allclose(np.stack(got.point, -1), np.asarray(want.point), atol=tol)
    same_face = np.abs(np.asarray(want.distance) + r) > 1e-3  # off the faces' ties
    np.testing.assert_allclose(np.stack(got.normal, -1)[same_face],
                               np.asarray(want.normal)[same_face], atol=1e-5)
    assert np.all(np.isfinite(np.stack(got.normal, -1)))
    # ties inside pick the first nearest face in x, y, z order, as point_box (argmin) does:
    # in a (10, 5, 5) box, (0, 2, 2) is 3 cm from the y and z faces, (8, 1, 3) 2 from x and z
    tie = [contacts.point_yaw_box(tuple(jnp.float32(v) for v in x), (0.0, 0.0, 0.0), 1.0, 0.0,
                                  (10.0, 5.0, 5.0)) for x in ((0, 2, 2), (8, 1, 3))]
    assert [float(c) for c in tie[0].normal] == [0.0, 1.0, 0.0] and float(tie[0].distance) == -3.0
    assert [float(c) for c in tie[1].normal] == [1.0, 0.0, 0.0] and float(tie[1].distance) == -2.0


def test_sphere_sphere_and_capsule_sphere():
    ct = contacts.sphere_sphere(jnp.array([3.0, 0, 0]), 1.0, jnp.zeros(3), 1.0)
    assert float(ct.distance) == pytest.approx(1.0) and np.allclose(ct.point, [1, 0, 0])
    ct = contacts.sphere_sphere(jnp.zeros(3), 1.0, jnp.zeros(3), 1.0)  # coincident
    assert float(ct.distance) == pytest.approx(-2.0) and np.allclose(ct.normal, [0, 1, 0])
    ct = contacts.capsule_sphere(jnp.array([-5.0, 2, 0]), jnp.array([5.0, 2, 0]), 0.5,
                                 jnp.array([1.0, 0, 0]), 1.0)
    assert float(ct.distance) == pytest.approx(0.5) and np.allclose(ct.normal, [0, 1, 0], atol=1e-6)
    ct = contacts.capsule_sphere(jnp.ones(3), jnp.ones(3), 1.0, jnp.zeros(3), 1.0)  # zero length
    assert float(ct.distance) == pytest.approx(np.sqrt(3) - 2, abs=1e-6)


@pytest.mark.parametrize("seed", range(6))
def test_capsule_box_against_brute_force(seed):
    rng = np.random.default_rng(100 + seed)
    centre, rot, half = (a.astype(np.float32) for a in (np.zeros(3), rand_rot(rng), rng.uniform(5, 20, 3)))
    p0, p1 = rng.normal(size=3) * 30, rng.normal(size=3) * 30
    r = rng.uniform(1, 5)
    ct = f_capsule_box(*(jnp.asarray(v, jnp.float32) for v in (p0, p1, r, centre, rot, half)))
    ts = np.linspace(0, 1, 801)[:, None]
    seg = p0 + ts * (p1 - p0)
    d = np.asarray(jax.vmap(lambda x: contacts.point_box(x, centre, rot, half).distance)(
        jnp.asarray(seg, jnp.float32)))
    assert float(ct.distance) == pytest.approx(d.min() - r, abs=0.02)


def test_terrain_contacts():
    terr = procedural("slope", size=256)  # h = 0.1 z
    ct = contacts.sphere_terrain(jnp.array([0.0, 20.0, 100.0]), 5.0, terr)
    n = np.array([0.0, 1.0, -0.1]) / np.linalg.norm([0.0, 1.0, -0.1])
    assert np.allclose(ct.normal, n, atol=1e-4)
    assert float(ct.distance) == pytest.approx((20 - 10) * n[1] - 5.0, abs=1e-3)  # exact on a plane
    flat = procedural("flat", size=64)
    ct = contacts.box_terrain(jnp.array([0.0, 9.0, 0.0]), quat.identity(()), jnp.array([5.0, 10.0, 5.0]),
                              flat)
    assert float(ct.distance) == pytest.approx(-1.0) and np.allclose(ct.normal, [0, 1, 0])
    tilt = quat.quat_from_axis_angle(jnp.array([0.0, 0.0, 1.0]), jnp.pi / 4)
    ct = contacts.box_terrain(jnp.array([0.0, 10.0, 0.0]), tilt, jnp.array([5.0, 5.0, 5.0]), flat)
    assert float(ct.distance) == pytest.approx(10 - 5 * np.sqrt(2), abs=1e-4)


def test_largest_push_equals_the_array_formulation():
    """resolve.largest_push (written on the x and z components) against numpy on
    (B, N, 3): per object, the largest horizontal push each way over its spheres."""
    from pfnn_jax.scene import resolve

    rng = np.random.default_rng(3)
    depth = np.maximum(rng.normal(size=(6, 5)), 0.0).astype(np.float32)  # some zero
    normal = rng.normal(size=(6, 5, 3)).astype(np.float32)
    normal[0, :, [0, 2]] = 0.0  # vertical normals: |n_h|^2 capped at 0.1
    n = normal * np.array([1.0, 0.0, 1.0], np.float32)
    v = depth[..., None] * n / np.maximum((n * n).sum(-1, keepdims=True), 0.1)
    want = v.max(-2) + v.min(-2)
    got = np.asarray(resolve.largest_push(jnp.asarray(depth), jnp.asarray(normal[..., 0]),
                                          jnp.asarray(normal[..., 2])))
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    assert got.shape == (6, 3) and np.all(got[:, 1] == 0.0)
