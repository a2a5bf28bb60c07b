"""NVMP as host of a 6DOF2000E: the sequence, the fault reactions and, above all, the safety gate."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import event, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nvmp import default_platform
from nvmp.core.dofs import ROLL
from nvmp.formats import moog_interface as mi
from nvmp.sim.moog_host import GATE_MARGIN, MAX_GAP_PERIODS, MIN_GAP_PERIODS, MoogHost, SafetyGate

P = default_platform()
DT = 1 / 60
NEUTRAL_MOOG = mi.to_moog(P.neutral)


def reply(state, faults=0, feedback=NEUTRAL_MOOG):
    return mi.Reply(faults, 0, state | mi.MODE_DOF, np.asarray(feedback, dtype=float))


def engaged_host(**kw):
    """A host through connecting and engaging, on its first ramp frame's doorstep."""
    host = MoogHost(P, **kw)
    host.arm()
    t = 0.0
    assert mi.decode_command(host.step(t)).word == mi.DOF_MODE
    t += DT
    assert mi.decode_command(host.step(t, reply=reply(mi.IDLE))).word == mi.ENGAGE
    t += DT
    first = mi.decode_command(host.step(t, P.neutral, reply=reply(mi.ENGAGED)))
    assert host.phase in ("ramp", "streaming") and first.word == mi.NEW_POSITION
    return host, t


def sent_poses(packets):
    return np.array([mi.from_moog(mi.decode_command(p).dofs) for p in packets])


