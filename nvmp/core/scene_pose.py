"""Where the scene's moving parts go for a batch of poses: arrays in, arrays out, no viser.

The scene has two moving things per platform (see docs/ARCHITECTURE.md): the flying frame (one
node; its cabin, top joints and labels are its children and move for free) and the twelve leg
parts (six outer cylinders at the base joints pointing up the legs, six pistons at the top joints
pointing down the legs), drawn as ONE batched mesh of a unit cylinder so a frame is one message.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nvmp.core.dofs import PITCH, ROLL, YAW
from nvmp.core.kinematics import InverseKinematics
from nvmp.core.rotations import euler_to_wxyz, wxyz_z_to


@dataclass(frozen=True)
class ScenePose:
    """Transforms for a batch of N platforms."""

    frame_position: np.ndarray  # (N, 3) platform frame origin in the base frame
    frame_wxyz: np.ndarray  # (N, 4)
    leg_positions: np.ndarray  # (N, 12, 3): cylinders A-F, then pistons A-F
    leg_wxyzs: np.ndarray  # (N, 12, 4)

    def take(self, rows: list[int]) -> ScenePose:
        """The transforms of some of the N platforms, in the order given."""
        return ScenePose(
            self.frame_position[rows], self.frame_wxyz[rows], self.leg_positions[rows], self.leg_wxyzs[rows]
        )


def leg_scales(
    cylinder_length: float, cylinder_radius: float, piston_length: float, piston_radius: float
) -> np.ndarray:
    """(12, 3) per-instance scales of the unit cylinder (radius 1, z from 0 to 1)."""
    cylinders = np.tile([cylinder_radius, cylinder_radius, cylinder_length], (6, 1))
    pistons = np.tile([piston_radius, piston_radius, piston_length], (6, 1))
    return np.concatenate([cylinders, pistons])


def scene_pose(ik: InverseKinematics, dofs: np.ndarray, frame_positions: np.ndarray) -> ScenePose:
    """Scene transforms of N poses `dofs` (N, 6) from their inverse kinematics `ik`."""
    n = ik.lengths.shape[0]
    legs_pos = np.empty((n, 12, 3))
    legs_pos[:, :6] = ik.base_joints
    legs_pos[:, 6:] = ik.platform_joints
    legs_wxyz = np.empty((n, 12, 4))
    legs_wxyz[:, :6] = wxyz_z_to(ik.directions)
    legs_wxyz[:, 6:] = wxyz_z_to(-ik.directions)
    frame_wxyz = euler_to_wxyz(dofs[:, ROLL], dofs[:, PITCH], dofs[:, YAW])
    return ScenePose(frame_positions, frame_wxyz, legs_pos, legs_wxyz)
