"""Per-frame engineering data of one platform and its bounded rolling history (pure: no I/O).

Every frame the simulation computes one telemetry row per platform (`frame_telemetry`, all
platforms at once): the commanded and displayed DOFs, leg lengths with their velocities and
accelerations, the platform's linear/angular velocity and acceleration, the six leg forces
(rigid-body inverse dynamics, nvmp/core/dynamics.py) and the specific force at the rider's head.
Rates are backward differences of the displayed motion at the frame rate, so they are what the
platform actually did, scaling included. `History` keeps the last 60 s of rows in a fixed ring
buffer (float32 data, float64 time): memory is bounded whatever the uptime (~0.75 MB per
platform at 60 Hz).
"""

from __future__ import annotations

import numpy as np

from nvmp.core.dofs import DOF_NAMES
from nvmp.core.dynamics import STANDARD_GRAVITY, frame_dynamics
from nvmp.core.kinematics import InverseKinematics
from nvmp.core.platform import Platform

# Column groups of a telemetry row: name -> (first column, labels, unit).
_GROUPS: list[tuple[str, tuple[str, ...], str]] = [
    ("commanded", DOF_NAMES, "rad|m"),
    ("dofs", DOF_NAMES, "rad|m"),
    ("leg_length", tuple("ABCDEF"), "m"),
    ("leg_velocity", tuple("ABCDEF"), "m/s"),
    ("leg_acceleration", tuple("ABCDEF"), "m/s^2"),
    ("linear_velocity", ("x", "y", "z"), "m/s"),
    ("angular_velocity", ("x", "y", "z"), "rad/s"),
    ("linear_acceleration", ("x", "y", "z"), "m/s^2"),
    ("angular_acceleration", ("x", "y", "z"), "rad/s^2"),
    ("leg_force", tuple("ABCDEF"), "N"),
    ("head_specific_force", ("x", "y", "z"), "g"),
]
GROUPS: dict[str, tuple[slice, tuple[str, ...], str]] = {}
_start = 0
for _name, _labels, _unit in _GROUPS:
    GROUPS[_name] = (slice(_start, _start + len(_labels)), _labels, _unit)
    _start += len(_labels)
WIDTH = _start
HISTORY_S = 60.0  # the longest chart window
# The axes a vector group's x, y, z are in, said in the CSV header.
_AXES = {
    "linear_velocity": "base axes",
    "angular_velocity": "base axes",
    "linear_acceleration": "base axes",
    "angular_acceleration": "base axes",
    "head_specific_force": "rider axes",
}


def column_names(platform: Platform) -> list[str]:
    """CSV header names, e.g. 'leg_force_A (N)'; leg letters are the platform's own."""
    names = []
    for group, (_, labels, unit) in GROUPS.items():
        if labels == tuple("ABCDEF"):
            labels = platform.letters
        if unit == "rad|m":
            names += [f"{group}_{n} ({'rad' if i < 3 else 'm'})" for i, n in enumerate(labels)]
        else:
            axes = _AXES.get(group)
            names += [f"{group}_{n} ({unit}{'' if axes is None else ', ' + axes})" for n in labels]
    return names


NO_ROW = np.full(WIDTH, np.nan)  # "no previous frame": its differences count as zero rates
DOFS = GROUPS["dofs"][0]  # the displayed pose's columns


def rest_row(platform: Platform, pose: np.ndarray) -> np.ndarray:
    """The row "before" a platform's first frame: at rest at `pose` (a new tab's platform starts
    settled). With it the first frame's rates are the first step's, not zero, so the second
    frame's acceleration is not the whole first step at once (a spike in every new tab's charts).
    """
    row = NO_ROW.copy()
    row[DOFS] = pose
    row[GROUPS["leg_length"][0]] = platform.leg_lengths(pose)
    row[GROUPS["leg_velocity"][0]] = 0.0
    return row


