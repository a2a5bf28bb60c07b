"""Thin UDP shell for the network roles: a listener thread and a host-side sender.

`UdpEndpoint` binds (loopback unless told otherwise), receives on a daemon thread and hands each
datagram to `handler(data, address) -> reply | None`; a reply goes back to the sender. The core
objects (nvmp.sim.moog_base, nvmp.formats.net_frames) do the decoding; this module only moves bytes and
counts what happens, so a bad packet, a handler bug or a flood never stops the loop:

- datagrams are drained non-blocking in bursts, the thread waits in select() between them;
- anything longer than `max_datagram` (2048) is counted as oversize and dropped undecoded;
- datagrams the kernel dropped because the buffer was full are counted too (Linux);
- a handler raising PacketError is counted by its kind; any other exception is counted and its
  text kept as last_error, never raised;
- `stats()` is a plain dict for the GUI: received, handled, bad by kind, packets/s, last error.

The handler runs on the endpoint's thread: it must be quick and must lock what it shares.

Arrival times (`timed=True`: `handler(data, address, arrived)`): when the datagram reached the
socket, on the time.perf_counter() clock, not when this thread got round to it, so a stall of
the process (the GIL held elsewhere, a lock, a slow handler) does not look like a late sender.
On Linux it is the kernel's receive stamp (SO_TIMESTAMPNS), which is CLOCK_REALTIME: it is
converted by its age, `perf_counter() - (time.time() - stamp)`, both clocks read together right
after the receive. Error bound: the two clock reads (~1 us apart) plus any change of the
realtime clock during the datagram's wait in the buffer: an NTP slew (at most 500 ppm, 0.05 ms
on a 100 ms wait) or a step (settimeofday): an age below 0 is taken as 0 and one above
MAX_AGE as MAX_AGE, so a stepped clock can misdate a datagram by at most MAX_AGE. Without
kernel stamps the arrival is the receive time (the old behaviour); so it is for the first
datagrams after the first stamping socket of the machine opens (the kernel turns stamping on by
deferred work). `caught_up()` tells a
timer whether every datagram that arrived so far has been handed over (see its docstring).
"""

from __future__ import annotations

import select
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable

from nvmp.formats.moog_interface import PacketError

MAX_DATAGRAM = 2048
BURST = 256  # datagrams per drain before looking at the close flag again
RECEIVE_BUFFER = 1 << 20  # kernel buffer asked for: a 10,000 packets/s flood fits a long pause

Handler = Callable[[bytes, tuple[str, int]], bytes | None]
TimedHandler = Callable[[bytes, tuple[str, int], float], bytes | None]  # + arrival (perf_counter s)
MAX_AGE = 5.0  # s: a kernel stamp older than this is taken as this old (a stepped wall clock)
# Linux reports how many datagrams the kernel dropped for a full receive buffer (SO_RXQ_OVFL, 40 in
# asm-generic/socket.h; Python does not name it) with each datagram: a flood's losses get counted too.
_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40 if sys.platform.startswith("linux") else None)
# Kernel receive stamps, struct timespec (SO_TIMESTAMPNS, 35 in asm-generic/socket.h; unnamed too).
_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
_TIMESPEC = struct.Struct("@ll")
_ANCILLARY = socket.CMSG_SPACE(4) + socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0


def _enable(sock: socket.socket, option: int | None) -> bool:
    """Turn on a SOL_SOCKET ancillary-data option (drop counts, arrival stamps) where the system
    has it; False where it does not."""
    if option is None or not _ANCILLARY:
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, option, 1)
    except OSError:
        return False
    return True


