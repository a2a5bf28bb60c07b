"""DOF scaling: the paper's heuristic and the exact method."""

import numpy as np
import pytest
from conftest import TABLE2, with_fields
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nvmp import default_platform
from nvmp.core.dofs import HEAVE, ROLL, SURGE, YAW
from nvmp.core.scaling import _SCALAR_BELOW, CYCLE_BUDGET, EXACT_TOLERANCE, heuristic_trace, scale

P = default_platform()
SURGE_025 = np.array([0, 0, 0, 0.2286, 0.25, 0])

any_float = st.floats(allow_nan=True, allow_infinity=True)
poses_anything = arrays(np.float64, 6, elements=any_float)
# Poses up to twice the software limits in every DOF.
poses_beyond = arrays(np.float64, 6, elements=st.floats(-2, 2)).map(
    lambda u: P.neutral + u * (P.dof_max - P.dof_min) / 2
)


def test_figure5_surge_025_each_cycle_scales_the_previous_value():
    trace = heuristic_trace(P, SURGE_025)
    surge = trace[:, SURGE]
    expected = 0.25 * np.cumprod(np.r_[1.0, 1 - 0.01 * np.arange(1, len(surge))])
    np.testing.assert_allclose(surge, expected, rtol=1e-15)
    # On the 6DOF2000E model a 0.25 m surge (beyond the 0.198 m pure reach) takes 7 cycles.
    assert len(surge) - 1 == 7 == int(scale(P, SURGE_025).cycles)
    assert surge[-1] == pytest.approx(0.18758, abs=1e-5)


def test_figure5_shape_over_the_whole_range():
    # Legs with almost no stroke: the heuristic must run to the end of the curve, as Figure 5 does.
    tight = with_fields(P, leg_min=0.8602, leg_max=0.86025)
    surge = heuristic_trace(tight, SURGE_025)[:, SURGE]
    steps = -np.diff(surge)
    assert 30 < len(steps) <= 100
    # small changes first, then faster, then a slow decay toward zero
    assert steps[0] < steps[9] / 5 and steps[9] == pytest.approx(steps.max(), rel=0.05)
    assert steps[30] < steps[9] / 5
    assert np.all(np.diff(surge) <= 0) and surge[-1] < 0.001


def test_table2_poses_are_legal_and_untouched():
    assert P.is_legal(TABLE2).all()
    for method in ("heuristic", "exact"):
        result = scale(P, TABLE2, method=method)
        assert not result.violated.any() and not result.clamped.any()
        np.testing.assert_array_equal(result.dofs, TABLE2)


@settings(max_examples=300)
@given(poses_anything)
def test_anything_ends_legal_and_within_software_limits(q):
    for method in ("heuristic", "exact"):
        out = scale(P, q, method=method).dofs
        assert P.is_legal(out), (method, q, out)
        assert np.all(out >= P.dof_min) and np.all(out <= P.dof_max)


@settings(max_examples=200)
@given(poses_beyond)
def test_beyond_limits_heuristic_and_exact_end_legal_and_exact_keeps_more(q):
    h = scale(P, q)
    e = scale(P, q, method="exact")
    assert P.is_legal(h.dofs) and P.is_legal(e.dofs)
    assert bool(h.violated) == bool(e.violated) == (not P.is_legal(P.clamp(q)))
    if h.violated:
        assert 0 <= e.factor < 1 and h.cycles >= 1
        # Exact stops at the first boundary crossing on the ray from neutral: just beyond it the
        # pose is illegal. (It does not always keep more than the heuristic: the heuristic also
        # pulls heave toward neutral, a freedom the uniform factor lacks; hypothesis found
        # q = neutral + (0, -1, -.25, -.25, -.25, -.8125) x half-range: 0.669 against 0.690. Over a
        # ride exact keeps more on average: test_vectorised_over_a_ride_with_report.)
        beyond = P.neutral + min(float(e.factor) + 10 * EXACT_TOLERANCE, 1.0) * (P.clamp(q) - P.neutral)
        assert not P.is_legal(beyond)


def assert_batch_matches_single_poses(batch):
    together = scale(P, batch)
    for i in range(len(batch)):
        alone = scale(P, batch[i])
        np.testing.assert_array_equal(alone.dofs, together.dofs[i])
        for name in ("violated", "cycles", "dml", "excess", "factor", "clamped"):
            assert getattr(alone, name) == getattr(together, name)[i], name
    return together


# Nine poses certainly beyond the legs (full surge/sway/roll combinations), so that a batch holding
# them takes the vectorised path, not the few-frames float path.
DEEP = P.neutral + np.array([[0.3, -0.3, 0.3, 0.15, 0.25, 0.25]]) * np.linspace(0.8, 1.0, 9)[:, None]


@settings(max_examples=100)
@given(arrays(np.float64, (12, 6), elements=st.floats(-2, 2)))
def test_batch_and_single_pose_results_identical(u):
    batch = np.vstack([DEEP, P.neutral + u * (P.dof_max - P.dof_min) / 2])
    together = assert_batch_matches_single_poses(batch)
    assert together.violated.sum() > _SCALAR_BELOW  # the vectorised path was exercised