def assert_within_limits(poses, speed=1.0, start=None):
    """Every pose legal and inside the DOF limits; frame-to-frame velocity and acceleration within limits."""
    poses = np.asarray(poses)
    assert np.all(P.is_legal(poses))
    assert np.all(poses >= P.dof_min) and np.all(poses <= P.dof_max)
    start = P.neutral if start is None else start
    seq = np.vstack([start, start, poses])  # at rest before the stream
    v = np.diff(seq, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    tol_v, tol_a = 1e-5, 1e-2  # float32 rounding of the sent values: ~3e-8 m per frame
    assert np.all(v <= P.velocity_max * speed + tol_v) and np.all(v >= P.velocity_min * speed - tol_v)
    assert np.all(a <= P.acceleration_max + tol_a) and np.all(a >= P.acceleration_min - tol_a)


# ---- the sequence ----------------------------------------------------------------------------------------
def test_nothing_is_sent_before_arm():
    host = MoogHost(P)
    for k in range(10):
        assert host.step(k * DT, P.neutral, reply(mi.IDLE)) is None
    assert not host.armed and host.phase == "disarmed"
    assert host.reply is not None  # replies are still read (the GUI shows them)


def test_connect_engage_ramp_stream_park():
    host = MoogHost(P, ramp_speed=0.25)
    host.arm()
    t = 0.0
    for _ in range(3):  # DOF_MODE holding neutral until the base answers
        cmd = mi.decode_command(host.step(t, P.neutral))
        assert cmd.word == mi.DOF_MODE
        np.testing.assert_allclose(cmd.dofs, [0, 0, -0.2286, 0, 0, 0], atol=1e-7)
        t += DT
    for state in (mi.IDLE, mi.STANDBY, mi.STANDBY):  # ENGAGE holding neutral until ENGAGED
        cmd = mi.decode_command(host.step(t, P.neutral, reply(state)))
        assert cmd.word == mi.ENGAGE and host.phase == "engaging"
        np.testing.assert_allclose(cmd.dofs, NEUTRAL_MOOG, atol=1e-7)
        t += DT
    desired = P.neutral + [0.1, 0, 0, 0, 0.05, 0]
    packets, phases = [], []
    for _ in range(240):
        packets.append(host.step(t, desired, reply(mi.ENGAGED)))
        phases.append(host.phase)
        t += DT
    assert {mi.decode_command(p).word for p in packets} == {mi.NEW_POSITION}
    poses = sent_poses(packets)
    ramp = np.array(phases) == "ramp"
    assert ramp[0] and not ramp[-1] and phases[-1] == "streaming"
    assert_within_limits(poses[ramp], speed=0.25)
    np.testing.assert_allclose(poses[-1], desired, atol=1e-6)
    host.park()
    cmd = mi.decode_command(host.step(t, desired, reply(mi.ENGAGED)))
    assert cmd.word == mi.PARK and host.phase == "parking"
    assert mi.decode_command(host.step(t + DT, desired, reply(mi.PARKING))).word == mi.PARK
    assert host.step(t + 2 * DT, desired, reply(mi.IDLE)) is None  # parked: disarmed, silent
    assert host.phase == "disarmed" and host.last_event == "parked"


def test_a_base_engaged_already_on_connecting_is_parked_not_taken_over():
    # Its velocity is unknown (another host may be driving it): no first command is known safe.
    pose = P.neutral + [0.05, 0, 0, 0.02, 0, 0]
    host = MoogHost(P)
    host.arm()
    first = mi.decode_command(host.step(0.0, P.neutral, reply(mi.ENGAGED, feedback=mi.to_moog(pose))))
    assert first.word == mi.PARK and host.phase == "parking" and "engaged already" in host.last_event
    assert host.counters["engaged elsewhere"] == 1


def through_engage(host, engaged_reply):
    host.arm()
    assert mi.decode_command(host.step(0.0)).word == mi.DOF_MODE
    assert mi.decode_command(host.step(DT, reply=reply(mi.IDLE))).word == mi.ENGAGE
    return mi.decode_command(host.step(2 * DT, P.neutral + [0.02, 0, 0, 0, 0, 0], engaged_reply))


def test_the_ramp_starts_where_the_base_engaged_not_at_nvmps_neutral():
    # domain.md: Moog's sample code puts neutral at -0.220775 m, MCIS at -0.2286 m (E11, z down).
    moog_neutral = NEUTRAL_MOOG.copy()
    moog_neutral[2] = -0.220775
    host = MoogHost(P, ramp_speed=1.0)
    first = through_engage(host, reply(mi.ENGAGED, feedback=moog_neutral))
    assert first.word == mi.NEW_POSITION and host.phase in ("ramp", "streaming")
    assert "7.8 mm" in host.last_event
    # One limited step from where the base is: at rest, so at most a_max * dt^2 of heave.
    step = abs(first.dofs[2] - moog_neutral[2])
    assert step <= P.acceleration_max[3] * DT**2 + 1e-7, step


@pytest.mark.parametrize(
    ("engaged", "why"),
    [
        (mi.Reply(0, 0, mi.ENGAGED, NEUTRAL_MOOG), "mode other than DOF"),  # mode bits 0: not DOF mode
        (reply(mi.ENGAGED, feedback=mi.to_moog(P.neutral + [0, 0, 0, 0, 0.25, 0])), "outside NVMP's limits"),
    ],
)
def test_a_base_that_engages_in_another_mode_or_at_an_illegal_pose_is_parked(engaged, why):
    host = MoogHost(P)
    assert through_engage(host, engaged).word == mi.PARK
    assert host.phase == "parking" and why in host.last_event


def test_a_reply_with_non_finite_feedback_parks():
    host, t = engaged_host()
    bad = mi.Reply(0, 0, mi.ENGAGED | mi.MODE_DOF, np.array([0, 0, math.nan, 0, 0, 0]))
    assert mi.decode_command(host.step(t + DT, P.neutral, bad)).word == mi.PARK
    assert "feedback not finite" in host.last_event


def test_a_late_command_moves_as_far_as_the_real_time_allows_and_an_early_one_is_not_sent():
    host, t = engaged_host(ramp_speed=1.0)
    far = P.neutral + [0.2, 0, 0, 0, 0, 0]
    t, packets = run_stream(host, t, [far] * 20)  # up to speed
    v = (sent_poses(packets[-1:]) - sent_poses(packets[-2:-1]))[0, ROLL] / DT
    assert v == pytest.approx(P.velocity_max[ROLL], rel=1e-3)
    assert host.step(t + 0.2 * DT, far, reply(mi.ENGAGED)) is None  # too soon: nothing sent
    late = host.step(t + 1.5 * DT, far, reply(mi.ENGAGED))  # 25 ms after the previous command
    step = (sent_poses([late]) - sent_poses(packets[-1:]))[0, ROLL]
    assert step / (1.5 * DT) == pytest.approx(P.velocity_max[ROLL], rel=1e-3)  # per second: the same speed
    assert host.counters["too soon"] == 1


SLOW = dataclasses.replace(P, acceleration_min=P.acceleration_min / 100, acceleration_max=P.acceleration_max / 100)


@settings(max_examples=30, deadline=None)
@given(
    st.sampled_from(["default", "slow brakes"]),
    arrays(np.float64, 6, elements=st.floats(-1.0, 1.0)),
    st.lists(st.floats(MIN_GAP_PERIODS * DT, MAX_GAP_PERIODS * DT), min_size=1, max_size=20),
)
def test_braking_stays_on_the_line_it_checked_and_comes_to_rest_whatever_the_gaps(which, fraction, gaps):
    """The induction the gate rests on (moog_host.RHO): from a velocity whose stopping line it
    checked, braking, whatever the gaps (repeated until rest), stays inside the checked stretch
    of that line and comes to rest, its velocity falling and its velocity change per command
    within the acceleration limits over the base's window; also with slow brakes (many commands)."""
    platform = P if which == "default" else SLOW
    gate = SafetyGate(platform, DT)
    # With slow brakes a tenth of the velocity limits: ~100 to 1000 commands to rest, over
    # centimetres (at full speed it would be metres, where float32 rounding is what is seen).
    p0, v0 = gate.pose.copy(), fraction * platform.velocity_max * (1.0 if platform is P else 0.1)
    gate.velocity = v0.copy()
    brake = np.minimum(-platform.acceleration_min, platform.acceleration_max)
    checked = gate._stopping_path(p0, v0)
    reach = 0.0 if not len(checked) else float(np.max(np.abs(checked[-1] - p0)))

    def along(pose):  # how far from p0 (the largest DOF), once checked to be on the line
        d = pose - p0
        off = d - (d @ v0) / max(v0 @ v0, 1e-300) * v0
        # The float32 rounding of each pose turns the line a little (2.6e-6 m seen after many
        # commands with slow brakes): well inside the margin the stretch was checked with.
        assert np.max(np.abs(off)) < GATE_MARGIN / 2, off
        return float(np.max(np.abs(d)))

    # Brake on every command; legality is not the point here (_safe checks the stretch; this
    # checks that braking stays inside it), so a stretch that leaves the legs is fine.
    gate._safe = lambda pose, velocity: False
    gate.legal = lambda poses, margin=GATE_MARGIN: np.ones(np.shape(poses)[:-1], dtype=bool)
    previous, gap = v0, DT
    for k in range(2000):  # slow brakes: ~140 commands at worst
        elapsed = gaps[k % len(gaps)]
        gate.step(elapsed=elapsed)
        window = min(elapsed, 0.5 * (gap + elapsed))
        v = gate.velocity
        assert np.all(np.abs(v) <= np.abs(previous) + 1e-5) and np.all(v * previous >= 0)
        assert np.all(np.abs(v - previous) <= brake * window + 1e-5), (v - previous) / (brake * window)
        assert along(gate.pose) <= reach + GATE_MARGIN / 2
        ahead = gate._stopping_path(gate.pose, v)
        assert not len(ahead) or along(ahead[-1]) <= reach + GATE_MARGIN / 2  # its own stretch: inside
        previous, gap = v, elapsed
        if not v.any():
            break
    assert not gate.velocity.any(), "not at rest"


def test_e16_sends_heave_zero_at_neutral():
    host = MoogHost(P, revision="E16")
    host.arm()
    np.testing.assert_allclose(mi.decode_command(host.step(0.0)).dofs, [0] * 6, atol=1e-7)


# ---- fault reactions -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "bad",
    [reply(mi.ENGAGED, mi.ENVELOPE), reply(mi.FAULT2, mi.WATCHDOG), reply(mi.FAULT1), reply(mi.DISABLED),
     reply(mi.IDLE), reply(mi.PARKING)],
)  # fmt: skip
def test_any_fault_or_unexpected_state_parks(bad):
    host, t = engaged_host()
    cmd = mi.decode_command(host.step(t + DT, P.neutral, bad))
    assert cmd.word == mi.PARK and host.phase in ("parking", "fault")
    assert host.counters["base fault"] == 1