class _Counters:
    """Counters written by one thread and read by others (a lock keeps the snapshot consistent)."""

    def __init__(self, *names: str) -> None:
        self._lock = threading.Lock()
        self._n = dict.fromkeys(names, 0)
        self.bad: dict[str, int] = {}
        self.last_error = ""
        self._second = int(time.monotonic())
        self._this_second = 0
        self.per_second = 0

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._n[name] += n

    def packet(self) -> None:
        now = int(time.monotonic())
        with self._lock:
            self._n["received"] += 1
            if now != self._second:
                self.per_second = self._this_second if now == self._second + 1 else 0
                self._second, self._this_second = now, 0
            self._this_second += 1

    def set(self, name: str, value: int) -> None:
        with self._lock:
            self._n[name] = value

    def error(self, name: str, text: str, kind: str | None = None) -> None:
        with self._lock:
            self._n[name] += 1
            if kind is not None:
                self.bad[kind] = self.bad.get(kind, 0) + 1
            self.last_error = text

    def snapshot(self) -> dict:
        with self._lock:
            rate = self.per_second if int(time.monotonic()) <= self._second + 1 else 0
            return {**self._n, "bad_by_kind": dict(self.bad), "last_error": self.last_error, "packets_per_s": rate}


class UdpEndpoint:
    """A UDP listener on a daemon thread; see the module docstring. Port 0 picks a free port."""

    def __init__(
        self,
        handler: Handler | TimedHandler,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        name: str = "udp",
        max_datagram: int = MAX_DATAGRAM,
        timed: bool = False,
        receive_buffer: int = RECEIVE_BUFFER,
    ) -> None:
        self.handler = handler
        self.timed = timed
        self.name = name
        self.max_datagram = max_datagram
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
            self._sock.bind((host, port))
        except OSError:
            self._sock.close()
            raise
        self._sock.setblocking(False)
        self._drops = _enable(self._sock, _RXQ_OVFL)
        self._stamps = timed and _enable(self._sock, _TIMESTAMPNS)
        # Held from each receive until its handler returns: `caught_up()` can tell "nothing is
        # waiting" from "one datagram is in this thread's hands".
        self._delivering = threading.Lock()
        self.counters = _Counters(
            "received", "handled", "bad", "oversize", "handler_errors", "replies", "send_errors", "kernel_drops"
        )
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"nvmp-{name}", daemon=True)
        self._thread.start()

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port): the real port when 0 was asked for."""
        return self._sock.getsockname()[:2]

    @property
    def port(self) -> int:
        return self.address[1]

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        sock = self._sock
        while not self._closed.is_set():
            try:
                ready, _, _ = select.select([sock], [], [], 0.05)
            except (OSError, ValueError):  # closed under us
                return
            if not ready:
                continue
            for _ in range(BURST):
                with self._delivering:
                    try:
                        received = self._receive(sock)
                    except BlockingIOError:
                        break
                    except OSError as exc:  # e.g. ICMP errors reported on a later receive
                        if self._closed.is_set():
                            return
                        self.counters.error("send_errors", f"{type(exc).__name__}: {exc}")
                        continue
                    self._one(*received)

    def _receive(self, sock: socket.socket) -> tuple[bytes, tuple[str, int], float]:
        """One datagram: (data, address, arrival on the perf_counter clock)."""
        if not (self._drops or self._stamps):
            data, address = sock.recvfrom(self.max_datagram + 1)
            return data, address, time.perf_counter()
        data, ancillary, _flags, address = sock.recvmsg(self.max_datagram + 1, _ANCILLARY)
        now, wall = time.perf_counter(), time.time()  # together: the realtime -> perf_counter offset
        arrived = now
        for level, kind, payload in ancillary:
            if level != socket.SOL_SOCKET:
                continue
            if kind == _RXQ_OVFL and len(payload) >= 4:
                self.counters.set("kernel_drops", struct.unpack("=I", payload[:4])[0])
            elif kind == _TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
                sec, nsec = _TIMESPEC.unpack(payload[: _TIMESPEC.size])
                arrived = now - min(max(wall - (sec + nsec * 1e-9), 0.0), MAX_AGE)
        return data, address, arrived

    def caught_up(self) -> bool:
        """True if every datagram that arrived before this call has been handled (its handler
        returned). Never blocks: False while this thread is receiving or handling one, or while
        one waits in the buffer. A timer judging a sender's silence (a watchdog) may judge it up
        to the time read before this call when True; when False it must wait for the arrivals."""
        if not self._delivering.acquire(blocking=False):
            return False
        try:
            ready, _, _ = select.select([self._sock], [], [], 0)
            return not ready
        except (OSError, ValueError):  # closed: nothing more will arrive
            return True
        finally:
            self._delivering.release()

    def _one(self, data: bytes, address: tuple[str, int], arrived: float) -> None:
        c = self.counters
        c.packet()
        if len(data) > self.max_datagram:
            c.error("oversize", f"datagram over {self.max_datagram} bytes from {address[0]}")
            return
        try:
            reply = self.handler(data, address, arrived) if self.timed else self.handler(data, address)
        except PacketError as exc:
            c.error("bad", str(exc), exc.kind)
            return
        except Exception as exc:  # a handler bug must not stop the listener
            c.error("handler_errors", f"{type(exc).__name__}: {exc}")
            return
        c.add("handled")
        if reply:
            try:
                self._sock.sendto(reply, address)
                c.add("replies")
            except OSError as exc:  # full buffer, unreachable sender: count, carry on
                c.error("send_errors", f"{type(exc).__name__}: {exc}")

    def stats(self) -> dict:
        """Counters for the GUI: received, handled, bad (bad_by_kind), oversize, handler_errors, replies,
        send_errors, kernel_drops (Linux), last_error, packets_per_s (the last full second), address, alive."""
        host, port = self.address if not self._closed.is_set() else ("", 0)
        return {"name": self.name, "address": f"{host}:{port}", "alive": self.alive, **self.counters.snapshot()}

    def close(self) -> None:
        """Stop the thread and close the socket (idempotent)."""
        self._closed.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> UdpEndpoint:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class UdpSender:
    """The host side: sends to (host, port) and drains replies without blocking.

    The socket is connected to the peer, so the kernel picks the local address and only the
    peer's datagrams are received: it listens on no other address.
    """

    def __init__(self, host: str, port: int, *, max_datagram: int = MAX_DATAGRAM) -> None:
        self.max_datagram = max_datagram
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.connect((host, port))
        except OSError:
            self._sock.close()
            raise
        self._sock.setblocking(False)
        self.peer: tuple[str, int] = self._sock.getpeername()[:2]  # kept: still known once closed
        self.counters = _Counters("sent", "send_errors", "received", "oversize", "receive_errors", "kernel_drops")
        # The base's replies the kernel dropped (buffer full: this side stalled).
        self._drops = _enable(self._sock, _RXQ_OVFL)

    def send(self, data: bytes) -> bool:
        try:
            self._sock.send(data)
        except OSError as exc:  # refused (nobody there yet), buffer full: count and carry on
            self.counters.error("send_errors", f"{type(exc).__name__}: {exc}")
            return False
        self.counters.add("sent")
        return True

    def send_timed(self, data: bytes) -> float:
        """Send; returns when it left (perf_counter read just before the call: the send gives the
        GIL away, and reading the clock after it would add another thread's turn of up to 5 ms)."""
        t = time.perf_counter()
        self.send(data)
        return t

    def receive(self, limit: int = 1000) -> list[bytes]:
        """Every datagram waiting (at most `limit`), oldest first; oversize ones are counted and dropped."""
        out: list[bytes] = []
        while len(out) < limit:
            try:
                if self._drops:  # one system call either way; the count rides along
                    data, ancillary, _flags, _address = self._sock.recvmsg(self.max_datagram + 1, _ANCILLARY)
                    for level, kind, payload in ancillary:
                        if level == socket.SOL_SOCKET and kind == _RXQ_OVFL and len(payload) >= 4:
                            self.counters.set("kernel_drops", struct.unpack("=I", payload[:4])[0])
                else:
                    data = self._sock.recv(self.max_datagram + 1)
            except BlockingIOError:
                break
            except OSError as exc:
                self.counters.error("receive_errors", f"{type(exc).__name__}: {exc}")
                break
            self.counters.packet()
            if len(data) > self.max_datagram:
                self.counters.error("oversize", f"datagram over {self.max_datagram} bytes")
                continue
            out.append(data)
        return out

    def stats(self) -> dict:
        return self.counters.snapshot()

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> UdpSender:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
