"""The network roles end to end on loopback UDP, with the simulation stepping in real time.

The virtual Moog base is driven by an independent peer written from the documented packet
layout (tests/moog_test_peer.py imports nothing from nvmp); NVMP's host output drives NVMP's
virtual base; NVMP frames come from a plain socket.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
from moog_test_peer import (
    ENGAGE,
    ENGAGED,
    FAULT2,
    IDLE,
    NEUTRAL_E11,
    NEW_POSITION,
    PARK,
    WATCHDOG,
    FakeBase,
    PeerHost,
    StreamingHost,
    wait_until,
)

from nvmp.core.dofs import PITCH, ROLL, SURGE
from nvmp.formats.net_frames import encode_frame
from nvmp.formats.platform_file import default_platform
from nvmp.io.network import FrameInputService, MoogBaseService, MoogOutput, NetworkRoles
from nvmp.sim.session import Phase, Session
from nvmp.sim.simulation import Simulation

P = default_platform()


class Loop:
    """What App._tick does with the network roles, at 60 Hz in the test's thread."""

    def __init__(self, roles: NetworkRoles, *sessions: Session) -> None:
        self.roles = roles
        self.sim = Simulation(P)
        for s in sessions:
            self.sim.add(s)
        self.next = time.perf_counter()

    def run(self, seconds: float, each=None) -> None:
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            self.roles.before_step()
            result = self.sim.step()
            self.roles.after_step(time.perf_counter(), result.sessions, [r.dofs for r in result.reports])
            if each is not None:
                each()
            self.next += 1 / 60
            time.sleep(max(0.0, self.next - time.perf_counter()))

    def until(self, predicate, timeout: float, what: str, each=None) -> None:
        end = time.perf_counter() + timeout
        while time.perf_counter() < end:
            self.run(1 / 30, each)
            if predicate():
                return
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture
def engaged():
    """A virtual base followed by one platform, engaged by the independent peer host.

    Its watchdog is 0.3 s rather than the hardware's 0.1 s, so that a stall of the test process
    on a loaded machine is not taken for a host that went silent."""
    base = MoogBaseService(P, port=0, engage_delay=0.2, watchdog_s=0.3)
    peer = PeerHost(base.endpoint.address)
    session = Session(P)
    loop = Loop(NetworkRoles(moog_base=base), session)
    try:
        base.claim(session)
        session.follow_network(base)
        loop.until(lambda: peer.exchange(ENGAGE)["state"] == ENGAGED, 10, "ENGAGED")
        yield SimpleNamespace(base=base, peer=peer, session=session, loop=loop)
    finally:
        peer.close()
        base.close()


@pytest.fixture
def streaming():
    """NVMP's host output armed for one platform and streaming to the independent fake base."""
    fake = FakeBase(engage_packets=5, park_packets=3)
    output = MoogOutput(P, *fake.address, token="t")
    source = Session(P)
    roles = NetworkRoles(output=output)
    loop = Loop(roles, source)
    try:
        loop.run(2.5)
        assert not fake.received()  # nothing leaves NVMP before the operator arms it
        assert output.arm(source, "t") is None
        loop.until(lambda: output.status()["phase"] == "streaming", 10, "streaming")
        yield SimpleNamespace(fake=fake, output=output, source=source, roles=roles, loop=loop)
    finally:
        output.close()
        fake.close()


def legal_all_along(poses) -> bool:
    return all(P.is_legal(p) for p in poses)


