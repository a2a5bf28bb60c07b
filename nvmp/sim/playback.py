"""Ride playback: a clock over a ride's frames (play, pause, stop, loop, speed, seek).

Pure state and arithmetic, no I/O: the session asks `pose()` every simulation frame after
`advance(dt)`. Between the ride's own frames the pose is interpolated linearly, so playing at
0.25x, or a ride recorded at another rate, still gives a smooth 60 Hz motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SPEED_MIN, SPEED_MAX = 0.25, 4.0


def _finite(value: float, what: str) -> float:
    # The clock's state must stay finite: one NaN position makes every later pose NaN (and int()
    # of it raises), so a bad value is refused where it enters, not discovered in the tick.
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number, not {value}")
    return value


@dataclass
class Playback:
    dofs: np.ndarray  # (frames, 6) NVMP order, SI units
    rate_hz: float = 60.0
    title: str = ""
    position: float = 0.0  # in ride frames (fractional)
    speed: float = 1.0
    playing: bool = False
    loop: bool = False

    def __post_init__(self) -> None:
        self.dofs = np.asarray(self.dofs, dtype=np.float64)
        if self.dofs.ndim != 2 or self.dofs.shape[1] != 6 or len(self.dofs) == 0:
            raise ValueError(f"a ride needs frames of six DOFs, got shape {self.dofs.shape}")
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)):
            raise ValueError(f"ride rate must be positive, got {self.rate_hz}")

    @property
    def frames(self) -> int:
        return len(self.dofs)

    @property
    def duration_s(self) -> float:
        return (self.frames - 1) / self.rate_hz

    @property
    def time_s(self) -> float:
        return self.position / self.rate_hz

    @property
    def finished(self) -> bool:
        return not self.playing and self.position >= self.frames - 1

    def play(self) -> None:
        if self.position >= self.frames - 1:
            self.position = 0.0  # play after the end starts over
        self.playing = True

    def pause(self) -> None:
        self.playing = False

    def stop(self) -> None:
        self.playing = False
        self.position = 0.0

    def set_speed(self, speed: float) -> None:
        """Playback speed, clamped to SPEED_MIN..SPEED_MAX; NaN or inf is refused (ValueError)."""
        self.speed = min(max(_finite(speed, "speed"), SPEED_MIN), SPEED_MAX)

    def seek(self, seconds: float) -> None:
        """Go to `seconds` into the ride, clamped to its length; NaN or inf is refused (ValueError)."""
        position = _finite(seconds, "seek time") * self.rate_hz
        self.position = min(max(position, 0.0), float(self.frames - 1))

    def advance(self, dt: float) -> None:
        """Move the clock by dt seconds of simulation time (if playing)."""
        if not self.playing:
            return
        last = self.frames - 1
        self.position += dt * self.rate_hz * self.speed
        if self.position >= last:
            if self.loop and last > 0:
                self.position %= last
            else:
                self.position = float(last)
                self.playing = False

    def pose(self) -> np.ndarray:
        """The ride's pose at the current position, interpolated between frames."""
        i = int(self.position)
        if i >= self.frames - 1:
            return self.dofs[-1].copy()
        w = self.position - i
        return self.dofs[i] * (1.0 - w) + self.dofs[i + 1] * w
