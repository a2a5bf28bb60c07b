"""Inverse and forward kinematics, Jacobian, leg rates, sign conventions."""

import math

import numpy as np
import pytest
from conftest import TABLE2
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nvmp import ForwardKinematicsError, default_platform
from nvmp.core import kinematics as kin
from nvmp.core.dofs import HEAVE, PITCH, ROLL, SURGE, SWAY, YAW

P = default_platform()


def pose(**kw):
    q = P.neutral.copy()
    for name, value in kw.items():
        q[["roll", "pitch", "yaw", "heave", "surge", "sway"].index(name)] = value
    return q


def paper_scalar_ik(platform, dofs):
    """Eq. 7-8 of the paper written out in scalar form, one leg at a time."""
    roll, pitch, yaw, heave, surge, sway = dofs
    q = kin.rotation_matrices(roll, pitch, yaw)
    xr, yr, zr = surge, sway, heave + platform.home_height
    out = []
    for (xa, ya, za), (xb, yb, zb) in zip(platform.base_joints, platform.platform_joints, strict=True):
        u = xa - q[0, 0] * xb - q[0, 1] * yb - q[0, 2] * zb
        v = ya - q[1, 0] * xb - q[1, 1] * yb - q[1, 2] * zb
        w = za - q[2, 0] * xb - q[2, 1] * yb - q[2, 2] * zb
        out.append(math.sqrt((xr - u) ** 2 + (yr - v) ** 2 + (zr - w) ** 2))
    return np.array(out)


# Poses well inside the workspace (legal for the default platform most of the time).
workspace = arrays(
    np.float64,
    6,
    elements=st.floats(-1, 1, allow_nan=False),
).map(lambda u: P.neutral + u * np.array([0.15, 0.15, 0.15, 0.08, 0.06, 0.06]))


def test_rotation_is_rz_ry_rx():
    r, p, y = 0.3, -0.2, 0.5
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    np.testing.assert_allclose(kin.rotation_matrices(r, p, y), rz @ ry @ rx, atol=1e-15)


def test_neutral_and_park_leg_lengths():
    np.testing.assert_allclose(P.leg_lengths(P.park), 0.739, atol=1e-12)
    np.testing.assert_allclose(P.leg_lengths([0, 0, 0, 0.4572, 0, 0]), 1.019, atol=1e-12)
    assert np.ptp(P.leg_lengths(P.neutral)) < 1e-12  # symmetric layout: all legs equal at neutral


@given(workspace)
def test_fast_ik_matches_paper_scalar_form(q):
    np.testing.assert_allclose(P.leg_lengths(q), paper_scalar_ik(P, q), atol=1e-12)
    np.testing.assert_allclose(P.inverse(q).lengths, paper_scalar_ik(P, q), atol=1e-12)


@settings(max_examples=25)
@given(arrays(np.float64, (7, 6), elements=st.floats(-0.4, 0.4, allow_nan=False)))
def test_batch_and_single_pose_identical(batch):
    batch = batch + P.neutral
    together = P.leg_lengths(batch)
    for i in range(len(batch)):
        np.testing.assert_allclose(P.leg_lengths(batch[i]), together[i], rtol=0, atol=1e-14)
    # any leading shape, and a batch spanning several internal chunks
    np.testing.assert_allclose(P.leg_lengths(batch.reshape(7, 1, 6))[:, 0], together, atol=1e-14)


def test_large_batch_spanning_chunks_matches_full_ik():
    rng = np.random.default_rng(1)
    q = P.neutral + rng.uniform(-0.2, 0.2, (40_000, 6))
    np.testing.assert_allclose(P.leg_lengths(q), P.inverse(q).lengths, atol=1e-12)
    assert P.leg_lengths(q.reshape(200, 200, 6)).shape == (200, 200, 6)


