"""The UDP shell on real loopback sockets: the endpoint, the sender, the three roles against each other.

The independent peer (tests/moog_test_peer.py, struct only) drives NVMP's virtual base and plays a
real base for NVMP's host; NVMP's host also drives NVMP's virtual base. A flood of bad packets is
counted without stopping anything.
"""

import math
import socket
import struct
import threading
import time

import moog_test_peer as peer
import numpy as np
import pytest

from nvmp import default_platform
from nvmp.formats import moog_interface as mi
from nvmp.formats.net_frames import SequenceFilter, decode_frame, encode_frame
from nvmp.io.udp import UdpEndpoint, UdpSender
from nvmp.sim.moog_base import VirtualMoogBase
from nvmp.sim.moog_host import MoogHost

P = default_platform()


class serve_base:  # noqa: N801 (used like a function in `with`)
    """The virtual base behind a listener, with a simulation thread updating it at 200 Hz the way the
    server's tick will (the handler only receives). The simulated platform is an ideal follower
    (actual = target) to keep the tests fast; its real motion is tested in test_moog_base.py."""

    def __init__(self, base):
        self.base, self.lock, self.running = base, threading.Lock(), True

        def handler(data, address):
            with self.lock:
                return base.receive(data, time.monotonic())

        self.endpoint = UdpEndpoint(handler, name="moog-base")
        self.thread = threading.Thread(target=self._simulate, daemon=True)
        self.thread.start()

    def _simulate(self):
        while self.running:
            with self.lock:
                self.base.update(time.monotonic(), self.base.target)
                self.ticks += 1
            time.sleep(0.005)

    ticks = 0

    def __enter__(self):
        return self.endpoint

    def __exit__(self, *exc):
        self.running = False
        self.thread.join()
        self.endpoint.close()


# ---- endpoint and sender ---------------------------------------------------------------------------
def test_endpoint_binds_loopback_and_replies_to_the_sender():
    with UdpEndpoint(lambda data, address: data.upper()) as ep:
        host, port = ep.address
        assert host == "127.0.0.1" and port > 0
        with UdpSender("127.0.0.1", port) as s:
            assert s.send(b"ping")
            assert peer.wait_until(lambda: ep.stats()["replies"] == 1)
            got = []
            assert peer.wait_until(lambda: got.extend(s.receive()) or got)
            assert got == [b"PING"]
            assert s.stats()["sent"] == 1 and s.stats()["received"] == 1
        stats = ep.stats()
        assert (stats["received"], stats["handled"], stats["alive"]) == (1, 1, True)
        assert stats["address"] == f"127.0.0.1:{port}"


def test_handler_errors_and_bad_packets_are_counted_never_raised():
    def handler(data, address):
        if data == b"boom":
            raise RuntimeError("handler bug")
        return decode_frame(data) and None

    with UdpEndpoint(handler) as ep, UdpSender(*ep.address) as s:
        for data in (b"boom", b"short", b"x" * 3000, encode_frame(1, [0, 0, 0, 0.2286, 0, 0]), b"XXXX" + b"\0" * 28):
            s.send(data)
        assert peer.wait_until(lambda: ep.stats()["received"] == 5)
        st = ep.stats()
        assert (st["handler_errors"], st["bad"], st["oversize"], st["handled"]) == (1, 2, 1, 1)
        assert st["bad_by_kind"] == {"size": 1, "magic": 1}
        assert st["alive"] and st["last_error"].startswith("bad magic")


def test_close_stops_the_thread_and_frees_the_port():
    ep = UdpEndpoint(lambda d, a: None)
    port = ep.port
    ep.close()
    ep.close()
    assert not ep.alive
    UdpEndpoint(lambda d, a: None, port=port).close()  # the port is free again


def test_busy_port_is_an_error():
    with UdpEndpoint(lambda d, a: None) as ep, pytest.raises(OSError):
        UdpEndpoint(lambda d, a: None, port=ep.port)


def test_sender_to_nobody_counts_errors():
    with UdpEndpoint(lambda d, a: None) as ep:
        port = ep.port
    with UdpSender("127.0.0.1", port) as s:
        for _ in range(5):
            s.send(b"x" * 32)
            s.receive()
        st = s.stats()
        assert st["sent"] + st["send_errors"] == 5 and st["send_errors"] + st["receive_errors"] >= 1