def test_peer_host_engages_streams_and_parks_the_virtual_base_and_its_platform():
    base = MoogBaseService(P, port=0, engage_delay=0.3, watchdog_s=0.5)
    peer = PeerHost(base.endpoint.address)
    session = Session(P)
    loop = Loop(NetworkRoles(moog_base=base), session)
    try:
        base.claim(session)
        session.follow_network(base)
        loop.run(0.2)
        assert session.phase is Phase.PARKED  # the base starts settled (POWER_UP -> IDLE)
        assert peer.exchange(ENGAGE)["state"] in (2, ENGAGED)  # STANDBY while engaging

        def keep_alive():
            peer.exchange(ENGAGE)

        loop.until(lambda: peer.exchange(ENGAGE)["state"] == ENGAGED, 10, "ENGAGED", keep_alive)
        np.testing.assert_allclose(session.pose, P.neutral, atol=1e-6)
        # Stream a roll to 0.15 rad and a pitch of 0.1 rad in Moog's convention (pitch negated).
        target = (0.15, -0.1, -0.2286, 0.05, 0.0, 0.0)
        replies = []
        loop.run(2.0, lambda: replies.append(peer.exchange(NEW_POSITION, target)))
        assert session.pose[ROLL] == pytest.approx(0.15, abs=1e-6)
        assert session.pose[PITCH] == pytest.approx(0.1, abs=1e-6)
        assert session.pose[SURGE] == pytest.approx(0.05, abs=1e-6)
        # The reply's feedback is the platform's actual pose, in Moog's order and signs.
        fb = replies[-1]["feedback"]
        assert fb[0] == pytest.approx(0.15, abs=1e-5) and fb[1] == pytest.approx(-0.1, abs=1e-5)
        assert fb[2] == pytest.approx(-0.2286, abs=1e-5)
        # A command beyond the legs is refused: the platform holds, the fault bit is latched.
        far = (0.3, -0.3, -0.2286, 0.2, 0.3, 0.2)
        reply = {}
        loop.run(0.5, lambda: reply.update(peer.exchange(NEW_POSITION, far)))
        assert reply["faults"] & 0x0002 and reply["state"] == ENGAGED
        assert session.pose[ROLL] == pytest.approx(0.15, abs=1e-6)
        # PARK: the platform settles and the base goes back to IDLE.
        loop.until(lambda: peer.exchange(PARK)["state"] == IDLE, 15, "IDLE after PARK")
        assert session.phase is Phase.PARKED and session.pose[3] == pytest.approx(0.0, abs=1e-6)
    finally:
        peer.close()
        base.close()


def test_a_stream_that_stops_trips_the_watchdog_and_the_platform_parks(engaged):
    engaged.loop.run(1.0)  # the host went silent for 1 s (watchdog 0.3 s)
    status = engaged.base.status()
    assert status["state"] == "FAULT2" and "WATCHDOG" in status["faults"]
    engaged.loop.until(lambda: engaged.session.phase is Phase.PARKED, 15, "the platform to park")
    reply = engaged.peer.exchange(NEW_POSITION)  # a host coming back sees the fault
    assert reply["state"] == FAULT2 and reply["faults"] & WATCHDOG


def test_bad_packets_are_counted_and_never_move_the_platform_out_of_its_limits(engaged):
    base, peer, session, loop = engaged.base, engaged.peer, engaged.session, engaged.loop
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        nan = struct.pack(">I6fI", NEW_POSITION, float("nan"), 0, -0.2286, 0, 0, 0, 0)
        unknown = struct.pack(">I6fI", 999, *NEUTRAL_E11, 0)
        poses = []
        rounds = []

        def abuse():
            rounds.append(1)
            for data in (nan, unknown, b"\x01" * 31, b"\x02" * 33, b"x" * 4000):
                for _ in range(40):
                    flood.sendto(data, base.endpoint.address)
            peer.exchange(NEW_POSITION, (0.1, 0.0, -0.2286, 0.0, 0.0, 0.0))
            poses.append(session.pose.copy())

        loop.run(1.0, abuse)
        status = base.status()
        counts, udp = status["counters"], status["udp"]
        n = 40 * len(rounds)  # of each kind; the last round's may still be on their way
        for kind in ("nan", "unknown word"):
            assert n - 40 <= counts[kind] <= n
        assert 2 * n - 80 <= counts["size"] <= 2 * n and n - 40 <= udp["oversize"] <= n
        assert udp["kernel_drops"] == 0
        assert status["faults"] == ["INVALID_FRAME"] or "INVALID_FRAME" in status["faults"]
        assert base.endpoint.alive and legal_all_along(poses)
        assert session.pose[ROLL] == pytest.approx(0.1, abs=1e-6)  # the valid stream still drives it
    finally:
        flood.close()


