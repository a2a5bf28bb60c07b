"""The motion limiter, the quaternion helpers, the scene transforms and the demo motion."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nvmp import default_platform
from nvmp.core.demo_motion import demo_pose
from nvmp.core.kinematics import positions, rotation_matrices
from nvmp.core.motion import limit_step
from nvmp.core.rotations import euler_to_wxyz, matrix_to_wxyz, wxyz_to_matrix, wxyz_z_to
from nvmp.core.scene_pose import leg_scales, scene_pose

P = default_platform()
DT = 1 / 60

angles = arrays(np.float64, 3, elements=st.floats(-np.pi, np.pi))
unit_vectors = arrays(np.float64, 3, elements=st.floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 1e-3)


@given(angles)
def test_matrix_quaternion_round_trip(a):
    q = rotation_matrices(*a)
    wxyz = matrix_to_wxyz(q)
    assert wxyz[0] >= 0 and np.linalg.norm(wxyz) == pytest.approx(1)
    np.testing.assert_allclose(wxyz_to_matrix(wxyz), q, atol=1e-12)


@given(angles)
def test_euler_to_wxyz_matches_the_rotation_matrix(a):
    np.testing.assert_allclose(wxyz_to_matrix(euler_to_wxyz(*a)), rotation_matrices(*a), atol=1e-12)


def test_matrix_to_wxyz_near_half_turns():
    for axis in np.eye(3):
        half_turn = 2 * np.outer(axis, axis) - np.eye(3)  # 180 degrees about the axis
        wxyz = matrix_to_wxyz(half_turn)
        np.testing.assert_allclose(np.abs(wxyz[1:]), axis, atol=1e-12)


@given(unit_vectors)
def test_wxyz_z_to_takes_z_onto_the_direction(v):
    u = v / np.linalg.norm(v)
    r = wxyz_to_matrix(wxyz_z_to(u))
    # 1e-8: next to u = -Z, 1 + z rounds to 0 and the quaternion keeps only ~1e-8 of the direction.
    np.testing.assert_allclose(r @ [0, 0, 1], u, atol=1e-8)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-9)


def test_wxyz_z_to_straight_down_is_defined():
    r = wxyz_to_matrix(wxyz_z_to(np.array([0.0, 0.0, -1.0])))
    np.testing.assert_allclose(r @ [0, 0, 1], [0, 0, -1], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    arrays(np.float64, 6, elements=st.floats(-1, 1)),
    arrays(np.float64, 6, elements=st.floats(-1, 1)),
    st.floats(0.2, 1.0),
)
def test_limiter_respects_limits_and_arrives(start_u, target_u, speed):
    half = (P.dof_max - P.dof_min) / 2
    centre = (P.dof_max + P.dof_min) / 2
    pose, target = centre + start_u * half, centre + target_u * half
    velocity = np.zeros(6)
    poses = [pose]
    for _ in range(900):
        pose, velocity = limit_step(P, pose, velocity, target, DT, speed)
        poses.append(pose)
    poses = np.array(poses)
    v = np.diff(poses, axis=0) / DT
    a = np.diff(np.vstack([np.zeros(6), v]), axis=0) / DT
    assert np.all(v <= P.velocity_max * speed + 1e-9) and np.all(v >= P.velocity_min * speed - 1e-9)
    assert np.all(a <= P.acceleration_max + 1e-6) and np.all(a >= P.acceleration_min - 1e-6)
    np.testing.assert_array_equal(poses[-1], target)  # arrived exactly, then stays
    overshoot = np.max((poses - target) * np.sign(target - poses[0]), axis=0)
    assert np.all(overshoot <= 1e-4)


def test_scene_pose_places_cylinders_at_base_and_pistons_at_top():
    poses = np.array([P.neutral, [0.1, -0.05, 0.2, 0.3, 0.05, -0.03]])
    ik = P.inverse(poses)
    t = scene_pose(ik, poses, positions(P, poses))
    np.testing.assert_allclose(t.leg_positions[:, :6], np.broadcast_to(P.base_joints, (2, 6, 3)))
    np.testing.assert_allclose(t.leg_positions[:, 6:], ik.platform_joints)
    z_cyl = wxyz_to_matrix(t.leg_wxyzs[:, :6])[..., :, 2]
    z_pis = wxyz_to_matrix(t.leg_wxyzs[:, 6:])[..., :, 2]
    np.testing.assert_allclose(z_cyl, ik.directions, atol=1e-12)
    np.testing.assert_allclose(z_pis, -ik.directions, atol=1e-12)
    np.testing.assert_allclose(wxyz_to_matrix(t.frame_wxyz), ik.rotations, atol=1e-12)
    scales = leg_scales(0.7, 0.045, 0.37, 0.025)
    assert scales.shape == (12, 3) and scales[0, 2] == 0.7 and scales[6, 0] == 0.025


def test_demo_motion_stays_within_software_limits_and_moves():
    t = np.arange(0, 120, 1 / 60)
    poses = demo_pose(P, t)
    assert poses.shape == (len(t), 6)
    assert np.all(poses >= P.dof_min) and np.all(poses <= P.dof_max)
    assert np.all(np.ptp(poses, axis=0) > 0.3 * (P.dof_max - P.dof_min))
    v = np.diff(poses, axis=0) * 60
    assert np.all(np.abs(v) <= P.velocity_max)  # the demo itself is within the velocity limits
    legal = P.is_legal(poses)
    assert 0.02 < 1 - legal.mean() < 0.6  # sometimes beyond the legs: scaling has work to do
    assert not np.allclose(demo_pose(P, 5.0, phase=37.0), demo_pose(P, 5.0))
