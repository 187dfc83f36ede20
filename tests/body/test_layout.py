"""pfnn_jax.body.layout: where each block of X and Y lies, for any joint count, against
Holden's sizes and the offsets written out independently."""

import pytest

from data_tools import features
from pfnn_jax.body.layout import Layout


def test_layout_sizes():
    assert Layout(31).x_dim == 342 and Layout(31).y_dim == 311
    assert Layout(22).x_dim == 120 + 6 * 22 + 36 and Layout(22).y_dim == 32 + 9 * 22
    xb = Layout(31).x_blocks()
    assert xb["joint_pos"] == (120, 213) and xb["terrain"] == (306, 342)
    assert Layout(31).y_blocks()["joint_rot"] == (218, 311)
    # the blocks tile X and Y exactly, in order, for any joint count
    for j in (1, 21, 31, 65):
        for blocks, dim in ((Layout(j).x_blocks(), Layout(j).x_dim), (Layout(j).y_blocks(), Layout(j).y_dim)):
            edges = [b for ab in blocks.values() for b in ab]
            assert edges[0] == 0 and edges[-1] == dim and edges[1:-1:2] == edges[2:-1:2]
        assert Layout.from_dims(Layout(j).x_dim, Layout(j).y_dim) == Layout(j)
    with pytest.raises(ValueError, match="X width 343 and Y width 311"):
        Layout.from_dims(343, 311)


def test_the_phase_manifold_blocks_close_x_and_y():
    """M learned phase channels: 2 M manifold columns after the style block in X; in Y the
    next frame's 2 M manifold then M phase changes after the rotations; the rest unchanged."""
    plain, lay = Layout(21, 7), Layout(21, 7, 5)
    assert lay.x_dim == plain.x_dim + 10 and lay.y_dim == plain.y_dim + 15
    assert lay.x_blocks()["phase_manifold"] == (plain.x_dim, plain.x_dim + 10)
    assert lay.x_manifold == plain.x_dim
    assert lay.y_manifold == plain.y_dim and lay.y_phase_change == plain.y_dim + 10
    assert {k: v for k, v in lay.x_blocks().items() if k != "phase_manifold"} == {
        k: v for k, v in plain.x_blocks().items() if k != "phase_manifold"}
    for blocks, dim in ((lay.x_blocks(), lay.x_dim), (lay.y_blocks(), lay.y_dim)):
        edges = [b for ab in blocks.values() for b in ab]
        assert edges[0] == 0 and edges[-1] == dim and edges[1:-1:2] == edges[2:-1:2]
    assert Layout.from_dims(lay.x_dim, lay.y_dim, n_styles=7, n_phases=5) == lay
    with pytest.raises(ValueError, match="2 x 5 phase channels"):
        Layout.from_dims(plain.x_dim, plain.y_dim, n_styles=7, n_phases=5)
    with pytest.raises(ValueError, match="n_phases must be a non-negative integer"):
        Layout(21, 0, -1)


def test_layout_offsets_agree_with_the_numpy_reference_and_features():
    """The layout's offsets against the same numbers written independently (Holden's
    C++ arithmetic, as reference.py spells it out) for several joint counts."""
    for j in (5, 21, 22, 31):
        lay = Layout(j)
        w = 12
        assert lay.x_joint_pos == w * 10 and lay.x_joint_vel == w * 10 + 3 * j
        assert lay.y_joint_pos == 8 + w // 2 * 4 and lay.y_joint_rot == 8 + w // 2 * 4 + 6 * j
        assert [lay.x_gait(g) for g in range(6)] == [48 + 12 * g + 6 for g in range(6)]
    assert features.WINDOW == 60 and features.STEP == 10
