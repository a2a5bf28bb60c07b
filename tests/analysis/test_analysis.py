"""Ride analysis (nvmp.analysis.analysis) and `nvmp analyze` (nvmp.cli.ride_commands) with real numbers."""

import argparse
import io
import json

import numpy as np
import pytest
from conftest import RIDES
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nvmp import Platform, default_platform, save_platform
from nvmp.analysis.analysis import (
    RideAnalysis,
    analyze,
    envelope_exceedances,
    format_duration,
    input_rates,
    paper_number,
    plot_analysis,
)
from nvmp.core.dofs import HEAVE, ROLL, SURGE
from nvmp.core.dynamics import leg_forces
from nvmp.core.scaling import heuristic_trace, scale

P = default_platform()
G = 9.80665
C, D = 2, 3  # legs C and D: the back pair, stretched by a forward surge


def still(frames: int) -> np.ndarray:
    return np.tile(P.neutral, (frames, 1))


def surge_ride() -> np.ndarray:
    """300 frames: 100 at neutral, 100 with a 0.25 m surge (beyond the 0.198 m pure reach), 100 at neutral."""
    ride = still(300)
    ride[100:200, SURGE] = 0.25
    return ride


def legal_ride(frames: int = 600) -> np.ndarray:
    t = np.arange(frames) / 60
    ride = still(frames)
    ride[:, ROLL] = 0.05 * np.sin(2 * np.pi * 0.5 * t)
    ride[:, HEAVE] += 0.03 * np.sin(2 * np.pi * 0.3 * t)
    ride[:, SURGE] = 0.04 * np.sin(2 * np.pi * 0.2 * t + 1)
    return ride


# ---- the Table 1 columns -----------------------------------------------------------------------
def test_legal_ride_has_nothing_to_report():
    a = analyze(P, legal_ride(), 60.0, "gentle")
    assert (a.title, a.frames, a.rate_hz, a.duration_s) == ("gentle", 600, 60.0, 10.0)
    assert a.violated == a.excess == a.clamped_frames == 0
    assert a.max_dml == a.avg_dml == 0.0 and a.cycles_max == 0 and a.cycles_mean == 0.0
    assert a.leg_short_frames == a.leg_long_frames == (0,) * 6
    assert a.kept_heuristic == a.kept_exact == 1.0 and a.exact_gain == 0.0
    assert a.velocity_exceed_frames == a.acceleration_exceed_frames == (0,) * 6
    assert a.first_velocity_exceed == a.first_acceleration_exceed == (None,) * 6
    assert abs(a.peak_velocity[ROLL]) == pytest.approx(0.05 * np.pi, rel=1e-3)  # 0.157 rad/s, within 0.52


def test_surge_025_for_100_frames():
    ride = surge_ride()
    cycles = len(heuristic_trace(P, ride[150])) - 1
    assert cycles == 7  # docs/scaling.md: a 0.25 m surge takes 7 cycles on this model
    a = analyze(P, ride)
    assert a.frames == 300 and a.violated == 100
    assert a.max_dml == pytest.approx(0.07) and a.avg_dml == pytest.approx(0.07)
    assert a.cycles_max == 7 and a.cycles_mean == pytest.approx(7.0)
    assert a.excess == 0  # 7 cycles are well inside the default budget of 60
    # Legs C and D long in exactly those frames, nothing else out of range.
    assert a.leg_long_frames == (0, 0, 100, 100, 0, 0)
    assert a.leg_short_frames == (0,) * 6
    assert a.clamped_frames == 0  # 0.25 m is inside the surge software range (+0.259 m)
    # Motion kept: the heuristic's prod(1 - 0.01 k), k = 1..7; exact the first boundary (0.198 / 0.25).
    assert a.kept_heuristic == pytest.approx(np.prod(1 - 0.01 * np.arange(1, 8)))
    assert a.kept_exact == pytest.approx(float(scale(P, ride[150], "exact").factor))
    assert a.kept_exact == pytest.approx(0.7903, abs=1e-3)
    assert a.exact_gain == pytest.approx(a.kept_exact - a.kept_heuristic) and a.exact_gain > 0.03
    # The jump in and out of the surge is a step: velocity on the step frames, acceleration there
    # and on the frames after.
    assert a.velocity_exceed_frames[SURGE] == 2 and a.first_velocity_exceed[SURGE] == 100
    assert a.acceleration_exceed_frames[SURGE] == 4 and a.first_acceleration_exceed[SURGE] == 100
    assert a.peak_velocity[SURGE] == pytest.approx(0.25 * 60)


def test_excess_counted_against_the_cycle_budget():
    ride = surge_ride()
    assert analyze(P, ride, cycle_budget=3).excess == 100
    assert analyze(P, ride, cycle_budget=7).excess == 0  # exactly the budget is not excess
    assert analyze(P, ride, cycle_budget=6).excess == 100
    # A coarser move limit needs fewer cycles, each removing more motion.
    coarse = analyze(P, ride, mlimit=0.05)
    assert coarse.cycles_max < 7 and coarse.max_dml == pytest.approx(0.05 * coarse.cycles_max)
    assert coarse.kept_heuristic < analyze(P, ride).kept_heuristic


