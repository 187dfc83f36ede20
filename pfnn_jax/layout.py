"""Holden's X / Y feature layout for a skeleton of J joints: the ONE definition.

Every reader and writer of X / Y (the database builder, the normalisation, the trainer,
the baselines' gating columns, the controller's input and output, the export, the
metrics and the numpy references) takes its offsets from :class:`Layout`, usually as
``rig.layout`` (:class:`pfnn_jax.rig.Rig`). Holden's 342 / 311 is the layout of his
31-joint CMU skeleton.

X (120 + 6 J + 36):  trajectory positions x (12), z (12), directions x (12), z (12) at
  frames i-60, i-50, ..., i+50 in the root frame of i; 6 gaits x 12 (stand, walk, jog,
  crouch, jump, bump); joint positions (3 J) and velocities (3 J) of frame i-1 in the
  root frame of i-1; terrain heights at the 3 probes (right, centre, left) x 12.
Y (32 + 9 J):  root velocity x, z and angular velocity (frame i -> i+1), phase change,
  4 foot contacts (left heel, left toe, right heel, right toe), future trajectory
  positions x (6), z (6), directions x (6), z (6) at i+1, i+11, ..., i+51 in the root
  frame of i+1; joint positions, velocities (frame i) and root-space rotation logs.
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
    """Offsets of every block of X and Y for ``n_joints`` joints (static, hashable)."""

    n_joints: int

    def __post_init__(self):
        if not (isinstance(self.n_joints, int) and self.n_joints >= 1):
            raise ValueError(f"layout: n_joints must be a positive integer, got {self.n_joints!r}")

    # --- X ---------------------------------------------------------------------------
    @property
    def x_joint_pos(self) -> int:
        return N_TRAJ * 10

    @property
    def x_joint_vel(self) -> int:
        return self.x_joint_pos + 3 * self.n_joints

    @property
    def x_terrain(self) -> int:
        return self.x_joint_pos + 6 * self.n_joints

    @property
    def x_dim(self) -> int:
        return self.x_terrain + 3 * N_TRAJ

    def x_gait(self, g: int, sample: int = N_TRAJ // 2) -> int:
        """Column of gait ``g`` at trajectory sample ``sample`` (6 = the current frame)."""
        return 4 * N_TRAJ + N_TRAJ * g + sample

    # --- Y ---------------------------------------------------------------------------
    y_root_vel = 0
    y_root_angvel = 2
    y_dphase = 3
    y_contacts = 4
    y_future = 8  # positions x (6), z (6), directions x (6), z (6)

    @property
    def y_joint_pos(self) -> int:
        return self.y_future + 4 * N_FUT

    @property
    def y_joint_vel(self) -> int:
        return self.y_joint_pos + 3 * self.n_joints

    @property
    def y_joint_rot(self) -> int:
        return self.y_joint_pos + 6 * self.n_joints

    @property
    def y_dim(self) -> int:
        return self.y_joint_pos + 9 * self.n_joints

    def x_blocks(self) -> dict[str, tuple[int, int]]:
        """Named (start, stop) slices of X."""
        j3, o = 3 * self.n_joints, self.x_joint_pos
        return {
            "traj_pos_x": (0, 12),
            "traj_pos_z": (12, 24),
            "traj_dir_x": (24, 36),
            "traj_dir_z": (36, 48),
            "gaits": (48, 120),
            "joint_pos": (o, o + j3),
            "joint_vel": (o + j3, o + 2 * j3),
            "terrain": (o + 2 * j3, o + 2 * j3 + 36),
        }

    def y_blocks(self) -> dict[str, tuple[int, int]]:
        """Named (start, stop) slices of Y."""
        j3, o = 3 * self.n_joints, self.y_joint_pos
        return {
            "root_vel": (0, 2),
            "root_angvel": (2, 3),
            "dphase": (3, 4),
            "contacts": (4, 8),
            "future_pos": (8, 20),
            "future_dir": (20, 32),
            "joint_pos": (o, o + j3),
            "joint_vel": (o + j3, o + 2 * j3),
            "joint_rot": (o + 2 * j3, o + 3 * j3),
        }

    @staticmethod
    def from_dims(x_dim: int, y_dim: int, where: str = "network") -> Layout:
        """The layout whose X / Y widths are (x_dim, y_dim); an error naming both otherwise."""
        j, r = divmod(x_dim - 156, 6)
        if r or j < 1 or Layout(j).y_dim != y_dim:
            raise ValueError(
                f"{where}: X width {x_dim} and Y width {y_dim} are not Holden's layout "
                "for any joint count (X = 156 + 6 J, Y = 32 + 9 J)"
            )
        return Layout(j)