def test_nvmp_host_drives_nvmp_virtual_base_and_stop_parks_both():
    base = MoogBaseService(P, port=0, engage_delay=0.3, watchdog_s=0.5)
    output = MoogOutput(P, *base.endpoint.address, token="s3cret")
    source, follower = Session(P), Session(P)
    loop = Loop(NetworkRoles(moog_base=base, output=output), source, follower)
    try:
        base.claim(follower)
        follower.follow_network(base)
        loop.run(3.0)  # the source rises to neutral
        assert output.arm(source, "guess") == "wrong operator token" and not output.host.armed
        assert "too many wrong operator tokens" in output.arm(source, "s3cret")  # throttled: not even compared
        time.sleep(0.55)
        assert output.arm(source, "s3cret") is None  # the wait is over: the right token works
        loop.until(lambda: output.status()["phase"] == "streaming", 15, "the host to stream")
        assert base.status()["state"] == "ENGAGED"
        source.set_dof(ROLL, 0.12)
        source.set_dof(SURGE, -0.05)
        output.sent.clear()
        loop.run(3.0)
        np.testing.assert_allclose(follower.pose, source.pose, atol=1e-5)
        assert follower.pose[ROLL] == pytest.approx(0.12, abs=1e-5)
        times, sent = np.array([t for t, _ in output.sent]), np.array([x for _, x in output.sent])
        # Per second of real time between the commands as they left (the gate steps over the time
        # since the previous command; a few percent for the time between deciding and sending).
        v = np.diff(sent, axis=0) / np.diff(times)[:, None]
        assert np.all(v <= P.velocity_max * 1.05) and np.all(v >= P.velocity_min * 1.05)
        assert np.abs(v).max() > 0.4  # it did move at speed
        # Acceleration by the real send times (velocity change / time between the gaps' middles).
        gaps = np.diff(times)
        a = np.diff(v, axis=0) / (0.5 * (gaps[1:] + gaps[:-1]))[:, None]
        worst = np.max(np.maximum(a / P.acceleration_max, a / P.acceleration_min))
        print(f"real send times: worst acceleration {worst:.3f}x the limit over {len(a)} commands")
        assert worst < 1.25  # bench/bench_network.py prints the tight figure
        assert legal_all_along(sent)
        output.stop()
        loop.until(lambda: base.status()["state"] == "IDLE", 20, "the base to park")
        loop.until(lambda: follower.phase is Phase.PARKED, 10, "the follower to settle")
        assert not output.host.armed  # parked: arming again is the operator's call
    finally:
        output.close()
        base.close()


def test_nvmp_host_against_an_independent_fake_base_parks_on_a_closed_tab(streaming):
    output = streaming.output
    output.forget(streaming.source)  # the armed tab closed
    streaming.loop.until(lambda: output.status()["phase"] == "disarmed", 10, "park, then disarmed")
    words = [w for w, _ in streaming.fake.received()]
    assert words[0] == 170 and ENGAGE in words and NEW_POSITION in words and words[-1] == PARK


def test_network_frames_drive_any_number_of_tabs_and_a_silent_stream_holds():
    frames = FrameInputService(P, port=0)
    a, b = Session(P), Session(P)
    loop = Loop(NetworkRoles(frames=frames), a, b)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        loop.run(3.0)
        a.follow_network(frames)
        b.follow_network(frames)
        seq = iter(range(1_000_000))
        pose = P.neutral.copy()
        pose[ROLL] = 0.1

        def send():
            sender.sendto(encode_frame(next(seq), pose), frames.endpoint.address)

        loop.run(2.0, send)
        assert a.pose[ROLL] == pytest.approx(0.1, abs=1e-6) and b.pose[ROLL] == pytest.approx(0.1, abs=1e-6)
        # Garbage and a stale stream: counted, and the platforms hold where they are.
        for data in (b"NVMP" + b"\x00" * 10, b"XXXX" + b"\x00" * 28, encode_frame(5, pose)[:-1]):
            sender.sendto(data, frames.endpoint.address)
        loop.run(1.0)
        assert frames.status()["udp"]["bad"] >= 3 and not frames.status()["fresh"]
        assert a.pose[ROLL] == pytest.approx(0.1, abs=1e-6)
        assert a.machine_state == "network"
        # Away to the keyboard and back with no stream: it holds where it is, not at the old frame.
        a.set_dof(ROLL, -0.1)
        loop.run(1.5)
        a.set_machine_state("network")
        loop.run(1.0)
        assert a.pose[ROLL] == pytest.approx(-0.1, abs=1e-6) and a.network is None
    finally:
        sender.close()
        frames.close()


def test_the_moog_base_follows_one_tab_at_a_time():
    base = MoogBaseService(P, port=0)
    a, b = Session(P), Session(P)
    try:
        base.claim(a)
        a.follow_network(base)
        with pytest.raises(LookupError, match=f"trainee #{a.id}"):
            base.claim(b)
        base.release(a)
        base.claim(b)
        assert base.status()["holder"] == b.id
        # A holder that goes on to another machine state (a hotkey, Park, the dropdown) lets go.
        b.follow_network(base)
        b.press(ROLL, +1)
        assert b.network is None and b.machine_state == "keyboard"
        base.claim(a)
        assert base.status()["holder"] == a.id
    finally:
        base.close()