def test_clamped_frames_and_short_legs():
    ride = still(50)
    ride[10:20, HEAVE] = 0.0  # below the heave software range (0.0506 m): clamped, still legal
    ride[30:35, HEAVE] = 0.06  # within the range, but low heave plus roll drives legs short
    ride[30:35, ROLL] = 0.3
    a = analyze(P, ride)
    assert a.clamped_frames == 10
    report = P.check(P.clamp(ride))
    assert a.violated == int((~report.legal).sum()) == 5
    assert a.leg_short_frames == tuple(int(v) for v in report.short.sum(axis=0))
    assert sum(a.leg_short_frames) > 0


def test_agrees_with_scale_on_a_random_ride_whatever_the_chunk():
    rng = np.random.default_rng(11)
    t = np.arange(5000) / 60
    half = (P.dof_max - P.dof_min) / 2
    ride = P.neutral + 0.7 * half * np.sin(t[:, None] * rng.uniform(0.5, 3, 6) + rng.uniform(0, 6, 6))
    h, e = scale(P, ride), scale(P, ride, "exact")
    v = h.violated
    calls = []
    a = analyze(P, ride, chunk=777, progress=lambda done, total: calls.append((done, total)))
    assert 0 < a.violated == int(v.sum()) < 5000
    assert a.excess == int(h.excess.sum()) and a.cycles_max == int(h.cycles.max())
    assert a.max_dml == pytest.approx(h.dml.max()) and a.avg_dml == pytest.approx(h.dml[v].mean())
    assert a.kept_heuristic == pytest.approx(h.factor[v].mean()) and a.kept_exact == pytest.approx(e.factor[v].mean())
    assert a.kept_exact >= a.kept_heuristic
    report = P.check(P.clamp(ride))
    assert a.leg_short_frames == tuple(int(x) for x in report.short.sum(axis=0))
    assert a.leg_long_frames == tuple(int(x) for x in report.long.sum(axis=0))
    whole = analyze(P, ride, chunk=10**6)
    for name in ("violated", "excess", "cycles_max", "leg_short_frames", "leg_long_frames", "clamped_frames"):
        assert getattr(a, name) == getattr(whole, name)
    assert a.avg_dml == pytest.approx(whole.avg_dml) and a.kept_exact == pytest.approx(whole.kept_exact)
    # The progress callback: once per chunk, increasing, ending at the total.
    assert calls == [(min(k + 777, 5000), 5000) for k in range(0, 5000, 777)]


def test_progress_reaches_total_with_the_default_chunk():
    calls = []
    analyze(P, still(45_000), progress=lambda done, total: calls.append((done, total)))
    assert calls == [(20_000, 45_000), (40_000, 45_000), (45_000, 45_000)]


def test_methods_can_be_left_out():
    ride = surge_ride()
    heur = analyze(P, ride, methods=("heuristic",))
    assert heur.kept_exact is None and heur.exact_gain is None and heur.max_dml == pytest.approx(0.07)
    exact = analyze(P, ride, methods=("exact",))
    assert exact.violated == 100 and exact.leg_long_frames == (0, 0, 100, 100, 0, 0)
    assert exact.excess is exact.max_dml is exact.avg_dml is exact.kept_heuristic is None
    assert exact.kept_exact == pytest.approx(0.7903, abs=1e-3)
    json.dumps(exact.to_dict(), allow_nan=False)
    with pytest.raises(ValueError, match="methods"):
        analyze(P, ride, methods=())
    with pytest.raises(ValueError, match="methods"):
        analyze(P, ride, methods=("magic",))


def test_bad_arguments():
    with pytest.raises(ValueError, match="rate_hz"):
        analyze(P, still(3), rate_hz=0)
    with pytest.raises(ValueError, match="mlimit"):
        analyze(P, still(3), mlimit=0)
    with pytest.raises(ValueError, match="chunk"):
        analyze(P, still(3), chunk=0)
    with pytest.raises(ValueError, match="last axis of 6"):
        analyze(P, np.zeros((3, 5)))


# ---- velocity and acceleration envelope --------------------------------------------------------
def test_step_in_roll_is_flagged_on_the_step_frame():
    ride = still(100)
    ride[50:, ROLL] = 0.1  # a 0.1 rad step between frames 49 and 50
    a = analyze(P, ride)
    assert a.velocity_exceed_frames[ROLL] == 1 and a.first_velocity_exceed[ROLL] == 50
    assert a.peak_velocity[ROLL] == pytest.approx(6.0)  # 0.1 rad in 1/60 s
    # +360 rad/s^2 on the step frame, -360 on the next one.
    assert a.acceleration_exceed_frames[ROLL] == 2 and a.first_acceleration_exceed[ROLL] == 50
    assert abs(a.peak_acceleration[ROLL]) == pytest.approx(360.0)
    others = [i for i in range(6) if i != ROLL]
    assert all(a.velocity_exceed_frames[i] == 0 and a.first_velocity_exceed[i] is None for i in others)
    assert a.violated == 0  # a 0.1 rad roll is legal: only the envelope objects
    v_out, a_out = envelope_exceedances(P, ride, 60.0)
    assert np.flatnonzero(v_out[:, ROLL]).tolist() == [50] and np.flatnonzero(a_out[:, ROLL]).tolist() == [50, 51]