# ---- NVMP network frames over UDP ------------------------------------------------------------------
def test_network_frames_over_loopback():
    frames, lock = [], threading.Lock()
    seq = SequenceFilter()

    def handler(data, address):
        frame = decode_frame(data)
        with lock:
            if seq.accept(frame.sequence, time.monotonic()):
                frames.append(frame)

    with UdpEndpoint(handler, name="network") as ep, UdpSender(*ep.address) as s:
        for k in (1, 2, 2, 3, 1, 4):
            s.send(encode_frame(k, [0.01 * k, 0, 0, 0.2286, 0, 0]))
        s.send(struct.pack(">4sI6f", b"NVMP", 5, math.nan, 0, 0, 0, 0, 0))
        assert peer.wait_until(lambda: ep.stats()["received"] == 7)
    assert [f.sequence for f in frames] == [1, 2, 3, 4]
    assert seq.counters["duplicate"] == 1 and seq.counters["out of order"] == 1
    assert ep.stats()["bad_by_kind"] == {"nan": 1}


# ---- the independent peer drives NVMP's virtual base --------------------------------------------------
def test_peer_drives_the_virtual_base_through_the_full_sequence():
    base = VirtualMoogBase(P, engage_delay=0.1, watchdog_s=0.5)
    with serve_base(base) as ep:
        host = peer.PeerHost(ep.address)
        try:
            r = host.exchange(peer.DOF_MODE)
            assert (r["state"], r["faults"]) == (peer.IDLE, 0)
            assert r["feedback"] == (0.0,) * 6  # settled
            deadline = time.monotonic() + 2.0
            while r["state"] != peer.ENGAGED and time.monotonic() < deadline:
                r = host.exchange(peer.ENGAGE)
                time.sleep(0.01)
            assert r["state"] == peer.ENGAGED
            assert r["feedback"][2] == pytest.approx(-0.2286)
            # NEW_POSITION: roll 0.05 rad, pitch nose up 0.03 rad (Moog +pitch), lateral 0.02 m right.
            pose = (0.05, 0.03, -0.25, 0.01, 0.0, 0.02)
            for _ in range(5):
                r = host.exchange(peer.NEW_POSITION, pose)
                time.sleep(0.01)
            assert r["faults"] == 0 and r["state"] == peer.ENGAGED
            np.testing.assert_allclose(r["feedback"], pose, atol=1e-6)
            # In NVMP's convention: pitch -0.03 (front up), sway -0.02 (right), heave 0.25 up.
            np.testing.assert_allclose(base.pose, [0.05, -0.03, 0.0, 0.25, 0.01, -0.02], atol=1e-6)
            # Out of the envelope: refused with the fault bit, the base holds.
            r = host.exchange(peer.NEW_POSITION, (0.0, 0.0, -0.2286, 0.3, 0.0, 0.0))
            assert r["faults"] & peer.ENVELOPE and r["state"] == peer.ENGAGED
            np.testing.assert_allclose(r["feedback"], pose, atol=1e-6)
            r = host.exchange(peer.RESET)
            assert r["faults"] == 0
            deadline = time.monotonic() + 2.0
            while r["state"] != peer.IDLE and time.monotonic() < deadline:
                r = host.exchange(peer.PARK)
                time.sleep(0.01)
            assert (r["state"], r["faults"], r["feedback"]) == (peer.IDLE, 0, (0.0,) * 6)
            assert r["io"] & 0x01  # base at home
        finally:
            host.close()


def test_virtual_base_watchdog_over_loopback():
    base = VirtualMoogBase(P, engage_delay=0.0, watchdog_s=0.1)
    with serve_base(base) as ep:
        host = peer.PeerHost(ep.address)
        try:
            r = host.exchange(peer.ENGAGE)
            deadline = time.monotonic() + 1.0
            while r["state"] != peer.ENGAGED and time.monotonic() < deadline:
                time.sleep(0.01)
                r = host.exchange(peer.ENGAGE)
            assert r["state"] == peer.ENGAGED
            time.sleep(0.2)  # the host stops streaming
            r = host.exchange(peer.NEW_POSITION)
            assert r["state"] == peer.FAULT2 and r["faults"] & peer.WATCHDOG
        finally:
            host.close()


# ---- NVMP's host against the independent fake base, and against NVMP's virtual base -------------------------
def run_host(host, address, desired, seconds, stop_when=None, rate=200.0):
    """Run `host` against the base at `address` in real time; returns the commands sent."""
    sent = []
    with UdpSender(*address) as link:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            now = time.monotonic()
            replies = link.receive()
            reply = mi.decode_reply(replies[-1]) if replies else None
            cmd = host.step(now, desired, reply)
            if cmd is not None:
                link.send(cmd)
                sent.append(cmd)
            if stop_when is not None and stop_when():
                break
            time.sleep(1 / rate)
    return sent


