"""The platform model: joint geometry, leg limits, DOF software limits, neutral and park poses.

A `Platform` is immutable; every kinematic function takes one. It is built in memory: reading
and writing platform files (and the default, the Moog 6DOF2000E fitted by
scripts/fit_moog_6dof2000e.py) is the formats layer's job, in nvmp/formats/platform_file.py
(`default_platform`, `load_platform`, `save_platform`), so this module does no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nvmp.core import kinematics, limits
from nvmp.core.dofs import as_dofs
from nvmp.core.dynamics import Dynamics, leg_forces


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


@dataclass(frozen=True, eq=False)
class Platform:
    """A 6-6 Stewart platform. Arrays are in SI units, DOFs in NVMP order (see nvmp.core.dofs)."""

    name: str
    base_joints: np.ndarray  # (6, 3) m, a_i in the base frame R
    platform_joints: np.ndarray  # (6, 3) m, b_i in the platform frame R'
    home_height: float  # m, height of R' above R when heave = 0 (settled)
    leg_min: float  # m
    leg_max: float  # m
    dof_min: np.ndarray  # (6,) software excursion limits, absolute (heave from settled)
    dof_max: np.ndarray  # (6,)
    velocity_min: np.ndarray  # (6,) rad/s, m/s
    velocity_max: np.ndarray  # (6,)
    acceleration_min: np.ndarray  # (6,) rad/s^2, m/s^2
    acceleration_max: np.ndarray  # (6,)
    neutral: np.ndarray  # (6,) the pose "Proceed to neutral" goes to; scaling scales about it
    park: np.ndarray  # (6,) the settled pose
    letters: tuple[str, ...] = ("A", "B", "C", "D", "E", "F")
    colors: tuple[str, ...] = ("#e6194b", "#f58231", "#ffe119", "#3cb44b", "#4363d8", "#911eb4")
    description: str = ""
    # Ride-file layout defaults for this platform ([ride] table: byte_order, channel_order, header,
    # rate_hz, span); nvmp.formats.ride.RideLayout.from_dict validates it. Empty: NVMP's defaults.
    ride_layout: dict = field(default_factory=dict)
    # Masses, inertias, rider head and leg force limits ([dynamics] table; nvmp.core.dynamics has the
    # model and the documented default assumptions). None: the defaults.
    dynamics: Dynamics = field(default_factory=Dynamics)
    # Derived once, used on every frame.
    _leg_map: np.ndarray = field(init=False, repr=False)
    characteristic_length: float = field(init=False, repr=False)
    assembly_mode: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in (
            "base_joints", "platform_joints", "dof_min", "dof_max", "velocity_min", "velocity_max",
            "acceleration_min", "acceleration_max", "neutral", "park",
        ):  # fmt: skip
            arr = np.array(getattr(self, name), dtype=np.float64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "letters", tuple(self.letters))
        object.__setattr__(self, "colors", tuple(self.colors))
        if self.dynamics is None:
            object.__setattr__(self, "dynamics", Dynamics())
        object.__setattr__(self, "_leg_map", kinematics._leg_map(self))
        radius = float(np.mean(np.linalg.norm(self.platform_joints[:, :2], axis=1)))
        object.__setattr__(self, "characteristic_length", radius if radius > 0 else 1.0)
        det = np.linalg.det(kinematics.twist_jacobian(self, self.neutral))
        object.__setattr__(self, "assembly_mode", float(np.sign(det)))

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