def heave_profile(sign: float, accel_g: float, decel_g: float) -> np.ndarray:
    """Heave from rest: accelerate at sign * accel_g to 0.294 m/s, hold, brake at decel_g to rest."""
    up = accel_g * G / 60
    down = decel_g * G / 60
    v = [0.0] * 10 + [min(k * up, 0.294) for k in range(1, 4)] + [0.294] * 5
    while v[-1] > 0:
        v.append(max(v[-1] - down, 0.0))
    v += [0.0] * 10
    ride = still(len(v))
    ride[:, HEAVE] += sign * np.cumsum(v) / 60
    return ride


def test_heave_acceleration_limits_are_asymmetric():
    # Up at +0.6 g (limit +0.7 g) braking at -0.4 g: within; down at -0.6 g (limit -0.5 g): beyond.
    assert -0.5 * G == pytest.approx(P.acceleration_min[HEAVE]) and 0.7 * G == pytest.approx(P.acceleration_max[HEAVE])
    up = analyze(P, heave_profile(+1, 0.6, 0.4))
    assert up.peak_acceleration[HEAVE] == pytest.approx(0.6 * G)
    assert up.acceleration_exceed_frames == (0,) * 6 and up.velocity_exceed_frames == (0,) * 6
    down = analyze(P, heave_profile(-1, 0.6, 0.4))
    assert down.peak_acceleration[HEAVE] == pytest.approx(-0.6 * G)
    assert down.acceleration_exceed_frames[HEAVE] == 3 and down.first_acceleration_exceed[HEAVE] == 10
    assert down.velocity_exceed_frames == (0,) * 6
    # Beyond +0.7 g up fails too.
    assert analyze(P, heave_profile(+1, 0.75, 0.4)).acceleration_exceed_frames[HEAVE] == 2  # third step is capped


def test_a_ride_running_exactly_at_the_velocity_limit_passes():
    ride = still(200)
    ride[:, SURGE] = np.arange(200) * P.velocity_max[SURGE] / 60 - 0.2  # exactly 0.5 m/s
    a = analyze(P, ride)
    assert a.velocity_exceed_frames[SURGE] == 0 and a.peak_velocity[SURGE] == pytest.approx(0.5)


def test_rates_are_backward_differences():
    ride = still(5)
    ride[:, SURGE] = [0.0, 0.01, 0.03, 0.06, 0.06]
    v, acc = input_rates(P, ride, 60.0)
    np.testing.assert_allclose(v[:, SURGE], [0.6, 1.2, 1.8, 0.0])
    np.testing.assert_allclose(acc[:, SURGE], [36.0, 36.0, -108.0])
    assert v.shape == (4, 6) and acc.shape == (3, 6)


@pytest.mark.parametrize("frames", [0, 1, 2])
def test_tiny_rides(frames):
    ride = surge_ride()[150 : 150 + frames]
    a = analyze(P, ride)
    assert a.frames == frames and a.violated == frames and a.duration_s == pytest.approx(frames / 60)
    assert a.acceleration_exceed_frames == (0,) * 6 and a.first_acceleration_exceed == (None,) * 6
    assert a.peak_acceleration == (0.0,) * 6
    if frames < 2:
        assert a.peak_velocity == (0.0,) * 6 and a.first_velocity_exceed == (None,) * 6
    json.dumps(a.to_dict(), allow_nan=False)
    assert analyze(P, P.neutral).frames == 1  # a single pose is a one-frame ride


def test_nan_counts_as_neutral():
    ride = surge_ride()
    ride[150, SURGE] = np.nan
    a = analyze(P, ride)
    assert a.violated == 99 and a.velocity_exceed_frames[SURGE] == 4


# ---- dynamics ----------------------------------------------------------------------------------
STATIC = 1436.4890275  # N per leg at neutral for the default 550 kg (tests/core/test_dynamics.py)