def test_fault_then_operator_reset():
    host, t = engaged_host()
    host.step(t + DT, P.neutral, reply(mi.FAULT2, mi.WATCHDOG))
    assert mi.decode_command(host.step(t + 2 * DT, None, reply(mi.FAULT2, mi.WATCHDOG))).word == mi.PARK
    assert host.phase == "fault"
    host.arm()  # arming does nothing in a fault
    assert host.phase == "fault"
    host.reset()
    assert mi.decode_command(host.step(t + 3 * DT, None, reply(mi.FAULT2, mi.WATCHDOG))).word == mi.RESET
    assert host.step(t + 4 * DT, None, reply(mi.IDLE)) is None and host.phase == "disarmed"


def test_latched_fault_before_engage_refuses_to_engage():
    host = MoogHost(P)
    host.arm()
    host.step(0.0)
    assert mi.decode_command(host.step(DT, None, reply(mi.IDLE, mi.INVALID_FRAME))).word == mi.PARK
    assert host.phase == "fault"


def test_no_reply_parks():
    host, t = engaged_host(reply_timeout=0.2)
    for _ in range(11):
        t += DT
        assert mi.decode_command(host.step(t, P.neutral)).word == mi.NEW_POSITION
    t += 0.1
    assert mi.decode_command(host.step(t, P.neutral)).word == mi.PARK
    assert host.counters["reply timeout"] == 1


