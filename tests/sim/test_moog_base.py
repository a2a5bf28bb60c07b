"""The virtual 6DOF2000E base: states, refusals, watchdog, feedback, fuzzing (all in simulated time)."""

import math
import struct

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nvmp import default_platform
from nvmp.core.dofs import HEAVE, ROLL
from nvmp.formats import moog_interface as mi
from nvmp.sim.moog_base import VirtualMoogBase

P = default_platform()
DT = 1 / 60


def cmd(word, pose=None, revision="E11"):
    pose = P.neutral if pose is None else np.asarray(pose, dtype=float)
    return mi.encode_command(word, mi.to_moog(pose, revision, P.neutral[HEAVE]))


def stream(base, t, seconds, word=mi.NEW_POSITION, pose=None):
    """Send `word` every frame for `seconds` of simulated time, updating the base; returns (t, last reply)."""
    reply = None
    for _ in range(round(seconds / DT)):
        t += DT
        reply = mi.decode_reply(base.receive(cmd(word, pose), t))
        base.update(t)
    return t, reply


def engaged_base(**kw):
    base = VirtualMoogBase(P, engage_delay=0.2, **kw)
    t, _ = stream(base, 0.0, 0.05, mi.DOF_MODE)
    t, r = stream(base, t, 1.5, mi.ENGAGE)
    assert r.state == mi.ENGAGED and base.state == mi.ENGAGED
    return base, t


def test_power_up_then_idle():
    base = VirtualMoogBase(P, power_up_delay=0.5)
    assert mi.decode_reply(base.receive(cmd(mi.DOF_MODE), 10.0)).state == mi.POWER_UP
    assert mi.decode_reply(base.receive(cmd(mi.ENGAGE), 10.3)).state == mi.POWER_UP  # ignored while powering up
    assert base.counters["ignored"] == 2
    base.update(10.5)
    assert base.state == mi.IDLE
    assert VirtualMoogBase(P).receive(cmd(mi.DOF_MODE), 0.0)[8:12] == bytes([0, 0, 0, mi.IDLE | mi.MODE_DOF])


def test_full_sequence_engage_stream_park():
    base = VirtualMoogBase(P, engage_delay=0.5)
    t, r = stream(base, 0.0, 0.1, mi.DOF_MODE)
    assert (r.state, r.faults, r.io & mi.INFO_BASE_AT_HOME) == (mi.IDLE, 0, 1)
    np.testing.assert_array_equal(r.feedback, [0, 0, 0, 0, 0, 0])  # settled: E11 heave 0
    t, r = stream(base, t, 0.3, mi.ENGAGE)
    assert r.state == mi.STANDBY and base.phase == "rising"
    assert 0 < base.pose[HEAVE] < P.neutral[HEAVE] and not base.pose[[0, 1, 2, 4, 5]].any()  # pure heave
    t, r = stream(base, t, 1.0, mi.ENGAGE)
    assert r.state == mi.ENGAGED and base.phase == "normal"
    assert r.feedback[2] == pytest.approx(-0.2286)  # neutral in E11 terms
    pose = P.neutral + [0.1, -0.05, 0.08, 0.03, 0.04, -0.02]
    t, r = stream(base, t, 1.0, mi.NEW_POSITION, pose)
    np.testing.assert_allclose(base.target, pose, atol=1e-7)
    np.testing.assert_allclose(base.pose, pose, atol=1e-7)
    np.testing.assert_allclose(r.feedback, mi.to_moog(pose), atol=1e-6)
    t, r = stream(base, t, 0.1, mi.PARK)
    assert r.state == mi.PARKING and base.phase == "to_park"
    t, r = stream(base, t, 3.0, mi.PARK)
    assert (r.state, base.phase, r.faults) == (mi.IDLE, "parked", 0)
    np.testing.assert_array_equal(base.pose, P.park)
    assert base.counters["valid"] == base.counters["packets"]


def test_engaged_needs_the_delay_and_the_rise():
    base = VirtualMoogBase(P, engage_delay=2.0)
    t, _ = stream(base, 0.0, 1.5, mi.ENGAGE)
    assert base.phase == "normal" and base.state == mi.STANDBY  # risen, delay not over
    t, r = stream(base, t, 0.6, mi.ENGAGE)
    assert r.state == mi.ENGAGED