def test_following_an_idle_base_from_a_tilted_pose_parks_through_neutral_never_illegally():
    base = MoogBaseService(P, port=0)  # POWER_UP -> IDLE: its platform is parked
    session = Session(P)
    loop = Loop(NetworkRoles(moog_base=base), session)
    try:
        loop.run(2.5)
        session.set_dof(ROLL, 0.3)
        session.set_dof(3, 0.09)
        loop.until(lambda: session.pose[ROLL] > 0.29, 10, "the tilt")
        base.claim(session)
        session.follow_network(base)
        poses = []
        loop.until(lambda: session.phase is Phase.PARKED, 20, "parked", lambda: poses.append(session.last.dofs.copy()))
        assert legal_all_along(poses)  # to neutral through the full pipeline, then pure heave
        rolled = [x for x in poses if abs(x[ROLL]) > 1e-6]
        assert all(x[3] >= P.dof_min[3] - 1e-9 for x in rolled)  # no low heave while still rolled
        v = np.diff(np.array(poses), axis=0) * 60
        assert np.all(v <= P.velocity_max + 1e-6) and np.all(v >= P.velocity_min - 1e-6)
    finally:
        base.close()


def test_a_parked_tab_following_an_engaged_base_rises_without_a_jump():
    base = MoogBaseService(P, port=0, engage_delay=0.2, watchdog_s=0.5)
    peer = PeerHost(base.endpoint.address)
    session = Session(P)
    loop = Loop(NetworkRoles(moog_base=base), session)
    try:
        loop.run(2.5)
        session.park()
        loop.until(lambda: session.phase is Phase.PARKED, 15, "the tab parked")
        loop.until(lambda: peer.exchange(ENGAGE)["state"] == ENGAGED, 15, "the base engaged on its own model",
                   lambda: peer.exchange(ENGAGE))  # fmt: skip
        base.claim(session)
        session.follow_network(base)
        heave = []
        loop.run(4.0, lambda: (peer.exchange(NEW_POSITION), heave.append(session.last.dofs[3])))
        assert np.max(np.abs(np.diff(heave))) * 60 <= P.velocity_max[3] + 1e-6
        assert heave[-1] == pytest.approx(P.neutral[3], abs=1e-6)
    finally:
        peer.close()
        base.close()


def test_arming_while_the_base_still_parks_after_a_closed_tab_says_why():
    fake = FakeBase(engage_packets=5, park_packets=200)  # a slow park
    output = MoogOutput(P, *fake.address, token="t")
    a, b = Session(P), Session(P)
    loop = Loop(NetworkRoles(output=output), a, b)
    try:
        loop.run(2.5)
        assert output.arm(a, "t") is None
        loop.until(lambda: output.status()["phase"] == "streaming", 10, "streaming")
        output.forget(a)  # a's tab closed: parking, no session
        problem = output.arm(b, "t")
        assert problem is not None and "parking" in problem
    finally:
        output.close()
        fake.close()


def test_the_output_never_sends_two_commands_closer_than_a_period(streaming):
    loop, roles, output = streaming.loop, streaming.roles, streaming.output
    # The loop catching up after a stall: a burst of frames in a few milliseconds.
    for _ in range(5):
        for _ in range(12):
            result = loop.sim.step()
            roles.after_step(time.perf_counter(), result.sessions, [r.dofs for r in result.reports])
        loop.run(0.3)
    # On the sender's clock: never two commands closer than one period.
    sent = np.diff(np.array([t for t, _ in output.sent])[-80:])
    assert sent.min() >= 1 / 60, sent.min()
    # On the receiver's clock its own scheduling adds jitter (one datagram read late, the next
    # on time), but over the bursts the rate stays one per period: a burst of 12 per stall
    # would add ~55 commands to these 80.
    received = np.array(streaming.fake.times)[-81:]
    assert (received[-1] - received[0]) / 80 >= 0.97 / 60


def test_the_base_keeps_time_when_its_tab_switches_to_the_keyboard(engaged):
    """The holder leaves the network state: the base runs on its own model (its watchdog too)."""
    engaged.session.set_machine_state("keyboard")
    engaged.loop.run(1.0)  # no host packets meanwhile: the watchdog must still trip
    assert engaged.base.status()["state"] == "FAULT2"


def test_shutting_down_parks_an_engaged_base_rather_than_leaving_it_to_its_watchdog(streaming):
    streaming.output.close()  # Ctrl+C: the loop has stopped offering poses
    words = [w for w, _ in streaming.fake.received()]
    assert words[-1] == PARK and streaming.fake.state == IDLE
    assert streaming.output.status()["phase"] == "disarmed"