def test_engage_timeout_parks():
    host = MoogHost(P, engage_timeout=0.5)
    host.arm()
    host.step(0.0)
    t = DT
    while t < 0.6:
        word = mi.decode_command(host.step(t, None, reply(mi.IDLE if t < DT * 1.5 else mi.STANDBY))).word
        t += DT
    assert word == mi.PARK and host.counters["engage timeout"] == 1


def test_stop_button_parks_from_every_armed_phase():
    for frames in (0, 1, 5):
        host = MoogHost(P)
        host.arm()
        for k in range(frames):
            host.step(k * DT, P.neutral, reply(mi.IDLE if k == 0 else mi.ENGAGED))
        host.park()
        assert mi.decode_command(host.step(1.0, P.neutral, None)).word == mi.PARK


def test_disarm_while_engaged_parks_instead():
    host, t = engaged_host()
    host.disarm()
    assert host.phase == "parking"
    host = MoogHost(P)
    host.arm()
    host.disarm()
    assert host.step(0.0) is None


# ---- the gate -----------------------------------------------------------------------------------------
def run_stream(host, t, desired_seq, times=None):
    out = []
    for k, d in enumerate(desired_seq):
        t += DT
        out.append(host.step(t, d, reply(mi.ENGAGED), None if times is None else times[k]))
    return t, out


