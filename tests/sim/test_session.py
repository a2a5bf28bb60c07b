"""Session logic of the simulator, without a browser: inputs, limits, scaling, colour state."""

import numpy as np
import pytest

from nvmp import default_platform
from nvmp.core.dofs import HEAVE, PITCH, ROLL, SURGE
from nvmp.sim.session import DEFAULT_STEP_M, DEFAULT_STEP_RAD, Phase, Session
from nvmp.sim.simulation import Simulation
from nvmp.sim.sources import KeyboardSource, NetworkSource

P = default_platform()
DT = 1 / 60


def settle(sim, frames=600):
    reports = []
    for _ in range(frames):
        reports.append(sim.step().reports)
    return reports


def sim_with(n=1):
    sim = Simulation(P)
    sessions = [sim.add() for _ in range(n)]
    return sim, sessions


def test_new_session_rises_from_park_to_neutral_within_limits():
    sim, (s,) = sim_with()
    reports = settle(sim, 300)
    heave = np.array([r[0].dofs[HEAVE] for r in reports])
    assert heave[0] == pytest.approx(0.0, abs=0.01) and heave[-1] == pytest.approx(0.2286, abs=1e-9)
    v = np.diff(np.r_[0.0, heave]) / DT
    assert np.abs(v).max() <= 0.5 * P.velocity_max[HEAVE] + 1e-9  # returns move at half speed
    a = np.diff(v) / DT
    assert a.max() <= P.acceleration_max[HEAVE] + 1e-6 and a.min() >= P.acceleration_min[HEAVE] - 1e-6
    assert not reports[-1][0].moved


def test_hotkeys_step_each_dof_and_shift_steps_back():
    sim, (s,) = sim_with()
    settle(sim, 200)
    s.press(PITCH, +1)
    settle(sim, 120)
    assert s.last.dofs[PITCH] == pytest.approx(DEFAULT_STEP_RAD)
    s.press(SURGE, -1)
    s.press(SURGE, -1)
    settle(sim, 120)
    assert s.last.dofs[SURGE] == pytest.approx(-2 * DEFAULT_STEP_M)
    s.settings.step_m = 0.01
    s.press(HEAVE, +1)
    settle(sim, 60)
    assert s.last.dofs[HEAVE] == pytest.approx(0.2386)


def test_targets_are_clamped_to_the_software_limits():
    sim, (s,) = sim_with()
    for _ in range(20):
        s.press(ROLL, +1)
    assert s.target[ROLL] == pytest.approx(P.dof_max[ROLL])
    s.set_dof(ROLL, float("nan"))  # ignored
    assert s.target[ROLL] == pytest.approx(P.dof_max[ROLL])