def test_reply_policy_and_counters():
    base, t = engaged_base()
    assert base.receive(b"\0" * 31, t) is None  # wrong size: counted, no reply
    assert base.receive(b"x" * 2000, t) is None
    r = mi.decode_reply(base.receive(struct.pack(">I6fI", 999, 0, 0, 0, 0, 0, 0, 0), t))
    assert r.faults == mi.INVALID_FRAME and r.state == mi.ENGAGED
    r = mi.decode_reply(base.receive(struct.pack(">I6fI", 130, math.nan, 0, 0, 0, 0, 0, 0), t))
    assert r.faults == mi.INVALID_FRAME
    c = base.counters
    assert (c["size"], c["unknown word"], c["nan"]) == (2, 1, 1)
    assert base.last_error == "NaN in roll"
    np.testing.assert_allclose(base.target, P.neutral)  # nothing moved


def test_command_outside_range_is_refused_and_held():
    base, t = engaged_base()
    good = P.neutral + [0.1, 0, 0, 0, 0, 0]
    t, _ = stream(base, t, 0.1, mi.NEW_POSITION, good)
    far = P.neutral + [0.6, 0, 0, 0, 0, 0]  # roll 0.6 > the interface's 0.50605
    r = mi.decode_reply(base.receive(cmd(mi.NEW_POSITION, far), t + DT))
    assert r.faults == mi.CMD_RANGE_ERR and r.state == mi.ENGAGED
    np.testing.assert_allclose(base.update(t + DT), good, atol=1e-7)  # holds the last valid pose
    assert base.counters["command range"] == 1


@pytest.mark.parametrize(
    "offset",
    [
        [0, 0, 0, 0, 0.3, 0],  # surge 0.3: inside the interface's 0.381, outside the 0.259 software limit
        [0, 0, 0, 0, 0.23, 0],  # inside the software limit, beyond the legs (pure surge reaches 0.198)
        [0.3, 0.3, 0.38, 0, 0.1, 0.1],  # each DOF inside its limit, together beyond the legs
    ],
)
def test_command_outside_the_envelope_latches_envelope_and_holds(offset):
    base, t = engaged_base()
    pose = P.neutral + np.array(offset)
    r = mi.decode_reply(base.receive(cmd(mi.NEW_POSITION, pose), t + DT))
    assert r.faults == mi.ENVELOPE and r.state == mi.ENGAGED
    np.testing.assert_allclose(base.update(t + DT), P.neutral)
    # RESET clears the latched bit and keeps the base engaged.
    r = mi.decode_reply(base.receive(cmd(mi.RESET), t + 2 * DT))
    assert (r.faults, r.state) == (0, mi.ENGAGED)


def test_pose_on_the_software_limit_is_accepted_despite_float32_rounding():
    base, t = engaged_base()
    pose = P.neutral.copy()
    pose[ROLL] = P.dof_max[ROLL]
    r = mi.decode_reply(base.receive(cmd(mi.NEW_POSITION, pose), t + DT))
    assert r.faults == 0
    assert base.target[ROLL] <= P.dof_max[ROLL]


def test_watchdog_trips_and_parks_then_reset():
    base, t = engaged_base(watchdog_s=0.1)
    pose = P.neutral + [0, 0, 0, 0, 0.1, 0]
    t, _ = stream(base, t, 1.0, mi.NEW_POSITION, pose)
    # The host goes quiet; a flood of bad packets does not feed the watchdog.
    for k in range(20):
        base.receive(b"\1" * 7, t + 0.005 * k)
    base.update(t + 0.09)
    assert base.state == mi.ENGAGED
    base.update(t + 0.11)
    assert base.state == mi.FAULT2 and base.faults & mi.WATCHDOG and base.phase == "to_park"
    assert base.counters["watchdog"] == 1
    np.testing.assert_allclose(base.target, P.neutral)
    t += 0.11
    for _ in range(200):
        t += DT
        base.update(t)
    assert base.phase == "parked" and base.state == mi.FAULT2
    # Commands other than RESET are ignored in FAULT2 (a host's PARK is expected there).
    r = mi.decode_reply(base.receive(cmd(mi.ENGAGE), t))
    assert r.state == mi.FAULT2 and r.faults & mi.WATCHDOG
    r = mi.decode_reply(base.receive(cmd(mi.RESET), t))
    assert (r.state, r.faults) == (mi.IDLE, 0)


