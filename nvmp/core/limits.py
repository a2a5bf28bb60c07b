"""Leg-length and DOF limit checks: which leg is short or long, and by how much."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from nvmp.core.dofs import DOF_NAMES, as_dofs
from nvmp.core.kinematics import jacobian, leg_lengths

if TYPE_CHECKING:
    from nvmp.core.model import PlatformModel

# A leg counts as legal this close outside its limit (m). It absorbs floating-point rounding
# (the settled pose puts every leg exactly at its minimum) and is far below anything mechanical.
LEG_TOLERANCE = 1e-9


def leg_bounds(platform: PlatformModel) -> tuple[float, float]:
    """The shortest and longest leg lengths that count as legal (limits widened by LEG_TOLERANCE).

    Every legality test in NVMP (scaling, the simulator's red legs, analysis) uses these bounds.
    """
    return platform.leg_min - LEG_TOLERANCE, platform.leg_max + LEG_TOLERANCE


@dataclass(frozen=True)
class LegLimitReport:
    """Per-leg verdict for a batch of leg-length sets (..., 6)."""

    lengths: np.ndarray  # (..., 6) m
    short: np.ndarray  # (..., 6) bool: below the minimum
    long: np.ndarray  # (..., 6) bool: above the maximum
    shortfall: np.ndarray  # (..., 6) m below the minimum (0 when not short)
    overshoot: np.ndarray  # (..., 6) m above the maximum (0 when not long)
    margin: np.ndarray  # (...,) m to the nearest limit over the six legs, negative when illegal

    @property
    def legal(self) -> np.ndarray:
        """(...,) True where all six legs are within their limits."""
        return ~np.any(self.short | self.long, axis=-1)

    def describe(self, letters: tuple[str, ...] = ("A", "B", "C", "D", "E", "F")) -> list[str]:
        """One message per violating leg of a single pose, e.g. 'leg C long by 0.0123 m'."""
        if self.lengths.ndim != 1:
            raise ValueError("describe() is for one pose; index the batch first")
        out = []
        for i, letter in enumerate(letters):
            if self.short[i]:
                out.append(f"leg {letter} short by {self.shortfall[i]:.4f} m ({self.lengths[i]:.4f} m)")
            if self.long[i]:
                out.append(f"leg {letter} long by {self.overshoot[i]:.4f} m ({self.lengths[i]:.4f} m)")
        return out


def check_leg_lengths(platform: PlatformModel, lengths: np.ndarray) -> LegLimitReport:
    """Compare leg lengths (..., 6) with the platform's limits."""
    lengths = np.asarray(lengths, dtype=np.float64)
    below = platform.leg_min - lengths
    above = lengths - platform.leg_max
    # NaN lengths are illegal on both counts: never let a NaN pass as "within limits".
    short = ~(below <= LEG_TOLERANCE)
    long = ~(above <= LEG_TOLERANCE)
    margin = np.min(np.minimum(-below, -above), axis=-1)
    margin = np.where(np.any(np.isnan(lengths), axis=-1), -np.inf, margin)
    return LegLimitReport(
        lengths, short, long, np.where(short, np.nan_to_num(below, nan=np.inf), 0.0),
        np.where(long, np.nan_to_num(above, nan=np.inf), 0.0), margin,
    )  # fmt: skip


def check_pose(platform: PlatformModel, dofs: np.ndarray) -> LegLimitReport:
    """Leg-limit verdict for poses (..., 6)."""
    return check_leg_lengths(platform, leg_lengths(platform, dofs))


def clamp_dofs(platform: PlatformModel, dofs: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Clamp each DOF to the platform's software excursion limits (shrunk by `margin` on each
    side, in the DOF's own unit); NaN becomes neutral. The one clamp of a DOF vector in NVMP.

    This is the paper's first step before DOF scaling. A NaN (a broken input) cannot be clamped
    to anything meaningful, so it is replaced by that DOF's neutral value rather than passed on.
    """
    dofs = as_dofs(dofs)
    # One cheap pass (a sum is NaN iff some element is NaN or infinities cancel) spares the
    # elementwise NaN test on the usual all-finite input.
    with np.errstate(over="ignore", invalid="ignore"):
        total = dofs.sum()
    if total != total:
        dofs = np.where(np.isnan(dofs), platform.neutral, dofs)
    # maximum/minimum directly: np.clip's wrapper costs more than the work on one pose.
    lo, hi = platform.dof_min, platform.dof_max
    if margin:
        lo, hi = lo + margin, hi - margin
    out = np.maximum(dofs, lo)
    return np.minimum(out, hi, out=out)


def dof_violations(platform: PlatformModel, dofs: np.ndarray) -> list[str]:
    """Messages for each DOF of one pose outside the software excursion limits."""
    dofs = as_dofs(dofs)
    out = []
    for i, name in enumerate(DOF_NAMES):
        if not platform.dof_min[i] <= dofs[i] <= platform.dof_max[i]:
            out.append(f"{name} {dofs[i]:.4f} outside [{platform.dof_min[i]:.4f}, {platform.dof_max[i]:.4f}]")
    return out


def envelope_leg_rates(platform: PlatformModel) -> tuple[float, float]:
    """The leg speed (m/s) and acceleration (m/s^2) the DOF envelope can ask for at neutral.

    No actuator rating of the 6DOF2000E is public; these are the largest |dL/dt| and |d2L/dt2|
    any leg sees when every DOF moves at its velocity (acceleration) limit in the worst
    combination of signs at the neutral pose: sum_j |J_ij| v_j (velocity-product terms of the
    acceleration left out). Motion inside the envelope stays inside them near neutral; the
    charts draw them as the legs' limits, and they flag motion that is beyond the envelope.
    """
    j = np.abs(jacobian(platform, platform.neutral))
    v = np.maximum(np.abs(platform.velocity_min), np.abs(platform.velocity_max))
    a = np.maximum(np.abs(platform.acceleration_min), np.abs(platform.acceleration_max))
    return float((j @ v).max()), float((j @ a).max())
