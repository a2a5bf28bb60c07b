"""Telemetry rows, their rolling history, decimation and the chart specs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nvmp.core.dofs import HEAVE, ROLL
from nvmp.core.dynamics import STANDARD_GRAVITY, leg_forces, rider_head
from nvmp.core.kinematics import positions
from nvmp.core.limits import envelope_leg_rates
from nvmp.formats.platform_file import default_platform
from nvmp.sim.session import Session
from nvmp.sim.simulation import Simulation
from nvmp.sim.telemetry import GROUPS, NO_ROW, WIDTH, History, column_names, decimate, frame_telemetry
from nvmp.web.charts import chart_arrays, chart_specs, render_png

P = default_platform()
DT = 1 / 60


def cols(group):
    return GROUPS[group][0]


def telemetry(x, previous=None, dof_rates=None):
    """One frame of the (N, 6) displayed poses x after `previous` rows (None: the first frame)."""
    previous = np.tile(NO_ROW, (len(x), 1)) if previous is None else previous
    dof_rates = np.zeros_like(x) if dof_rates is None else dof_rates
    return frame_telemetry(P, x, x, P.inverse(x), positions(P, x), previous, dof_rates, DT)


def test_rows_at_rest_carry_the_static_load_and_one_g():
    x = P.neutral[None]
    rows, _, over = telemetry(x)
    assert rows.shape == (1, WIDTH)
    np.testing.assert_allclose(rows[0, cols("leg_force")], leg_forces(P, P.neutral).forces, rtol=1e-12)
    np.testing.assert_allclose(rows[0, cols("head_specific_force")], [0, 0, 1], atol=1e-12)
    assert not rows[0, cols("leg_velocity")].any() and not over[0]


def test_constant_heave_velocity_gives_leg_and_platform_velocity_and_no_acceleration():
    v = 0.1  # m/s
    t = np.arange(5) * DT
    poses = np.tile(P.neutral, (5, 1))
    poses[:, HEAVE] += v * t
    rows = rates = None
    for i in range(5):
        rows, rates, _ = telemetry(poses[i : i + 1], rows, rates)
    assert rows[0, cols("linear_velocity")] == pytest.approx([0, 0, v], abs=1e-9)
    assert rows[0, cols("linear_acceleration")] == pytest.approx([0, 0, 0], abs=1e-6)
    expected = (P.leg_lengths(poses[4]) - P.leg_lengths(poses[3])) / DT
    np.testing.assert_allclose(rows[0, cols("leg_velocity")], expected, rtol=1e-9)
    # Every leg lengthens when the platform rises.
    assert np.all(rows[0, cols("leg_velocity")] > 0)


def test_an_accelerating_motion_gives_its_rates_forces_and_head_force_by_backward_differences():
    # Heave and roll along parabolas: constant acceleration after the first frames.
    a_heave, a_roll = 1.5, 0.8  # m/s^2, rad/s^2
    t = np.arange(6) * DT
    poses = np.tile(P.neutral, (6, 1))
    poses[:, HEAVE] += 0.5 * a_heave * t**2
    poses[:, ROLL] += 0.5 * a_roll * t**2
    rows = rates = None
    for i in range(6):
        rows, rates, _ = telemetry(poses[i : i + 1], rows, rates)
    v = (poses[5] - poses[4]) / DT
    a = (v - (poses[4] - poses[3]) / DT) / DT
    assert rows[0, cols("linear_acceleration")] == pytest.approx([0, 0, a_heave])
    assert rows[0, cols("angular_acceleration")][0] == pytest.approx(a_roll)  # roll about x at roll-only
    lengths = P.leg_lengths(poses[3:6])
    leg_a = (lengths[2] - 2 * lengths[1] + lengths[0]) / DT**2
    np.testing.assert_allclose(rows[0, cols("leg_acceleration")], leg_a, rtol=1e-6)
    assert np.abs(leg_a).max() > 0.1  # the legs really accelerate
    expected = leg_forces(P, poses[5], v, a).forces
    np.testing.assert_allclose(rows[0, cols("leg_force")], expected, rtol=1e-9)
    static = leg_forces(P, poses[5]).forces
    assert np.abs(expected - static).max() > 100  # the inertial part is there (N)
    head = rider_head(P, poses[5], v, a).specific_force_rider / STANDARD_GRAVITY
    np.testing.assert_allclose(rows[0, cols("head_specific_force")], head, rtol=1e-9)
    assert head[2] > 1.1  # pushed up: more than 1 g along the spine


def test_a_new_tab_rising_from_park_has_no_acceleration_spike_in_its_first_frames():
    sim = Simulation(P, 60.0)
    session = sim.add(Session(P))
    accels = []
    for _ in range(10):
        report = sim.step().reports[0]
        accels.append(report.telemetry[cols("linear_acceleration")][2])
    # The limiter never accelerates harder than the heave limit; the first step is a real one.
    assert max(np.abs(accels)) <= P.acceleration_max[HEAVE] + 1e-6, accels
    assert session.last.telemetry[cols("linear_velocity")][2] > 0


def test_first_frame_of_a_platform_has_zero_rates():
    x = P.neutral[None] + 0.01
    rows, _, _ = telemetry(x)
    assert not rows[0, cols("leg_velocity")].any() and not rows[0, cols("linear_acceleration")].any()


def test_history_is_a_bounded_ring_oldest_first():
    h = History(seconds=1.0, rate_hz=10.0)
    for i in range(25):
        h.append(i * 0.1, np.full(WIDTH, i))
    assert h.count == 10 and h._rows.nbytes == 10 * WIDTH * 4
    t, rows = h.window(0.45)
    np.testing.assert_allclose(t, [2.0, 2.1, 2.2, 2.3, 2.4])
    np.testing.assert_array_equal(rows[:, 0], [20, 21, 22, 23, 24])
    t, rows = h.window(60)
    assert len(t) == 10 and np.all(np.diff(t) > 0)
    h.clear()
    assert len(h.window(5)[0]) == 0


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(1, 4000),
    max_points=st.integers(4, 400),
    seed=st.integers(0, 2**32 - 1),
)
def test_decimation_keeps_every_peak_and_bounds_the_points(n, max_points, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    values = rng.normal(size=(n, 3)).cumsum(axis=0)
    values[rng.integers(n), 1] = 1e3  # a spike
    dt_, dv = decimate(t, values, max_points)
    assert len(dt_) <= max_points or n <= max_points
    assert np.all(np.diff(dt_) >= 0)
    if n <= max_points:
        np.testing.assert_array_equal(dv, values)
        return
    # Every row is in a bucket: the whole window's extremes, its first and last time, are kept.
    np.testing.assert_array_equal(dv.max(axis=0), values.max(axis=0))
    np.testing.assert_array_equal(dv.min(axis=0), values.min(axis=0))
    assert dt_[0] == t[0] and dt_[-1] == t[-1]


def test_decimation_ignores_a_missing_value_next_to_a_peak():
    t = np.arange(179) * DT  # the first 3 s of a tab, 120 points: buckets of uneven size
    values = np.zeros((179, 1))
    values[10, 0], values[11, 0] = 9.0, np.nan
    _, dv = decimate(t, values, 120)
    assert np.nanmax(dv) == 9.0


def test_decimation_keeps_the_direction_of_a_slope():
    t = np.arange(1000) * DT
    falling = -t[:, None]
    _, dv = decimate(t, falling, 100)
    assert np.all(np.diff(dv[:, 0]) <= 0)


def test_chart_specs_cover_the_issue_and_draw_their_limits():
    specs = chart_specs(P)
    assert list(specs) == [
        "dofs",
        "leg_lengths",
        "leg_velocities",
        "leg_accelerations",
        "platform_velocity",
        "platform_acceleration",
        "leg_forces",
        "rider_head",
    ]
    assert [v for _, v in specs["leg_lengths"].limits] == [P.leg_min, P.leg_max]
    v_leg, a_leg = envelope_leg_rates(P)
    assert [v for _, v in specs["leg_velocities"].limits] == [-v_leg, v_leg]
    assert 0.5 < v_leg < 2 and 5 < a_leg < 30
    assert [v for _, v in specs["leg_forces"].limits] == [P.dynamics.force_min / 1e3, P.dynamics.force_max / 1e3]
    t = np.arange(10) * DT
    rows = np.arange(10 * WIDTH, dtype=np.float32).reshape(10, WIDTH)
    arrays = chart_arrays(specs["leg_forces"], t, rows)
    assert len(arrays) == 1 + 6 + 2 and all(len(a) == 10 for a in arrays)
    np.testing.assert_allclose(arrays[1], rows[:, cols("leg_force").start] * 1e-3)
    assert np.all(arrays[-1] == P.dynamics.force_max / 1e3)
    assert render_png(specs["leg_forces"], t, rows, 400, 200).startswith(b"\x89PNG\r\n\x1a\n")


def test_column_names_match_the_width():
    names = column_names(P)
    assert len(names) == WIDTH and len(set(names)) == WIDTH
    assert names[0] == "commanded_roll (rad)" and "leg_force_A (N)" in names


def test_simulation_keeps_each_platforms_history():
    sim = Simulation(P)
    a, b = sim.add(Session(P)), sim.add(Session(P))
    for _ in range(240):
        sim.step()
    b.set_dof(ROLL, 0.2)
    for _ in range(120):
        sim.step()
    ta, ra = a.history.window(60)
    tb, rb = b.history.window(60)
    assert len(ta) == len(tb) == 360
    assert np.abs(ra[:, cols("angular_velocity")]).max() == 0  # a only rose by pure heave
    assert np.abs(rb[-120:, cols("angular_velocity")]).max() > 0.1
    assert not a.last.force_over and a.last.telemetry.shape == (WIDTH,)
