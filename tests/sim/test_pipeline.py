"""The tick's batched stages (nvmp/sim/pipeline.py), each alone and together: pure functions of
(N, 6) arrays, so N platforms at once give what each gives alone."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nvmp import default_platform
from nvmp.core.dofs import HEAVE, ROLL, SURGE
from nvmp.core.scaling import scale
from nvmp.sim.park import RETURN_SPEED
from nvmp.sim.pipeline import (
    Gathered,
    clamp_outside_pure_heave,
    guard_targets,
    run_frame,
    scale_poses,
    solve_legs,
)
from nvmp.sim.telemetry import rest_row

P = default_platform()
DT = 1 / 60


def gathered(targets, poses=None, speed=1.0, bypass=None, scaling="heuristic"):
    targets = np.atleast_2d(np.asarray(targets, dtype=float))
    n = len(targets)
    poses = np.tile(P.neutral, (n, 1)) if poses is None else np.atleast_2d(poses)
    return Gathered(
        pose=poses.copy(),
        velocity=np.zeros((n, 6)),
        target=targets,
        speed=np.full((n, 1), speed),
        bypass=np.zeros(n, bool) if bypass is None else np.asarray(bypass),
        scaling=[scaling] * n,
        previous=np.array([rest_row(P, pose) for pose in poses]),
        dof_rates=np.zeros((n, 6)),
    )


def test_the_guard_holds_exactly_the_rows_whose_target_or_speed_is_not_finite():
    pose = np.tile(P.neutral, (5, 1)) + 0.01
    target = np.tile(P.neutral, (5, 1))
    target[1, ROLL] = np.nan
    target[2, SURGE] = -np.inf
    speed = np.array([[1.0], [1.0], [1.0], [np.nan], [0.0]])
    out, out_speed, broken = guard_targets(target, speed, pose)
    assert broken.tolist() == [False, True, True, True, True]
    assert np.array_equal(out[0], target[0]) and np.array_equal(out[1:], pose[1:])
    assert out_speed[:, 0].tolist() == [1.0] + [RETURN_SPEED] * 4
    assert np.isnan(target[1, ROLL])  # the caller's arrays are not changed


def test_the_clamp_spares_only_the_pure_heave_stretch():
    below = P.neutral.copy()
    below[HEAVE] = 0.0  # the settled pose, below the heave software minimum
    out = clamp_outside_pure_heave(P, np.array([below, below]), np.array([True, False]))
    assert out[0, HEAVE] == 0.0 and out[1, HEAVE] == P.dof_min[HEAVE]


def test_scaling_runs_each_platform_by_its_own_method_and_reports_what_it_did():
    wide = P.neutral.copy()
    wide[ROLL], wide[SURGE] = P.dof_max[ROLL], P.dof_max[SURGE]  # legs out of range together
    assert not P.is_legal(wide)
    poses = np.array([wide, wide, wide, P.neutral])
    shown, report = scale_poses(P, poses, ["heuristic", "exact", None, "heuristic"], np.zeros(4, bool))
    assert np.allclose(shown[0], scale(P, wide, method="heuristic").dofs)
    assert np.allclose(shown[1], scale(P, wide, method="exact").dofs)
    assert np.array_equal(shown[2], wide) and np.array_equal(shown[3], P.neutral)
    assert report.cycles[0] > 0 and report.factor[1] < 1.0 and report.cycles[2:] == [0, 0]
    assert P.is_legal(shown[:2]).all()
    legs = solve_legs(P, poses, shown)
    assert legs.out_of_range[:3].any(axis=1).all() and not legs.out_of_range[3].any()
    assert np.allclose(legs.ik.lengths, P.leg_lengths(shown))


def test_a_frame_moves_toward_the_target_within_the_limits_and_clamps_what_is_beyond_them():
    far = P.neutral.copy()
    far[SURGE] = 10.0  # beyond the software range: clamped before the limiter
    g = gathered(far)
    frame = run_frame(P, DT, g)
    step = frame.new_pose[0] - P.neutral
    assert 0 < step[SURGE] <= P.acceleration_max[SURGE] * DT * DT + 1e-12
    for _ in range(600):
        g = gathered(far, frame.new_pose)
        g.velocity = frame.new_velocity
        frame = run_frame(P, DT, g)
    assert frame.new_pose[0, SURGE] == pytest.approx(P.dof_max[SURGE])
    assert not frame.broken.any() and not frame.new_velocity.any()  # arrived, at rest


POSES = st.lists(
    st.tuples(*[st.floats(lo, hi) for lo, hi in zip(P.dof_min, P.dof_max, strict=True)]), min_size=1, max_size=6
)


@settings(max_examples=40, deadline=None)
@given(POSES, st.lists(st.sampled_from(["heuristic", "exact", None]), min_size=6, max_size=6))
def test_n_platforms_in_one_frame_give_what_each_gives_alone(targets, methods):
    g = gathered(targets)
    g.scaling = methods[: len(targets)]
    together = run_frame(P, DT, g)
    for i in range(len(targets)):
        alone = run_frame(P, DT, g.take([i]))
        assert np.allclose(alone.shown[0], together.shown[i], rtol=0, atol=1e-12)
        assert np.allclose(alone.rows[0], together.rows[i], rtol=0, atol=1e-9)
        assert alone.scaled.cycles[0] == together.scaled.cycles[i]


def test_a_target_stage_slots_in_before_the_guard_and_the_clamp():
    """The motion-cueing slot: whatever a stage gives still passes the guard and the clamp."""

    def push_surge(platform, dt, targets, g):
        out = targets.copy()
        out[:, SURGE] += 5.0  # far beyond the range
        out[1] = np.nan  # and broken for the second platform
        return out

    g = gathered([P.neutral, P.neutral])
    plain = run_frame(P, DT, g)
    cued = run_frame(P, DT, g, [push_surge])
    assert plain.new_pose[0, SURGE] == 0.0 and cued.new_pose[0, SURGE] > 0.0
    assert cued.broken.tolist() == [False, True] and np.array_equal(cued.new_pose[1], P.neutral)
    assert np.isfinite(cued.rows).all()


def test_a_non_finite_pose_raises_instead_of_reaching_a_tab():
    g = gathered(P.neutral)
    g.velocity[0, ROLL] = np.nan  # a broken motion state (the guard checks targets, not state)
    with pytest.raises(FloatingPointError):
        run_frame(P, DT, g)