def test_dynamics_of_a_still_ride():
    a = analyze(P, still(120))
    assert a.dynamics_pose == "heuristic" and a.singular_frames == 0
    np.testing.assert_allclose(a.leg_force_max, STATIC, rtol=1e-9)
    np.testing.assert_allclose(a.leg_force_min, STATIC, rtol=1e-9)
    assert a.force_limits == (-10000.0, 10000.0) and a.force_limit_frames == 0 and a.force_limit_first_frame is None
    assert a.leg_force_limit_frames == (0,) * 6
    assert a.head_specific_force_max_g == pytest.approx(1.0, abs=1e-12)
    assert a.head_specific_force_min_g == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(a.head_specific_force_axis_min_g, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(a.head_specific_force_axis_max_g, [0, 0, 1], atol=1e-12)
    assert a.head_acceleration_max == 0.0


def test_dynamics_of_a_heave_sinusoid():
    t = np.arange(600) / 60
    ride = still(600)
    ride[:, HEAVE] += 0.05 * np.sin(2 * np.pi * t)  # 1 Hz, 0.05 m: peak acceleration 1.97 m/s^2
    a = analyze(P, ride)
    peak = 0.05 * (2 * np.pi) ** 2
    assert a.head_acceleration_max == pytest.approx(peak, rel=2e-3)
    assert a.head_specific_force_max_g == pytest.approx(1 + peak / G, rel=2e-3)
    assert a.head_specific_force_min_g == pytest.approx(1 - peak / G, rel=2e-3)
    assert a.head_specific_force_max_frame % 60 == 45  # the bottom of each cycle: t = 0.75 s
    # Each frame's forces are its static ones times (g + a) / g, a the sampled heave acceleration
    # (lower down the legs lean more, so the static forces themselves grow toward the bottom).
    for frames, values in ((a.leg_force_max_frame, a.leg_force_max), (a.leg_force_min_frame, a.leg_force_min)):
        k = frames[0]
        accel = (ride[k + 1, HEAVE] - 2 * ride[k, HEAVE] + ride[k - 1, HEAVE]) * 3600
        static = leg_forces(P, ride[k]).forces
        np.testing.assert_allclose(values, static * (G + accel) / G, rtol=1e-9)
    assert a.leg_force_max_frame[0] % 60 == 45 and a.leg_force_min_frame[0] % 60 == 15


def test_frames_beyond_the_force_limits():
    from nvmp.core.bodies import Dynamics

    fields = {f: getattr(P, f) for f, spec in Platform.__dataclass_fields__.items() if spec.init}
    weak = Platform(**{**fields, "dynamics": Dynamics(force_min=-1000.0, force_max=1000.0)})
    a = analyze(weak, still(50))  # 1,436 N static per leg: every leg beyond 1,000 N on every frame
    assert a.force_limit_frames == 50 and a.force_limit_first_frame == 0 and a.leg_force_limit_frames == (50,) * 6
    ride = still(80)
    ride[60:, HEAVE] += 0.5 * 1.8 * (np.arange(20) / 60) ** 2  # 1.8 m/s^2 up from frame 60 on
    strong = Platform(**{**fields, "dynamics": Dynamics(force_min=-5000.0, force_max=1500.0)})
    a = analyze(strong, ride)
    assert a.force_limit_first_frame == 60 and a.force_limit_frames == 20


def test_dynamics_pose_scaled_or_input():
    scaled = analyze(P, surge_ride())
    raw = analyze(P, surge_ride(), dynamics_on="input")
    exact = analyze(P, surge_ride(), methods=("exact",))
    assert (scaled.dynamics_pose, raw.dynamics_pose, exact.dynamics_pose) == ("heuristic", "input", "exact")
    # The input jumps 0.25 m in one frame, the heuristic-scaled pose 0.1876 m: smaller spikes.
    assert raw.head_acceleration_max > scaled.head_acceleration_max > exact.head_acceleration_max * 0.9
    assert raw.head_acceleration_max == pytest.approx(0.25 * 3600, rel=1e-9)  # the step's central difference
    with pytest.raises(ValueError, match="dynamics_on"):
        analyze(P, surge_ride(), dynamics_on="raw")


@pytest.mark.parametrize("frames", [0, 1, 2])
def test_dynamics_of_tiny_rides(frames):
    a = analyze(P, still(frames))
    if frames == 0:
        assert a.leg_force_max == (None,) * 6 and a.leg_force_max_frame == (None,) * 6
        assert a.head_specific_force_max_g is None and a.head_acceleration_max_frame is None
        assert a.head_specific_force_axis_max_g == (None,) * 3
    else:
        np.testing.assert_allclose(a.leg_force_max, STATIC, rtol=1e-9)
        assert a.head_specific_force_max_g == pytest.approx(1.0)
    json.dumps(a.to_dict(), allow_nan=False)


# ---- to_dict and formatting --------------------------------------------------------------------
def test_to_dict_is_plain_json():
    a = analyze(P, surge_ride(), title="surge")
    d = a.to_dict()
    text = json.dumps(d, allow_nan=False)
    back = json.loads(text)
    assert back == d
    assert back["violated"] == 100 and back["max_dml"] == pytest.approx(0.07)
    assert back["leg_long_frames"] == {"A": 0, "B": 0, "C": 100, "D": 100, "E": 0, "F": 0}
    assert back["first_velocity_exceed"]["surge"] == 100 and back["first_velocity_exceed"]["roll"] is None
    assert back["methods"] == ["heuristic", "exact"] and back["cycle_budget"] == 60
    assert back["violated_fraction"] == pytest.approx(1 / 3)
    assert isinstance(a, RideAnalysis) and {type(v) for v in back.values()} <= {str, int, float, dict, list}


def test_paper_formatting():
    assert paper_number(0.4, 2) == ".40" and paper_number(0.099, 3) == ".099" and paper_number(0.54, 2) == ".54"
    assert paper_number(1.0, 2) == "1.00" and paper_number(None, 2) == "-"
    assert format_duration(279.5) == "4:39.5" and format_duration(2700) == "45:00.0"
    assert format_duration(0.5) == "0.50 s" and format_duration(3725) == "1:02:05"
    assert format_duration(59.99) == "1:00.0"


# ---- speed -------------------------------------------------------------------------------------
def test_a_45_minute_ride_is_analyzed_whole():
    """162,000 frames, both methods and the dynamics (its speed is measured by bench/bench_core.py)."""
    rng = np.random.default_rng(3)
    t = np.arange(162_000) / 60
    half = (P.dof_max - P.dof_min) / 2
    waves = np.sin(2 * np.pi * t[:, None, None] * rng.uniform(0.05, 1.5, (3, 6)) + rng.uniform(0, 6, (3, 6)))
    ride = P.neutral + 0.5 * half * waves.sum(axis=1) / 3
    a = analyze(P, ride)
    assert a.frames == 162_000 and 0 < a.violated < a.frames


# ---- plot --------------------------------------------------------------------------------------
def png_size(path):
    image = pytest.importorskip("PIL.Image")
    with image.open(path) as im:
        im.verify()
    with image.open(path) as im:
        return im.size, im.format


@pytest.mark.parametrize("frames", [300, 25_000])
def test_plot_writes_a_png(tmp_path, frames):
    pytest.importorskip("matplotlib")
    ride = still(frames)
    ride[:, ROLL] = 0.1 * np.sin(np.arange(frames) / 60)
    ride[100:200, SURGE] = 0.25  # violated and a step
    out = tmp_path / "ride.png"
    plot_analysis(P, ride, 60.0, out, title="test ride")
    (width, height), fmt = png_size(out)
    assert fmt == "PNG" and width > 600 and height > 400
    assert 20_000 < out.stat().st_size < 2_000_000


def test_plot_tiny_rides(tmp_path):
    pytest.importorskip("matplotlib")
    for frames in (1, 2):
        out = tmp_path / f"tiny{frames}.png"
        plot_analysis(P, surge_ride()[150 : 150 + frames], 60.0, out, analysis=analyze(P, surge_ride()[:frames]))
        assert png_size(out)[1] == "PNG"


# ---- property ----------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 300).flatmap(
        lambda n: arrays(np.float64, (n, 6), elements=st.floats(-3, 3, allow_nan=False, allow_infinity=False))
    ),
    st.integers(1, 400),
    st.floats(1, 1000),
)
def test_analyze_never_crashes_and_counts_are_frames(u, chunk, rate):
    ride = P.neutral + u * (P.dof_max - P.dof_min) / 2
    a = analyze(P, ride, rate, chunk=chunk)
    n = len(ride)
    assert a.frames == n and a.duration_s == pytest.approx(n / rate)
    for count in (a.violated, a.excess, a.clamped_frames, *a.leg_short_frames, *a.leg_long_frames):
        assert 0 <= count <= n
    for count in (*a.velocity_exceed_frames, *a.acceleration_exceed_frames):
        assert 0 <= count <= n
    assert a.excess <= a.violated and max(a.leg_short_frames + a.leg_long_frames) <= a.violated
    for first, count in zip(a.first_velocity_exceed, a.velocity_exceed_frames, strict=True):
        assert (first is None) == (count == 0) and (first is None or 1 <= first < n)
    for first, count in zip(a.first_acceleration_exceed, a.acceleration_exceed_frames, strict=True):
        assert (first is None) == (count == 0) and (first is None or 2 <= first < n)
    assert 0 <= a.kept_heuristic <= 1 and 0 <= a.kept_exact <= 1 and 0 <= a.avg_dml <= a.max_dml <= 1
    assert 0 <= a.force_limit_frames <= n and (a.force_limit_first_frame is None) == (a.force_limit_frames == 0)
    assert max(a.leg_force_limit_frames) <= a.force_limit_frames and a.singular_frames == 0
    assert all(lo <= hi for lo, hi in zip(a.leg_force_min, a.leg_force_max, strict=True))
    assert 0 <= a.head_specific_force_min_g <= a.head_specific_force_max_g and a.head_acceleration_max >= 0
    json.dumps(a.to_dict(), allow_nan=False)


