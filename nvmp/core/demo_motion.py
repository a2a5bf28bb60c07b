"""A built-in demonstration motion: smooth, deterministic, now and then beyond the legs.

It keeps an idle simulator moving (the "demo" machine state) and gives the load benchmark 30
independently moving platforms. Each DOF is a sum of three sines with incommensurate periods
(7-31 s), so the motion never visibly repeats; amplitudes reach ~75 % of each DOF's software
range, which combined now and then pushes legs out of range and gives DOF scaling work to do.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from nvmp.core.limits import clamp_dofs

if TYPE_CHECKING:
    from nvmp.core.platform import Platform

_PERIODS = np.array(
    [
        [11.0, 17.3, 29.1],
        [13.7, 19.1, 7.9],
        [23.3, 9.7, 31.0],
        [8.3, 14.9, 21.7],
        [12.1, 27.4, 7.1],
        [15.7, 10.3, 25.9],
    ]
)
_WEIGHTS = np.array([0.5, 0.3, 0.2])


def demo_pose(platform: Platform, t: np.ndarray | float, phase: float = 0.0) -> np.ndarray:
    """Demo poses at times t (s), shape (..., 6); `phase` (s) offsets one trainee from another."""
    t = np.asarray(t, dtype=np.float64)[..., None, None] + phase
    centre = (platform.dof_max + platform.dof_min) / 2
    half = (platform.dof_max - platform.dof_min) / 2
    # Start every DOF at zero phase offset from neutral: sin(0) = 0 at t = 0.
    wave = np.sum(_WEIGHTS * np.sin(2 * np.pi * t / _PERIODS), axis=-1)
    pose = centre + 0.75 * half * wave
    # Heave oscillates about neutral rather than the middle of its range.
    pose[..., 3] += platform.neutral[3] - centre[3]
    return clamp_dofs(platform, pose)