def test_the_watchdog_judges_arrivals_so_a_stall_of_nvmp_does_not_fault_a_host_on_time():
    base, t = engaged_base(watchdog_s=0.1)
    # NVMP stalls 150 ms: the host's datagrams arrive every frame but wait in the socket. The
    # 60 Hz loop runs first; the shell says it has heard everything only up to t.
    arrivals = [t + DT * (k + 1) for k in range(9)]
    base.update(t + 0.15, heard=t)
    assert base.state == mi.ENGAGED
    for a in arrivals:  # handled late, each with its arrival time
        assert mi.decode_reply(base.receive(cmd(mi.NEW_POSITION), a)).state == mi.ENGAGED
    base.update(t + 0.155)  # caught up
    assert base.state == mi.ENGAGED and base.counters["watchdog"] == 0
    # The host stops: judged by the clock once the shell has heard everything.
    base.update(arrivals[-1] + 0.09)
    assert base.state == mi.ENGAGED
    base.update(arrivals[-1] + 0.11)
    assert base.state == mi.FAULT2 and base.faults & mi.WATCHDOG


def test_a_host_that_paused_is_faulted_by_its_next_arrival_even_when_it_is_handled_late():
    base, t = engaged_base(watchdog_s=0.1)
    base.update(t + 0.3, heard=t)  # the listener lags; the host really paused 0.15 s
    assert base.state == mi.ENGAGED
    r = mi.decode_reply(base.receive(cmd(mi.NEW_POSITION), t + 0.15))
    assert r.state == mi.FAULT2 and r.faults & mi.WATCHDOG


def test_watchdog_also_during_engage_and_not_in_idle():
    base = VirtualMoogBase(P, engage_delay=5.0, watchdog_s=0.1)
    base.update(0.0)
    base.update(100.0)
    assert base.state == mi.IDLE  # nobody talking to an idle base is fine
    t, _ = stream(base, 100.0, 0.3, mi.ENGAGE)
    base.update(t + 0.2)
    assert base.state == mi.FAULT2 and base.phase == "settling"  # was rising: straight down


@pytest.mark.parametrize(("word", "state"), [(mi.DISABLE, mi.DISABLED), (mi.INHIBIT, mi.INHIBITED)])
def test_disable_and_inhibit_park_and_ignore_commands(word, state):
    base, t = engaged_base()
    r = mi.decode_reply(base.receive(cmd(word), t + DT))
    assert r.state == state and base.phase == "to_park"
    t, r = stream(base, t + DT, 0.5, mi.NEW_POSITION, P.neutral + [0.1, 0, 0, 0, 0, 0])
    assert r.state == state and base.counters["ignored"] > 0
    r = mi.decode_reply(base.receive(cmd(mi.RESET), t + DT))
    assert r.state == mi.IDLE


def test_length_and_mda_modes_are_refused():
    base = VirtualMoogBase(P)
    for word in (mi.LENGTH_MODE, mi.MDA_MODE):
        r = mi.decode_reply(base.receive(cmd(word), 0.0))
        assert r.faults == mi.INVALID_FRAME and r.state == mi.IDLE
        assert r.state_word & mi.MODE_MASK == mi.MODE_DOF
    assert base.counters["unsupported"] == 2


def test_new_position_while_idle_is_ignored():
    base = VirtualMoogBase(P)
    t, r = stream(base, 0.0, 0.2, mi.NEW_POSITION, P.neutral + [0.1, 0, 0, 0, 0, 0])
    assert (r.state, r.faults, base.phase) == (mi.IDLE, 0, "parked")
    np.testing.assert_array_equal(base.target, P.park)


def test_e16_heave_zero_is_neutral():
    base = VirtualMoogBase(P, revision="E16", engage_delay=0.1)
    r = None
    t = 0.0
    for _ in range(90):
        t += DT
        r = mi.decode_reply(base.receive(mi.encode_command(mi.ENGAGE, [0, 0, 0, 0, 0, 0]), t))
        base.update(t)
    assert r.state == mi.ENGAGED and r.faults == 0
    assert r.feedback[2] == pytest.approx(0.0, abs=1e-7)
    # The E11 settled value 0 means neutral here; -0.1 (up 0.1 m) is accepted, +0.2286 (settled) is not.
    r = mi.decode_reply(base.receive(mi.encode_command(mi.NEW_POSITION, [0, 0, -0.1, 0, 0, 0]), t))
    assert r.faults == 0 and base.target[HEAVE] == pytest.approx(0.3286)
    r = mi.decode_reply(base.receive(mi.encode_command(mi.NEW_POSITION, [0, 0, 0.2286, 0, 0, 0]), t))
    assert r.faults == mi.ENVELOPE


