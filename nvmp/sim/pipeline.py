"""The tick's batched stages: pure functions over the (N, 6) arrays of N platforms.

`run_frame` is the pipeline, read top to bottom:

    targets (gathered from the sessions' sources)
      -> target stages (the slot for motion cueing: vehicle motion -> target poses)
      -> guard non-finite -> clamp to the software limits -> velocity/acceleration limiter
      -> clamp -> DOF scaling -> inverse kinematics -> telemetry and dynamics -> scene transforms

Every stage is arrays in, arrays out, and reads only the `Gathered` arrays (never a Session), so
it can be tested alone and a frame can be re-run for any subset of platforms (how one session's
failure is kept from the others, see nvmp/sim/simulation.py). A motion-cueing stage slots in as
one more `TargetStage` passed to `run_frame`: it sees the gathered targets before they are
guarded and clamped, so whatever it produces passes every check below it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from nvmp.core.kinematics import InverseKinematics, positions
from nvmp.core.limits import clamp_dofs, leg_bounds
from nvmp.core.motion import limit_step
from nvmp.core.platform import Platform
from nvmp.core.scaling import scale
from nvmp.core.scene_pose import ScenePose, scene_pose
from nvmp.sim.park import RETURN_SPEED
from nvmp.sim.telemetry import DOFS, frame_telemetry

SCALING_METHODS: tuple[str, ...] = ("heuristic", "exact")


@dataclass
class Gathered:
    """The sessions' inputs to one tick as (N, ...) arrays: all the batched stages read."""

    pose: np.ndarray  # (N, 6)
    velocity: np.ndarray  # (N, 6)
    target: np.ndarray  # (N, 6)
    speed: np.ndarray  # (N, 1)
    bypass: np.ndarray  # (N,) bool: the pure-heave stretch between park and neutral
    scaling: list[str | None]  # scaling method, None: off
    previous: np.ndarray  # (N, telemetry.WIDTH) the previous frame's telemetry row
    dof_rates: np.ndarray  # (N, 6)

    def take(self, rows: list[int]) -> Gathered:
        return Gathered(
            self.pose[rows], self.velocity[rows], self.target[rows], self.speed[rows], self.bypass[rows],
            [self.scaling[i] for i in rows], self.previous[rows], self.dof_rates[rows],
        )  # fmt: skip


@dataclass
class Scaled:
    """Per-platform DOF scaling report (plain lists; legal or unscaled platforms keep the defaults)."""

    cycles: list[int]
    dml: list[float]
    excess: list[bool]
    factor: list[float]


@dataclass
class Legs:
    ik: InverseKinematics  # of the displayed (scaled) poses
    input_lengths: np.ndarray  # (N, 6) leg lengths of the commanded poses, before scaling
    out_of_range: np.ndarray  # (N, 6) bool: those beyond the leg limits (drawn red)
    origins: np.ndarray  # (N, 3) platform frame origins


@dataclass
class Frame:
    """What the batched stages computed for N platforms (arrays in Gathered's order)."""

    broken: np.ndarray  # (N,) bool: the target or speed was not finite and was held
    new_pose: np.ndarray
    new_velocity: np.ndarray
    commanded: np.ndarray
    shown: np.ndarray
    scaled: Scaled
    legs: Legs
    violated: list[bool]
    moved: list[bool]
    rows: np.ndarray
    dof_rates: np.ndarray
    force_over: list[bool]
    scene: ScenePose


# A stage between gathering and guarding: (platform, dt, targets (N, 6), gathered) -> targets.
TargetStage = Callable[[Platform, float, np.ndarray, Gathered], np.ndarray]