def test_inverse_returns_consistent_geometry():
    ik = P.inverse(TABLE2)
    assert ik.leg_vectors.shape == (3, 6, 3) and ik.platform_joints.shape == (3, 6, 3)
    np.testing.assert_allclose(np.linalg.norm(ik.directions, axis=-1), 1.0)
    np.testing.assert_allclose(ik.platform_joints - ik.base_joints, ik.leg_vectors)
    np.testing.assert_allclose(ik.directions * ik.lengths[..., None], ik.leg_vectors)


# ---- sign conventions: one test per row of the table in docs/conventions.md --------------------------------
def joints_world(q):
    return P.inverse(q).platform_joints


def front_joints():
    return P.platform_joints[:, 0] > 0.1


def test_positive_surge_moves_platform_forward():
    moved = joints_world(pose(surge=0.05)) - joints_world(P.neutral)
    np.testing.assert_allclose(moved, [[0.05, 0, 0]] * 6, atol=1e-12)


def test_positive_sway_moves_platform_left():
    moved = joints_world(pose(sway=0.05)) - joints_world(P.neutral)
    np.testing.assert_allclose(moved, [[0, 0.05, 0]] * 6, atol=1e-12)


def test_positive_heave_moves_platform_up():
    moved = joints_world(pose(heave=0.3)) - joints_world(P.neutral)
    np.testing.assert_allclose(moved, [[0, 0, 0.3 - 0.2286]] * 6, atol=1e-12)


def test_positive_pitch_lowers_the_front():
    dz = (joints_world(pose(pitch=0.1)) - joints_world(P.neutral))[:, 2]
    front = P.platform_joints[:, 0] > 0.1
    back = P.platform_joints[:, 0] < -0.1
    assert np.all(dz[front] < -0.02) and np.all(dz[back] > 0.02)


def test_positive_roll_lowers_the_right_side():
    dz = (joints_world(pose(roll=0.1)) - joints_world(P.neutral))[:, 2]
    right = P.platform_joints[:, 1] < -0.1  # -Y is the right side
    left = P.platform_joints[:, 1] > 0.1
    assert np.all(dz[right] < -0.01) and np.all(dz[left] > 0.01)


def test_positive_yaw_turns_the_front_left():
    tip = joints_world(pose(yaw=0.2))[0]  # leg A's platform joint is at the front
    assert P.platform_joints[0, 0] > 0.25
    angle_before = math.atan2(P.platform_joints[0, 1], P.platform_joints[0, 0])
    assert math.atan2(tip[1], tip[0]) == pytest.approx(angle_before + 0.2, abs=1e-12)


def test_heave_is_measured_from_the_settled_position():
    assert P.neutral[HEAVE] == pytest.approx(0.2286)
    assert P.park[HEAVE] == 0.0
    assert joints_world(P.park)[:, 2] == pytest.approx(P.home_height)


# ---- Jacobian and rates ---------------------------------------------------------------------
@given(workspace)
def test_jacobian_matches_finite_differences(q):
    j = P.jacobian(q)
    h = 1e-6
    numeric = np.stack([(P.leg_lengths(q + h * e) - P.leg_lengths(q - h * e)) / (2 * h) for e in np.eye(6)], axis=1)
    np.testing.assert_allclose(j, numeric, atol=1e-7)


def test_jacobian_columns_in_dof_order():
    j = P.jacobian(P.neutral)
    u = P.inverse(P.neutral).directions
    np.testing.assert_allclose(j[:, HEAVE], u[:, 2])
    np.testing.assert_allclose(j[:, SURGE], u[:, 0])
    np.testing.assert_allclose(j[:, SWAY], u[:, 1])
    # Pure heave at neutral lengthens every leg equally; pure yaw too (symmetric layout).
    assert np.ptp(j[:, HEAVE]) < 1e-12 and np.ptp(np.abs(j[:, YAW])) < 1e-12


def test_condition_number_grows_toward_singularity():
    good = kin.condition_number(P, P.neutral)
    assert 1 < good < 50
    # All legs nearly horizontal (platform lowered to the base plane) is a singular configuration.
    low = kin.condition_number(P, pose(heave=-P.home_height + 1e-3))
    assert low > 100 * good