@pytest.mark.parametrize(
    ("bad", "counter"),
    [
        (None, "missing"),
        ([math.nan, 0, 0, 0.2286, 0, 0], "invalid"),
        ([0, 0, 0, math.inf, 0, 0], "invalid"),
        ([0, 0, 0], "invalid"),
        ("neutral", "invalid"),
        ([0, 0, 0, 0.2286, 0.25, 0], "illegal"),  # surge 0.25: beyond the legs
        ([0, 0, 0, 0.2286, 1e30, 0], "illegal"),
        ([0, 0, 0, 0.0, 0, 0], "illegal"),  # the settled pose is below the heave software range
    ],
)
def test_bad_desired_poses_hold_the_last_safe_one(bad, counter):
    host, t = engaged_host()
    good = P.neutral + [0.05, 0, 0, 0, 0.03, 0]
    t, _ = run_stream(host, t, [good] * 120)
    t, packets = run_stream(host, t, [bad] * 30)
    poses = sent_poses(packets)
    np.testing.assert_allclose(poses, np.broadcast_to(good, poses.shape), atol=1e-6)
    assert host.counters[counter] == 30


def test_stale_desired_pose_holds():
    host, t = engaged_host(stale_s=0.1)
    good = P.neutral + [0.05, 0, 0, 0, 0, 0]
    t, _ = run_stream(host, t, [good] * 120)
    moved = P.neutral + [-0.1, 0, 0, 0, 0, 0]
    t0 = t
    t, packets = run_stream(host, t, [moved] * 10, times=[t0 - 0.2] * 10)  # produced 0.2 s ago
    np.testing.assert_allclose(sent_poses(packets)[-1], good, atol=1e-6)
    assert host.counters["stale"] == 10
    t, packets = run_stream(host, t, [moved] * 5, times=[t + (k + 1) * DT for k in range(5)])
    assert sent_poses(packets)[-1][ROLL] < good[ROLL]  # fresh again: follows


def test_a_jump_in_the_desired_pose_is_not_a_jump_in_the_output():
    host, t = engaged_host(ramp_speed=1.0)
    far = P.neutral + [0.3, -0.3, 0.3, 0.05, 0.0, 0.0]
    assert P.is_legal(far)
    t, packets = run_stream(host, t, [far] * 200 + [P.neutral] * 200)
    poses = sent_poses(packets)
    assert_within_limits(poses)
    assert np.max(np.abs(np.diff(poses, axis=0))) < 0.012  # 0.7 rad/s / 60 Hz at most


def test_a_path_that_leaves_the_legs_stops_at_the_boundary():
    # Both ends legal, the per-DOF limited path between them is not (found by search; leg F long).
    a = np.array([-0.23, -0.207, 0.12, 0.321, 0.054, 0.033])
    b = np.array([0.17, 0.28, 0.261, 0.317, -0.027, 0.11])
    assert P.is_legal(a) and P.is_legal(b)
    gate = SafetyGate(P, DT)
    gate.reset(a)
    assert gate.accept(b) is None
    poses, verdicts = [], []
    for _ in range(240):
        moog, verdict = gate.step()
        poses.append(mi.from_moog(moog))
        verdicts.append(verdict)
    assert "braked" in verdicts and "stopped" not in verdicts
    assert_within_limits(poses, start=a)
    assert np.min(P.check(np.array(poses)).margin) >= 0


def test_gate_margin_keeps_targets_off_the_limits():
    gate = SafetyGate(P, DT)
    edge = P.neutral.copy()
    edge[ROLL] = P.dof_max[ROLL] + 1e-3  # beyond the software limit: refused
    assert gate.accept(edge) == "illegal"
    edge[ROLL] = P.dof_max[ROLL]  # on it: taken, one margin inside
    assert gate.accept(edge) is None and gate.target[ROLL] == P.dof_max[ROLL] - GATE_MARGIN