def frame_telemetry(
    platform: Platform,
    commanded: np.ndarray,
    dofs: np.ndarray,
    ik: InverseKinematics,
    origins: np.ndarray,
    previous: np.ndarray,
    previous_dof_rates: np.ndarray,
    dt: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Telemetry rows (N, WIDTH) for N platforms, their DOF rates (N, 6) and (N,) force-limit flags.

    `ik` and `origins` are `kinematics.inverse` and `kinematics.positions` of the (N, 6) displayed
    poses `dofs` (the loop has both already). `previous` is each platform's previous row (NO_ROW
    for its first frame): its pose, leg lengths and leg rates are what the backward differences
    need, so only the DOF rates (not in a row: it holds angular velocity) are carried separately.
    """
    lengths = ik.lengths
    rate = 1.0 / dt
    dof_rates = np.nan_to_num((dofs - previous[:, DOFS]) * rate)
    dof_accels = np.nan_to_num((dof_rates - previous_dof_rates) * rate)
    leg_rates = np.nan_to_num((lengths - previous[:, GROUPS["leg_length"][0]]) * rate)
    leg_accels = np.nan_to_num((leg_rates - previous[:, GROUPS["leg_velocity"][0]]) * rate)
    d = frame_dynamics(platform, ik, origins, dofs, dof_rates, dof_accels)
    rows = np.concatenate(
        [
            commanded,
            dofs,
            lengths,
            leg_rates,
            leg_accels,
            d.velocity,
            d.angular_velocity,
            d.acceleration,
            d.angular_acceleration,
            d.forces,
            d.head_specific_force_rider / STANDARD_GRAVITY,
        ],
        axis=1,
    )
    return rows, dof_rates, d.over_limit


class History:
    """The last `seconds` of telemetry rows of one platform, in a fixed ring buffer."""

    def __init__(self, seconds: float = HISTORY_S, rate_hz: float = 60.0) -> None:
        self.capacity = int(round(seconds * rate_hz))
        self._t = np.zeros(self.capacity)
        self._rows = np.zeros((self.capacity, WIDTH), dtype=np.float32)
        self._next = 0
        self.count = 0

    def append(self, t: float, row: np.ndarray) -> None:
        i = self._next
        self._t[i] = t
        self._rows[i] = row
        self._next = (i + 1) % self.capacity
        self.count = min(self.count + 1, self.capacity)

    def clear(self) -> None:
        self._next = self.count = 0

    def window(self, seconds: float, columns: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Times (n,) and rows (n, WIDTH) of the last `seconds`, oldest first (copies).

        `columns` (indices) picks only those columns: the charts copy what they draw, no more.
        """
        n = self.count
        if n == 0:
            width = WIDTH if columns is None else len(columns)
            return np.zeros(0), np.zeros((0, width), dtype=np.float32)
        # The ring holds at most two runs (older after the write position, newer before it):
        # slices, not fancy indexing (this runs 300 times a second at 30 tabs).
        start = (self._next - n) % self.capacity
        runs = [slice(start, start + n)] if start + n <= self.capacity else [slice(start, None), slice(0, self._next)]
        t = np.concatenate([self._t[r] for r in runs]) if len(runs) > 1 else self._t[runs[0]]
        first = int(np.searchsorted(t, t[-1] - seconds - 1e-9))
        pick = slice(None) if columns is None else columns
        rows = [self._rows[r, pick] for r in runs]
        rows = np.concatenate(rows) if len(rows) > 1 else rows[0]
        return t[first:].copy(), rows[first:].copy()


def decimate(t: np.ndarray, values: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """At most max_points (>= 4) samples that keep every peak: each bucket gives its min and max.

    `values` is (n, k). The window is cut into max_points / 2 buckets of as equal a size as
    possible (every row in one); each bucket contributes two samples at its first and last time,
    and each series puts its minimum and maximum there, the maximum first where the series falls
    across the bucket (last value below the first), so no spike is lost to the stride and a slope
    keeps its direction. A peak is drawn up to one bucket's width from where it happened. NaN
    (a frame without a value) is ignored unless a whole bucket is NaN. Two `reduceat` calls:
    charts of 30 tabs are decimated 300 times a second, and numpy's axis reductions on small
    arrays cost ~50 us each.
    """
    n = len(t)
    if n <= max_points:
        return t, values
    buckets = max(2, max_points // 2)
    edges = (np.arange(buckets + 1) * n) // buckets  # n > max_points: each bucket has >= 2 rows
    starts, ends = edges[:-1], edges[1:] - 1
    v_min, v_max = np.fmin.reduceat(values, starts, axis=0), np.fmax.reduceat(values, starts, axis=0)
    falling = values[ends] < values[starts]
    out = np.empty((2 * buckets, values.shape[1]), dtype=values.dtype)
    out[0::2] = np.where(falling, v_max, v_min)
    out[1::2] = np.where(falling, v_min, v_max)
    times = np.empty(2 * buckets)
    times[0::2], times[1::2] = t[starts], t[ends]
    return times, out