def smooth_trajectory(t):
    amp = np.array([0.1, 0.08, 0.12, 0.05, 0.06, 0.04])
    freq = np.array([0.3, 0.5, 0.2, 0.7, 0.4, 0.6])
    phase = np.arange(6)
    w = 2 * np.pi * freq
    q = P.neutral + amp * np.sin(w * t[:, None] + phase)
    qd = amp * w * np.cos(w * t[:, None] + phase)
    qdd = -amp * w**2 * np.sin(w * t[:, None] + phase)
    return q, qd, qdd


def test_leg_rates_analytic_match_finite_differences_of_lengths():
    t = np.arange(0, 5, 1 / 600)  # fine sampling so the finite differences are accurate
    q, qd, qdd = smooth_trajectory(t)
    v, a = kin.leg_rates(P, q, qd, qdd)
    fv, fa = kin.finite_difference_rates(P.leg_lengths(q), rate_hz=600)
    inner = slice(5, -5)
    np.testing.assert_allclose(v[inner], fv[inner], atol=2e-5)
    np.testing.assert_allclose(a[inner], fa[inner], atol=2e-3)
    # and through the Jacobian: leg velocity = J qdot
    np.testing.assert_allclose(np.einsum("nij,nj->ni", P.jacobian(q), qd), v, atol=1e-12)


def test_finite_difference_rates_at_60hz():
    t = np.arange(0, 2, 1 / 60)
    series = 0.5 * t**2  # exact for second-order differences
    v, a = kin.finite_difference_rates(series)
    np.testing.assert_allclose(v, t, atol=1e-9)
    np.testing.assert_allclose(a, 1.0, atol=1e-6)
    with pytest.raises(ValueError):
        kin.finite_difference_rates([1.0, 2.0])


# ---- forward kinematics ---------------------------------------------------------------------
@given(workspace)
def test_forward_round_trip_from_neutral(q):
    result = kin.forward(P, P.leg_lengths(q))
    assert result.converged
    np.testing.assert_allclose(result.dofs, q, atol=1e-8)
    assert result.residual <= 1e-10


@given(workspace, arrays(np.float64, 6, elements=st.floats(-1e-3, 1e-3)))
def test_forward_warm_start_converges_in_few_iterations(q, offset):
    result = kin.forward(P, P.leg_lengths(q), guess=q + offset)
    assert result.converged and result.residual <= 1e-10
    assert result.iterations <= 5


def test_forward_batch_with_guesses():
    lengths = P.leg_lengths(TABLE2)
    result = kin.forward(P, lengths, guess=TABLE2 + 0.01)
    assert result.converged.all()
    np.testing.assert_allclose(result.dofs, TABLE2, atol=1e-9)
    np.testing.assert_allclose(P.forward(lengths), TABLE2, atol=1e-9)


def test_forward_reports_impossible_lengths():
    impossible = np.array([[0.3, 2.0, 0.3, 2.0, 0.3, 2.0], [np.nan] * 6, [0.86] * 6])
    result = kin.forward(P, impossible)
    assert list(result.converged) == [False, False, True]
    assert np.isnan(result.dofs[0]).all() and result.reason[0] != ""
    assert result.reason[1] == "non-finite input"
    with pytest.raises(ForwardKinematicsError, match=r"row \(0,\)"):
        P.forward(impossible)


def test_forward_rejects_a_mirrored_assembly_mode():
    # The platform reflected below the base plane has the same leg lengths: never return it.
    below = P.neutral.copy()
    below[HEAVE] = -2 * P.home_height - P.neutral[HEAVE]
    lengths = P.leg_lengths(below)
    np.testing.assert_allclose(lengths, P.leg_lengths(P.neutral), atol=1e-12)
    result = kin.forward(P, lengths, guess=below)
    assert not result.converged and "assembly mode" in str(result.reason)


def test_angles_and_indices():
    assert (ROLL, PITCH, YAW, HEAVE, SURGE, SWAY) == (0, 1, 2, 3, 4, 5)