def test_host_sequence_against_the_independent_fake_base():
    fake = peer.FakeBase(engage_packets=5, park_packets=3)
    host = MoogHost(P, ramp_speed=1.0)
    desired = P.neutral + [0.04, 0, 0, 0, 0.02, 0]
    try:
        assert run_host(host, fake.address, desired, 0.2) == []  # not armed: silent
        host.arm()
        run_host(host, fake.address, desired, 2.0, stop_when=lambda: host.phase == "streaming")
        assert host.phase == "streaming"
        run_host(host, fake.address, desired, 0.2)
        host.park()
        run_host(host, fake.address, desired, 2.0, stop_when=lambda: host.phase == "disarmed")
        assert host.phase == "disarmed" and host.last_event == "parked"
        got = fake.received()
    finally:
        fake.close()
    words = [w for w, _ in got]
    # The documented order: DOF_MODE ... ENGAGE ... NEW_POSITION ... PARK, each block contiguous.
    blocks = [w for k, w in enumerate(words) if k == 0 or w != words[k - 1]]
    assert blocks == [peer.DOF_MODE, peer.ENGAGE, peer.NEW_POSITION, peer.PARK]
    for w, dofs in got:
        if w in (peer.DOF_MODE, peer.ENGAGE):
            assert dofs == pytest.approx(peer.NEUTRAL_E11, abs=1e-7)
    stream = np.array([d for w, d in got if w == peer.NEW_POSITION])
    # Independently of nvmp: Moog order roll, pitch, heave, surge, yaw, lateral; E11 heave about -0.2286.
    np.testing.assert_allclose(stream[-1], [0.04, 0, -0.2286, 0.02, 0, 0], atol=1e-6)
    # No command moves further than the velocity limits allow over two periods: the host steps
    # over the real time since its previous command (late ones further), never more than that.
    step = np.abs(np.diff(stream, axis=0)).max(axis=0)
    per_second = np.array([30, 30, 0, 0, 40, 0]) * math.pi / 180 + [0, 0, 0.3, 0.5, 0, 0.5]
    assert np.all(step <= per_second * 2 / 60 + 1e-6)


def test_host_parks_on_an_injected_fault_from_the_fake_base():
    fake = peer.FakeBase(engage_packets=2)
    host = MoogHost(P)
    try:
        host.arm()
        run_host(host, fake.address, P.neutral, 2.0, stop_when=lambda: host.phase in ("ramp", "streaming"))
        fake.inject = (peer.ENVELOPE, peer.FAULT2)
        run_host(host, fake.address, P.neutral, 1.0, stop_when=lambda: host.phase == "fault")
        assert host.phase == "fault"
        assert fake.received()[-1][0] == peer.PARK
    finally:
        fake.close()


def test_nvmp_host_drives_nvmp_virtual_base():
    base = VirtualMoogBase(P, engage_delay=0.1, watchdog_s=0.5)
    host = MoogHost(P, ramp_speed=1.0)
    desired = P.neutral + [0.03, -0.02, 0.02, 0.01, 0.01, -0.01]
    with serve_base(base) as ep:
        host.arm()
        run_host(host, ep.address, desired, 2.5, stop_when=lambda: host.phase == "streaming")
        assert host.phase == "streaming" and base.state == mi.ENGAGED
        run_host(host, ep.address, desired, 2.0, stop_when=lambda: np.allclose(base.pose, desired, atol=1e-6))
        np.testing.assert_allclose(base.pose, desired, atol=1e-6)
        host.park()
        run_host(host, ep.address, desired, 2.0, stop_when=lambda: host.phase == "disarmed")
        assert host.phase == "disarmed" and base.state == mi.IDLE and base.faults == 0
        assert base.counters["envelope"] == 0 and base.counters["valid"] == base.counters["packets"]


