"""Rigid-body inverse dynamics (nvmp.core.dynamics) against cases with known answers."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nvmp import Platform, default_platform
from nvmp.core import bodies
from nvmp.core import dynamics as dyn
from nvmp.core import kinematics as kin
from nvmp.core.dofs import HEAVE, PITCH, ROLL, SURGE, SWAY, YAW

P = default_platform()
G = 9.80665
BODY = P.dynamics.body  # flying frame + payload, COM on the axis
M = BODY.mass


def at(**dofs):
    """A pose: neutral with some DOFs set."""
    q = P.neutral.copy()
    for name, value in dofs.items():
        q[globals()[name.upper()]] = value
    return q


def vector(**dofs):
    """A rate or acceleration vector in DOF order."""
    v = np.zeros(6)
    for name, value in dofs.items():
        v[globals()[name.upper()]] = value
    return v


def reconstruct(platform, pose, forces):
    """Net force and moment about the platform origin (world) that six axial leg forces apply."""
    ik = platform.inverse(pose)
    p = ik.platform_joints - kin.positions(platform, pose)[..., None, :]
    push = forces[..., None] * ik.directions
    return push.sum(axis=-2), np.cross(p, push).sum(axis=-2)


# ---- mass properties ---------------------------------------------------------------------------
def test_defaults_are_the_documented_assumptions():
    d = P.dynamics
    assert (d.flying_frame.mass, d.payload.mass, M) == (150.0, 400.0, 550.0)
    np.testing.assert_allclose(BODY.com, [0, 0, (150 * 0.05 + 400 * 0.6) / 550])
    np.testing.assert_array_equal(d.head, [0, 0, 1.1])
    assert (d.force_min, d.force_max, d.gravity) == (-10000.0, 10000.0, 9.80665)


def test_combined_uses_the_parallel_axis_theorem():
    a = bodies.RigidBody(2.0, (0.5, 0, 0), np.zeros((3, 3)))
    b = bodies.RigidBody(2.0, (-0.5, 0, 0), np.zeros((3, 3)))
    both = bodies.combine([a, b])
    assert both.mass == 4.0
    np.testing.assert_allclose(both.com, 0)
    np.testing.assert_allclose(both.inertia, np.diag([0, 1.0, 1.0]))  # 2 * 2 kg * 0.5^2
    # A body with its own inertia, offset along z: I_xx and I_yy grow by m d^2 about the combined COM.
    c = bodies.RigidBody(1.0, (0, 0, 1.0), np.eye(3))
    d = bodies.RigidBody(3.0, (0, 0, 0), 2 * np.eye(3))
    cd = bodies.combine([c, d])
    np.testing.assert_allclose(cd.com, [0, 0, 0.25])
    np.testing.assert_allclose(cd.inertia, np.diag([3 + 0.75, 3 + 0.75, 3.0]))  # 1 * 0.75^2 + 3 * 0.25^2


# ---- the three verification cases --------------------------------------------------------------
def test_static_load_is_spread_equally_over_symmetric_legs():
    result = dyn.leg_forces(P, P.neutral)
    u = P.inverse(P.neutral).directions
    np.testing.assert_allclose(result.forces * u[:, 2], M * G / 6, rtol=1e-12)
    np.testing.assert_allclose(result.forces, result.forces[0], rtol=1e-12)
    assert result.forces[0] == pytest.approx(1436.489, abs=1e-3) and not result.singular
    np.testing.assert_allclose(result.force, [0, 0, M * G], atol=1e-9)
    np.testing.assert_allclose(result.moment, 0, atol=1e-9)
    assert not result.over_limit.any()
    # Anywhere at rest the legs carry exactly the weight.
    pose = at(roll=0.1, pitch=-0.15, yaw=0.2, heave=0.3, surge=0.05, sway=-0.04)
    force, moment = reconstruct(P, pose, dyn.leg_forces(P, pose).forces)
    np.testing.assert_allclose(force, [0, 0, M * G], atol=1e-8)
    expected = np.cross(kin.rotation_matrices(0.1, -0.15, 0.2) @ BODY.com, [0, 0, M * G])
    np.testing.assert_allclose(moment, expected, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("a", [-4.9, -1.0, 2.5, 6.86])
@pytest.mark.parametrize("pose", [P.neutral, at(roll=0.12, pitch=-0.08, yaw=0.1, surge=0.03)])
def test_pure_heave_acceleration_scales_the_static_forces(a, pose):
    static = dyn.leg_forces(P, pose).forces
    moving = dyn.leg_forces(P, pose, vector(heave=0.25), vector(heave=a)).forces
    np.testing.assert_allclose(moving, static * (G + a) / G, rtol=1e-12)


def test_constant_yaw_rate_with_the_com_on_the_axis_changes_nothing():
    static = dyn.leg_forces(P, P.neutral).forces
    spinning = dyn.leg_forces(P, P.neutral, vector(yaw=0.7)).forces
    np.testing.assert_allclose(spinning, static, rtol=1e-12)


def test_constant_yaw_rate_with_the_com_off_the_axis_is_centripetal():
    rate, offset = 0.6, np.array([0.2, -0.1, 0.5])
    body = bodies.RigidBody(300.0, offset, np.diag([40.0, 50.0, 60.0]))
    result = dyn.leg_forces(P, P.neutral, vector(yaw=rate), mass=body)
    force, moment = reconstruct(P, P.neutral, result.forces)
    # The legs pull the COM toward the axis: m (-rate^2 r_horizontal), plus the weight.
    expected = 300.0 * np.array([-(rate**2) * offset[0], -(rate**2) * offset[1], G])
    np.testing.assert_allclose(force, expected, rtol=1e-12)
    np.testing.assert_allclose(result.force, expected, rtol=1e-12)
    np.testing.assert_allclose(moment, result.moment, rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("alpha", [-6.98, 2.0, 5.0])
def test_yaw_acceleration_needs_a_torque_of_izz_alpha(alpha):
    result = dyn.leg_forces(P, P.neutral, vector(yaw=0.3), vector(yaw=alpha))
    force, moment = reconstruct(P, P.neutral, result.forces)
    assert moment[2] == pytest.approx(BODY.inertia[2, 2] * alpha, rel=1e-12)
    np.testing.assert_allclose(moment[:2], 0, atol=1e-9)
    np.testing.assert_allclose(force, [0, 0, M * G], rtol=1e-12, atol=1e-9)
    # The torque comes from the legs' tangential components: alternate legs push and pull.
    static = dyn.leg_forces(P, P.neutral).forces
    delta = result.forces - static
    assert np.all(np.sign(delta[::2]) == -np.sign(delta[1::2]))


# ---- properties --------------------------------------------------------------------------------
def spd(values):
    """A symmetric positive definite, physically valid inertia from 3 values and a rotation."""
    moments = 5 + np.abs(values[:3]) * 50
    moments[2] = min(moments[2], moments[0] + moments[1])
    q = kin.rotation_matrices(*values[3:6])
    return q @ np.diag(moments) @ q.T


unit = st.floats(-1, 1, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(
    arrays(np.float64, 6, elements=unit),
    arrays(np.float64, 6, elements=unit),
    arrays(np.float64, 6, elements=unit),
    arrays(np.float64, 9, elements=unit),
    st.floats(20, 2000),
)
def test_forces_reproduce_the_required_wrench(u, ud, udd, shape, mass):
    pose = P.neutral + u * (P.dof_max - P.dof_min) / 2
    assume(P.is_legal(pose))
    rates, accels = ud * P.velocity_max, udd * P.acceleration_max
    body = bodies.RigidBody(mass, shape[6:9] * 0.5, spd(shape))
    result = dyn.leg_forces(P, pose, rates, accels, mass=body)
    assert not result.singular
    force, moment = reconstruct(P, pose, result.forces)
    scale = np.linalg.norm(result.force) + np.linalg.norm(result.moment) / P.characteristic_length
    assert np.abs(force - result.force).max() <= 1e-9 * scale
    assert np.abs(moment - result.moment).max() <= 1e-9 * scale * P.characteristic_length
    # The wrench itself, from an independent (n, 3, 3) implementation on nvmp.core.kinematics.
    q = kin.rotation_matrices(*pose[:3])
    w, alpha = kin._angular(pose, rates, accels)
    rho = q @ body.com
    a_o = np.array([accels[SURGE], accels[SWAY], accels[HEAVE]])
    a_c = a_o + np.cross(alpha, rho) + np.cross(w, np.cross(w, rho))
    f_expected = mass * (a_c + [0, 0, G])
    inertia = q @ body.inertia @ q.T
    m_expected = inertia @ alpha + np.cross(w, inertia @ w) + np.cross(rho, f_expected)
    np.testing.assert_allclose(result.force, f_expected, rtol=1e-12, atol=1e-9 * scale)
    np.testing.assert_allclose(result.moment, m_expected, rtol=1e-12, atol=1e-9 * scale)
    # And the same through the batch path (a chunk of many poses) as alone.
    batch = dyn.leg_forces(P, np.tile(pose, (5, 1)), rates, accels, mass=body).forces
    np.testing.assert_allclose(batch, np.tile(result.forces, (5, 1)), rtol=1e-12, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, 3, elements=unit), arrays(np.float64, 3, elements=unit), arrays(np.float64, 3, elements=unit))
def test_angular_acceleration_matches_finite_differences(theta, rate, accel):
    theta, rate, accel = theta * 0.4, rate * 0.8, accel * 8
    h = 1e-5

    def pose_at(t):
        q = np.zeros(6)
        q[:3] = theta + rate * t + 0.5 * accel * t * t
        r = np.zeros(6)
        r[:3] = rate + accel * t
        a = np.zeros(6)
        a[:3] = accel
        return q, r, a

    m0 = dyn.platform_motion(P, *pose_at(0.0))
    plus, minus = dyn.platform_motion(P, *pose_at(h)), dyn.platform_motion(P, *pose_at(-h))
    fd_alpha = (plus.angular_velocity - minus.angular_velocity) / (2 * h)
    np.testing.assert_allclose(m0.angular_acceleration, fd_alpha, atol=1e-6)
    # omega^ = Q_dot Q^T, from finite differences of the rotation matrix.
    w_hat = (plus.rotation - minus.rotation) / (2 * h) @ m0.rotation.T
    np.testing.assert_allclose(w_hat, -w_hat.T, atol=1e-7)
    np.testing.assert_allclose([w_hat[2, 1], w_hat[0, 2], w_hat[1, 0]], m0.angular_velocity, atol=1e-7)
    # Same as nvmp.core.kinematics (whose E_dot formula this is).
    w, alpha = kin._angular(*pose_at(0.0))
    np.testing.assert_allclose(m0.angular_velocity, w, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(m0.angular_acceleration, alpha, rtol=1e-13, atol=1e-14)


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, 6, elements=unit))
def test_head_specific_force_at_rest_is_one_g_up(u):
    pose = P.neutral + u * (P.dof_max - P.dof_min) / 2
    head = dyn.rider_head(P, pose)
    assert tuple(head.specific_force) == (0.0, 0.0, G)
    assert tuple(head.acceleration) == (0.0, 0.0, 0.0)
    q = kin.rotation_matrices(*pose[:3])
    np.testing.assert_allclose(head.specific_force_rider, q.T @ [0, 0, G], atol=1e-12)
    assert np.linalg.norm(head.specific_force_g) == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(head.position, kin.positions(P, pose) + q @ P.dynamics.head, atol=1e-12)


def test_head_feels_heave_and_rotation():
    heave = dyn.rider_head(P, P.neutral, vector(heave=0.2), vector(heave=3.0))
    np.testing.assert_allclose(heave.specific_force, [0, 0, G + 3.0])
    np.testing.assert_allclose(heave.specific_force_g, [0, 0, (G + 3.0) / G])
    # Roll acceleration about the platform origin: the head 1.1 m above it is thrown sideways.
    roll = dyn.rider_head(P, P.neutral, vector(roll=0.5), vector(roll=4.0))
    np.testing.assert_allclose(roll.acceleration, [0, -4.0 * 1.1, -(0.5**2) * 1.1], atol=1e-12)
    np.testing.assert_allclose(roll.angular_velocity_rider, [0.5, 0, 0])
    # Rolled (+roll lowers the right side): the seat pushes the rider up and to the left (+y).
    tilted = dyn.rider_head(P, at(roll=0.2))
    np.testing.assert_allclose(tilted.specific_force_g, [0, math.sin(0.2), math.cos(0.2)], atol=1e-12)


# ---- batches, overrides, singular poses ----------------------------------------------------------
def test_shapes_and_overrides():
    poses = np.tile(P.neutral, (2, 3, 1))
    result = dyn.leg_forces(P, poses, np.zeros(6), np.zeros((2, 3, 6)))
    assert result.forces.shape == (2, 3, 6) and result.force.shape == (2, 3, 3) and result.singular.shape == (2, 3)
    assert dyn.leg_forces(P, P.neutral).forces.shape == (6,)
    assert dyn.rider_head(P, poses).specific_force.shape == (2, 3, 3)
    assert dyn.leg_forces(P, np.zeros((0, 6))).forces.shape == (0, 6)
    force, moment = dyn.required_wrench(P, poses)
    assert force.shape == moment.shape == (2, 3, 3)
    # A Dynamics override brings its own limits, gravity and head.
    light = bodies.Dynamics(force_min=-500.0, force_max=1000.0, gravity=0.0, head=(0.0, 0.0, 0.0))
    result = dyn.leg_forces(P, P.neutral, mass=light)
    np.testing.assert_allclose(result.forces, 0, atol=1e-9)
    heavy = dyn.leg_forces(P, P.neutral, mass=bodies.Dynamics(force_min=-500.0, force_max=1000.0))
    assert heavy.over_limit.all() and (heavy.force_min, heavy.force_max) == (-500.0, 1000.0)
    assert not dyn.rider_head(P, P.neutral, mass=light).specific_force.any()


def test_singular_poses_give_nan_and_a_flag_not_an_exception():
    fields = {f: getattr(P, f) for f, spec in Platform.__dataclass_fields__.items() if spec.init}
    # All six legs vertical: nothing resists a sideways force or a yaw torque.
    vertical = Platform(**{**fields, "platform_joints": P.base_joints, "home_height": 0.65, "park": P.neutral})
    result = dyn.leg_forces(vertical, np.tile(vertical.neutral, (3, 1)))
    assert result.singular.all() and np.isnan(result.forces).all() and not result.over_limit.any()
    # A NaN pose in a batch: flagged, the others computed.
    poses = np.tile(P.neutral, (4, 1))
    poses[2, ROLL] = np.nan
    result = dyn.leg_forces(P, poses)
    assert result.singular.tolist() == [False, False, True, False]
    assert np.isnan(result.forces[2]).all() and np.isfinite(result.forces[[0, 1, 3]]).all()


def test_far_poses_fall_back_to_pivoting_and_stay_exact(monkeypatch):
    # Poses far from neutral (well outside the legs) make the preconditioned pivots weak.
    poses = P.neutral + np.array([[0.9, 0.0, 1.4, 0.3, 0.5, -0.5], [0.0, 1.2, -1.5, -0.2, 0.0, 0.6]])
    result = dyn.leg_forces(P, poses, np.ones(6), -np.ones(6))
    force, moment = reconstruct(P, poses, result.forces)
    np.testing.assert_allclose(force, result.force, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(moment, result.moment, rtol=1e-9, atol=1e-6)
    # The elimination without pivoting and LAPACK's pivoting solve agree where both apply.
    rng = np.random.default_rng(7)
    poses = P.neutral + rng.uniform(-0.5, 0.5, (200, 6)) * (P.dof_max - P.dof_min) / 2
    rates, accels = rng.normal(size=(200, 6)), rng.normal(size=(200, 6))
    fast = dyn.leg_forces(P, poses, rates, accels)
    monkeypatch.setattr(dyn, "_PIVOT_FLOOR", np.inf)  # every pose takes the fallback
    slow = dyn.leg_forces(P, poses, rates, accels)
    assert not slow.singular.any() and not fast.singular.any()
    np.testing.assert_allclose(fast.forces, slow.forces, rtol=1e-10, atol=1e-8)


# ---- rates along a sampled motion --------------------------------------------------------------
def test_sampled_rates_are_exact_for_a_parabola_and_centred():
    t = np.arange(7) / 60
    dofs = np.tile(P.neutral, (7, 1))
    dofs[:, SURGE] = 0.1 + 0.3 * t + 2.0 * t * t
    dofs[:, YAW] = -0.2 * t * t
    rates, accels = dyn.sampled_rates(dofs, 60.0)
    np.testing.assert_allclose(rates[:, SURGE], 0.3 + 4.0 * t, atol=1e-12)
    np.testing.assert_allclose(accels[:, SURGE], 4.0, atol=1e-9)
    np.testing.assert_allclose(accels[:, YAW], -0.4, atol=1e-9)
    np.testing.assert_allclose(rates[:, HEAVE], 0)
    # The acceleration of frame k is the backward difference of frame k + 1 (analysis' convention).
    _, backward = dyn.backward_differences(dofs.T, 60.0)
    np.testing.assert_array_equal(accels[1:-1], backward.T)
    still = dyn.sampled_rates(np.tile(P.neutral, (1, 1)))
    assert not still[0].any() and not still[1].any()
    two = dyn.sampled_rates(np.array([P.neutral, P.neutral + vector(surge=0.01)]), 60.0)
    np.testing.assert_allclose(two[0][:, SURGE], 0.6)
    assert not two[1].any()
    with pytest.raises(ValueError, match="frames, 6"):
        dyn.sampled_rates(np.zeros((2, 3, 6)))


def test_pitch_acceleration_through_a_whole_sampled_motion():
    """A pitch sinusoid sampled at 600 Hz: forces from sampled rates agree with analytic rates."""
    t = np.arange(600) / 600
    dofs = np.tile(P.neutral, (600, 1))
    dofs[:, PITCH] = 0.2 * np.sin(2 * np.pi * t)
    rates, accels = dyn.sampled_rates(dofs, 600.0)
    exact_rates = np.zeros_like(dofs)
    exact_rates[:, PITCH] = 0.2 * 2 * np.pi * np.cos(2 * np.pi * t)
    exact_accels = np.zeros_like(dofs)
    exact_accels[:, PITCH] = -0.2 * (2 * np.pi) ** 2 * np.sin(2 * np.pi * t)
    sampled = dyn.leg_forces(P, dofs[1:-1], rates[1:-1], accels[1:-1]).forces
    exact = dyn.leg_forces(P, dofs[1:-1], exact_rates[1:-1], exact_accels[1:-1]).forces
    np.testing.assert_allclose(sampled, exact, atol=1e-4 * np.abs(exact).max())


@settings(max_examples=100, deadline=None)
@given(
    st.integers(1, 8).flatmap(
        lambda n: st.tuples(
            st.lists(st.floats(-0.3, 0.3), min_size=6 * n, max_size=6 * n),
            st.lists(st.floats(-1.0, 1.0), min_size=6 * n, max_size=6 * n),
            st.lists(st.floats(-10.0, 10.0), min_size=6 * n, max_size=6 * n),
        )
    )
)
def test_the_live_loops_frame_dynamics_equals_the_general_path(platform, arrays):
    from nvmp.core.dynamics import frame_dynamics, platform_motion, solve_dynamics

    p = platform
    x, v, a = (np.array(values).reshape(-1, 6) for values in arrays)
    x = x * [1, 1, 1, 0.4, 0.6, 0.6] + p.neutral  # near neutral: mostly legal, some beyond the legs
    fast = frame_dynamics(p, p.inverse(x), kin.positions(p, x), x, v, a)
    legs, head = solve_dynamics(p, x, v, a)
    motion = platform_motion(p, x, v, a)
    np.testing.assert_allclose(fast.forces, legs.forces, rtol=1e-9, atol=1e-6)
    np.testing.assert_array_equal(fast.over_limit, legs.over_limit.any(axis=1))
    np.testing.assert_allclose(fast.head_specific_force_rider, head.specific_force_rider, atol=1e-9)
    np.testing.assert_allclose(fast.angular_acceleration, motion.angular_acceleration, atol=1e-9)
    np.testing.assert_allclose(fast.acceleration, motion.acceleration, atol=1e-12)
    np.testing.assert_allclose(fast.velocity, motion.velocity, atol=1e-12)
    np.testing.assert_allclose(fast.angular_velocity, motion.angular_velocity, atol=1e-12)