# ---- property: whatever the desired poses, the sent ones are legal and smooth ---------------------------
DESIRED = st.one_of(
    st.none(),
    arrays(np.float64, 6, elements=st.floats(-0.3, 0.3)).map(lambda o: P.neutral + o),  # often illegal
    arrays(np.float64, 6, elements=st.floats(-0.08, 0.08)).map(lambda o: P.neutral + o),  # mostly legal
    arrays(np.float64, 6, elements=st.floats(allow_nan=True, allow_infinity=True)),
    st.just(P.neutral),
)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(DESIRED, st.integers(1, 25)), min_size=1, max_size=10), st.floats(0.05, 1.0))
def test_the_gate_never_sends_an_illegal_or_too_fast_pose(segments, ramp_speed):
    host, t = engaged_host(ramp_speed=ramp_speed)
    desired = [d for d, n in segments for _ in range(n)]
    t, packets = run_stream(host, t, desired)
    first = sent_poses([host.step(t + DT, None, reply(mi.ENGAGED))])  # one more, a hold
    poses = np.vstack([sent_poses(packets), first])
    assert_within_limits(poses)
    assert host.counters["stopped"] == 0
    assert np.all(P.check(poses).margin >= 0)


def _legal_pool(n=300, seed=5):
    """Legal poses spread over the whole software range (rejection sampling)."""
    rng = np.random.default_rng(seed)
    poses = rng.uniform(P.dof_min, P.dof_max, size=(20 * n, 6))
    return poses[P.is_legal(poses)][:n]


POOL = _legal_pool()
WIDE = st.integers(0, len(POOL) - 1).map(lambda i: POOL[i])


@settings(max_examples=20, deadline=None)
@given(st.lists(st.tuples(WIDE, st.integers(10, 60)), min_size=1, max_size=6))
def test_the_gate_brakes_at_the_legs_on_wide_legal_targets(segments):
    """Legal targets far apart: the limited path between them often leaves the legs; the gate brakes."""
    gate = SafetyGate(P, DT)
    poses, verdicts = [], []
    for target, frames in segments:
        gate.accept(target)
        for _ in range(frames):
            moog, verdict = gate.step()
            poses.append(mi.from_moog(moog))
            verdicts.append(verdict)
    event("braked" if "braked" in verdicts else "never braked")
    assert "stopped" not in verdicts
    assert_within_limits(poses)


def test_a_pose_on_a_limit_is_taken_just_inside_the_margin_not_refused(platform):
    """A slider at its maximum, or a scaled pose exactly on a leg limit, must not freeze the base."""
    p = platform
    gate = SafetyGate(p, 1 / 60)
    on_limit = p.neutral.copy()
    on_limit[0] = p.dof_max[0]
    assert gate.accept(on_limit) is None
    assert gate.target[0] == pytest.approx(p.dof_max[0] - GATE_MARGIN) and gate.legal(gate.target)
    # On a leg limit: the exact scaling's output for an illegal surge lies on the boundary.
    from nvmp.core.scaling import scale

    far = p.neutral.copy()
    far[4] = 0.25
    boundary = scale(p, far, method="exact").dofs
    assert p.is_legal(boundary) and not gate.legal(boundary)
    assert gate.accept(boundary) is None and gate.legal(gate.target)
    assert gate.target[4] > 0.18
    # Beyond the legs is still refused: the last target holds.
    held = gate.target.copy()
    assert gate.accept(far) == "illegal"
    np.testing.assert_array_equal(gate.target, held)


def assert_within_limits_in_real_time(times, poses, start=None):
    """The base's view of commands sent at `times`, at rest at `start` one period before the
    first: velocity = pose change / real gap; acceleration = velocity change between consecutive
    commands / the time between the middles of their gaps, and also / the later gap."""
    start = P.neutral if start is None else start
    times = np.concatenate([[times[0] - 2 * DT, times[0] - DT], times])
    poses = np.vstack([start, start, poses])
    gaps = np.diff(times)
    v = np.diff(poses, axis=0) / gaps[:, None]
    dv = np.diff(v, axis=0)
    tol_v, tol_a = 1e-5, 1e-2  # float32 rounding of the sent values: ~3e-8 m per frame
    assert np.all(v <= P.velocity_max + tol_v) and np.all(v >= P.velocity_min - tol_v)
    for window in (0.5 * (gaps[1:] + gaps[:-1]), gaps[1:]):
        a = dv / window[:, None]
        worst = np.max(np.maximum(a / P.acceleration_max, a / P.acceleration_min))
        assert np.all(a <= P.acceleration_max + tol_a) and np.all(a >= P.acceleration_min - tol_a), worst