# ---- a flood of bad packets --------------------------------------------------------------------------------
def test_flood_of_bad_packets_is_counted_and_the_base_keeps_working():
    base = VirtualMoogBase(P, engage_delay=0.0)
    bad = [
        b"", b"\0", b"\0" * 31, b"\0" * 33, b"\xff" * 2000, b"\0" * 3000,
        struct.pack(">I6fI", 999, 0, 0, 0, 0, 0, 0, 0),
        struct.pack(">I6fI", 130, math.nan, 0, 0, 0, 0, 0, 0),
    ]  # fmt: skip
    served = serve_base(base)
    with served as ep:
        flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        flood.bind(("127.0.0.1", 0))
        try:
            start, ticks = time.monotonic(), served.ticks
            for k in range(10_000):
                flood.sendto(bad[k % len(bad)], ep.address)
                if k % 100 == 99:  # 10,000 packets/s
                    time.sleep(max(0.0, start + (k + 1) / 10_000 - time.monotonic()))
            elapsed = time.monotonic() - start
            ticks = served.ticks - ticks
            previous = -1
            while previous != ep.stats()["received"]:  # until the listener has drained everything
                previous = ep.stats()["received"]
                time.sleep(0.05)
            # Nothing moved: the flood carried no valid command; the simulation kept ticking.
            assert base.state == mi.IDLE and base.phase == "parked" and base.faults == mi.INVALID_FRAME
            assert np.array_equal(base.target, P.park) and np.array_equal(base.pose, P.park)
            assert ticks > 0.25 * 200 * elapsed, ticks
            # Valid packets right after are still handled (and bring the kernel's drop count along).
            host = peer.PeerHost(ep.address)
            try:
                assert host.exchange(peer.RESET)["faults"] == 0
                assert host.exchange(peer.ENGAGE)["state"] in (peer.STANDBY, peer.ENGAGED)
            finally:
                host.close()
        finally:
            flood.close()
        st = ep.stats()
        assert elapsed < 2.0 and st["alive"] and st["handler_errors"] == 0
        assert st["received"] + st["kernel_drops"] == 10_002  # every datagram counted, dropped ones too
        c = base.counters
        assert st["oversize"] + c["size"] + c["unknown word"] + c["nan"] + c["valid"] == st["received"]
        assert c["valid"] == 2
        assert base.faults == 0 and base.state in (mi.STANDBY, mi.ENGAGED)


# ---- arrival times and kernel drops ----------------------------------------------------------------------
def test_a_timed_handler_gets_each_datagrams_arrival_not_when_it_was_handled():
    """Five datagrams sent at once to a handler that takes 40 ms each: handled 40 ms apart, but
    each carries its arrival (the kernel's stamp on Linux), all within a few ms of the send."""
    handled, arrivals, release = [], [], threading.Event()

    def slow(data, address, arrived):
        release.wait(2.0)
        time.sleep(0.04)
        handled.append(time.perf_counter())
        arrivals.append(arrived)

    with UdpEndpoint(slow, timed=True) as ep, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        assert ep.caught_up()
        # The kernel turns stamping on a moment after the first socket asks (deferred work):
        # datagrams before that are stamped when read.
        time.sleep(0.2)
        start = time.perf_counter()
        for k in range(5):
            s.sendto(bytes([k]), ep.address)
        sent = time.perf_counter()
        time.sleep(0.05)
        assert not ep.caught_up()  # one in the handler's hands, four waiting
        release.set()
        assert peer.wait_until(lambda: len(handled) == 5 and ep.caught_up(), 3.0)
    assert handled[-1] - handled[0] > 0.15
    assert all(start - 1e-3 <= a <= sent + 5e-3 for a in arrivals), [a - start for a in arrivals]
    assert arrivals == sorted(arrivals)


def test_a_flood_into_a_small_buffer_while_the_handler_is_slow_counts_the_kernels_drops():
    """2,000 datagrams as fast as possible into a 4 KB receive buffer, the handler taking 1 ms
    each: most are dropped by the kernel, and the count says how many (received + dropped =
    sent; the count rides on the next datagram read, so one more follows after a pause)."""

    def slow(data, address):
        time.sleep(0.001)

    with UdpEndpoint(slow, receive_buffer=4096) as ep, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for k in range(2000):
            s.sendto(k.to_bytes(4, "big") * 8, ep.address)
        assert peer.wait_until(lambda: not ep.stats()["received"] or ep.caught_up(), 10.0)
        time.sleep(0.1)
        s.sendto(b"last", ep.address)
        assert peer.wait_until(lambda: ep.caught_up() and ep.stats()["handled"] == ep.stats()["received"], 5.0)
        time.sleep(0.05)
        st = ep.stats()
    print(f"sent 2001, received {st['received']}, kernel drops {st['kernel_drops']}")
    assert st["kernel_drops"] > 1000
    assert st["received"] + st["kernel_drops"] == 2001


def test_the_sender_counts_replies_the_kernel_dropped():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as base:
        base.bind(("127.0.0.1", 0))
        with UdpSender(*base.getsockname()) as link:
            link._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a tiny buffer
            link.send(b"hello")
            _, host = base.recvfrom(64)
            for _ in range(500):
                base.sendto(b"x" * 32, host)  # nobody reads meanwhile: most are dropped
            time.sleep(0.05)
            got = len(link.receive())
            base.sendto(b"last", host)
            time.sleep(0.05)
            got += len(link.receive())
            st = link.stats()
    assert st["kernel_drops"] > 0 and got + st["kernel_drops"] == 501, (got, st)
