import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pfnn_jax.body.skeleton import (
    CMU31_NAMES,
    CMU31_PARENTS,
    Skeleton,
    fk,
    global_to_local,
    mirror_map,
    mirror_pose,
    mirror_quats,
    mirror_vectors,
)
from pfnn_jax.geometry import quat
from tests.conftest import RELEASE, require_shared


def random_pose(parents, batch=(), seed=0):
    rng = np.random.default_rng(seed)
    j = len(parents)
    q = rng.normal(size=(*batch, j, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    p = rng.normal(size=(*batch, j, 3)).astype(np.float32) * 10
    return jnp.asarray(q), jnp.asarray(p)


def fk_numpy(lrot, lpos, parents):
    """Independent reference with 4x4 matrices."""
    from scipy.spatial.transform import Rotation

    lrot, lpos = np.asarray(lrot, np.float64), np.asarray(lpos, np.float64)
    mats = []
    for j, p in enumerate(parents):
        m = np.eye(4)
        m[:3, :3] = Rotation.from_quat(lrot[j][[1, 2, 3, 0]]).as_matrix()
        m[:3, 3] = lpos[j]
        mats.append(m if p < 0 else mats[p] @ m)
    return np.stack([m[:3, 3] for m in mats])


def test_fk_matches_matrix_reference():
    lrot, lpos = random_pose(CMU31_PARENTS)
    grot, gpos = fk(lrot, lpos, CMU31_PARENTS)
    np.testing.assert_allclose(gpos, fk_numpy(lrot, lpos, CMU31_PARENTS), atol=1e-3)
    assert grot.shape == (31, 4)


def test_fk_inverse_round_trip_batched_and_jit():
    lrot, lpos = random_pose(CMU31_PARENTS, batch=(3, 2), seed=1)
    f = jax.jit(fk, static_argnums=2)
    grot, gpos = f(lrot, lpos, CMU31_PARENTS)
    lrot2, lpos2 = global_to_local(grot, gpos, CMU31_PARENTS)
    same = np.abs(np.sum(np.asarray(lrot2) * np.asarray(lrot), -1))
    np.testing.assert_allclose(same, 1.0, atol=1e-5)
    np.testing.assert_allclose(lpos2, lpos, atol=1e-3)


def test_skeleton_validation():
    with pytest.raises(ValueError, match="depth-first"):
        Skeleton(("a", "b"), (-1, 1), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="duplicate"):
        Skeleton(("a", "a"), (-1, 0), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="offsets"):
        Skeleton(("a", "b"), (-1, 0), np.zeros((3, 3)))
    s = Skeleton(("a", "b"), (-1, 0), [[0, 0, 0], [0, 3, 4]])
    assert s.index("b") == 1 and s.children(0) == (1,)
    np.testing.assert_allclose(s.bone_lengths(), [0, 5])
    with pytest.raises(KeyError, match="zz"):
        s.index("zz")
    assert hash(s) == hash(Skeleton(("a", "b"), (-1, 0), [[0, 0, 0], [0, 3, 4]]))


def test_rest_pose_bone_lengths_zero_length_bones():
    off = np.random.default_rng(2).normal(size=(31, 3)).astype(np.float32)
    off[[1, 6, 11]] = 0.0  # CMU zero-length joints
    s = Skeleton(CMU31_NAMES, CMU31_PARENTS, off)
    lrot, lpos = s.rest_pose()
    _, gpos = fk(lrot, lpos, s.parents)
    p = np.array(s.parents)
    lengths = np.linalg.norm(np.asarray(gpos)[1:] - np.asarray(gpos)[p[1:]], axis=-1)
    np.testing.assert_allclose(lengths, s.bone_lengths()[1:], atol=1e-5)


def test_mirror_map_conventions():
    m = mirror_map(CMU31_NAMES)
    names = np.array(CMU31_NAMES)
    assert names[m[CMU31_NAMES.index("LHipJoint")]] == "RHipJoint"
    assert names[m[CMU31_NAMES.index("LThumb")]] == "RThumb"
    assert names[m[CMU31_NAMES.index("LeftHandIndex1")]] == "RightHandIndex1"
    assert names[m[CMU31_NAMES.index("LowerBack")]] == "LowerBack"
    assert names[m[CMU31_NAMES.index("Head")]] == "Head"
    mixamo = ["mixamorig:Hips", "mixamorig:LeftUpLeg", "mixamorig:RightUpLeg"]
    assert list(mirror_map(mixamo)) == [0, 2, 1]
    blender = ["root", "thigh.L", "thigh.R", "foot_l", "foot_r", "Bip01_L_Foot", "Bip01_R_Foot"]
    assert list(mirror_map(blender)) == [0, 2, 1, 4, 3, 6, 5]
    # a lone side joint maps to itself
    assert list(mirror_map(["Hips", "LeftArm"])) == [0, 1]


def test_mirror_pose_is_reflection_of_fk_and_involution():
    rng = np.random.default_rng(3)
    off = rng.normal(size=(31, 3)).astype(np.float32)
    m = mirror_map(CMU31_NAMES)
    # symmetric rest offsets: each twin's offset is the reflection of the other's
    off[m] = off * np.array([-1, 1, 1], np.float32)
    for j in range(31):
        if m[j] == j:
            off[j, 0] = 0.0
    lrot, _ = random_pose(CMU31_PARENTS, seed=4)
    lpos = jnp.asarray(off).at[0].set(jnp.array([5.0, 90.0, -3.0]))
    mrot, mpos = mirror_pose(lrot, lpos, m)
    _, gpos = fk(lrot, lpos, CMU31_PARENTS)
    _, gpos_m = fk(mrot, mpos, CMU31_PARENTS)
    expected = np.asarray(gpos)[m] * np.array([-1, 1, 1])
    np.testing.assert_allclose(gpos_m, expected, atol=1e-3)
    rrot, rpos = mirror_pose(mrot, mpos, m)
    np.testing.assert_allclose(rrot, lrot, atol=1e-7)
    np.testing.assert_allclose(rpos, lpos, atol=1e-7)


def test_mirror_quats_is_reflection():
    q = quat.quat_normalize(jnp.array([0.3, 0.2, -0.5, 0.7]))
    v = jnp.array([1.0, 2.0, 3.0])
    s = jnp.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(quat.quat_mul_vec(mirror_quats(q), v * s),
                               quat.quat_mul_vec(q, v) * s, atol=1e-6)
    np.testing.assert_allclose(mirror_vectors(v), [-1, 2, 3])


def test_holden_character_parents_match():
    path = require_shared(RELEASE / "character" / "character_parents.bin")
    parents = np.fromfile(path, "<f4").astype(int)
    assert tuple(parents) == CMU31_PARENTS