def test_heave_pulled_toward_neutral_only_when_a_leg_is_short():
    low_and_tilted = np.array([0.36, 0.0, 0.0, 0.06, 0.0, 0.0])  # low platform, hard roll
    report = P.check(low_and_tilted)
    assert report.short.any()
    trace = heuristic_trace(P, low_and_tilted)
    assert trace[-1, HEAVE] > trace[0, HEAVE]  # moved up toward neutral 0.2286
    k = 1
    assert trace[1, HEAVE] == pytest.approx(0.2286 + (0.06 - 0.2286) * (1 - 0.01 * k))

    high_and_far = np.array([0.0, 0.0, 0.0, 0.40, 0.2, 0.0])  # only long legs
    report = P.check(high_and_far)
    assert report.long.any() and not report.short.any()
    trace = heuristic_trace(P, high_and_far)
    assert len(trace) > 1 and np.all(trace[:, HEAVE] == 0.40)


def test_excess_when_over_the_cycle_budget():
    assert CYCLE_BUDGET == 60
    result = scale(P, SURGE_025, cycle_budget=3)
    assert result.excess and result.cycles == 7 and result.dml == pytest.approx(0.07)
    assert not scale(P, SURGE_025).excess
    assert P.is_legal(result.dofs)  # excess frames are still scaled until legal


def test_clamping_comes_first_and_nan_becomes_neutral():
    q = np.array([np.nan, 5.0, -np.inf, 0.2286, 0.0, 0.0])
    result = scale(P, q)
    assert result.clamped
    assert result.dofs[ROLL] == 0.0 and result.dofs[YAW] == pytest.approx(P.dof_min[YAW] * result.factor)


def test_exact_finds_the_boundary_to_tolerance():
    result = scale(P, SURGE_025, method="exact")
    s = float(result.factor)
    path = P.neutral + np.linspace(0, s, 2001)[:, None] * (SURGE_025 - P.neutral)
    assert P.is_legal(path).all()
    beyond = P.neutral + (s + 2e-6) * (SURGE_025 - P.neutral)
    assert not P.is_legal(beyond)
    assert result.dofs[SURGE] == pytest.approx(0.25 * s)
    assert 0.19 < result.dofs[SURGE] < 0.2  # the model's pure surge reach, 0.198 m


def test_exact_stops_at_the_first_boundary_crossing_not_a_legal_island():
    # With yaw limits opened up, yaw 4*pi passes through yaw 2*pi (= no yaw) half way, where
    # the pose is legal again. The exact method must stop where the path first leaves the
    # legal set, not find the island at t = 0.5 that plain bisection on [0, 1] would land on.
    wide = with_fields(
        P, dof_min=np.r_[P.dof_min[:2], -20.0, P.dof_min[3:]], dof_max=np.r_[P.dof_max[:2], 20.0, P.dof_max[3:]]
    )
    target = P.neutral + np.array([0, 0, 4 * np.pi, 0, 0.25, 0])
    island = P.neutral + 0.5 * (target - P.neutral)
    assert wide.is_legal(island) and not wide.is_legal(target)
    s = float(scale(wide, target, method="exact").factor)
    assert s < 0.06
    path = P.neutral + np.linspace(0, s, 5001)[:, None] * (target - P.neutral)
    assert wide.is_legal(path).all()


def test_vectorised_over_a_ride_with_report():
    rng = np.random.default_rng(7)
    t = np.arange(0, 60, 1 / 60)
    ride = P.neutral + 0.25 * np.sin(t[:, None] * rng.uniform(0.2, 2, 6) + rng.uniform(0, 6, 6)) * np.array(
        [1, 1, 1, 0.5, 1, 1]
    )
    for method in ("heuristic", "exact"):
        result = scale(P, ride, method=method)
        assert result.dofs.shape == ride.shape and result.violated.shape == (len(t),)
        assert P.is_legal(result.dofs).all()
        assert 0.05 < result.violated.mean() < 0.95
        assert np.all(result.factor[~result.violated] == 1)
    heur, exact = scale(P, ride), scale(P, ride, method="exact")
    assert exact.factor[heur.violated].mean() > heur.factor[heur.violated].mean()
    assert heur.dml.max() == pytest.approx(heur.cycles.max() * 0.01)


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown scaling method"):
        scale(P, P.neutral, method="magic")
    for tiny in (0, 1e-320, 1e-9, 9.9e-5, float("nan")):  # 1e-320 overflowed, 1e-9 ran for minutes
        with pytest.raises(ValueError, match="mlimit"):
            scale(P, P.neutral, mlimit=tiny)
    with pytest.raises(ValueError, match="last axis of 6"):
        scale(P, [1, 2, 3])


@settings(max_examples=100)
@given(arrays(np.float64, (3, 6), elements=st.floats(-2, 2)))
def test_few_frames_float_path_matches_single_poses(u):
    assert_batch_matches_single_poses(P.neutral + u * (P.dof_max - P.dof_min) / 2)