# ---- `nvmp analyze` ----------------------------------------------------------------------------
def parser(with_json=True):
    from nvmp.cli.ride_commands import add_analyze_parser

    main = argparse.ArgumentParser(prog="nvmp")
    sub = main.add_subparsers(dest="command", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--platform")
    if with_json:
        common.add_argument("--json", action="store_true")
    add_analyze_parser(sub, common)
    return main


def run(capsys, *argv, with_json=True):
    args = parser(with_json).parse_args(["analyze", *argv])
    code = args.func(args)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def rides(tmp_path):
    ride_mod = pytest.importorskip("nvmp.formats.ride")
    paths = {}
    for name, dofs in (("surge", surge_ride()), ("gentle", legal_ride())):
        path = tmp_path / f"{name}.csv"  # CSV is exact, so the numbers are the ones above
        ride_mod.write_ride(path, ride_mod.Ride(dofs, 60.0, name), P)
        paths[name] = str(path)
    binary = tmp_path / "surge.ride"
    ride_mod.write_ride(binary, ride_mod.Ride(surge_ride(), 60.0, "surge"), P)
    paths["binary"] = str(binary)
    bad = tmp_path / "broken.ride"
    bad.write_bytes(b"\x00" * 13)  # not a whole number of 12-byte frames
    paths["bad"] = str(bad)
    return paths


def test_cli_table(capsys, rides):
    code, out, err = run(capsys, rides["surge"], rides["gentle"], "--cycle-budget", "3")
    assert code == 0 and err == ""
    header, surge, gentle = out.splitlines()[:3]
    assert header.split()[:7] == ["Ride", "Frames", "Duration", "Violated", "Excess", "Max", "dml"]
    assert surge.split()[1:9] == ["300", "0:05.0", "100", "100", ".07", ".070", "75.0", "%"]
    assert gentle.split()[1:7] == ["600", "0:10.0", "0", "0", ".00", ".000"]
    assert "legs beyond their limits (frames): C long 100, D long 100" in out
    assert "surge 2 frames, first frame 100 (t 1.67 s)" in out
    assert "legs beyond their limits (frames): none" in out


def test_cli_binary_ride_with_layout_options(capsys, rides):
    code, out, _ = run(capsys, rides["binary"], "--byte-order", "big", "--channel-order", "moog", "--rate", "60")
    assert code == 0 and "C long 100, D long 100" in out
    # Read with the wrong channel order the surge lands on yaw: a different ride, still analyzed.
    code, out, _ = run(capsys, rides["binary"], "--channel-order", "paper")
    assert code == 0 and "C long 100" not in out


def test_cli_json_and_method(capsys, rides):
    code, out, _ = run(capsys, rides["surge"], rides["gentle"], "--json")
    data = json.loads(out)
    assert code == 0 and [d["file"] for d in data] == [rides["surge"], rides["gentle"]]
    assert data[0]["violated"] == 100 and data[0]["leg_long_frames"]["C"] == 100 and data[0]["title"] == "surge"
    code, out, _ = run(capsys, rides["surge"], "--json", "--method", "heuristic", "--mlimit", "0.02")
    (d,) = json.loads(out)
    assert d["kept_exact"] is None and d["methods"] == ["heuristic"] and d["mlimit"] == 0.02
    # Without --json in the common parent the subcommand adds its own.
    code, out, _ = run(capsys, rides["surge"], "--json", with_json=False)
    assert json.loads(out)[0]["violated"] == 100


def test_cli_dynamics_of_a_sample_ride(capsys):
    sample = str(RIDES / "daytona.ride")
    code, out, _ = run(capsys, sample, "--json", "--method", "heuristic")
    (d,) = json.loads(out)
    assert code == 0 and d["dynamics_pose"] == "heuristic" and d["singular_frames"] == 0
    for key in ("leg_force_max", "leg_force_min", "leg_force_max_frame", "leg_force_min_frame"):
        assert set(d[key]) == set("ABCDEF") and all(isinstance(v, (int, float)) for v in d[key].values())
    assert all(d["leg_force_min"][k] < STATIC < d["leg_force_max"][k] < 1e5 for k in "ABCDEF")
    assert all(0 <= d["leg_force_max_frame"][k] < d["frames"] for k in "ABCDEF")
    assert d["force_limits"] == [-10000.0, 10000.0] and isinstance(d["force_limit_frames"], int)
    assert set(d["head_specific_force_axis_max_g"]) == {"x", "y", "z"}
    assert 0 < d["head_specific_force_min_g"] < 1 < d["head_specific_force_max_g"] < 20
    assert 0 < d["head_acceleration_max"] < 200 and isinstance(d["head_acceleration_max_frame"], int)
    code, out, _ = run(capsys, sample, "--json", "--dynamics-on", "input")
    (raw,) = json.loads(out)
    assert raw["dynamics_pose"] == "input" and raw["head_acceleration_max"] < d["head_acceleration_max"]
    code, out, _ = run(capsys, sample)
    assert code == 0 and "leg forces on the heuristic-scaled pose (N, + pushes" in out
    assert "rider head: specific force (what the rider feels, 1 g up at rest)" in out and "per axis" in out


def test_cli_force_limits_in_the_text(capsys, rides, tmp_path):
    low = tmp_path / "low.toml"
    save_platform(P, low)
    low.write_text(low.read_text().replace("leg_force = [-10000.0, 10000.0]", "leg_force = [-500.0, 500.0]"))
    code, out, _ = run(capsys, rides["gentle"], "--platform", str(low))
    assert code == 0 and "beyond the leg force limits: 600 frames (A 600, B 600" in out and "first frame 0" in out
    code, out, _ = run(capsys, rides["gentle"])
    assert "leg forces: within the limits" in out


def test_cli_bad_ride_is_reported_and_the_others_analyzed(capsys, rides):
    code, out, err = run(capsys, rides["bad"], rides["surge"], str(rides["surge"]) + ".missing")
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("nvmp: ") for line in lines)
    assert lines[0].startswith(f"nvmp: {rides['bad']}: ") and lines[1].startswith(f"nvmp: {rides['surge']}.missing: ")
    assert "300" in out and "C long 100" in out  # the good ride is still reported
    code, out, err = run(capsys, rides["bad"], "--json")
    assert code == 2 and json.loads(out) == [] and err.count("\n") == 1


