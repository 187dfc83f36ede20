"""Holden's X / Y feature layout for a skeleton of J joints: the ONE definition.

Every reader and writer of X / Y (the database builder, the normalisation, the trainer,
the baselines' gating columns, the controller's input and output, the export, the
metrics and the numpy references) takes its offsets from :class:`Layout`, usually as
``rig.layout`` (:class:`pfnn_jax.body.rig.Rig`). Holden's 342 / 311 is the layout of his
31-joint CMU skeleton.

X (120 + 6 J + 36 + S + 2 M):  trajectory positions x (12), z (12), directions x (12), z (12) at
  frames i-60, i-50, ..., i+50 in the root frame of i; 6 gaits x 12 (stand, walk, jog,
  crouch, jump, bump); joint positions (3 J) and velocities (3 J) of frame i-1 in the
  root frame of i-1; terrain heights at the 3 probes (right, centre, left) x 12; then,
  for a network trained with S styles (the Rig's ``styles``), the style as S weights
  (one-hot in the data, blended at run time); then, for a network given a learned phase
  of M channels (DeepPhase's Periodic Autoencoder, ``experiments.train_phase
  --manifold``; the Rig's ``phase_channels``), the phase manifold of frame i (2 M: each
  channel's ``amp sin 2 pi phase``, then each one's ``amp cos 2 pi phase``). Holden's
  layout has S = 0 and M = 0.
Y (32 + 9 J + 3 M):  root velocity x, z and angular velocity (frame i -> i+1), phase change,
  4 foot contacts (left heel, left toe, right heel, right toe), future trajectory
  positions x (6), z (6), directions x (6), z (6) at i+1, i+11, ..., i+51 in the root
  frame of i+1; joint positions, velocities (frame i) and root-space rotation logs; then,
  with M phase channels, the phase manifold of frame i+1 (2 M, as in X) and each
  channel's phase change to frame i+1 (M, cycles per frame).
"""

from __future__ import annotations

import dataclasses

WINDOW = 60  # frames either side of the current one (60 fps)
STEP = 10  # trajectory sample spacing (frames)
N_TRAJ = 2 * WINDOW // STEP  # 12 trajectory samples
N_FUT = WINDOW // STEP  # 6 future samples in Y
N_GAITS = 6
N_CONTACTS = 4


@dataclasses.dataclass(frozen=True)
class Layout:
    """Offsets of every block of X and Y for ``n_joints`` joints and ``n_styles`` styles
    (static, hashable)."""

    n_joints: int
    n_styles: int = 0
    n_phases: int = 0  # learned phase channels M: a manifold block in X and in Y

    def __post_init__(self):
        if not (isinstance(self.n_joints, int) and self.n_joints >= 1):
            raise ValueError(f"layout: n_joints must be a positive integer, got {self.n_joints!r}")
        if not (isinstance(self.n_styles, int) and self.n_styles >= 0):
            raise ValueError(f"layout: n_styles must be a non-negative integer, got {self.n_styles!r}")
        if not (isinstance(self.n_phases, int) and self.n_phases >= 0):
            raise ValueError(f"layout: n_phases must be a non-negative integer, got {self.n_phases!r}")

    # --- X: block starts and the width, from x_blocks ------------------------------------
    x_joint_pos = property(lambda self: self.x_blocks()["joint_pos"][0])
    x_joint_vel = property(lambda self: self.x_blocks()["joint_vel"][0])
    x_terrain = property(lambda self: self.x_blocks()["terrain"][0])
    x_style = property(lambda self: self.x_blocks()["style"][0])
    x_manifold = property(lambda self: self.x_blocks()["phase_manifold"][0])
    x_dim = property(lambda self: self.x_blocks()["phase_manifold"][1])

    def x_gait(self, g: int, sample: int = N_TRAJ // 2) -> int:
        """Column of gait ``g`` at trajectory sample ``sample`` (6 = the current frame)."""
        return 4 * N_TRAJ + N_TRAJ * g + sample

    # --- Y ---------------------------------------------------------------------------
    y_root_vel = 0
    y_root_angvel = 2
    y_dphase = 3
    y_contacts = 4
    y_future = 8  # positions x (6), z (6), directions x (6), z (6)
    y_joint_pos = property(lambda self: self.y_blocks()["joint_pos"][0])
    y_joint_vel = property(lambda self: self.y_blocks()["joint_vel"][0])
    y_joint_rot = property(lambda self: self.y_blocks()["joint_rot"][0])
    y_manifold = property(lambda self: self.y_blocks()["phase_manifold"][0])
    y_phase_change = property(lambda self: self.y_blocks()["phase_change"][0])
    y_dim = property(lambda self: self.y_blocks()["phase_change"][1])

    def x_blocks(self) -> dict[str, tuple[int, int]]:
        """Named (start, stop) slices of X."""
        j3 = 3 * self.n_joints
        blocks = _contiguous([("traj_pos_x", N_TRAJ), ("traj_pos_z", N_TRAJ), ("traj_dir_x", N_TRAJ),
                              ("traj_dir_z", N_TRAJ), ("gaits", 6 * N_TRAJ), ("joint_pos", j3),
                              ("joint_vel", j3), ("terrain", 3 * N_TRAJ), ("style", self.n_styles),
                              ("phase_manifold", 2 * self.n_phases)])
        return blocks

    def y_blocks(self) -> dict[str, tuple[int, int]]:
        """Named (start, stop) slices of Y."""
        j3 = 3 * self.n_joints
        blocks = _contiguous([("root_vel", 2), ("root_angvel", 1), ("dphase", 1), ("contacts", 4),
                              ("future_pos", 2 * N_FUT), ("future_dir", 2 * N_FUT), ("joint_pos", j3),
                              ("joint_vel", j3), ("joint_rot", j3), ("phase_manifold", 2 * self.n_phases),
                              ("phase_change", self.n_phases)])
        return blocks

    @staticmethod
    def from_dims(x_dim: int, y_dim: int, where: str = "network", n_styles: int = 0,
                  n_phases: int = 0) -> Layout:
        """The layout whose X / Y widths are (x_dim, y_dim) with ``n_styles`` styles and
        ``n_phases`` learned phase channels; an error naming both otherwise."""
        j, r = divmod(x_dim - 156 - n_styles - 2 * n_phases, 6)
        if r or j < 1 or Layout(j, n_styles, n_phases).y_dim != y_dim:
            raise ValueError(
                f"{where}: X width {x_dim} and Y width {y_dim} are not Holden's layout "
                f"for any joint count (X = 156 + 6 J + {n_styles} styles + 2 x {n_phases} phase "
                f"channels, Y = 32 + 9 J + 3 x {n_phases})"
            )
        return Layout(j, n_styles, n_phases)


def _contiguous(widths):
    """{name: (start, stop)} of consecutive blocks of the given widths."""
    out, at = {}, 0
    for name, w in widths:
        out[name] = (at, at + w)
        at += w
    return out