def test_every_move_respects_velocity_and_acceleration_limits():
    sim, (s,) = sim_with()
    settle(sim, 200)
    s.set_dof(ROLL, 0.3)
    s.set_dof(SURGE, -0.2)
    poses = np.array([r[0].commanded for r in settle(sim, 240)])
    v = np.diff(poses, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    assert np.all(v <= P.velocity_max + 1e-9) and np.all(v >= P.velocity_min - 1e-9)
    assert np.all(a <= P.acceleration_max + 1e-6) and np.all(a >= P.acceleration_min - 1e-6)
    assert poses[-1][ROLL] == pytest.approx(0.3) and poses[-1][SURGE] == pytest.approx(-0.2)


def test_park_and_neutral_move_smoothly():
    sim, (s,) = sim_with()
    settle(sim, 200)
    s.park()
    poses = np.array([r[0].dofs for r in settle(sim, 240)])
    assert np.abs(np.diff(poses[:, HEAVE])).max() <= 0.3 * DT + 1e-12
    np.testing.assert_allclose(poses[-1], P.park, atol=1e-9)
    s.proceed_to_neutral()
    settle(sim, 240)
    np.testing.assert_allclose(s.last.dofs, P.neutral, atol=1e-9)


def test_scaling_on_keeps_legs_legal_and_warns():
    sim, (s,) = sim_with()
    settle(sim, 200)
    s.set_dof(SURGE, 0.25)  # beyond the 0.198 m pure reach
    settle(sim, 120)
    r = s.last
    assert r.violated and r.danger and r.cycles == 7 and r.dml == pytest.approx(0.07)
    assert P.is_legal(r.dofs) and r.dofs[SURGE] < 0.2
    assert list(r.out_of_range) == [False, False, True, True, False, False]  # legs C and D


def test_scaling_off_shows_the_illegal_pose_and_colour_coding_can_be_off():
    sim, (s,) = sim_with()
    s.set_scaling(False)
    settle(sim, 200)
    s.set_dof(SURGE, 0.25)
    settle(sim, 120)
    r = s.last
    assert r.dofs[SURGE] == pytest.approx(0.25) and not P.is_legal(r.dofs)
    assert r.danger and r.out_of_range[2] and r.lengths[2] > P.leg_max
    s.settings.color_coding = False
    settle(sim, 1)
    assert not s.last.danger


def test_exact_method_keeps_more_motion():
    sim, (a, b) = sim_with(2)
    b.set_scaling(True, "exact")
    settle(sim, 200)
    for s in (a, b):
        s.set_dof(SURGE, 0.25)
    settle(sim, 120)
    assert b.last.dofs[SURGE] > a.last.dofs[SURGE] and P.is_legal(b.last.dofs)
    with pytest.raises(ValueError):
        b.set_scaling(True, "magic")


def test_sessions_are_independent():
    sim, sessions = sim_with(3)
    settle(sim, 200)
    sessions[1].press(PITCH, +1)
    settle(sim, 120)
    assert sessions[1].last.dofs[PITCH] == pytest.approx(DEFAULT_STEP_RAD)
    assert sessions[0].last.dofs[PITCH] == 0 and sessions[2].last.dofs[PITCH] == 0
    sim.remove(sessions[0].id)
    assert len(sim.step().sessions) == 2


def test_switching_machine_state_never_jumps():
    sim, (s,) = sim_with()
    settle(sim, 200)
    s.set_machine_state("demo")
    poses = [r[0].commanded for r in settle(sim, 600)]
    s.set_machine_state("keyboard")  # holds where it is
    poses += [r[0].commanded for r in settle(sim, 60)]
    steps = np.abs(np.diff(np.array(poses), axis=0))
    assert np.all(steps <= np.maximum(np.abs(P.velocity_min), P.velocity_max) * DT + 1e-9)
    assert np.ptp(np.array(poses[:600]), axis=0).max() > 0.02  # the demo did move
    with pytest.raises(ValueError):
        s.set_machine_state("teleport")


def test_a_keypress_during_demo_takes_over_from_the_current_pose():
    sim, (s,) = sim_with()
    s.set_machine_state("demo")
    settle(sim, 300)
    before = s.pose.copy()
    s.press(ROLL, +1)
    assert s.machine_state == "keyboard"
    assert s.target[ROLL] == pytest.approx(min(before[ROLL] + DEFAULT_STEP_RAD, P.dof_max[ROLL]))


def test_one_vectorised_step_equals_stepping_sessions_alone():
    sim, sessions = sim_with(4)
    alone = []
    for k, s in enumerate(sessions):
        s.set_dof(ROLL, 0.1 * k - 0.15)
        solo = Simulation(P)
        twin = solo.add(Session(P))
        twin.set_dof(ROLL, 0.1 * k - 0.15)
        alone.append((solo, twin))
    settle(sim, 90)
    for s, (solo, twin) in zip(sessions, alone, strict=True):
        settle(solo, 90)
        np.testing.assert_allclose(s.last.dofs, twin.last.dofs, atol=1e-12)


def test_park_goes_via_neutral_then_settles_by_pure_heave_and_rises_on_input():
    sim, (s,) = sim_with()
    settle(sim, 200)
    s.set_dof(ROLL, 0.2)
    settle(sim, 120)
    s.park()
    poses = np.array([r[0].dofs for r in settle(sim, 400)])
    below_range = poses[:, HEAVE] < P.dof_min[HEAVE]
    assert below_range.any() and s.phase is Phase.PARKED
    # below the heave software range the pose is pure heave: nothing else moves there
    np.testing.assert_allclose(np.delete(poses[below_range], HEAVE, axis=1), 0.0, atol=1e-12)
    assert P.is_legal(poses).all()
    np.testing.assert_allclose(poses[-1], P.park, atol=1e-12)
    s.press(SURGE, +1)  # a key while parked: rise to neutral first, then the step
    assert s.phase is Phase.RISING
    poses = np.array([r[0].dofs for r in settle(sim, 300)])
    risen = poses[:, HEAVE] < P.neutral[HEAVE] - 1e-9
    np.testing.assert_allclose(poses[risen][:, SURGE], 0.0, atol=1e-12)
    assert s.phase is Phase.NORMAL and s.last.dofs[SURGE] == pytest.approx(DEFAULT_STEP_M)


def test_choosing_the_current_machine_state_again_keeps_the_target():
    sim, (s,) = sim_with()
    settle(sim, 200)
    s.press(HEAVE, +1)
    s.set_machine_state("keyboard")  # e.g. the dropdown echoing its value
    assert s.target[HEAVE] == pytest.approx(0.2786)


def _within_limits(poses, slack=1e-3):
    v = np.diff(np.asarray(poses), axis=0) / DT
    a = np.diff(v, axis=0) / DT
    assert np.all(v <= P.velocity_max + 1e-6) and np.all(v >= P.velocity_min - 1e-6)
    assert np.all(a <= P.acceleration_max + slack) and np.all(a >= P.acceleration_min - slack)


def test_a_ride_beyond_the_software_limits_brakes_into_the_limit_not_against_it():
    from nvmp.sim.playback import Playback

    sim, (s,) = sim_with()
    settle(sim, 400)
    t = np.arange(0, 4, DT)
    frames = np.tile(P.neutral, (len(t), 1))
    frames[:, ROLL] = 0.6 * np.sin(2 * np.pi * 0.25 * t)  # beyond the 0.3665 rad roll limit
    s.settings.scaling = False
    s.load_ride(Playback(frames, 60.0), play=True)
    poses = []
    for r in settle(sim, 240):
        poses.append(r[0].commanded)
        assert s.pose[ROLL] <= P.dof_max[ROLL] + 1e-12  # the limiter's own pose stays inside too
    poses = np.array(poses)
    assert poses[:, ROLL].max() == pytest.approx(P.dof_max[ROLL])  # it does reach the limit
    _within_limits(poses)  # and arrives there within the acceleration limits


def test_after_rising_a_playing_ride_is_followed_at_full_speed():
    from nvmp.sim.playback import Playback

    sim, (s,) = sim_with()
    t = np.arange(0, 20, DT)
    frames = np.tile(P.neutral, (len(t), 1))
    frames[:, ROLL] = 0.15 * np.sin(3.0 * t)  # 0.45 rad/s at its peak, within the 0.52 limit
    s.load_ride(Playback(frames, 60.0), play=True)  # as `nvmp serve --play` does for a new tab
    settle(sim, 400)  # rises first, then plays
    assert s.phase is Phase.NORMAL and s.speed == 1.0
    rolls = np.array([r[0].commanded[ROLL] for r in settle(sim, 300)])
    assert np.abs(np.diff(rolls)).max() / DT > 0.44


def test_a_non_finite_target_holds_the_pose_with_a_notice_and_the_platform_recovers():
    sim, (s,) = sim_with()
    settle(sim, 400)
    s.set_dof(ROLL, 0.1)
    settle(sim, 120)
    s.source = KeyboardSource(np.full(6, np.nan))  # a bug in some input source
    reports = settle(sim, 5)
    assert np.all(np.isfinite(s.pose)) and s.notices
    assert reports[-1][0].dofs[ROLL] == pytest.approx(0.1, abs=1e-6)
    assert len(s.notices) == 1  # one notice for the spell, not one a frame
    s.set_dof(ROLL, 0.1)
    settle(sim, 5)
    s.source = KeyboardSource(np.array([np.inf, 0, 0, 0.2286, 0, 0]))  # inf too: not driven to the limit
    reports = settle(sim, 5)
    assert len(s.notices) == 2
    assert np.all(np.isfinite(s.pose)) and s.notices
    assert reports[-1][0].dofs[ROLL] == pytest.approx(0.1, abs=1e-6)
    s.set_dof(ROLL, 0.0)
    settle(sim, 120)
    assert s.pose[ROLL] == pytest.approx(0.0, abs=1e-9)


def _attacked(sim, victim_frames=60):
    """Two settled sessions; returns their reports per frame over `victim_frames` frames."""
    reports = settle(sim, victim_frames)
    return [{id(s): r for s, r in zip(sim.sessions, frame, strict=False)} for frame in reports]


def _ride_session(sim):
    from nvmp.sim.playback import Playback

    s = sim.add()
    t = np.arange(600) / 60
    dofs = np.tile(P.neutral, (600, 1))
    dofs[:, ROLL] = 0.1 * np.sin(t)
    s.load_ride(Playback(dofs, title="sine"), play=True)
    return s


def test_a_nan_from_one_tab_costs_that_tab_alone():
    """Issue 11.3: a NaN playback position used to raise in the tick and freeze every tab."""
    sim = Simulation(P)
    other = sim.add()
    attacker = _ride_session(sim)
    settle(sim, 400)
    other.set_dof(ROLL, 0.12)
    attacker.playback.position = float("nan")  # what seek(nan) did before it was refused
    counts = {other.id: 0, attacker.id: 0}
    for _ in range(120):
        result = sim.step()
        for s in result.sessions:
            counts[s.id] += 1
    assert counts[other.id] == 120  # the other tab never missed a frame
    assert other.pose[ROLL] == pytest.approx(0.12, abs=1e-9)  # and got where it was going
    assert attacker.machine_state == "keyboard" and np.isfinite(attacker.pose).all()
    assert counts[attacker.id] == 119  # it missed the failed frame only, then holds
    assert sum("failed" in n for n in attacker.notices) == 1
    assert sim.faults == 1


def test_a_failing_input_source_is_let_go_and_logged_once(capsys):
    sim = Simulation(P)
    other, s = sim.add(), sim.add()
    settle(sim, 400)

    class Broken:
        label = "broken"

        def follow(self, pose):
            raise RuntimeError("socket on fire")

    s.follow_network(Broken())
    held = s.pose.copy()
    for _ in range(60):
        assert other in sim.step().sessions
    assert s.machine_state == "keyboard" and np.allclose(s.pose, held)
    assert capsys.readouterr().err.count("socket on fire") == 1


def test_a_session_whose_state_breaks_a_batched_stage_is_reset_and_the_rest_step_together():
    sim = Simulation(P)
    a, b, c = sim.add(), sim.add(), sim.add()
    settle(sim, 400)
    b.set_dof(ROLL, 0.05)
    last_good = a.last.commanded.copy()
    a.velocity = np.full(6, np.nan)  # poisons limit_step for this row only
    result = sim.step()
    assert result.sessions == [b, c] and len(result.reports) == 2
    assert result.scene.frame_position.shape == (2, 3)
    assert np.array_equal(a.pose, last_good) and not a.velocity.any()
    assert sum("failed" in n for n in a.notices) == 1
    assert len(sim.step().sessions) == 3  # held, it steps again


def test_playback_refuses_non_finite_speed_and_seek():
    from nvmp.sim.playback import Playback

    p = Playback(np.zeros((10, 6)))
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(ValueError, match="finite"):
            p.seek(bad)
        with pytest.raises(ValueError, match="finite"):
            p.set_speed(bad)
    assert p.position == 0.0 and p.speed == 1.0
    with pytest.raises(ValueError):
        Playback(np.zeros((10, 6)), rate_hz=float("inf"))


@pytest.mark.parametrize("reset", [False, True], ids=["input failed", "stage failed"])
def test_a_fault_while_rising_never_lifts_heave_in_one_frame(reset):
    """A new tab rises from park by pure heave, below the heave software range: a fault there
    once switched it to the full pipeline, whose clamp lifted heave 31 mm in one frame."""
    sim = Simulation(P)
    s = sim.add()
    settle(sim, 8)
    assert s.phase is Phase.RISING and s.pose[HEAVE] < P.dof_min[HEAVE]

    class Broken:
        label = "broken"

        def follow(self, pose):
            raise RuntimeError("boom")

    if reset:
        s.velocity = np.full(6, np.nan)
    else:
        s.source = NetworkSource(P, Broken(), s.pose)
    heave = [s.pose[HEAVE]]
    for _ in range(400):
        sim.step()
        heave.append(s.pose[HEAVE])
    steps = np.abs(np.diff(heave))
    assert steps.max() <= P.velocity_max[HEAVE] * DT * 1.0001  # never faster than the limit
    assert s.phase is Phase.NORMAL and s.pose[HEAVE] == pytest.approx(P.neutral[HEAVE])
    assert sim.faults == 1


def test_set_setting_checks_its_values(platform):
    s = Session(platform)
    s.set_setting("step_m", 0.01)
    s.set_setting("color_coding", False)
    assert s.settings.step_m == 0.01 and not s.settings.color_coding
    for name, bad in (("step_m", float("nan")), ("step_rad", -1.0), ("step_rad", 0.0), ("speed", 1.0)):
        with pytest.raises(ValueError):
            s.set_setting(name, bad)
    assert s.settings.step_rad == pytest.approx(0.05)