def jittery_stream(segments, gaps):
    """Run an engaged host with commands `gaps` apart (an iterator); (times, poses, host) of the
    NEW_POSITIONs and where the stream started."""
    host, t = engaged_host(ramp_speed=1.0)
    # The ramp's first command (sent by engaged_host at t) left from rest at the engaged pose.
    start = mi.from_moog(mi.to_float32(NEUTRAL_MOOG))
    times, packets = [t], [mi.encode_command(mi.NEW_POSITION, host.gate.moog)]
    for target, frames in segments:
        for _ in range(frames):
            t += next(gaps)
            packet = host.step(t, target, reply(mi.ENGAGED))
            if packet is not None and mi.decode_command(packet).word == mi.NEW_POSITION:
                times.append(t)
                packets.append(packet)
    return np.array(times), sent_poses(packets), host, start


@settings(max_examples=25, deadline=None)
@given(
    st.lists(
        st.tuples(st.one_of(WIDE, st.just(P.neutral)), st.integers(5, 40), st.floats(0.0, 0.02)),
        min_size=1,
        max_size=6,
    ),
    st.integers(0, 2**31),
)
# Found by search on the gate that braked along a per-period path, at 1.0098x the acceleration
# limit (a late command took the path's point at the real gap: harder braking than the window
# allows), 1.65x, 1.52x and 1.047x (the command after: the gate had kept the path's rate as its
# velocity, not the one the base saw over the gap).
@example(segments=[(POOL[288], 10, 0.0), (POOL[288], 21, 0.0), (POOL[0], 7, 0.00390625)], seed=0)
@example(
    segments=[(POOL[16], 16, 1e-10), (POOL[102], 8, 0.004068495872332921), (POOL[102], 15, 0.004781729561994414)],
    seed=7114,
)
@example(segments=[(POOL[133], 18, 0.007351991894411599), (POOL[209], 17, 0.0), (POOL[0], 5, 0.015625)], seed=1)
@example(segments=[(P.neutral, 5, 0.0), (POOL[148], 38, 0.015625), (POOL[281], 7, 0.009765625)], seed=0)
def test_on_a_jittery_clock_the_velocity_and_acceleration_hold_per_real_second(segments, seed):
    """Commands late by up to 20 ms (Python threads under load): the velocity and acceleration
    the base sees, by the real send times, stay within the limits, and every pose sent is legal."""
    rng = np.random.default_rng(seed)
    gaps = iter([DT + jitter * rng.random() for _, frames, jitter in segments for _ in range(frames)])
    times, poses, host, start = jittery_stream([(target, frames) for target, frames, _ in segments], gaps)
    assert np.all(P.is_legal(poses))
    event("braked" if host.counters["braked"] else "never braked")
    if len(poses) > 1:
        assert_within_limits_in_real_time(times, poses, start)


@pytest.mark.parametrize("pattern", [(0.023, 0.018), (0.018, 0.023), (DT, 0.030), (0.040, DT)])
def test_alternating_gaps_keep_the_acceleration_the_base_sees_within_the_limits(pattern):
    """The field report: a 23 ms gap then an 18 ms one (and the like) took the acceleration the
    base saw to 1.07-1.58x the limit; toward far targets and back, at full speed."""
    far = [POOL[i] for i in (3, 50, 120, 200)]
    segments = [(target, 60) for target in far] + [(P.neutral, 90)]
    gaps = (pattern[k % 2] for k in range(10**6))
    times, poses, host, start = jittery_stream(segments, gaps)
    assert np.all(P.is_legal(poses)) and len(poses) > 300
    assert_within_limits_in_real_time(times, poses, start)
