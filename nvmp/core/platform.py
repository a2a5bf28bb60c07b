"""`Platform`: the platform model (its numbers, in nvmp/core/model.py) with its kinematics, limit
checks and description as methods, the object the rest of NVMP passes around.

A `Platform` is immutable; every kinematic function takes one. It is built in memory: reading
and writing platform files (and the default, the Moog 6DOF2000E fitted by
scripts/fit_moog_6dof2000e.py) is the formats layer's job, in nvmp/formats/platform_file.py
(`default_platform`, `load_platform`, `save_platform`), so this module does no I/O.
"""

from __future__ import annotations

import numpy as np

from nvmp.core import kinematics, limits
from nvmp.core.dofs import as_dofs
from nvmp.core.dynamics import leg_forces
from nvmp.core.model import PlatformModel


class ForwardKinematicsError(ValueError):
    """Forward kinematics found no trustworthy pose for some rows; `.result` has the details."""

    def __init__(self, result: kinematics.ForwardKinematics) -> None:
        if np.ndim(result.converged) == 0:
            super().__init__(f"forward kinematics failed: {result.reason}")
        else:
            bad = np.argwhere(~result.converged)
            first = ", ".join(f"row {tuple(int(k) for k in i)}: {result.reason[tuple(i)]}" for i in bad[:5])
            more = f" (and {len(bad) - 5} more)" if len(bad) > 5 else ""
            super().__init__(f"forward kinematics failed for {len(bad)} pose(s): {first}{more}")
        self.result = result


class Platform(PlatformModel):
    """A 6-6 Stewart platform: the model's numbers (fields in nvmp/core/model.py) and its kinematics,
    limit checks and description as methods. Immutable; build one with its fields, or read a file
    with nvmp.formats.platform_file (`default_platform`, `load_platform`)."""

    # ---- kinematics ---------------------------------------------------------------------
    def leg_lengths(self, dofs: np.ndarray) -> np.ndarray:
        """Leg lengths (m) for poses (..., 6) -> (..., 6)."""
        return kinematics.leg_lengths(self, dofs)

    def inverse(self, dofs: np.ndarray) -> kinematics.InverseKinematics:
        """Leg vectors, lengths, directions and joint positions for poses (..., 6)."""
        return kinematics.inverse(self, dofs)

    def forward(
        self, lengths: np.ndarray, guess: np.ndarray | None = None, tolerance: float = 1e-10, max_iterations: int = 30
    ) -> np.ndarray:
        """Pose(s) (..., 6) with the given leg lengths; raises ForwardKinematicsError if any fails."""
        result = kinematics.forward(self, lengths, guess=guess, tolerance=tolerance, max_iterations=max_iterations)
        if not np.all(result.converged):
            raise ForwardKinematicsError(result)
        return result.dofs

    def jacobian(self, dofs: np.ndarray) -> np.ndarray:
        """d(leg lengths)/d(DOFs), (..., 6, 6)."""
        return kinematics.jacobian(self, dofs)

    def check(self, dofs: np.ndarray) -> limits.LegLimitReport:
        """Which legs are short or long for poses (..., 6), and by how much."""
        return limits.check_pose(self, dofs)

    def is_legal(self, dofs: np.ndarray) -> np.ndarray:
        """(...,) True where every leg is within its limits."""
        return limits.check_pose(self, dofs).legal

    def clamp(self, dofs: np.ndarray) -> np.ndarray:
        """DOFs clamped to the software excursion limits."""
        return limits.clamp_dofs(self, as_dofs(dofs))

    def to_dict(self) -> dict:
        """Plain-Python description (for --json and the GUI)."""
        from nvmp.core.dofs import DOF_NAMES

        def per_dof(lo: np.ndarray, hi: np.ndarray) -> dict:
            return {n: [float(lo[i]), float(hi[i])] for i, n in enumerate(DOF_NAMES)}

        return {
            "name": self.name,
            "description": self.description,
            "home_height": self.home_height,
            "legs": {
                "min": self.leg_min,
                "max": self.leg_max,
                "letters": list(self.letters),
                "colors": list(self.colors),
            },
            "joints": {"base": self.base_joints.tolist(), "platform": self.platform_joints.tolist()},
            "poses": {"neutral": self.neutral.tolist(), "park": self.park.tolist()},
            "limits": {
                "range": per_dof(self.dof_min, self.dof_max),
                "velocity": per_dof(self.velocity_min, self.velocity_max),
                "acceleration": per_dof(self.acceleration_min, self.acceleration_max),
            },
            "dynamics": self.dynamics.to_dict(),
            "neutral_leg_forces": leg_forces(self, self.neutral).forces.tolist(),
            "neutral_leg_lengths": self.leg_lengths(self.neutral).tolist(),
            "park_leg_lengths": self.leg_lengths(self.park).tolist(),
        }
