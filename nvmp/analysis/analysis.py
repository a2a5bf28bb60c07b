"""Ride analysis: the paper's Table 1 for a whole ride, plus leg hits, both scaling methods and the envelope.

`analyze(platform, dofs, rate_hz)` takes a ride as DOFs (frames, 6) in NVMP order and returns a
`RideAnalysis`: the columns of the paper's Table 1 (frames, violated, excess, max dml, average dml
over the violated frames), how often each leg is short or long, how much of the motion each scaling
method keeps, and which frames of the input move a DOF faster (velocity) or harder (acceleration)
than the platform's envelope allows. Pure core: arrays in, a frozen dataclass out, no I/O.
`plot_analysis` draws the same ride as a PNG (matplotlib, imported only when called).

Dynamics (`nvmp.core.dynamics`: Newton-Euler on the top body, massless legs): the six axial leg forces
and the specific force and acceleration at the rider's head along the ride, by default on the
pose NVMP displays and would send to the hardware, the clamped and **scaled** pose (heuristic when
it runs, as the simulator's default, else exact); `dynamics_on="input"` uses the clamped pose
before scaling instead (as the leg-length figures are). Rates for the dynamics are central
differences centred on each frame (`dynamics.sampled_rates`). Scaling changes the pose by whole
cycles (the heuristic's cycle k scales by 1 - 0.01 k), so the scaled pose jumps where the cycle
count changes, and those jumps are real accelerations of what is displayed: compare both.

Velocity and acceleration are backward (causal) finite differences at the ride rate:
v[k] = (x[k] - x[k-1]) * rate for frames k >= 1, a[k] = (v[k] - v[k-1]) * rate for k >= 2. They
are what the platform is asked to do when frame k arrives, so a ride with a step shows a huge
velocity and acceleration exactly on the step frame (and the opposite acceleration on the next):
that is the frame the hardware would fault on. (A central difference, as in
`kinematics.finite_difference_rates`, would blame the frames before the step.) Frame 0 has no
velocity and frames 0-1 no acceleration; a ride of 1 or 2 frames reports none (zeros and None).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np

from nvmp.core.dofs import DOF_NAMES, DOF_UNITS, as_dofs
from nvmp.core.dynamics import STANDARD_GRAVITY, backward_differences, sampled_rates, solve_dynamics
from nvmp.core.limits import clamp_dofs, leg_bounds
from nvmp.core.scaling import CYCLE_BUDGET, METHODS, MIN_MLIMIT, MLIMIT, scale

if TYPE_CHECKING:
    from nvmp.core.platform import Platform

# Frames per scaling call (and per progress report): big enough that per-call overhead is
# negligible, small enough that a progress bar moves on a 45-minute ride.
CHUNK = 20_000
# A rate counts as beyond the envelope only past this fraction of the limit: absorbs the
# rounding of differencing a ride that runs exactly at a limit.
ENVELOPE_TOLERANCE = 1e-9
# Above this many frames, plot_analysis draws a min/max envelope per pixel column.
PLOT_DECIMATE_ABOVE = 20_000

Progress = Callable[[int, int], object]
DYNAMICS_ON = ("scaled", "input")
# Fields holding one value per axis (x, y, z of the rider frame): keyed by axis in to_dict.
_AXIS_FIELDS = ("head_specific_force_axis_min_g", "head_specific_force_axis_max_g")


@dataclass(frozen=True)
class RideAnalysis:
    """One ride, summarised. Per-leg tuples are in leg order A-F, per-DOF tuples in NVMP DOF order.

    The Table 1 columns and the cycle figures are the heuristic's (the paper's method); the
    fields of a method that was not run (see `analyze(methods=...)`) are None.
    """

    title: str
    frames: int
    duration_s: float  # frames / rate_hz: each frame stands for 1 / rate_hz seconds
    rate_hz: float
    # The paper's Table 1 (dml averaged over the violated frames; 0 when none is violated).
    violated: int
    excess: int | None
    max_dml: float | None
    avg_dml: float | None
    cycles_max: int | None  # heuristic cycles, over the violated frames
    cycles_mean: float | None
    # Per leg: frames where it is below its minimum / above its maximum after clamping, before scaling.
    leg_short_frames: tuple[int, ...]
    leg_long_frames: tuple[int, ...]
    clamped_frames: int  # frames with some DOF beyond the software excursion limits
    # Mean fraction of the (clamped) motion kept over the violated frames (1 when none is).
    kept_heuristic: float | None
    kept_exact: float | None
    exact_gain: float | None  # kept_exact - kept_heuristic
    # Per DOF, frames of the input motion beyond the velocity / acceleration envelope.
    velocity_exceed_frames: tuple[int, ...]
    acceleration_exceed_frames: tuple[int, ...]
    first_velocity_exceed: tuple[int | None, ...]
    first_acceleration_exceed: tuple[int | None, ...]
    peak_velocity: tuple[float, ...]  # signed value of the largest magnitude (0 without frames)
    peak_acceleration: tuple[float, ...]
    # Dynamics along the ride (nvmp.core.dynamics), on the pose named by `dynamics_pose`. Leg forces in
    # N, + pushes the platform away from the base; None without frames (or all singular).
    dynamics_pose: str  # "heuristic" / "exact" (the scaled pose) or "input" (clamped, before scaling)
    leg_force_max: tuple[float | None, ...]
    leg_force_max_frame: tuple[int | None, ...]
    leg_force_min: tuple[float | None, ...]
    leg_force_min_frame: tuple[int | None, ...]
    leg_force_limit_frames: tuple[int, ...]  # per leg, frames beyond its force limits
    force_limit_frames: int  # frames with some leg beyond the force limits
    force_limit_first_frame: int | None
    force_limits: tuple[float, float]  # (min, max) N, from the platform's [dynamics]
    singular_frames: int  # frames where the legs cannot hold the platform (forces undefined)
    # At the rider's head: specific force (what the rider feels, 1 g up at rest) in g, rider frame
    # (x forward, y left, z up), and the head's acceleration in m/s^2.
    head_specific_force_max_g: float | None  # largest magnitude
    head_specific_force_max_frame: int | None
    head_specific_force_min_g: float | None  # smallest magnitude (1 g sitting still)
    head_specific_force_min_frame: int | None
    head_specific_force_axis_min_g: tuple[float | None, ...]  # per axis x, y, z
    head_specific_force_axis_max_g: tuple[float | None, ...]
    head_acceleration_max: float | None  # m/s^2, magnitude (0 at rest)
    head_acceleration_max_frame: int | None
    # What produced the numbers.
    mlimit: float = MLIMIT
    cycle_budget: int = CYCLE_BUDGET
    methods: tuple[str, ...] = METHODS
    leg_letters: tuple[str, ...] = ("A", "B", "C", "D", "E", "F")
    # With dynamics_pose "heuristic"/"exact", the same figures on the clamped input before scaling
    # (the ride itself): the difference is what the scaling's frame-to-frame jumps add. None otherwise.
    input_leg_force_range: tuple[float, float] | None = None  # N, min and max over all legs
    input_force_limit_frames: int | None = None
    input_head_specific_force_max_g: float | None = None
    input_head_acceleration_max: float | None = None

    @property
    def violated_fraction(self) -> float:
        return self.violated / self.frames if self.frames else 0.0

    def to_dict(self) -> dict:
        """JSON-ready plain Python: per-leg values keyed by leg letter, per-DOF values by DOF name.

        Non-finite floats (only possible from infinite input) become None.
        """
        out: dict = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name.startswith("leg_") and f.name != "leg_letters":
                value = dict(zip(self.leg_letters, value, strict=True))
            elif f.name.startswith(("velocity_", "acceleration_", "first_", "peak_")):
                value = dict(zip(DOF_NAMES, value, strict=True))
            elif f.name in _AXIS_FIELDS:
                value = dict(zip("xyz", value, strict=True))
            out[f.name] = _plain(value)
        out["violated_fraction"] = self.violated_fraction
        return out


def _plain(value: object) -> object:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def analyze(
    platform: Platform,
    dofs: np.ndarray,
    rate_hz: float = 60.0,
    title: str = "",
    *,
    mlimit: float = MLIMIT,
    cycle_budget: int = CYCLE_BUDGET,
    chunk: int | None = None,
    progress: Progress | None = None,
    methods: Sequence[str] = METHODS,
    dynamics_on: str = "scaled",
) -> RideAnalysis:
    """Analyze a ride: DOFs (frames, 6) in NVMP order, sampled at `rate_hz`.

    Both scaling methods run vectorised over chunks of `chunk` frames (default 20,000);
    `progress(done_frames, total_frames)` is called after each chunk. `methods` chooses the
    scaling methods to run ("heuristic" gives the Table 1 columns, "exact" the motion it keeps);
    a method left out leaves its fields None. Non-finite DOFs are treated as scaling treats them
    (NaN becomes neutral). `dynamics_on` is the pose the leg forces and the rider's head are
    computed on: "scaled" (what NVMP displays: the heuristic's result if it runs, else the exact
    method's) or "input" (clamped, before scaling). A 45-minute ride (162,000 frames) takes
    0.3-0.8 s with both methods, most of it the exact method and the dynamics. Everything,
    the envelope and the dynamics too, runs chunk by chunk (`chunk` only changes memory and
    speed, never a figure beyond float rounding): memory is the ride plus one chunk's arrays.
    """
    methods = tuple(methods)
    if not methods or any(m not in METHODS for m in methods):
        raise ValueError(f"methods must be some of {', '.join(METHODS)}, got {methods!r}")
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be a positive number, got {rate_hz}")
    if not MIN_MLIMIT <= mlimit <= 1:
        raise ValueError(f"mlimit must be from {MIN_MLIMIT:g} to 1, got {mlimit}")
    if dynamics_on not in DYNAMICS_ON:
        raise ValueError(f"dynamics_on must be one of {', '.join(DYNAMICS_ON)}, got {dynamics_on!r}")
    chunk = CHUNK if chunk is None else int(chunk)
    if chunk < 1:
        raise ValueError(f"chunk must be at least 1 frame, got {chunk}")
    ride = as_dofs(dofs)
    if ride.ndim == 1:
        ride = ride[None, :]
    if ride.ndim != 2:
        raise ValueError(f"expected a ride of shape (frames, 6), got {ride.shape}")
    n = ride.shape[0]
    heuristic, exact = "heuristic" in methods, "exact" in methods
    shown_method = "heuristic" if heuristic else "exact"
    # Everything runs chunk by chunk, so memory is the ride plus one chunk's working set (the
    # whole-ride arrays of rates, forces and head motion were 4.6 GB for a 99 MB ride); the
    # accumulators reduce each chunk to the same figures as over the whole ride at once.
    env = _EnvelopeSummary(platform, rate_hz)
    dyn = _DynamicsSummary(platform, rate_hz)
    # On the scaled pose, the same figures of the clamped input too: the report tells which come
    # from the scaling's frame-to-frame jumps and which from the ride itself.
    dyn_input = _DynamicsSummary(platform, rate_hz) if dynamics_on == "scaled" else None
    shown_tail = np.empty((0, 6))  # the last (up to) two shown poses before this chunk
    input_tail = np.empty((0, 6))

    lo_leg, hi_leg = leg_bounds(platform)
    violated = excess = clamped = cycles_max = cycles_sum = 0
    dml_sum = dml_max = kept_h = kept_e = 0.0
    short = np.zeros(6, dtype=np.int64)
    long = np.zeros(6, dtype=np.int64)
    for start in range(0, n, chunk):
        stop = min(start + chunk, n)
        size = stop - start
        # Scaled two frames further: the dynamics' central differences at the chunk's last frames need them.
        ahead = ride[start : min(stop + 2, n)]
        # Clamp and IK once for both methods; each scales only the violated frames (a legal frame
        # keeps its clamped pose: scale() would give exactly that, after its own clamp and IK).
        clamped_ahead = clamp_dofs(platform, ahead)
        lengths_ahead = platform.leg_lengths(clamped_ahead)
        violated_ahead = ~((lengths_ahead >= lo_leg) & (lengths_ahead <= hi_leg)).all(axis=1)
        clamped_flags = (clamped_ahead != ahead).any(axis=1)
        results = {
            m: _scale_violated(platform, clamped_ahead, violated_ahead, clamped_flags, m, mlimit, cycle_budget, size)
            for m in methods
        }  # fmt: skip
        first = results[methods[0]]
        shown_ahead = results[shown_method].ahead_dofs if dynamics_on == "scaled" else clamped_ahead
        window = np.concatenate([shown_tail, shown_ahead])
        solved = dyn.add(window, start - len(shown_tail), start, stop)
        if dyn_input is not None:
            input_window = np.concatenate([input_tail, clamped_ahead])
            dyn_input.add_where_changed(input_window, window, solved, start - len(input_tail), start, stop)
            input_tail = np.concatenate([input_tail, clamped_ahead[:size]])[-2:]
        shown_tail = np.concatenate([shown_tail, shown_ahead[:size]])[-2:]
        env.add(ride[max(0, start - 2) : stop], max(0, start - 2), start)
        idx = np.flatnonzero(first.violated)
        clamped += int(np.count_nonzero(first.clamped))
        violated += idx.size
        if idx.size:
            lengths = lengths_ahead[idx]  # legs can only be out of range on violated frames
            short += np.count_nonzero(lengths < lo_leg, axis=0)
            long += np.count_nonzero(lengths > hi_leg, axis=0)
        if heuristic:
            h = results["heuristic"]
            excess += int(np.count_nonzero(h.excess))
            if idx.size:
                dml, cycles = h.dml[idx], h.cycles[idx]
                dml_sum += float(dml.sum())
                dml_max = max(dml_max, float(dml.max()))
                cycles_sum += int(cycles.sum())
                cycles_max = max(cycles_max, int(cycles.max()))
                kept_h += float(h.factor[idx].sum())
        if exact and idx.size:
            kept_e += float(results["exact"].factor[idx].sum())
        if progress is not None:
            progress(min(start + chunk, n), n)
    if progress is not None and n == 0:
        progress(0, 0)

    def mean(total: float) -> float:
        return total / violated if violated else 0.0

    keep_h = (mean(kept_h) if violated else 1.0) if heuristic else None
    keep_e = (mean(kept_e) if violated else 1.0) if exact else None
    env = env.result() if n else _envelope(platform, ride, rate_hz)
    dyn = dyn.result() if n else _dynamics_summary(platform, ride, rate_hz)
    if dyn_input is not None and n:
        d = dyn_input.result()
        forces = [v for v in (*d["leg_force_min"], *d["leg_force_max"]) if v is not None]
        dyn["input_leg_force_range"] = (min(forces), max(forces)) if forces else None
        dyn["input_force_limit_frames"] = d["force_limit_frames"]
        dyn["input_head_specific_force_max_g"] = d["head_specific_force_max_g"]
        dyn["input_head_acceleration_max"] = d["head_acceleration_max"]
    return RideAnalysis(
        title=title,
        frames=n,
        duration_s=n / rate_hz,
        rate_hz=float(rate_hz),
        violated=violated,
        excess=excess if heuristic else None,
        max_dml=dml_max if heuristic else None,
        avg_dml=min(mean(dml_sum), dml_max) if heuristic else None,  # min: the rounding of the sum
        cycles_max=cycles_max if heuristic else None,
        cycles_mean=mean(cycles_sum) if heuristic else None,
        leg_short_frames=tuple(int(v) for v in short),
        leg_long_frames=tuple(int(v) for v in long),
        clamped_frames=clamped,
        kept_heuristic=keep_h,
        kept_exact=keep_e,
        exact_gain=keep_e - keep_h if heuristic and exact else None,
        mlimit=float(mlimit),
        cycle_budget=int(cycle_budget),
        methods=methods,
        leg_letters=tuple(platform.letters),
        dynamics_pose=shown_method if dynamics_on == "scaled" else "input",
        **env,
        **dyn,
    )


@dataclass(frozen=True)
class _Head:
    """The scaling of a chunk's first `size` frames (`ahead_dofs`: all, the look-ahead too, for the dynamics)."""

    violated: np.ndarray
    clamped: np.ndarray
    excess: np.ndarray
    dml: np.ndarray
    cycles: np.ndarray
    factor: np.ndarray
    ahead_dofs: np.ndarray  # all frames, the look-ahead too


def _scale_violated(
    platform: Platform,
    clamped: np.ndarray,
    violated: np.ndarray,
    clamped_flags: np.ndarray,
    method: str,
    mlimit: float,
    cycle_budget: int,
    size: int,
) -> _Head:
    """scale(platform, raw, method) for a part whose clamped poses and violated frames are known."""
    n = len(clamped)
    dofs, cycles, factor = clamped, np.zeros(n, dtype=np.int64), np.ones(n)
    idx = np.flatnonzero(violated)
    if idx.size:
        sub = scale(platform, clamped[idx], method, mlimit=mlimit, cycle_budget=cycle_budget)
        dofs = clamped.copy()
        dofs[idx], cycles[idx], factor[idx] = sub.dofs, sub.cycles, sub.factor
    dml = np.minimum(cycles * mlimit, 1.0)
    return _Head(
        violated[:size], clamped_flags[:size], (cycles > cycle_budget)[:size], dml[:size], cycles[:size],
        factor[:size], dofs,
    )  # fmt: skip


class _Extreme:
    """The running np.argmax / np.argmin of a series fed in chunks: same value and (first) frame, NaN wins."""

    def __init__(self, pick: Callable) -> None:
        self.pick, self.better = pick, (np.greater if pick is np.argmax else np.less)
        self.value: float | None = None
        self.frame: int | None = None

    def add(self, values: np.ndarray, offset: int) -> None:
        if not values.size:
            return
        k = int(self.pick(values))
        value = float(values[k])
        if self.value is None or (not math.isnan(self.value) and (math.isnan(value) or self.better(value, self.value))):
            self.value, self.frame = value, offset + k


class _EnvelopeSummary:
    """`_envelope` of a ride fed in consecutive windows (each with its two frames before, if any)."""

    def __init__(self, platform: Platform, rate_hz: float) -> None:
        self.platform, self.rate_hz = platform, rate_hz
        self.count = {name: np.zeros(6, dtype=np.int64) for name in ("velocity", "acceleration")}
        self.first: dict[str, list[int | None]] = {name: [None] * 6 for name in self.count}
        self.peak: dict[str, list[float]] = {name: [0.0] * 6 for name in self.count}
        self.peak_abs: dict[str, list[float]] = {name: [-1.0] * 6 for name in self.count}

    def add(self, window: np.ndarray, window_start: int, start: int) -> None:
        """Frames `start`.. of `window` (whose row 0 is frame `window_start`, at most 2 before `start`)."""
        p = self.platform
        velocity, acceleration = _rates(p, window, self.rate_hz)
        for name, values, lo, hi, offset in (
            ("velocity", velocity, p.velocity_min, p.velocity_max, 1),
            ("acceleration", acceleration, p.acceleration_min, p.acceleration_max, 2),
        ):
            skip = max(0, start - window_start - offset)  # columns of frames before `start`
            values = values[:, skip:]
            if not values.shape[1]:
                continue
            frame0 = window_start + offset + skip
            beyond = _beyond(values, lo, hi)
            count = np.count_nonzero(beyond, axis=1)
            first = np.argmax(beyond, axis=1)
            self.count[name] += count
            size = np.abs(values)
            k = np.argmax(size, axis=1)
            for i in range(6):
                if count[i] and self.first[name][i] is None:
                    self.first[name][i] = frame0 + int(first[i])
                best = self.peak_abs[name][i]
                # Strictly larger (or NaN, as np.argmax): the first peak wins.
                if not math.isnan(best) and not size[i, k[i]] <= best:
                    self.peak_abs[name][i], self.peak[name][i] = float(size[i, k[i]]), float(values[i, k[i]])

    def result(self) -> dict:
        out: dict = {}
        for name in self.count:
            out[f"{name}_exceed_frames"] = tuple(int(c) for c in self.count[name])
            out[f"first_{name}_exceed"] = tuple(self.first[name])
            out[f"peak_{name}"] = tuple(self.peak[name])
        return out


class _DynamicsSummary:
    """`_dynamics_summary` of the shown poses fed in consecutive windows (with two frames either side)."""

    def __init__(self, platform: Platform, rate_hz: float) -> None:
        self.platform, self.rate_hz = platform, rate_hz
        self.leg_over = np.zeros(6, dtype=np.int64)
        self.over_frames = self.singular = 0
        self.over_first: int | None = None
        self.force_max = [_Extreme(np.argmax) for _ in range(6)]
        self.force_min = [_Extreme(np.argmin) for _ in range(6)]
        self.head_max, self.head_min, self.accel_max = _Extreme(np.argmax), _Extreme(np.argmin), _Extreme(np.argmax)
        self.axis_min = np.full(3, np.inf)
        self.axis_max = np.full(3, -np.inf)
        self.limits = (0.0, 0.0)

    def add(self, window: np.ndarray, window_start: int, start: int, stop: int) -> tuple:
        """Frames start..stop-1 of `window` (row 0 is frame `window_start`; up to 2 more frames either side).

        The central differences of a frame use only its neighbours, and the ride's first and last
        frames are the window's whenever they are in it (a window then has at least 3 frames when
        the ride has), so every frame's rates are exactly the whole ride's.
        """
        rates, accels = sampled_rates(window, self.rate_hz)
        rows = slice(start - window_start, stop - window_start)
        legs, head = solve_dynamics(self.platform, window[rows], rates[rows], accels[rows])
        self.add_solved(legs, head, start)
        return legs, head

    def add_where_changed(
        self, window: np.ndarray, other: np.ndarray, solved: tuple, window_start: int, start: int, stop: int
    ) -> None:
        """`add(window, ...)`, solving only the frames near where `window` differs from `other`.

        `solved` is `other`'s (legs, head) for the same frames. A frame's rates depend on the
        frames up to two away (one in the middle of the ride, two at its ends), so a frame farther
        than that from every difference has `other`'s dynamics exactly: copied, not solved again.
        """
        legs, head = solved
        rows = slice(start - window_start, stop - window_start)
        differ = (window != other).any(axis=1)
        near = differ.copy()
        for k in (1, 2):
            near[k:] |= differ[:-k]
            near[:-k] |= differ[k:]
        pick = np.flatnonzero(near[rows])
        if pick.size:
            rates, accels = sampled_rates(window, self.rate_hz)
            at = pick + rows.start
            part_legs, part_head = solve_dynamics(self.platform, window[at], rates[at], accels[at])
            forces, over, singular = legs.forces.copy(), legs.over_limit.copy(), legs.singular.copy()
            specific, accel = head.specific_force_rider.copy(), head.acceleration.copy()
            forces[pick], over[pick], singular[pick] = part_legs.forces, part_legs.over_limit, part_legs.singular
            specific[pick], accel[pick] = part_head.specific_force_rider, part_head.acceleration
            legs = SimpleNamespace(
                forces=forces, over_limit=over, singular=singular, force_min=legs.force_min, force_max=legs.force_max
            )
            head = SimpleNamespace(specific_force_rider=specific, acceleration=accel)
        self.add_solved(legs, head, start)

    def add_solved(self, legs: object, head: object, start: int) -> None:
        """The solved dynamics of frames start.. (from `add`, here or of another summary)."""
        self.limits = (legs.force_min, legs.force_max)
        over = legs.over_limit
        any_over = over.any(axis=1)
        self.leg_over += np.count_nonzero(over, axis=0)
        self.over_frames += int(np.count_nonzero(any_over))
        if self.over_first is None and any_over.any():
            self.over_first = start + int(np.argmax(any_over))
        self.singular += int(np.count_nonzero(legs.singular))
        f = legs.forces
        valid = ~np.isnan(f)
        for i in range(6):
            column, ok = f[:, i], valid[:, i]
            if ok.any():
                self.force_max[i].add(np.where(ok, column, -np.inf), start)
                self.force_min[i].add(np.where(ok, column, np.inf), start)
        g = head.specific_force_rider / STANDARD_GRAVITY
        magnitude = np.sqrt((g * g).sum(axis=1))
        self.head_max.add(magnitude, start)
        self.head_min.add(magnitude, start)
        self.accel_max.add(np.sqrt((head.acceleration**2).sum(axis=1)), start)
        np.minimum(self.axis_min, g.min(axis=0), out=self.axis_min)
        np.maximum(self.axis_max, g.max(axis=0), out=self.axis_max)

    def result(self) -> dict:
        out: dict = {
            "force_limits": self.limits,
            "leg_force_limit_frames": tuple(int(c) for c in self.leg_over),
            "force_limit_frames": self.over_frames,
            "force_limit_first_frame": self.over_first,
            "singular_frames": self.singular,
        }
        for name, extremes in (("max", self.force_max), ("min", self.force_min)):
            out[f"leg_force_{name}"] = tuple(e.value for e in extremes)
            out[f"leg_force_{name}_frame"] = tuple(e.frame for e in extremes)
        for value, frame, e in (
            ("head_specific_force_max_g", "head_specific_force_max_frame", self.head_max),
            ("head_specific_force_min_g", "head_specific_force_min_frame", self.head_min),
            ("head_acceleration_max", "head_acceleration_max_frame", self.accel_max),
        ):
            out[value], out[frame] = e.value, e.frame
        out["head_specific_force_axis_min_g"] = tuple(float(v) for v in self.axis_min)
        out["head_specific_force_axis_max_g"] = tuple(float(v) for v in self.axis_max)
        return out


def ride_dynamics(platform: Platform, shown: np.ndarray, rate_hz: float) -> tuple:
    """(LegForces, RiderHead) along a ride of poses (frames, 6), rates by central differences."""
    rates, accels = sampled_rates(shown, rate_hz)
    return solve_dynamics(platform, shown, rates, accels)


def _dynamics_summary(platform: Platform, shown: np.ndarray, rate_hz: float) -> dict:
    """The dynamics fields of RideAnalysis for the poses `shown` (frames, 6)."""
    n = shown.shape[0]
    legs, head = ride_dynamics(platform, shown, rate_hz)
    over = legs.over_limit
    any_over = over.any(axis=1)
    out: dict = {
        "force_limits": (legs.force_min, legs.force_max),
        "leg_force_limit_frames": tuple(int(c) for c in np.count_nonzero(over, axis=0)),
        "force_limit_frames": int(np.count_nonzero(any_over)),
        "force_limit_first_frame": int(np.argmax(any_over)) if any_over.any() else None,
        "singular_frames": int(np.count_nonzero(legs.singular)),
    }
    f = legs.forces
    valid = ~np.isnan(f)
    for name, pick, fill in (("max", np.argmax, -np.inf), ("min", np.argmin, np.inf)):
        frames = pick(np.where(valid, f, fill), axis=0) if n else np.zeros(6, dtype=np.int64)
        ok = valid.any(axis=0) if n else np.zeros(6, dtype=bool)
        out[f"leg_force_{name}"] = tuple(float(f[k, i]) if ok[i] else None for i, k in enumerate(frames))
        out[f"leg_force_{name}_frame"] = tuple(int(k) if ok[i] else None for i, k in enumerate(frames))
    g = head.specific_force_rider / STANDARD_GRAVITY
    magnitude = np.sqrt((g * g).sum(axis=1))
    accel = np.sqrt((head.acceleration**2).sum(axis=1))
    for value, frame, values, pick in (
        ("head_specific_force_max_g", "head_specific_force_max_frame", magnitude, np.argmax),
        ("head_specific_force_min_g", "head_specific_force_min_frame", magnitude, np.argmin),
        ("head_acceleration_max", "head_acceleration_max_frame", accel, np.argmax),
    ):
        k = int(pick(values)) if n else None
        out[value], out[frame] = (None if k is None else float(values[k])), k
    out["head_specific_force_axis_min_g"] = tuple(float(v) for v in g.min(axis=0)) if n else (None,) * 3
    out["head_specific_force_axis_max_g"] = tuple(float(v) for v in g.max(axis=0)) if n else (None,) * 3
    return out


def input_rates(platform: Platform, dofs: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Backward-difference velocity (frames-1, 6) and acceleration (frames-2, 6) of a ride.

    Row j of the velocity belongs to frame j + 1, row j of the acceleration to frame j + 2 (see the
    module docstring). NaN DOFs count as neutral, as in scaling.
    """
    velocity, acceleration = _rates(platform, dofs, rate_hz)
    return velocity.T, acceleration.T


def _rates(platform: Platform, dofs: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocity (6, frames-1) and acceleration (6, frames-2), DOF-major: every pass runs on contiguous rows."""
    x = np.array(np.asarray(dofs, dtype=np.float64).T, order="C")
    if np.isnan(x).any():
        x = np.where(np.isnan(x), platform.neutral[:, None], x)
    return backward_differences(x, rate_hz)


def envelope_exceedances(platform: Platform, dofs: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Per frame and DOF, (frames, 6) bool: the input's velocity / acceleration is beyond the envelope."""
    velocity, acceleration = _rates(platform, dofs, rate_hz)
    n = np.shape(dofs)[0]
    v_out, a_out = np.zeros((6, n), dtype=bool), np.zeros((6, n), dtype=bool)
    v_out[:, 1:] = _beyond(velocity, platform.velocity_min, platform.velocity_max)
    a_out[:, 2:] = _beyond(acceleration, platform.acceleration_min, platform.acceleration_max)
    return v_out.T, a_out.T


def _beyond(values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(6, m) rates against per-DOF limits (6,)."""
    slack = ENVELOPE_TOLERANCE * np.maximum(np.abs(lo), np.abs(hi))
    return (values < (lo - slack)[:, None]) | (values > (hi + slack)[:, None])


def _envelope(platform: Platform, ride: np.ndarray, rate_hz: float) -> dict:
    velocity, acceleration = _rates(platform, ride, rate_hz)
    out: dict = {}
    for name, values, lo, hi, offset in (
        ("velocity", velocity, platform.velocity_min, platform.velocity_max, 1),
        ("acceleration", acceleration, platform.acceleration_min, platform.acceleration_max, 2),
    ):
        beyond = _beyond(values, lo, hi)
        count = np.count_nonzero(beyond, axis=1)
        first = np.argmax(beyond, axis=1) if values.shape[1] else np.zeros(6, dtype=np.int64)
        out[f"{name}_exceed_frames"] = tuple(int(c) for c in count)
        out[f"first_{name}_exceed"] = tuple(int(f) + offset if c else None for f, c in zip(first, count, strict=True))
        if values.shape[1]:
            peak = values[np.arange(6), np.argmax(np.abs(values), axis=1)]
            out[f"peak_{name}"] = tuple(float(v) for v in peak)
        else:
            out[f"peak_{name}"] = (0.0,) * 6
    return out


# ---------------------------------------------------------------------------------------------
# Plot
# ---------------------------------------------------------------------------------------------

# DOF line colours: dark and distinct from the leg colours of the default platform.
_DOF_COLORS = ("#1f3b73", "#b5580b", "#2a7a2a", "#1f3b73", "#b5580b", "#2a7a2a")
_VIOLATED_SHADE = "#f6c6c6"


def plot_analysis(
    platform: Platform,
    dofs: np.ndarray,
    rate_hz: float,
    path: str | Path,
    title: str = "",
    analysis: RideAnalysis | None = None,
) -> None:
    """Draw a ride as a PNG at `path`: DOFs, leg lengths and forces against the limits, and dml, over time.

    Panels on one time axis (seconds; minutes for rides over 5 minutes): rotations (rad) and
    translations (m) of the input, the heuristic's scaled values dashed where they differ, an x
    where a run of frames beyond the velocity/acceleration envelope starts; the six leg lengths
    after clamping and before scaling, in the platform's leg colours, with leg_min/leg_max and the
    violated frames shaded; the six axial leg forces (kN, + pushes) on the analysis'
    `dynamics_pose`, with the actuator force limits; the heuristic's dml per frame. Rides over
    20,000 frames are drawn as a min/max envelope per pixel column, so no peak is hidden (leg
    lengths then as a grey band of all six, each leg in its colour where it is beyond a limit;
    leg forces as a band per leg). `analysis` (from `analyze`) supplies the
    summary line and the scaling parameters; it is computed when not given.
    """
    # The Agg canvas directly, never pyplot: no global backend state, safe inside a server.
    import matplotlib.patheffects as pe
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    ride = as_dofs(dofs)
    if ride.ndim == 1:
        ride = ride[None, :]
    n = ride.shape[0]
    if analysis is None:
        analysis = analyze(platform, ride, rate_hz, title)
    title = title or analysis.title
    result = scale(platform, ride, "heuristic", mlimit=analysis.mlimit, cycle_budget=analysis.cycle_budget)
    clean = clamp_dofs(platform, ride)  # NaN -> neutral, as the scaling sees it
    shown = np.where(np.isnan(ride), platform.neutral, ride)
    lengths = platform.leg_lengths(clean)
    v_out, a_out = envelope_exceedances(platform, ride, rate_hz)
    fast = v_out | a_out
    fast_starts = fast & ~np.vstack([np.zeros((1, 6), dtype=bool), fast[:-1]])

    minutes = n / rate_hz > 300
    per_frame = 1.0 / rate_hz / (60.0 if minutes else 1.0)
    t = np.arange(n) * per_frame
    bucket = max(1, math.ceil(n / _PLOT_COLUMNS)) if n > PLOT_DECIMATE_ABOVE else 1
    tb = t[::bucket]
    dot = "o" if n < 3 else None  # a line of one or two points would not show

    fig = Figure(figsize=(13, 12.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax_rot, ax_lin, ax_leg, ax_force, ax_dml = fig.subplots(5, 1, sharex=True, height_ratios=(1, 1, 1.35, 1.1, 0.75))
    legend = {"loc": "upper left", "bbox_to_anchor": (1.005, 1), "fontsize": 9, "frameon": False}

    # Scaled values where they differ from the input, one frame either side so that the dashed
    # line leaves and rejoins the solid one.
    scaled = np.where(_dilate(np.abs(result.dofs - clean) > 1e-12), result.dofs, np.nan)
    dashed = (0, (3, 2))
    for ax, dof_range in ((ax_rot, range(0, 3)), (ax_lin, range(3, 6))):
        for i in dof_range:
            color = _DOF_COLORS[i]
            if bucket == 1:
                ax.plot(t, shown[:, i], color=color, lw=1.1, label=DOF_NAMES[i], marker=dot)
                ax.plot(t, scaled[:, i], color=color, lw=1.1, ls=dashed, marker=dot, mfc="none")
            else:
                lo, hi = _column_range(shown[:, i], bucket)
                ax.fill_between(tb, lo, hi, color=color, alpha=0.4, lw=0.6, label=DOF_NAMES[i])
                for edge in _column_range(scaled[:, i], bucket):
                    ax.plot(tb, edge, color=color, lw=0.9, ls=dashed)
            hit = _first_per_bucket(fast_starts[:, i], bucket)
            ax.plot(t[hit], shown[hit, i], ls="none", marker="x", ms=5, mew=1.3, color=color)
        ax.set_ylabel(f"{'rotation' if ax is ax_rot else 'translation'} ({DOF_UNITS[dof_range[0]]})")
        ax.grid(alpha=0.3)
    ax_lin.text(
        0.995, 0.03, "heave measured from the settled position", transform=ax_lin.transAxes, ha="right",
        va="bottom", fontsize=8, color="0.35",
    )  # fmt: skip
    styles = [
        Line2D([], [], color="0.3", lw=1.1, label="input"),
        Line2D([], [], color="0.3", lw=1.1, ls=dashed, label="scaled (heuristic)"),
        Line2D(
            [], [], color="0.3", ls="none", marker="x", ms=5, mew=1.3, label="beyond velocity or\nacceleration limit"
        ),
    ]
    ax_rot.legend(handles=ax_rot.get_legend_handles_labels()[0] + styles, **legend)
    ax_lin.legend(**legend)

    runs = _runs(result.violated if bucket == 1 else _decimated_mask(result.violated, bucket))
    spans = [(start * bucket * per_frame, (stop - start) * bucket * per_frame) for start, stop in runs]
    shade = _VIOLATED_SHADE
    for ax in (ax_leg, ax_dml):
        if spans:
            ax.broken_barh(spans, (0, 1), transform=ax.get_xaxis_transform(), color=shade, lw=0, zorder=0)
    outline = [pe.Stroke(linewidth=2.6, foreground="0.25"), pe.Normal()]
    leg_handles = []
    if bucket > 1:
        lo, hi = _column_range(lengths.min(axis=1), bucket)[0], _column_range(lengths.max(axis=1), bucket)[1]
        ax_leg.fill_between(tb, lo, hi, color="#b9b9b9", lw=0, zorder=1)
        leg_handles.append(Patch(color="#b9b9b9", label="all legs"))
    lo_leg, hi_leg = leg_bounds(platform)
    short, long = lengths < lo_leg, lengths > hi_leg
    for k, letter in enumerate(platform.letters):
        color = platform.colors[k]
        if bucket == 1:
            ax_leg.plot(t, lengths[:, k], color=color, lw=1.4, path_effects=outline, zorder=2, marker=dot)
        else:
            # Spikes from the limit out to the column's extreme, separately above and below.
            low = _column_range(np.where(short[:, k], lengths[:, k], np.nan), bucket)[0]
            high = _column_range(np.where(long[:, k], lengths[:, k], np.nan), bucket)[1]
            for edge, limit in ((low, platform.leg_min), (high, platform.leg_max)):
                keep = np.isfinite(edge)
                # A dark wider copy underneath outlines the colour (path effects on a collection
                # draw path by path: ten times slower).
                ax_leg.vlines(tb[keep], limit, edge[keep], color="0.25", lw=3.4, zorder=2)
                ax_leg.vlines(tb[keep], limit, edge[keep], color=color, lw=2.0, zorder=2)
        leg_handles.append(Line2D([], [], color=color, lw=2, path_effects=outline, label=f"leg {letter}"))
    for value in (platform.leg_min, platform.leg_max):
        ax_leg.axhline(value, color="black", lw=1.2, ls="--", zorder=3)
    leg_handles.append(
        Line2D(
            [],
            [],
            color="black",
            lw=1.2,
            ls="--",
            label=f"leg limits\n{platform.leg_min:.3f}, {platform.leg_max:.3f} m",
        )
    )
    leg_handles.append(Patch(color=shade, label="violated (scaled)"))
    ax_leg.legend(handles=leg_handles, **legend)
    ax_leg.set_ylabel("leg length (m)\nbefore scaling")
    ax_leg.grid(alpha=0.3)
    span = platform.leg_max - platform.leg_min
    low = min(float(np.nanmin(lengths)), platform.leg_min) if n else platform.leg_min
    high = max(float(np.nanmax(lengths)), platform.leg_max) if n else platform.leg_max
    ax_leg.set_ylim(low - 0.05 * span, high + 0.05 * span)

    if analysis.dynamics_pose == "input":
        pose = clean
    elif analysis.dynamics_pose == "exact":
        pose = scale(platform, ride, "exact").dofs
    else:
        pose = result.dofs
    kilo = ride_dynamics(platform, pose, rate_hz)[0].forces / 1000.0
    force_handles = []
    for k, letter in enumerate(platform.letters):
        color = platform.colors[k]
        if bucket == 1:
            ax_force.plot(t, kilo[:, k], color=color, lw=1.1, marker=dot)
        else:
            lo, hi = _column_range(kilo[:, k], bucket)
            ax_force.fill_between(tb, lo, hi, color=color, alpha=0.35, lw=0.6)
        force_handles.append(Line2D([], [], color=color, lw=2, label=f"leg {letter}"))
    f_lo, f_hi = (v / 1000.0 for v in analysis.force_limits)
    for value in (f_lo, f_hi):
        ax_force.axhline(value, color="black", lw=1.2, ls="--", zorder=3)
    force_handles.append(Line2D([], [], color="black", lw=1.2, ls="--", label=f"force limits\n{f_lo:+g}, {f_hi:+g} kN"))
    ax_force.legend(handles=force_handles, **legend)
    ax_force.set_ylabel(f"leg force (kN), + pushes\n{_pose_label(analysis.dynamics_pose)}", fontsize=9)
    ax_force.grid(alpha=0.3)
    finite = kilo[np.isfinite(kilo)]
    low = min(float(finite.min()), f_lo) if finite.size else f_lo
    high = max(float(finite.max()), f_hi) if finite.size else f_hi
    ax_force.set_ylim(low - 0.05 * (high - low), high + 0.05 * (high - low))

    dml = result.dml
    dy = dml if bucket == 1 else _column_range(dml, bucket)[1]
    tx = t if bucket == 1 else tb
    ax_dml.fill_between(tx, 0, dy, color="#7a1f1f", alpha=0.45, lw=0, step="mid" if bucket == 1 else None)
    ax_dml.plot(
        tx, dy, color="#7a1f1f", lw=0.9, drawstyle="steps-mid" if bucket == 1 else "default", label="dml", marker=dot
    )
    top = float(dml.max()) if n else 0.0
    budget = analysis.cycle_budget * analysis.mlimit
    show_budget = budget <= 1 and top >= 0.5 * budget
    if show_budget:
        ax_dml.axhline(budget, color="black", lw=1, ls=":", label=f"excess above\n{budget:.2f}")
    ax_dml.set_ylim(0, max(0.05, 1.15 * top, 1.08 * budget if show_budget else 0.0))
    ax_dml.set_ylabel("dml (heuristic)")
    ax_dml.legend(**legend)
    ax_dml.grid(alpha=0.3)
    note = f"   ({n:,} frames: min/max per column of {bucket})" if bucket > 1 else ""
    ax_dml.set_xlabel(f"time ({'min' if minutes else 's'}){note}")
    ax_dml.set_xlim(0, max(n * per_frame, 1e-9))

    fig.suptitle(f"{title or 'ride'}  ({platform.name})", fontsize=13, fontweight="bold")
    ax_rot.set_title(_summary(analysis), fontsize=9.5, loc="left")
    fig.savefig(path, dpi=100)


# Pixel columns of the long-ride envelope: about two per pixel of the 1,000-pixel-wide axes.
_PLOT_COLUMNS = 2000


def _dilate(mask: np.ndarray) -> np.ndarray:
    """`mask` (frames, ...) grown by one frame either way."""
    out = mask.copy()
    out[1:] |= mask[:-1]
    out[:-1] |= mask[1:]
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of each run of True."""
    edges = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True))


def _summary(a: RideAnalysis) -> str:
    """Two to four lines for the plot: Table 1, motion kept, the envelope."""
    plural = "" if a.frames == 1 else "s"
    first = f"{a.frames:,} frame{plural} at {a.rate_hz:g} Hz ({format_duration(a.duration_s)})"
    first += f";  violated {a.violated:,} ({100 * a.violated_fraction:.1f} %)"
    if a.excess is not None:
        first += f";  excess {a.excess};  max dml {paper_number(a.max_dml, 2)};  avg dml {paper_number(a.avg_dml, 3)}"
    kept = [
        f"{100 * v:.1f} % {m}" for m, v in (("heuristic", a.kept_heuristic), ("exact", a.kept_exact)) if v is not None
    ]
    second = (
        f"motion kept over violated frames: {' / '.join(kept)};  clamped to the DOF limits: {a.clamped_frames:,} frames"
    )
    lines = [first, second]
    for name, counts in (("velocity", a.velocity_exceed_frames), ("acceleration", a.acceleration_exceed_frames)):
        hits = [f"{DOF_NAMES[i]} {c:,}" for i, c in enumerate(counts) if c]
        if hits:
            lines.append(f"frames beyond the {name} limit: {', '.join(hits)}")
    top = [v for v in a.leg_force_max if v is not None]
    bottom = [v for v in a.leg_force_min if v is not None]
    if top and a.head_specific_force_max_g is not None:
        lines.append(
            f"{_pose_label(a.dynamics_pose)}: leg forces {min(bottom) / 1000:+.1f} .. {max(top) / 1000:+.1f} kN, "
            f"{a.force_limit_frames:,} frames beyond the force limits;  rider head: specific force "
            f"{a.head_specific_force_min_g:.2f} .. {a.head_specific_force_max_g:.2f} g, "
            f"acceleration max {a.head_acceleration_max:.1f} m/s^2"
        )
    return "\n".join(lines)


def _pose_label(dynamics_pose: str) -> str:
    return "input pose (clamped)" if dynamics_pose == "input" else f"{dynamics_pose}-scaled pose"


def paper_number(value: float | None, digits: int) -> str:
    """A number as the paper's Table 1 prints it: .40, .099 (no leading zero); '-' for None."""
    if value is None:
        return "-"
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("0.") else text


def format_duration(seconds: float) -> str:
    """4:39.5 (m:ss.s), 1:02:03 for an hour or more, 0.5 s below a second."""
    if seconds < 1:
        return f"{seconds:.2f} s"
    if seconds >= 3600:
        s = round(seconds)
        return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"
    m, s = divmod(seconds, 60)
    if round(s, 1) >= 60:
        m, s = m + 1, 0.0
    return f"{int(m)}:{s:04.1f}"


def _buckets(values: np.ndarray, bucket: int, fill: float) -> np.ndarray:
    n = values.shape[0]
    m = math.ceil(n / bucket)
    padded = np.full(m * bucket, fill, dtype=values.dtype)
    padded[:n] = values
    return padded.reshape(m, bucket)


def _column_range(y: np.ndarray, bucket: int) -> tuple[np.ndarray, np.ndarray]:
    """Per bucket of `bucket` frames, the min and the max (NaN where the bucket is all NaN)."""
    b = _buckets(y.astype(np.float64), bucket, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN buckets
        return np.nanmin(b, axis=1), np.nanmax(b, axis=1)


def _decimated_mask(mask: np.ndarray, bucket: int) -> np.ndarray:
    """Per bucket: any frame set."""
    if bucket <= 1:
        return mask
    return _buckets(mask, bucket, False).any(axis=1)


def _first_per_bucket(mask: np.ndarray, bucket: int) -> np.ndarray:
    """Frame indices where `mask` is set; with buckets, only the first such frame of each."""
    if bucket <= 1:
        return np.flatnonzero(mask)
    b = _buckets(mask, bucket, False)
    rows = np.flatnonzero(b.any(axis=1))
    return rows * bucket + np.argmax(b[rows], axis=1)
