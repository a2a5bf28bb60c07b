"""Synthetic sample rides (nvmp.analysis.ride_synth) and the shipped rides/ that scripts/make_rides.py makes."""

import importlib.util
import subprocess
import sys
from functools import cache

import numpy as np
import pytest
from conftest import ROOT

from nvmp import default_platform
from nvmp.analysis.ride_synth import KINDS, soft_limit, synthesize
from nvmp.core.dofs import ROLL, SWAY
from nvmp.core.scaling import scale

P = default_platform()
# The shipped rides (scripts/make_rides.py RIDES): kind -> (seconds, seed), and the band of
# violated frames the paper's Table 1 ride of the same character asks for.
SHIPPED = {"aggressive": (280.0, 4), "smooth": (240.0, 1), "daytona": (300.0, 2)}
BANDS = {"aggressive": (0.25, 0.35), "smooth": (0.08, 0.15), "daytona": (0.02, 0.06)}


@cache
def shipped(kind):
    seconds, seed = SHIPPED[kind]
    dofs = synthesize(P, kind, seconds, seed)
    dofs.setflags(write=False)
    return dofs


@cache
def shipped_scaling(kind):
    return scale(P, shipped(kind))


def test_kinds():
    assert KINDS == ("aggressive", "smooth", "daytona")
    with pytest.raises(ValueError, match="unknown ride kind"):
        synthesize(P, "flight", 10, 1)
    with pytest.raises(ValueError, match="rate_hz"):
        synthesize(P, "smooth", 10, 1, rate_hz=0)


@pytest.mark.parametrize("kind", KINDS)
def test_same_seed_same_ride_other_seed_other_ride(kind):
    a = synthesize(P, kind, 40, 7)
    np.testing.assert_array_equal(a, synthesize(P, kind, 40, 7))
    b = synthesize(P, kind, 40, 8)
    assert not np.array_equal(a, b)
    assert np.abs(a - b).max() > 0.01  # a different ride, not a rounding difference


def test_kinds_do_not_share_a_stream():
    rides = [synthesize(P, kind, 40, 1) for kind in KINDS]
    assert not np.array_equal(rides[0], rides[1]) and not np.array_equal(rides[1], rides[2])


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("rate_hz", [60.0, 30.0, 120.0])
def test_shape_and_rate(kind, rate_hz):
    dofs = synthesize(P, kind, 25.5, 3, rate_hz=rate_hz)
    assert dofs.shape == (round(25.5 * rate_hz), 6) and dofs.dtype == np.float64
    assert np.isfinite(dofs).all()


@pytest.mark.parametrize("kind", KINDS)
def test_within_software_limits_start_and_end_at_neutral(kind):
    dofs = shipped(kind)
    assert (dofs >= P.dof_min).all() and (dofs <= P.dof_max).all()
    assert not shipped_scaling(kind).clamped.any()  # nothing for the scaling's clamp to do
    np.testing.assert_array_equal(dofs[0], P.neutral)
    np.testing.assert_array_equal(dofs[-1], P.neutral)
    # It moves: every DOF uses a fair part of its range somewhere in the ride.
    reach = np.max(np.abs(dofs - P.neutral), axis=0) / ((P.dof_max - P.dof_min) / 2)
    assert (reach > 0.05).all(), reach


@pytest.mark.parametrize("kind", KINDS)
def test_violated_fraction_like_the_papers_ride(kind):
    result = shipped_scaling(kind)
    lo, hi = BANDS[kind]
    fraction = float(result.violated.mean())
    assert lo <= fraction <= hi, f"{kind}: {fraction:.1%} of frames violated, expected {lo:.0%}-{hi:.0%}"
    assert not result.excess.any()


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", [11, 12])
def test_violated_fraction_is_the_models_not_the_seeds(kind, seed):
    # Other seeds land in a somewhat wider band: the character comes from the model.
    seconds, _ = SHIPPED[kind]
    lo, hi = BANDS[kind]
    fraction = float(scale(P, synthesize(P, kind, seconds, seed)).violated.mean())
    assert 0.6 * lo <= fraction <= 1.3 * hi, f"{kind} seed {seed}: {fraction:.1%}"


def test_depth_of_violations_ranks_as_in_table1():
    # Table 1: Smooth has the deepest violations (max and average dml), Daytona the shallowest.
    avg = {k: float(shipped_scaling(k).dml[shipped_scaling(k).violated].mean()) for k in KINDS}
    top = {k: float(shipped_scaling(k).dml.max()) for k in KINDS}
    assert avg["smooth"] > avg["aggressive"] > avg["daytona"] > 0
    assert top["smooth"] > top["aggressive"] > top["daytona"] > 0


@pytest.mark.parametrize("kind", KINDS)
def test_smooth_within_velocity_limits_no_jumps(kind):
    dofs = shipped(kind)
    velocity = np.diff(dofs, axis=0) * 60.0
    # Every frame-to-frame step is within the velocity limits (the largest step of any DOF is
    # under 1/60 s of its limit: 5 mm or 0.5 degrees), and the steps themselves change smoothly.
    assert (velocity <= P.velocity_max).all() and (velocity >= P.velocity_min).all()
    accel = np.diff(dofs, n=2, axis=0) * 3600.0
    assert (np.abs(accel) <= 1.5 * np.maximum(P.acceleration_max, -P.acceleration_min)).all()


def test_models_have_their_vehicle_character():
    aggressive = shipped("aggressive") - P.neutral
    # Braking: surge back (washout onset) while the nose tilts down (pitch > 0), and vice versa.
    assert np.corrcoef(aggressive[:, 1], aggressive[:, 4])[0, 1] < -0.4
    daytona = shipped("daytona") - P.neutral
    # Left turns only: sustained roll (right side down) and sway to the left dominate.
    assert daytona[:, ROLL].mean() > 0.05 and daytona[:, SWAY].mean() > 0.02
    # Laps: the roll repeats with the lap period (46-48 s).
    roll = daytona[:, ROLL] - daytona[:, ROLL].mean()
    lag = 47 * 60
    assert np.corrcoef(roll[:-lag], roll[lag:])[0, 1] > 0.8


def test_soft_limit_is_continuous_monotonic_and_inside():
    x = P.neutral + np.linspace(-3, 3, 20001)[:, None] * (P.dof_max - P.dof_min)
    y = soft_limit(P, x)
    assert (y >= P.dof_min).all() and (y <= P.dof_max).all()
    assert (np.diff(y, axis=0) >= 0).all()
    assert np.abs(np.diff(y, axis=0)).max() <= np.abs(np.diff(x, axis=0)).max() + 1e-15  # slope <= 1
    middle = P.neutral + 0.5 * (P.dof_max - P.neutral)
    np.testing.assert_array_equal(soft_limit(P, middle), middle)  # identity well inside


def _load_make_rides():
    spec = importlib.util.spec_from_file_location("make_rides", ROOT / "scripts" / "make_rides.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass looks itself up there
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules[spec.name]
    return module


def test_shipped_rides_are_what_the_script_makes():
    pytest.importorskip("nvmp.formats.ride")
    rides = _load_make_rides().RIDES
    assert {r.kind: (r.seconds, r.seed) for r in rides} == SHIPPED  # this file tests those rides
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "make_rides.py"), "--check"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