def test_shutting_down_with_no_base_answering_does_not_wait_for_a_park():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as nobody:
        nobody.bind(("127.0.0.1", 0))  # a port that receives but never answers
        output = MoogOutput(P, *nobody.getsockname(), token="t")
        output.arm(Session(P), "t")
        time.sleep(0.2)
        start = time.perf_counter()
        output.close()
        assert time.perf_counter() - start < 4.0


def test_persistent_errors_in_the_send_thread_end_in_a_plain_park(streaming, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("a bug")

    monkeypatch.setattr(streaming.output.host, "step", broken)
    streaming.loop.until(lambda: streaming.fake.received()[-1][0] == PARK, 5, "a PARK")
    assert streaming.output.status()["errors"] >= 30 and "a bug" in streaming.output.host.last_event
    monkeypatch.undo()


# ---- STOP never waits ------------------------------------------------------------------------------------
def _stop_to_park_ms(trials: int, hog: bool) -> np.ndarray:
    """ms from MoogOutput.stop() to the first PARK's arrival (kernel stamp) at a fake base, each
    trial stopped at a random moment of the period while armed; optionally with a thread
    hogging the GIL with pure Python work the whole time."""
    fake = FakeBase(engage_packets=1, park_packets=1)
    output = MoogOutput(P, *fake.address, token="t")
    session = Session(P)
    rng = np.random.default_rng(11)
    done = threading.Event()

    def hog_the_gil() -> None:
        while not done.is_set():
            sum(range(5000))

    hogger = threading.Thread(target=hog_the_gil, daemon=True)
    if hog:
        hogger.start()
    latencies = []
    try:
        for _ in range(trials):
            assert output.arm(session, "t") is None
            assert wait_until(lambda: output.host.phase in ("ramp", "streaming"), 5.0)
            time.sleep(rng.random() / 60)
            n = len(fake.received())
            start = time.perf_counter()
            output.stop()
            assert wait_until(lambda n=n: PARK in [w for w, _ in fake.received()[n:]], 2.0)
            with fake._lock:
                arrived = next(a for (w, _), a in zip(fake.commands[n:], fake.arrivals[n:], strict=True) if w == PARK)
            latencies.append(arrived - start)
            assert wait_until(lambda: output.host.phase == "disarmed", 5.0)
    finally:
        done.set()
        if hog:
            hogger.join()
        output.close()
        fake.close()
    return np.array(latencies) * 1000


@pytest.mark.parametrize("hog", [False, True], ids=["quiet", "gil-hog"])
def test_stop_sends_the_first_park_at_once_not_at_the_next_period(hog):
    ms = _stop_to_park_ms(60, hog)
    p50, p99 = np.percentile(ms, [50, 99])
    what = "GIL hogged" if hog else "quiet"
    print(f"stop -> first PARK arrival ({what}): p50 {p50:.2f} ms, p99 {p99:.2f} ms, max {ms.max():.2f} ms")
    # Measured here: p50 0.05-0.07 ms, p99 0.2-1.2 ms (before: p50 ~8-10 ms, p99 17 ms quiet and
    # 33 ms with the GIL hogged: the PARK waited for the thread's next period). Bounds a loaded
    # 2-core machine keeps, which still fail a stop that waits for the next period.
    assert p50 < 3.0 and p99 < 10.0, (p50, p99)


# ---- the virtual base's watchdog judges by arrival, not by when NVMP got round to it ----------------------
def test_a_host_on_time_is_not_faulted_by_a_stalled_base_and_one_that_stops_is():
    """The base's processing stalls 150 ms at a time (its lock held, as a busy process would)
    while a host sends on time: no watchdog fault. Then the host stops: a fault within the
    timeout (plus a tick and generous slack for a loaded machine)."""
    base = MoogBaseService(P, port=0, engage_delay=0.0, watchdog_s=0.1)
    roles = NetworkRoles(moog_base=base)
    loop = Loop(roles)
    host = StreamingHost(base.endpoint.address)
    done = threading.Event()
    stalls = []

    def stall() -> None:
        while not done.wait(0.25):
            with base._lock:
                time.sleep(0.15)
            stalls.append(1)

    staller = threading.Thread(target=stall, daemon=True)
    try:
        try:
            loop.until(lambda: ENGAGED in host.states, 15, "ENGAGED")
        except AssertionError:
            if host.max_gap > 0.09:  # the base rightly faulted a late host while it rose
                pytest.skip(f"the host itself was late ({host.max_gap * 1000:.0f} ms): the machine is too loaded")
            raise
        staller.start()
        loop.run(3.0)
        done.set()
        staller.join()
        status = base.status()
        if host.max_gap > 0.09:
            pytest.skip(f"the host itself was late ({host.max_gap * 1000:.0f} ms): the machine is too loaded")
        print(f"host's largest gap {host.max_gap * 1000:.0f} ms, {len(stalls)} stalls of 150 ms, {status['state']}")
        assert len(stalls) >= 5
        assert status["state"] == "ENGAGED" and status["counters"]["watchdog"] == 0, status
        host.stop()
        last = host.sent[-1]
        faulted = []

        def note_the_fault() -> None:
            if not faulted and base.base.state == FAULT2:
                faulted.append(time.perf_counter())

        loop.until(lambda: base.status()["state"] == "FAULT2", 2, "the watchdog", note_the_fault)
        delay = (faulted[0] if faulted else time.perf_counter()) - last
        print(f"host stopped -> watchdog fault after {delay * 1000:.0f} ms (timeout 100 ms)")
        assert delay < 0.1 + 0.15
    finally:
        done.set()
        host.close()
        base.close()


def test_wrong_operator_tokens_are_throttled_per_tab_and_overall():
    """Guessing as fast as possible: before, every guess was compared (2.2 million/s in process,
    2-4k/s through the GUI); now a wait doubles per wrong token per tab and all tabs together
    share a small budget, so a second of guessing gets a handful compared."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as nobody:
        nobody.bind(("127.0.0.1", 0))
        output = MoogOutput(P, *nobody.getsockname(), token="t")
        try:
            tabs = [Session(P) for _ in range(20)]  # new tabs get no fresh budget
            compared = tried = 0
            end = time.perf_counter() + 1.0
            while time.perf_counter() < end:
                for tab in tabs:
                    tried += 1
                    compared += output.arm(tab, f"guess{tried}") == "wrong operator token"
            print(f"wrong tokens compared in 1 s: {compared} of {tried} tried")
            assert compared <= 6 and tried > 1000
            problem = output.arm(tabs[0], "t")
            assert problem is not None and "try again in" in problem and not output.host.armed
            wait = float(problem.rpartition("in ")[2].split()[0])
            assert 0.5 <= wait <= 30
            time.sleep(wait + 0.1)
            assert output.arm(tabs[0], "t") is None and output.host.armed  # after the wait: it works
        finally:
            output.close(park_timeout=0)


def test_the_panels_stop_arm_and_reset_run_on_viser_s_event_loop_and_show_kernel_drops():
    """viser awaits coroutine-function callbacks on its event loop (viser/_gui_api.py) instead of
    queueing them in its shared thread pool behind other tabs' work."""
    import asyncio
    import contextlib
    import inspect

    from nvmp.web.network_panel import NetworkPanel

    class Widget(SimpleNamespace):
        def on_click(self, cb):
            self.callbacks.append(cb)

        on_update = on_click

    class Gui:
        def __init__(self):
            self.buttons = {}

        def add_folder(self, *a, **k):
            return contextlib.nullcontext()

        def add_html(self, content):
            return Widget(content=content, callbacks=[])

        def add_dropdown(self, label, options, initial_value):
            return Widget(value=initial_value, callbacks=[])

        def add_text(self, label, value):
            return Widget(value=value, callbacks=[])

        def add_button(self, label, **k):
            self.buttons[label.split(":")[0]] = w = Widget(callbacks=[])
            return w

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as nobody:
        nobody.bind(("127.0.0.1", 0))
        output = MoogOutput(P, *nobody.getsockname(), token="t")
        notes = []
        try:
            gui, session = Gui(), Session(P)
            panel = NetworkPanel(gui, session, [], output, lambda *a: notes.append(a))
            for name in ("Arm", "STOP", "Reset base faults"):
                assert inspect.iscoroutinefunction(gui.buttons[name].callbacks[0]), name
            panel.token.value = "t"
            asyncio.run(gui.buttons["Arm"].callbacks[0](SimpleNamespace(client=object())))
            assert output.host.armed
            asyncio.run(gui.buttons["STOP"].callbacks[0](SimpleNamespace(client=object())))
            assert output.host.phase == "parking" and notes[-1][0] == "Stop"
            assert "dropped by the kernel 0" in panel._status_html()
        finally:
            output.close(park_timeout=0)