def guard_targets(target: np.ndarray, speed: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hold platforms whose target is not finite, or whose speed is not a fraction in (0, 1].

    NaN in the limiter's state would freeze a platform for good, and inf clamped would drive it
    to a limit, so a broken input holds the pose (at RETURN_SPEED). Returns (target, speed,
    broken mask)."""
    broken = ~np.isfinite(target).all(axis=1) | ~((speed[:, 0] > 0) & (speed[:, 0] <= 1))
    if broken.any():
        target, speed = target.copy(), speed.copy()
        target[broken] = pose[broken]
        speed[broken] = RETURN_SPEED
    return target, speed, broken


def clamp_outside_pure_heave(platform: Platform, dofs: np.ndarray, bypass: np.ndarray) -> np.ndarray:
    """`clamp_dofs` for every platform except those on the pure-heave stretch below the range."""
    return np.where(bypass[:, None], dofs, clamp_dofs(platform, dofs))


def scale_poses(
    platform: Platform, commanded: np.ndarray, methods: Sequence[str | None], bypass: np.ndarray
) -> tuple[np.ndarray, Scaled]:
    """DOF scaling of each platform by its own method (None: off); the displayed poses."""
    shown = commanded.copy()
    n = len(shown)
    report = Scaled([0] * n, [0.0] * n, [False] * n, [1.0] * n)
    for method in SCALING_METHODS:
        idx = [i for i in range(n) if methods[i] == method and not bypass[i]]
        if idx:
            result = scale(platform, commanded[idx], method=method)
            shown[idx] = result.dofs
            columns = (result.cycles.tolist(), result.dml.tolist(), result.excess.tolist(), result.factor.tolist())
            for i, c, d, e, f in zip(idx, *columns, strict=True):
                report.cycles[i], report.dml[i], report.excess[i], report.factor[i] = c, d, e, f
    return shown, report


def solve_legs(platform: Platform, commanded: np.ndarray, shown: np.ndarray) -> Legs:
    """Inverse kinematics of the displayed poses; which legs the commanded ones put out of range."""
    input_lengths = platform.leg_lengths(commanded)
    lo, hi = leg_bounds(platform)
    return Legs(
        platform.inverse(shown), input_lengths, (input_lengths < lo) | (input_lengths > hi), positions(platform, shown)
    )


def run_frame(platform: Platform, dt: float, g: Gathered, target_stages: Sequence[TargetStage] = ()) -> Frame:
    """One frame of every stage for the N gathered platforms; raises FloatingPointError if a
    pose or telemetry row came out non-finite (it must never reach a tab or the hardware)."""
    target = g.target
    for stage in target_stages:
        target = stage(platform, dt, target, g)
    target, speed, broken = guard_targets(target, g.speed, g.pose)
    # Targets beyond the software limits (a ride file, a network stream: both may ask for more)
    # are clamped BEFORE the limiter, so it brakes toward the limit in time; clamping only its
    # output would stop the pose dead at the limit and let the internal pose run on past it.
    target = clamp_outside_pure_heave(platform, target, g.bypass)
    new_pose, new_velocity = limit_step(platform, g.pose, g.velocity, target, dt, speed)
    commanded = clamp_outside_pure_heave(platform, new_pose, g.bypass)
    shown, scaled = scale_poses(platform, commanded, g.scaling, g.bypass)
    legs = solve_legs(platform, commanded, shown)
    rows, dof_rates, force_over = frame_telemetry(
        platform, commanded, shown, legs.ik, legs.origins, g.previous, g.dof_rates, dt
    )
    scene = scene_pose(legs.ik, shown, legs.origins)
    if not all(np.isfinite(a).all() for a in (new_pose, new_velocity, shown, rows)):
        bad = np.flatnonzero(~(np.isfinite(shown).all(axis=1) & np.isfinite(rows).all(axis=1)))
        raise FloatingPointError(f"non-finite pose or telemetry for {len(bad)} platform(s)")
    return Frame(
        broken, new_pose, new_velocity, commanded, shown, scaled, legs,
        legs.out_of_range.any(axis=1).tolist(), (g.previous[:, DOFS] != shown).any(axis=1).tolist(),
        rows, dof_rates, force_over.tolist(), scene,
    )  # fmt: skip
