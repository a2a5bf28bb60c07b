"""An independent Moog 6DOF2000E peer for the tests, written only from the documented layout.

Everything here comes from ../shared/reference/domain.md section 2 (struct ">I6fI" command,
">III6fI" reply, the command words, states and fault bits); it deliberately imports nothing from
nvmp, so a mistake shared by nvmp's encoder and decoder cannot hide behind a round trip.

- `PeerHost`: a host that drives a base over real loopback UDP.
- `FakeBase`: a minimal base on a thread (IDLE -> ENGAGED after a few ENGAGE/START packets,
  NEW_POSITION recorded, PARK -> IDLE after a few packets, optional injected fault), recording
  every command it receives.
"""

from __future__ import annotations

import socket
import struct
import sys
import threading
import time

CMD = struct.Struct(">I6fI")  # word; roll, pitch, heave, surge, yaw, lateral; spare
REPLY = struct.Struct(">III6fI")  # faults, discrete I/O, machine state; six feedback; spare

DISABLE, PARK, ENGAGE, START, LENGTH_MODE, DOF_MODE = 220, 210, 180, 175, 172, 170
RESET, INHIBIT, MDA_MODE, NEW_POSITION = 160, 150, 140, 130
POWER_UP, IDLE, STANDBY, ENGAGED, PARKING = 0, 1, 2, 3, 7
FAULT1, FAULT2, FAULT3, DISABLED, INHIBITED = 8, 9, 0xA, 0xB, 0xC
ESTOP, CMD_RANGE_ERR, INVALID_FRAME, WATCHDOG, ENVELOPE = 0x8000, 0x0200, 0x0100, 0x0080, 0x0002

# Kernel receive timestamps (Linux SO_TIMESTAMPNS, 35 in asm-generic/socket.h; Python does not
# name it): when a datagram ARRIVED, free of this process's own scheduling delay.
SO_TIMESTAMPNS = 35 if sys.platform.startswith("linux") else None
_TIMESPEC = struct.Struct("@ll")

# Neutral in Moog's E11 convention: heave z down, 0 at the settled bottom, neutral 0.2286 m up.
NEUTRAL_E11 = (0.0, 0.0, -0.2286, 0.0, 0.0, 0.0)


def command(word: int, dofs=NEUTRAL_E11) -> bytes:
    return CMD.pack(word, *dofs, 0)


def parse_reply(data: bytes) -> dict:
    faults, io, state, *feedback, _spare = REPLY.unpack(data)
    return {"faults": faults, "io": io, "state": state & 0x0F, "feedback": tuple(feedback)}


class PeerHost:
    """Sends commands to a base at `address` and reads its replies."""

    def __init__(self, address: tuple[str, int]) -> None:
        self.address = address
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(1.0)

    def exchange(self, word: int, dofs=NEUTRAL_E11) -> dict:
        """Send one command, return the reply (raises socket.timeout if none)."""
        return self.exchange_raw(command(word, dofs))

    def exchange_raw(self, data: bytes) -> dict:
        self.sock.sendto(data, self.address)
        return parse_reply(self.sock.recvfrom(2048)[0])

    def close(self) -> None:
        self.sock.close()


class StreamingHost:
    """A host on its own thread that keeps time whatever the base does: ENGAGE until a reply says
    ENGAGED, then NEW_POSITION at neutral, every `period` s on a fixed schedule, never waiting for
    a reply (replies are read without blocking). `sent` holds each send time (perf_counter)."""

    def __init__(self, address: tuple[str, int], period: float = 1 / 60) -> None:
        self.address, self.period = address, period
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.sent: list[float] = []
        self.states: list[int] = []  # the state of each reply, in order
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        word, k, start = ENGAGE, 0, time.perf_counter()
        while not self._stop.is_set():
            while True:
                try:
                    reply = parse_reply(self.sock.recv(2048))
                except (BlockingIOError, struct.error):
                    break
                except OSError:
                    return
                self.states.append(reply["state"])
                if reply["state"] == ENGAGED:
                    word = NEW_POSITION
            self.sent.append(time.perf_counter())
            try:
                self.sock.sendto(command(word), self.address)
            except OSError:
                pass
            k += 1
            self._stop.wait(max(0.0, start + k * self.period - time.perf_counter()))

    @property
    def max_gap(self) -> float:
        return max((b - a for a, b in zip(self.sent, self.sent[1:], strict=False)), default=0.0)

    def stop(self) -> None:
        """Stop sending (the socket stays open: the base's late replies are not refused)."""
        self._stop.set()
        self._thread.join(timeout=2.0)

    def close(self) -> None:
        self.stop()
        self.sock.close()


class FakeBase:
    """A fake real base on 127.0.0.1 (see the module docstring); `commands` is every (word, dofs) received."""

    def __init__(self, engage_packets: int = 5, park_packets: int = 3) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.address = self.sock.getsockname()
        self.engage_packets, self.park_packets = engage_packets, park_packets
        self.state, self.faults = IDLE, 0
        self.feedback = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # settled
        self.commands: list[tuple[int, tuple]] = []
        self.times: list[float] = []  # when each command was read (perf_counter)
        # When each command arrived (perf_counter), from the kernel's stamp where there is one.
        self.arrivals: list[float] = []
        self._stamped = False
        if SO_TIMESTAMPNS is not None:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                self._stamped = True
            except OSError:
                pass
        self.inject: tuple[int, int] | None = None  # (fault bits, state) to report from now on
        self._count = 0
        self._lock = threading.Lock()
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                data, ancillary, _flags, sender = self.sock.recvmsg(2048, 64)
            except (TimeoutError, OSError):
                continue
            read = time.perf_counter()
            arrived = read
            for level, kind, payload in ancillary:
                if self._stamped and level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, nsec = _TIMESPEC.unpack(payload[: _TIMESPEC.size])
                    # The stamp is wall-clock time: its age now, taken off the perf_counter now.
                    arrived = read - max(0.0, time.time() - (sec + nsec * 1e-9))
            if len(data) != CMD.size:
                continue
            word, *dofs, _spare = CMD.unpack(data)
            with self._lock:
                self.times.append(read)
                self.arrivals.append(arrived)
                self.commands.append((word, tuple(dofs)))
                self._advance(word, tuple(dofs))
                reply = REPLY.pack(self.faults, 0, self.state | 0x20, *self.feedback, 0)
            try:
                self.sock.sendto(reply, sender)
            except OSError:
                pass

    def _advance(self, word: int, dofs: tuple) -> None:
        if self.inject is not None:
            self.faults, self.state = self.inject
            return
        if word == RESET:
            self.faults, self.state = 0, IDLE
        elif self.state == IDLE and word in (ENGAGE, START):
            self.state, self._count = STANDBY, 0
        elif self.state == STANDBY:
            self._count += 1
            if self._count >= self.engage_packets:
                self.state, self.feedback = ENGAGED, NEUTRAL_E11
        elif self.state == ENGAGED and word == NEW_POSITION:
            self.feedback = dofs
        elif self.state == ENGAGED and word == PARK:
            self.state, self._count = PARKING, 0
        elif self.state == PARKING:
            self._count += 1
            if self._count >= self.park_packets:
                self.state, self.feedback = IDLE, (0.0,) * 6

    def received(self) -> list[tuple[int, tuple]]:
        with self._lock:
            return list(self.commands)

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=1.0)
        self.sock.close()


def wait_until(predicate, timeout: float = 2.0, interval: float = 0.002) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()
