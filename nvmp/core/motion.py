"""Velocity- and acceleration-limited motion toward a target pose (vectorised over platforms).

Every input source (sliders, hotkeys, "Proceed to neutral", "Park", and later joystick, ride and
network) only sets a *target*; the platform follows it with each DOF's velocity and acceleration
within the platform's limits, so nothing ever jumps. Per DOF, the limiter drives toward the target
along the fastest profile that can still brake in time (a bang-bang profile: accelerate, cruise at
the velocity limit, decelerate), landing on the target without overshoot.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from nvmp.core.platform import Platform

# Closer than this (rad or m) with a speed this small counts as arrived: snap to the target so
# the pose becomes exactly stationary and the scene stops sending updates.
ARRIVED = 1e-9


def limit_step(
    platform: Platform,
    pose: np.ndarray,
    velocity: np.ndarray,
    target: np.ndarray,
    dt: float,
    speed: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """One step of `dt` s from (pose, velocity) toward target, all (..., 6) -> new (pose, velocity).

    `speed` in (0, 1] scales the velocity limits (e.g. a gentle 0.5 for "Park").
    """
    v_lo, v_hi = platform.velocity_min * speed, platform.velocity_max * speed
    a_lo, a_hi = platform.acceleration_min, platform.acceleration_max
    error = target - pose
    # Braking: with deceleration a, a speed v needs v^2 / (2 a) to stop. Use the weaker of the
    # two acceleration limits so braking is always possible whichever way the DOF moves.
    brake = np.minimum(-a_lo, a_hi)
    # The largest speed v for this step after which we can still stop at the target:
    # |error| >= v dt + v^2 / (2 a), the continuous braking distance plus one step of margin
    # for the discrete steps (without that margin the profile overshoots by ~1e-4).
    reach = np.sqrt((brake * dt) ** 2 + 2 * brake * np.abs(error)) - brake * dt
    desired = np.sign(error) * np.minimum(reach, np.abs(error) / dt)
    desired = np.clip(desired, v_lo, v_hi)
    new_velocity = np.clip(desired, velocity + a_lo * dt, velocity + a_hi * dt)
    new_pose = pose + new_velocity * dt
    arrived = (np.abs(target - new_pose) < ARRIVED) & (np.abs(new_velocity) < 1e-6 + np.abs(a_hi) * dt)
    new_pose = np.where(arrived, target, new_pose)
    new_velocity = np.where(arrived, 0.0, new_velocity)
    return new_pose, new_velocity
