"""DOF scaling: bring commanded poses inside the leg limits (paper, "Piston lengths and DOF scaling").

Both methods first clamp every DOF to the platform's software excursion limits, as the paper
does, then scale poses whose legs are still out of range. Both are vectorised over a whole ride:
DOFs of shape (..., 6) in, scaled DOFs of the same shape and a per-frame report out.

- "heuristic": the paper's error minimisation. Cycle k (from 1) uses the dynamic move limit
  dml = mlimit * k and multiplies roll, pitch, yaw, surge and sway by (1 - dml), each cycle on the
  previous cycle's value; when a leg is below its minimum, heave is pulled toward neutral by the
  same factor. Cycles repeat until every leg is legal. The cumulative factor prod(1 - mlimit k)
  falls slowly, then fast, then decays slowly: the shape of the paper's Figure 5.
- "exact": the largest uniform factor s in [0, 1] about the neutral pose, neutral + s (pose -
  neutral), for which every pose on the way from neutral is legal (the first boundary crossing,
  not merely a legal point beyond an illegal stretch). Keeps more of the motion.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from nvmp.core.dofs import ANGLES, HEAVE, as_dofs
from nvmp.core.kinematics import one_pose_lengths
from nvmp.core.limits import clamp_dofs, leg_bounds

if TYPE_CHECKING:
    from nvmp.core.platform import Platform

Method = Literal["heuristic", "exact"]
METHODS: tuple[str, ...] = ("heuristic", "exact")

MLIMIT = 0.01
# The heuristic runs up to 1 / mlimit cycles a frame: 1e-9 ran for minutes on a 5-minute ride,
# 1e-320 overflowed. 1e-4 is at most 10,000 cycles (the paper's 0.01: 100).
MIN_MLIMIT = 1e-4
# The cycle budget that stands for one 1/60 s frame in the paper's 2003 implementation. The paper
# gives no figure, but Table 1 bounds it: its "Smooth" ride needed dml 0.54 (54 cycles at
# mlimit 0.01) on a frame that was not counted as excess, so the budget was above 54; and at 100
# cycles dml reaches 1, which zeroes the motion outright. 60 is the smallest round figure that
# agrees with the paper. Frames over budget are still scaled until legal (safety first); they
# are only flagged "excess".
CYCLE_BUDGET = 60
# Poses per batched IK call the heuristic aims for when it evaluates runs of cycles.
_RUN_POSES = 2048
# Below this many violated frames the heuristic runs frame by frame on floats (see scale()).
_SCALAR_BELOW = 8
# Exact method: s is found to within this (dimensionless) tolerance.
EXACT_TOLERANCE = 1e-6


@dataclass(frozen=True)
class ScalingResult:
    """Scaled poses and, per frame, what the scaling did."""

    dofs: np.ndarray  # (..., 6) legal poses
    violated: np.ndarray  # (...,) bool: the clamped pose had a leg out of range
    cycles: np.ndarray  # (...,) int: heuristic cycles used (0 for "exact" and legal frames)
    dml: np.ndarray  # (...,) final dynamic move limit, mlimit * cycles (0 when not violated)
    excess: np.ndarray  # (...,) bool: needed more cycles than the frame's budget
    factor: np.ndarray  # (...,) fraction of the clamped motion kept (1 when legal)
    clamped: np.ndarray  # (...,) bool: some DOF was outside its software limits
    method: str


def scale(
    platform: Platform,
    dofs: np.ndarray,
    method: Method = "heuristic",
    *,
    mlimit: float = MLIMIT,
    cycle_budget: int = CYCLE_BUDGET,
    tolerance: float = EXACT_TOLERANCE,
) -> ScalingResult:
    """Clamp poses (..., 6) to the software limits, then scale illegal ones until legal.

    `method` is "heuristic" (the paper's, parameters `mlimit` and `cycle_budget`) or "exact"
    (bisection to `tolerance`). Non-finite DOFs are replaced by neutral before clamping.
    """
    if method not in METHODS:
        raise ValueError(f"unknown scaling method {method!r}; choose one of {', '.join(METHODS)}")
    if not MIN_MLIMIT <= mlimit <= 1:
        raise ValueError(f"mlimit must be from {MIN_MLIMIT:g} to 1, got {mlimit}")
    raw = as_dofs(dofs)
    if raw.ndim == 1 and method == "heuristic":
        return _heuristic_one(platform, raw.tolist(), mlimit, cycle_budget)
    shape = raw.shape[:-1]
    flat = raw.reshape(-1, 6)
    clamped_dofs = clamp_dofs(platform, flat)
    clamped = (clamped_dofs != flat).any(axis=1)
    lengths = platform.leg_lengths(clamped_dofs)
    violated = ~_legal(platform, lengths)
    n = flat.shape[0]
    cycles = np.zeros(n, dtype=np.int64)
    factor = np.ones(n)
    out = clamped_dofs
    idx = np.flatnonzero(violated)
    if idx.size:
        out = clamped_dofs.copy()
        if method == "heuristic" and idx.size <= _SCALAR_BELOW:
            # A few violated frames (the 60 Hz loop's case): per-frame float cycles are cheaper
            # than paying numpy's per-call overhead on tiny arrays for every cycle.
            for i in idx:
                one = _heuristic_one(platform, clamped_dofs[i].tolist(), mlimit, cycle_budget)
                out[i], cycles[i], factor[i] = one.dofs, one.cycles, one.factor
        elif method == "heuristic":
            out[idx], cycles[idx], factor[idx] = _heuristic(platform, clamped_dofs[idx], lengths[idx], mlimit)
        else:
            out[idx], factor[idx] = _exact(platform, clamped_dofs[idx], tolerance)
    return ScalingResult(
        dofs=out.reshape(raw.shape),
        violated=violated.reshape(shape),
        cycles=cycles.reshape(shape),
        dml=np.minimum(cycles * mlimit, 1.0).reshape(shape),
        excess=(cycles > cycle_budget).reshape(shape),
        factor=factor.reshape(shape),
        clamped=clamped.reshape(shape),
        method=method,
    )


def _legal(platform: Platform, lengths: np.ndarray) -> np.ndarray:
    lo, hi = leg_bounds(platform)
    return ((lengths >= lo) & (lengths <= hi)).all(axis=-1)


def _margin(platform: Platform, lengths: np.ndarray) -> np.ndarray:
    """Distance (m) of the nearest leg to its nearest limit; negative when out of range."""
    return np.min(np.minimum(lengths - platform.leg_min, platform.leg_max - lengths), axis=-1)


def _keep_factors(mlimit: float) -> np.ndarray:
    """(1 - dml) of each cycle k = 1.. until dml reaches 1; index 0 is 1 (no cycle)."""
    last = int(np.ceil(1.0 / mlimit))
    return np.array([1.0] + [1.0 - min(mlimit * k, 1.0) for k in range(1, last + 1)])


def _cumulative_keep(keeps: np.ndarray) -> np.ndarray:
    """Motion kept after k cycles: keep_1 * keep_2 * ... * keep_k, multiplied in cycle order."""
    return np.multiply.accumulate(keeps)


# Both implementations below compute a frame after k cycles the same way, so they agree to the
# bit: roll, pitch, yaw, surge, sway = clamped value * cum[k] (the product of the cycles' factors,
# which is what "each cycle on the previous cycle's value" multiplies up to); heave = neutral +
# (clamped heave - neutral) * H, where H multiplies in the factor of each cycle that began with a
# leg short, in cycle order (heave unchanged while no cycle did).


def _heave(neutral: float | np.ndarray, h0: float | np.ndarray, pulled: float | np.ndarray) -> float | np.ndarray:
    return np.where(pulled == 1.0, h0, neutral + (h0 - neutral) * pulled)


def _heuristic(
    platform: Platform, dofs: np.ndarray, lengths: np.ndarray, mlimit: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper's cycles on frames that are all violated: (scaled, cycles, factor kept).

    Rather than one numpy pass per cycle (hundreds of tiny calls for a deep violation), it
    evaluates a run of the next K cycles of every pending frame in one batched IK call, assuming
    each frame's "a leg is short" state holds through the run; the first legal cycle of the run is
    accepted only if that assumption held up to it, otherwise the frame resumes from the last
    cycle computed correctly. K is about _RUN_POSES / pending frames: one cycle per round for a
    long ride, dozens for the few frames of one 60 Hz tick.
    """
    keeps = _keep_factors(mlimit)
    cum = _cumulative_keep(keeps)
    last = len(keeps) - 1
    nh = platform.neutral[HEAVE]
    lo = leg_bounds(platform)[0]
    m = dofs.shape[0]
    out = np.empty_like(dofs)
    cycles = np.full(m, -1, dtype=np.int64)
    # State of the pending frames, kept compacted: row in the output, clamped pose, cycles done,
    # heave factor H, and whether a leg is short in the current state.
    rows = np.arange(m)
    v0 = dofs
    c = np.zeros(m, dtype=np.int64)
    pulled = np.ones(m)
    short = (lengths < lo).any(axis=1)
    while rows.size:
        # Long runs when few frames are pending (numpy's per-call overhead dominates), single
        # cycles when many are (every pose evaluated beyond a frame's answer is wasted work).
        run = int(np.clip(_RUN_POSES // rows.size, 1, 64))
        cyc = c[:, None] + np.arange(1, run + 1)  # (p, run) cycle numbers of the candidates
        valid = cyc <= last
        np.minimum(cyc, last, out=cyc)
        factors = np.where(short[:, None] & valid, keeps[cyc], 1.0)
        factors[:, 0] *= pulled
        h = np.multiply.accumulate(factors, axis=1)
        cand = v0[:, None, :] * cum[cyc][..., None]
        cand[..., HEAVE] = _heave(nh, v0[:, None, HEAVE], h)
        cand_lengths = platform.leg_lengths(cand)
        legal = _legal(platform, cand_lengths) & valid
        if run == 1:
            prefix = valid[:, 0].astype(np.int64)
            cand_short = (cand_lengths < lo).any(axis=2)
        else:
            # Candidate j (1-based) is computed correctly while candidates 1..j-1 kept the run's
            # short state; the valid prefix is those plus the first one that changed it.
            cand_short = (cand_lengths < lo).any(axis=2)
            changed = cand_short[:, :-1] != short[:, None]
            prefix = np.where(changed.any(axis=1), np.argmax(changed, axis=1) + 1, run)
            prefix = np.minimum(prefix, valid.sum(axis=1))
        first_legal = np.where(legal.any(axis=1), np.argmax(legal, axis=1) + 1, run + 1)
        done = first_legal <= prefix
        if done.any():
            idx = np.flatnonzero(done)
            pick = first_legal[idx] - 1
            out[rows[idx]] = cand[idx, pick]
            cycles[rows[idx]] = cyc[idx, pick]
        # The rest resume from their last correctly computed (still illegal) candidate; those
        # already at the last cycle have only heave left, still illegal (possible only on a
        # platform whose heave range reaches beyond its legs): they get the neutral pose below.
        rest = ~done
        j = prefix - 1
        rest &= cyc[np.arange(len(rows)), j] < last
        idx = np.flatnonzero(rest)
        j = j[idx]
        c = cyc[idx, j]
        pulled = h[idx, j]
        short = cand_short[idx, j]
        v0 = v0[idx]
        if len(idx) < len(rows) - len(np.flatnonzero(done)):
            exhausted = np.setdiff1d(rows[~done], rows[idx], assume_unique=True)
            out[exhausted] = platform.neutral
        rows = rows[idx]
    failed = cycles < 0
    cycles[failed] = last
    factor = cum[cycles]
    factor[failed] = 0.0
    return out, cycles, factor


def heuristic_trace(platform: Platform, dofs: np.ndarray, mlimit: float = MLIMIT) -> np.ndarray:
    """The DOFs of one pose after each heuristic cycle, (cycles + 1, 6): row 0 is the clamped pose.

    This is the paper's Figure 5 for any pose; the GUI and the tests use it to show how a frame
    was scaled.
    """
    trace: list[list[float]] = []
    _heuristic_one(platform, as_dofs(dofs).reshape(6).tolist(), mlimit, CYCLE_BUDGET, trace)
    return np.array(trace)


def _heuristic_one(
    platform: Platform, pose: list[float], mlimit: float, cycle_budget: int, trace: list | None = None
) -> ScalingResult:
    """The heuristic for one pose in plain floats: the same steps as `_heuristic` and `scale`.

    The 60 Hz loop and single-pose callers pay ~2 us per numpy call; doing one pose's clamping,
    legality test and cycles on Python floats keeps a legal pose under ~15 us. Tests check that it
    agrees exactly with the vectorised path.
    """
    lo_dof, hi_dof, neutral = platform.dof_min.tolist(), platform.dof_max.tolist(), platform.neutral.tolist()
    clean = [neutral[i] if v != v else v for i, v in enumerate(pose)]  # NaN -> neutral
    dofs = [min(max(v, lo_dof[i]), hi_dof[i]) for i, v in enumerate(clean)]
    clamped = dofs != pose
    lo, hi = leg_bounds(platform)
    lengths = one_pose_lengths(platform, dofs)
    violated = not (min(lengths) >= lo and max(lengths) <= hi)
    if trace is not None:
        trace.append(dofs)
    cycles, factor = 0, 1.0
    if violated:
        keeps = _keep_factors(mlimit).tolist()
        cum = _cumulative_keep(np.array(keeps)).tolist()
        start, nh, pulled = dofs, neutral[HEAVE], 1.0
        for cycno in range(1, len(keeps)):
            if min(lengths) < lo:
                pulled = pulled * keeps[cycno]
            dofs = [v * cum[cycno] for v in start]
            dofs[HEAVE] = start[HEAVE] if pulled == 1.0 else nh + (start[HEAVE] - nh) * pulled
            cycles, factor = cycno, cum[cycno]
            if trace is not None:
                trace.append(dofs)
            lengths = one_pose_lengths(platform, dofs)
            if min(lengths) >= lo and max(lengths) <= hi:
                break
        else:
            dofs, factor = list(neutral), 0.0
            if trace is not None:
                trace.append(dofs)
    return ScalingResult(
        dofs=np.array(dofs),
        violated=np.array(violated),
        cycles=np.array(cycles),
        dml=np.array(min(cycles * mlimit, 1.0)),
        excess=np.array(cycles > cycle_budget),
        factor=np.array(factor),
        clamped=np.array(clamped),
        method="heuristic",
    )


def _exact(platform: Platform, dofs: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """Largest s in [0, 1] such that neutral + t (pose - neutral) is legal for every t <= s.

    A leg's length changes with t no faster than L = |d translation| + (|d roll| + |d pitch| +
    |d yaw|) * max|b_i| (the platform joint moves at most that far per unit t). So from a legal
    point with margin m, the next m / L of t is certainly legal: we march by such certified
    steps, which cannot jump over a boundary, and when the certified step is smaller than the
    tolerance we step by the tolerance; the first step that lands out of range ends the search
    within `tolerance` of the first boundary crossing.
    """
    neutral = platform.neutral
    delta = dofs - neutral
    reach = np.max(np.linalg.norm(platform.platform_joints, axis=1))
    lipschitz = np.linalg.norm(delta[:, 3:], axis=1) + np.sum(np.abs(delta[:, ANGLES]), axis=1) * reach
    lipschitz = np.maximum(lipschitz, 1e-300)
    n = dofs.shape[0]
    s = np.zeros(n)
    margin = np.full(n, _margin(platform, platform.leg_lengths(neutral)))
    active = np.arange(n)
    # Each certified step shrinks the distance to the boundary by a fixed fraction, so a few
    # hundred steps reach the tolerance; the cap only guards against pathological geometry and
    # then returns the (still legal, certified) s reached so far.
    for _ in range(10_000):
        step = np.maximum(margin[active] / lipschitz[active], tolerance)
        trial = np.minimum(s[active] + step, 1.0)
        lengths = platform.leg_lengths(neutral + trial[:, None] * delta[active])
        ok = _legal(platform, lengths)
        s[active[ok]] = trial[ok]
        margin[active[ok]] = _margin(platform, lengths[ok])
        # Done: a step failed (the boundary is within `tolerance`, or within the certified step
        # that ended exactly on it), or s reached 1.
        finished = ~ok | (trial >= 1.0)
        active = active[~finished]
        if active.size == 0:
            break
    return neutral + s[:, None] * delta, s