def test_e11_settled_heave_is_below_the_envelope():
    base, t = engaged_base()
    r = mi.decode_reply(base.receive(mi.encode_command(mi.NEW_POSITION, [0, 0, 0, 0, 0, 0]), t + DT))
    assert r.faults == mi.ENVELOPE


def test_actual_pose_from_the_caller_drives_feedback_and_phases():
    base = VirtualMoogBase(P, engage_delay=0.0)
    base.receive(cmd(mi.ENGAGE), 0.0)
    assert base.update(0.0, actual=P.park) is not None and base.phase == "rising"
    halfway = P.park + [0, 0, 0, 0.1, 0, 0]
    np.testing.assert_allclose(base.update(0.01, actual=halfway), P.neutral)
    assert base.feedback[2] == pytest.approx(-0.1)
    base.receive(cmd(mi.ENGAGE), 0.02)
    base.update(0.02, actual=P.neutral)
    assert base.phase == "normal" and base.state == mi.ENGAGED
    base.update(0.03, actual=[math.nan] * 6)  # a broken caller pose is ignored
    np.testing.assert_allclose(base.pose, P.neutral)


def test_deterministic_given_now():
    def run():
        base = VirtualMoogBase(P, engage_delay=0.3)
        out = []
        t = 0.0
        for k in range(120):
            t += DT
            word = mi.ENGAGE if k < 60 else mi.NEW_POSITION
            out.append(base.receive(cmd(word, P.neutral + [0.002 * k, 0, 0, 0, 0, 0] if k >= 60 else None), t))
            base.update(t)
        return out

    assert run() == run()


def test_time_never_runs_backwards():
    base, t = engaged_base(watchdog_s=0.1)
    base.receive(cmd(mi.NEW_POSITION), t - 50.0)  # a clock step back counts as now
    assert base.state == mi.ENGAGED


# ---- fuzzing: whatever arrives, the target is park, neutral or a legal pose ---------------------------
WORDS = st.sampled_from([*mi.COMMAND_NAMES, 999, 0, 2**32 - 1])
VALUES = st.one_of(
    st.floats(-0.625, 0.625, width=32),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -0.2286, 0.0, -0.4572]),
)
NEAR_NEUTRAL = st.builds(  # poses about neutral, many of them legal, a few beyond the legs
    lambda word, offset: (word, [float(v) for v in mi.to_moog(P.neutral + offset)]),
    st.sampled_from([mi.ENGAGE, mi.NEW_POSITION, mi.NEW_POSITION, mi.NEW_POSITION]),
    arrays(np.float64, 6, elements=st.floats(-0.3, 0.3)),
)
PACKET = st.one_of(
    NEAR_NEUTRAL,
    st.tuples(WORDS, st.lists(VALUES, min_size=6, max_size=6)),
    st.binary(max_size=40),
)


GAP = st.one_of(st.just(DT), st.just(DT), st.just(DT), st.floats(0.0, 0.2))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(PACKET, GAP), max_size=50), st.booleans())
def test_base_never_targets_an_illegal_pose(packets, with_actual):
    base = VirtualMoogBase(P, engage_delay=0.05, watchdog_s=0.1)
    t = 0.0
    engage = [((mi.ENGAGE, list(mi.to_moog(P.neutral))), DT)] + [((mi.DOF_MODE, [0.0] * 6), DT)] * 55
    packets = (engage[:5] if with_actual else engage) + packets  # engaged (risen), then anything
    actual = P.park.copy()
    moved = False
    for packet, gap in packets:
        t += gap
        data = packet if isinstance(packet, bytes) else struct.pack(">I6fI", packet[0], *packet[1], 0)
        reply = base.receive(data, t)
        assert reply is None or len(reply) == 40
        target = base.update(t, actual if with_actual else None)
        if with_actual:
            actual = target  # an ideal follower
        is_park = np.array_equal(target, P.park)
        inside = np.all(target >= P.dof_min - 1e-6) and np.all(target <= P.dof_max + 1e-6)
        assert is_park or (inside and P.is_legal(target)), target
        assert np.all(np.isfinite(base.feedback))
        moved |= not (is_park or np.array_equal(target, P.neutral))
    event("moved off neutral" if moved else "park or neutral only")