def test_cli_bad_options(capsys, rides, tmp_path):
    for option in (["--mlimit", "0"], ["--mlimit", "2"], ["--cycle-budget", "-1"], ["--rate", "0"], ["--rate", "nan"]):
        with pytest.raises(SystemExit) as exc:
            parser().parse_args(["analyze", rides["surge"], *option])
        assert exc.value.code == 2
    capsys.readouterr()
    bad_platform = tmp_path / "p.toml"
    bad_platform.write_text("name = 1\n")
    code, _, err = run(capsys, rides["surge"], "--platform", str(bad_platform))
    assert code == 2 and err.startswith("nvmp: ") and err.count("\n") == 1


def test_cli_help_says_what_happens_to_bad_files(capsys):
    with pytest.raises(SystemExit):
        parser().parse_args(["analyze", "--help"])
    out = capsys.readouterr().out
    assert "exit status is then 2" in out and "--plot" in out and "--no-progress" in out


def test_cli_plot_one_and_several(capsys, rides, tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "one.png"
    code, text, _ = run(capsys, rides["surge"], "--plot", str(out))
    assert code == 0 and out.exists() and f"plot: {out}" in text
    code, text, _ = run(capsys, rides["surge"], rides["gentle"], rides["binary"], "--plot", str(tmp_path / "all.png"))
    assert code == 0
    for name in ("all-surge.png", "all-gentle.png", "all-surge-2.png"):
        assert png_size(tmp_path / name)[1] == "PNG"


class FakeTTY(io.StringIO):
    def isatty(self):
        return True


def test_cli_progress_bar_only_on_a_terminal_for_long_rides(capsys, monkeypatch, tmp_path):
    ride_mod = pytest.importorskip("nvmp.formats.ride")
    long = tmp_path / "long.ride"
    ride_mod.write_ride(long, ride_mod.Ride(still(60_000), 60.0, "long"), P)
    tty = FakeTTY()
    monkeypatch.setattr("sys.stderr", tty)
    args = parser().parse_args(["analyze", str(long)])
    assert args.func(args) == 0
    bar = tty.getvalue()
    assert "analyzing" in bar and "100 %" in bar and bar.endswith("\r\033[K")
    tty.truncate(0)
    tty.seek(0)
    args = parser().parse_args(["analyze", str(long), "--no-progress"])
    assert args.func(args) == 0 and tty.getvalue() == ""
    # Not a terminal: nothing at all.
    pipe = io.StringIO()
    monkeypatch.setattr("sys.stderr", pipe)
    args = parser().parse_args(["analyze", str(long)])
    assert args.func(args) == 0 and pipe.getvalue() == ""
    capsys.readouterr()


# ---- chunked analysis: the same figures as the whole ride at once (issue 11, item 3) ------------
def whole_ride_reference(ride: np.ndarray, rate: float, pose: np.ndarray) -> dict:
    """The envelope and dynamics fields computed over the whole arrays at once (the pre-chunking path)."""
    from nvmp.analysis.analysis import _dynamics_summary, _envelope

    return {**_envelope(P, ride, rate), **_dynamics_summary(P, pose, rate)}


def rough_ride(frames: int, seed: int) -> np.ndarray:
    """Random walk beyond the legs' reach in places, with steps, a NaN and a singular-ish corner."""
    rng = np.random.default_rng(seed)
    ride = P.neutral + np.cumsum(rng.normal(0, 0.01, (frames, 6)), axis=0)
    ride[frames // 3, ROLL] += 0.3  # a step: velocity and acceleration beyond the envelope
    ride[frames // 2, HEAVE] = np.nan  # counts as neutral
    return ride


def assert_same(a: dict, b: dict, path: str = "") -> None:
    assert a.keys() == b.keys(), path
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, dict):
            assert_same(x, y, f"{path}.{key}")
        elif isinstance(x, float) and isinstance(y, float):
            assert x == pytest.approx(y, rel=1e-12, abs=1e-9), f"{path}.{key}: {x} != {y}"
        elif isinstance(x, list) and x and all(isinstance(v, float) for v in x):
            assert x == pytest.approx(y, rel=1e-12, abs=1e-9), f"{path}.{key}"
        else:
            assert x == y, f"{path}.{key}: {x!r} != {y!r}"


@pytest.mark.parametrize("dynamics_on", ["scaled", "input"])
@pytest.mark.parametrize(("frames", "chunk"), [(150, 1), (150, 2), (301, 3), (997, 64), (997, 997)])
def test_chunked_analysis_equals_the_whole_ride(frames, chunk, dynamics_on):
    ride = rough_ride(frames, seed=chunk)
    parts = analyze(P, ride, 60.0, "r", chunk=chunk, dynamics_on=dynamics_on)
    whole = analyze(P, ride, 60.0, "r", chunk=frames, dynamics_on=dynamics_on)
    assert_same(parts.to_dict(), whole.to_dict())
    # ... and the envelope and dynamics figures are those of whole-array numpy over the ride.
    clean = np.clip(np.where(np.isnan(ride), P.neutral, ride), P.dof_min, P.dof_max)
    pose = scale(P, ride, "heuristic").dofs if dynamics_on == "scaled" else clean
    for key, value in whole_ride_reference(ride, 60.0, pose).items():
        got = getattr(parts, key)
        if isinstance(value, float) or (isinstance(value, tuple) and value and isinstance(value[0], float)):
            assert got == pytest.approx(value, rel=1e-12, abs=1e-9), key
        else:
            assert got == value, key
    assert whole.violated > 0 and whole.force_limit_frames > 0 and sum(whole.velocity_exceed_frames) > 0
    if dynamics_on == "scaled":  # the ride's own figures (solved only near scaled frames) = the input analysis
        own = analyze(P, ride, 60.0, "r", chunk=frames, dynamics_on="input")
        lo, hi = min(own.leg_force_min), max(own.leg_force_max)
        assert parts.input_leg_force_range == pytest.approx((lo, hi), rel=1e-12)
        assert parts.input_force_limit_frames == own.force_limit_frames
        assert parts.input_head_specific_force_max_g == pytest.approx(own.head_specific_force_max_g, rel=1e-12)
        assert parts.input_head_acceleration_max == pytest.approx(own.head_acceleration_max, rel=1e-12)


@settings(max_examples=30, deadline=None)
@given(frames=st.integers(1, 30), chunk=st.integers(1, 12), seed=st.integers(0, 2**16))
def test_chunking_never_changes_a_figure(frames, chunk, seed):
    rng = np.random.default_rng(seed)
    ride = rough_ride(frames, seed) if frames > 2 else P.neutral + rng.normal(0, 0.1, (frames, 6))
    assert_same(analyze(P, ride, 60.0, chunk=chunk).to_dict(), analyze(P, ride, 60.0, chunk=frames).to_dict())


# ---- the report says which dynamics figures come from the scaling's jumps (issue 11, item 12) ----
def test_report_tells_scaling_jumps_from_the_ride_itself(capsys):
    ride = str(RIDES / "smooth_vehicle.ride")
    scaled = analyze_cli_json(capsys, ride)
    unscaled = analyze_cli_json(capsys, ride, "--dynamics-on", "input")
    # The scaled pose: tens of kN and > 10 g from the heuristic's frame-to-frame jumps ...
    assert max(scaled["leg_force_max"].values()) > 50_000 and scaled["head_specific_force_max_g"] > 13
    # ... the ride itself (clamped, before scaling): a few kN and about 1 g; the scaled analysis reports both.
    lo, hi = scaled["input_leg_force_range"]
    assert (lo, hi) == (min(unscaled["leg_force_min"].values()), max(unscaled["leg_force_max"].values()))
    assert -3_900 < lo < -3_700 and 7_300 < hi < 7_400 and scaled["input_force_limit_frames"] == 0
    assert scaled["input_head_specific_force_max_g"] == unscaled["head_specific_force_max_g"]
    assert 1.0 < scaled["input_head_specific_force_max_g"] < 1.05
    assert unscaled["input_leg_force_range"] is None
    code, out, _ = run(capsys, ride, with_json=False)
    assert code == 0
    assert (
        "  these forces and g come from the scaling's frame-to-frame jumps (the heuristic's cycle count changes "
        "in whole 1 % steps), not the ride;\n"
        "    the ride itself (clamped input, before scaling, --dynamics-on input): leg forces -3,801 .. +7,338 N, "
        "0 frames beyond the limits,\n"
        "    rider head at most 1.02 g, acceleration max 0.88 m/s^2"
    ) in out
    code, out, _ = run(capsys, ride, "--dynamics-on", "input", with_json=False)
    assert "scaling's frame-to-frame jumps" not in out and "the ride itself" not in out


def test_a_legal_ride_says_the_scaling_changes_nothing(capsys, tmp_path):
    from nvmp.formats import ride as ride_mod

    path = tmp_path / "gentle.csv"
    ride_mod.write_ride(path, ride_mod.Ride(legal_ride(), 60.0, "gentle"), P)
    code, out, _ = run(capsys, str(path), with_json=False)
    assert code == 0 and "  the ride itself (clamped input, before scaling) gives much the same:\n" in out


def analyze_cli_json(capsys, *argv):
    code, out, _ = run(capsys, *argv, "--json")
    assert code == 0
    (d,) = json.loads(out)
    return d


def test_mlimit_too_small_to_finish_is_refused(capsys, rides):
    # Before: --mlimit 1e-320 ended in an OverflowError traceback (1 / mlimit cycles), 1e-9 ran for minutes.
    for value in ("1e-320", "1e-9", "5e-5"):
        with pytest.raises(SystemExit) as exc:
            parser().parse_args(["analyze", rides["surge"], "--mlimit", value])
        assert exc.value.code == 2
        assert capsys.readouterr().err.splitlines()[-1].endswith(f"--mlimit: must be from 0.0001 to 1, got {value}")
    with pytest.raises(ValueError, match="mlimit must be from 0.0001 to 1, got 1e-320"):
        analyze(P, still(3), mlimit=1e-320)
    slow = analyze(P, surge_ride(), mlimit=1e-4, methods=("heuristic",))  # the smallest: 10,000 cycles at most
    assert slow.violated == slow.excess == 100 and slow.cycles_max == 69 and slow.max_dml == pytest.approx(0.0069)
