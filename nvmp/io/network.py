"""The network roles of `nvmp serve`, on UDP as the hardware uses it (shell over the pure cores).

1. `MoogBaseService` (--moog-port): NVMP listens like a 6DOF2000E (nvmp/sim/moog_base.py). One
   virtual base per server. A tab that follows it (machine state "network", source "Moog base")
   is its platform: the base's target drives that session and that session's pose is the base's
   feedback. With no tab following, the base moves its own model of the platform, so a host
   program can run against it head-less. One tab at a time (the feedback is one platform's).
2. `FrameInputService` (--net-port): NVMP's own frames (nvmp/formats/net_frames.py: "NVMP", sequence,
   six float32 DOFs). Any number of tabs may follow the same stream; a stream that stops is stale
   after 0.25 s and the followers hold where they are.
3. `MoogOutput` (--moog-output HOST:PORT): NVMP as the host of a real base (nvmp/sim/moog_host.py),
   sending one tab's displayed motion at 60 Hz through the safety gate. Off unless that option
   is given. Only the operator arms it (the token given with --operator-token, or one printed at
   start); every tab has the stop button, which parks (a stop anybody can press is the safe side).
   If the armed tab closes, the base parks: nobody would be left watching it.

Sources plug into `Session.network`: `follow(pose)` returns the target (None: hold) and, for the
Moog base, its motion phase, which becomes the session's park/rise mode.
"""

from __future__ import annotations

import hmac
import secrets
import struct
import threading
import time
from collections import deque

import numpy as np

from nvmp.core.platform import Platform
from nvmp.formats import moog_interface as mi
from nvmp.formats.net_frames import NetworkInput
from nvmp.io.udp import UdpEndpoint, UdpSender
from nvmp.sim.moog_base import ENGAGE_DELAY, WATCHDOG_S, VirtualMoogBase
from nvmp.sim.moog_host import MoogHost
from nvmp.sim.session import Session

NET_PORT = 9910  # NVMP frames: not a Moog port, free of the usual services
# How far the virtual base's listener may lag behind (datagrams waiting, NVMP's process stalled)
# before the watchdog stops waiting for their arrival times and judges by the clock.
LISTENER_LAG_S = 1.0


class MoogBaseService:
    """The virtual 6DOF2000E on UDP; see the module docstring."""

    label = "Moog base"
    kind = "moog base"  # what a web worker, which holds no service, tells the roles apart by

    def __init__(
        self,
        platform: Platform,
        host: str = "127.0.0.1",
        port: int = mi.PORT,
        *,
        revision: str = "E11",
        engage_delay: float = ENGAGE_DELAY,
        watchdog_s: float = WATCHDOG_S,
    ) -> None:
        if not watchdog_s > 0:
            raise ValueError(f"the watchdog timeout must be > 0 s, not {watchdog_s}")
        self.watchdog_s = float(watchdog_s)
        self.base = VirtualMoogBase(platform, revision=revision, engage_delay=engage_delay, watchdog_s=watchdog_s)
        self._lock = threading.Lock()  # the listener's thread and the 60 Hz loop share the base
        self.holder: Session | None = None
        self._last_update = 0.0
        # Timed: the watchdog judges each datagram by its kernel arrival stamp (nvmp/io/udp.py).
        self.endpoint = UdpEndpoint(self._datagram, host, port, name="moog-base", timed=True)

    def _datagram(self, data: bytes, address: tuple[str, int], arrived: float) -> bytes | None:
        with self._lock:
            return self.base.receive(data, arrived)

    def _heard(self) -> float:
        """Up to when the base has heard every datagram: now if the listener has handed over all
        that arrived, else no later than the newest it handed over (the base's own arrival times
        say that), bounded by LISTENER_LAG_S so a listener that hangs cannot keep the watchdog
        from firing forever. Read before taking the lock: never waits for the listener."""
        now = time.perf_counter()
        return now if self.endpoint.caught_up() else now - LISTENER_LAG_S

    def follow(self, pose: np.ndarray) -> tuple[np.ndarray | None, str | None]:
        """The holder's target and phase this frame; its pose is the base's feedback."""
        heard = self._heard()
        with self._lock:
            self._last_update = time.perf_counter()
            target = self.base.update(self._last_update, pose, heard)
            return target, self.base.phase

    def tick(self) -> None:
        """No tab follows the base now: it moves its own model (called by the 60 Hz loop)."""
        heard = self._heard()
        with self._lock:
            self.base.update(time.perf_counter(), heard=heard)

    @property
    def follower(self) -> Session | None:
        """The tab that follows the base now. A holder that went on to another machine state
        has let go: Session drops its network source when it leaves "network"."""
        holder = self.holder
        return holder if holder is not None and holder.network is self else None

    def claim(self, session: Session) -> None:
        with self._lock:  # two tabs choosing Follow at once: one wins
            follower = self.follower
            if follower is not None and follower is not session:
                raise LookupError(f"the Moog base drives trainee #{follower.id}'s platform")
            self.holder = session

    def release(self, session: Session) -> None:
        with self._lock:
            if self.holder is session:
                self.holder = None

    def status(self) -> dict:
        address = "{}:{}".format(*self.endpoint.address)  # a system call: outside the lock
        with self._lock:
            b = self.base
            status = {
                "address": address,
                "state": b.state_name,
                "faults": mi.describe_faults(b.faults),
                "phase": b.phase,
                "holder": None if self.holder is None else self.holder.id,
                "counters": dict(b.counters),  # packets, valid, and each reason a datagram was refused
                "last_error": b.last_error,
                "watchdog_s": self.watchdog_s,
            }
        status["udp"] = self.endpoint.stats()  # its own lock: not under the base's
        return status

    def close(self) -> None:
        self.endpoint.close()


class FrameInputService:
    """NVMP frames on UDP, followed by any number of tabs; see the module docstring."""

    label = "NVMP frames"
    kind = "frames"

    def __init__(self, platform: Platform, host: str = "127.0.0.1", port: int = NET_PORT) -> None:
        self.platform = platform
        self.input = NetworkInput()
        self.endpoint = UdpEndpoint(self._datagram, host, port, name="nvmp-frames")

    def _datagram(self, data: bytes, address: tuple[str, int]) -> None:
        self.input.receive(data, time.perf_counter())  # PacketError: counted by the endpoint
        return None

    def follow(self, pose: np.ndarray) -> tuple[np.ndarray | None, str | None]:
        # A frame is a target like any other input: finite is checked by the decoder, the software
        # limits and the legs by the session's clamp and scaling.
        return self.input.pose(time.perf_counter()), None

    def claim(self, session: Session) -> None:
        pass  # a stream can be followed by many

    def release(self, session: Session) -> None:
        pass

    def status(self) -> dict:
        fresh = self.input.pose(time.perf_counter()) is not None
        return {"address": "{}:{}".format(*self.endpoint.address), "fresh": fresh, "udp": self.endpoint.stats()}

    def close(self) -> None:
        self.endpoint.close()


MAX_LEAD_S = 0.002  # the step-to-send delay counted on at most (a longer one is a preemption)
OUTPUT_ERRORS_TO_PARK = 30  # consecutive send-thread errors (0.5 s at 60 Hz) before a plain PARK
PARK_ON_EXIT_S = 30.0  # how long shutting down waits for an engaged base to park
EXIT_SILENCE_S = 2.0  # ... unless the base has not answered for this long


# Wrong operator tokens (arm, reset) are throttled: each source (a tab) waits THROTTLE_FIRST_S
# after its first wrong token, twice as long after each further one, up to THROTTLE_MAX_S; all
# sources together get at most THROTTLE_BURST wrong tokens at once and THROTTLE_RATE per second
# after that (new tabs get no fresh budget). While a wait runs no token is compared at all, the
# right one neither: it works once the wait is over. The price: a flood of wrong tokens also
# delays the operator's arm (never STOP, which needs no token).
THROTTLE_FIRST_S = 0.5
THROTTLE_MAX_S = 30.0
THROTTLE_BURST = 5
THROTTLE_RATE = 0.5  # wrong tokens per second, all sources together


class _Throttle:
    """Back-off for failed token checks, per source and global (see THROTTLE_*); thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._sources: dict[object, tuple[int, float]] = {}  # source -> (failures in a row, wait until)
        self._budget = float(THROTTLE_BURST)
        self._t_budget = time.monotonic()

    def _refill(self, now: float) -> None:
        self._budget = min(float(THROTTLE_BURST), self._budget + (now - self._t_budget) * THROTTLE_RATE)
        self._t_budget = now

    def wait(self, source: object, now: float) -> float:
        """Seconds before an attempt from `source` may be checked (0: now)."""
        with self._lock:
            self._refill(now)
            _, until = self._sources.get(source, (0, 0.0))
            overall = 0.0 if self._budget >= 1.0 else (1.0 - self._budget) / THROTTLE_RATE
            return max(until - now, overall, 0.0)

    def failed(self, source: object, now: float) -> None:
        with self._lock:
            self._refill(now)
            self._budget -= 1.0
            failures, _ = self._sources.get(source, (0, 0.0))
            delay = min(THROTTLE_FIRST_S * 2.0**failures, THROTTLE_MAX_S)
            self._sources[source] = (failures + 1, now + delay)
            if len(self._sources) > 1000:  # bounded: forget sources whose wait is long over
                self._sources = {k: v for k, v in self._sources.items() if v[1] > now - THROTTLE_MAX_S}

    def succeeded(self, source: object) -> None:
        with self._lock:
            self._sources.pop(source, None)


_NO_PARK = ("disarmed", "fault", "resetting")  # phases in which host.park() does nothing
_PARK_WORD = struct.pack(">I", mi.PARK)


class MoogOutput:
    """One tab's motion to a real 6DOF2000E through `MoogHost`'s sequence and safety gate.

    Commands go out from a thread of its own, never closer together than one period: the gate
    limits the motion per command, so a burst (the 60 Hz loop catching up after a stall) would
    multiply the real-time speed. The loop only `offer`s the armed tab's displayed pose and its
    time; if it stops offering (a failed frame, a closed tab), the gate sees a stale pose and
    holds, and the base keeps receiving commands (no watchdog fault from a hiccup of ours).
    """

    def __init__(
        self,
        platform: Platform,
        host: str,
        port: int,
        *,
        revision: str = "E11",
        token: str | None = None,
        rate_hz: float = 60.0,
    ) -> None:
        self.host = MoogHost(platform, revision=revision, rate_hz=rate_hz)
        self.period = 1.0 / rate_hz
        self.sender = UdpSender(host, port)
        self.token = token or secrets.token_urlsafe(12)
        self._throttle = _Throttle()
        self.session: Session | None = None  # the tab whose motion goes out
        self._lock = threading.Lock()
        self._offer: tuple[np.ndarray, float] | None = None  # (pose, time) from the loop
        self.bad_replies = 0
        self.errors = 0  # exceptions in the send thread (each also shown as the last event)
        # When each of the last commands left (perf_counter) and the pose it carried (NVMP DOFs):
        # the motion the base really got, which a receiver's clock only sees through its own
        # scheduling jitter.
        self.sent: deque[tuple[float, np.ndarray]] = deque(maxlen=600)
        # From reading the clock for a step to its send: the recent median is added to the step's
        # time, so the motion is reckoned over the gap the base will see.
        self._delays: deque[float] = deque(maxlen=15)
        self._lead = 0.0
        # STOP must not wait behind anything: stop() sets this flag (read by the thread without the
        # lock) and wakes the thread, which sends the first PARK at once instead of at its next period.
        self._park_requested = False
        self._wake = threading.Event()  # the thread waits on it between commands
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._run, name="nvmp-moog-output", daemon=True)
        self._thread.start()

    def authorised(self, token: str) -> bool:
        """The token is the operator's (constant-time compare; not throttled: see `_check`)."""
        return hmac.compare_digest(token.encode(), self.token.encode())

    def _check(self, token: str, source: object) -> str | None:
        """Why `token` from `source` is refused (throttled or wrong), or None if it is right."""
        now = time.monotonic()
        wait = self._throttle.wait(source, now)
        if wait > 0:
            return f"too many wrong operator tokens: try again in {wait:.1f} s"
        if not self.authorised(token):
            self._throttle.failed(source, now)
            return "wrong operator token"
        self._throttle.succeeded(source)
        return None

    def arm(self, session: Session, token: str) -> str | None:
        """Operator: send this session's motion. Returns why not, or None. Wrong tokens are
        throttled per tab and overall (THROTTLE_*)."""
        problem = self._check(token, ("session", session.id))
        if problem:
            return problem
        with self._lock:
            phase = self.host.phase
            if phase != "disarmed":
                if self.session is not None and self.session is not session:
                    return f"already armed for trainee #{self.session.id}'s platform; stop it first"
                if phase in ("parking", "fault", "resetting"):
                    return f"the motion base is {phase}; arm again once it is disarmed (Reset clears faults)"
                return None  # already armed for this platform
            self.session = session
            self._offer = None
            self.host.arm()
        return None

    def stop(self) -> None:
        """The stop button (anybody): park the base now. Never blocks (no lock is waited for)
        and waits for no other thread: the first PARK leaves from the caller's thread (under a
        busy thread each switch to another costs up to the 5 ms switch interval), and the output
        thread, woken at once, parks the host and sends PARK from then on.

        The output thread looks at the stop flag just before each send, so a command it decided
        before the stop is dropped; only one already past that look (a few bytecodes from its
        send) can still reach the base after this PARK, and the thread's own PARK follows it at
        once. The base ignores a position while it parks.
        """
        self._park_requested = True  # read by the thread without the lock
        try:
            # The phase and the last pose sent are read without the lock (attributes replaced
            # whole); an armed host parks whatever it is doing, as host.park() decides.
            if self.host.phase not in _NO_PARK:
                self.sender.send(mi.encode_command(mi.PARK, self.host.gate.moog))
            # The phase shows "parking" at once if the lock is free; if it is not, the thread parks.
            if self._lock.acquire(blocking=False):
                try:
                    self.host.park()
                finally:
                    self._lock.release()
        finally:
            self._wake.set()

    def reset(self, token: str, source: object = None) -> str | None:
        """Operator: clear the base's latched faults. `source` (e.g. the tab's session) keys the
        throttle of wrong tokens, as for arm()."""
        problem = self._check(token, ("session", source.id) if isinstance(source, Session) else source)
        if problem:
            return problem
        with self._lock:
            self.host.reset()
        return None

    def forget(self, session: Session) -> None:
        """The armed tab closed: park (nobody is left to press stop)."""
        with self._lock:
            if self.session is session:
                self.host.park()
                self.session = None
                self._park_requested = True  # the first PARK at once, as for stop()
                self._wake.set()

    def offer(self, now: float, desired: np.ndarray | None) -> None:
        """The loop's newest displayed pose of the armed tab (None: it has none this frame)."""
        if desired is not None:
            self._offer = (np.array(desired, dtype=float), now)  # replaced whole: safe across threads

    def _run(self) -> None:
        last = -np.inf
        failures = 0  # consecutive errors of the step below
        while True:
            self._wake.clear()  # before the checks: a stop() from here on wakes the wait below
            if self._closing.is_set():
                return
            urgent = self._park_requested
            self._park_requested = False
            # Never closer than one period to the previous command (a late wake-up is not caught
            # up), except the first PARK after a stop: it carries no motion.
            wait = last + self.period - time.perf_counter()
            if wait > 0 and not urgent:
                self._wake.wait(wait)
                continue
            try:
                # Spaced from when the previous command really left, not from when it was decided:
                # a thread preempted between the two must not send the next one early.
                last = self._step(urgent) or time.perf_counter()
                failures = 0
            except Exception as exc:  # a bug here must not end the commands (the base would fault)
                last = time.perf_counter()
                failures += 1
                self.errors += 1
                error = f"output error: {type(exc).__name__}: {exc}"
                self.host.last_event = error
                if failures >= OUTPUT_ERRORS_TO_PARK:
                    # Persistent: park the base with a plain PARK at the last pose sent, the one
                    # command that needs nothing of the code that is failing.
                    self.host.park()
                    self.host.last_event = f"{error} ({failures} in a row): parking"
                    self.sender.send(mi.encode_command(mi.PARK, self.host.gate.moog))

    def _replies(self) -> mi.Reply | None:
        """The newest reply waiting (decoded), counting unreadable ones."""
        reply = None
        for data in self.sender.receive():
            try:
                reply = mi.decode_reply(data)
            except mi.PacketError as exc:
                self.bad_replies += 1
                if exc.reply is not None:  # readable words, feedback not finite: the host parks
                    reply = exc.reply
        return reply

    def _step(self, park: bool = False) -> float | None:
        """One command to the base, if the host sequence has one. Returns when it left.

        `park`: a stop was requested; the PARK goes out before the replies are read, since each
        receive call gives the GIL away (one switch interval, 5 ms, under a busy thread).
        """
        reply = None if park else self._replies()
        offer = self._offer
        desired, desired_time = (None, None) if offer is None else offer
        with self._lock:
            if park:
                self.host.park()
            if self.session is None:
                desired = None
            # Sampled after the replies were read, plus the step's usual time to the send: the
            # gate reckons its motion over the gap the base will see (moog_host: real send times).
            now = time.perf_counter()
            command = self.host.step(now + self._lead, desired, reply, desired_time)
        if command is None:
            return None
        if self._park_requested and command[:4] != _PARK_WORD:
            return None  # a stop since this was decided: its PARK has left, no motion follows it
        sent = self.sender.send_timed(command)
        self._delays.append(sent - now)
        self._lead = min(float(np.median(self._delays)), MAX_LEAD_S)
        with self._lock:
            self.host.command_sent(sent)
        self.sent.append((sent, self.host.gate.pose.copy()))
        return sent

    def status(self) -> dict:
        with self._lock:
            status = self.host.status()
            status["session"] = None if self.session is None else self.session.id
        status["peer"] = "{}:{}".format(*self.sender.peer)
        status["udp"] = self.sender.stats()  # replies received, kernel_drops among them
        status["bad_replies"] = self.bad_replies
        status["errors"] = self.errors
        return status

    @property
    def moving(self) -> bool:
        """True while the base may be engaged by us: shutting down must park it first."""
        with self._lock:
            return self.host.phase in ("connecting", "engaging", "ramp", "streaming", "parking")

    def close(self, park_timeout: float = PARK_ON_EXIT_S) -> None:
        """Stop; an engaged base is parked first (up to `park_timeout` s), never left to its
        watchdog. A second Ctrl+C during the wait interrupts it."""
        try:
            if self.moving:
                self.stop()
                start = time.perf_counter()
                while self.moving and self._thread.is_alive():
                    now = time.perf_counter()
                    if now - start > park_timeout or self.host.reply_age(now) > EXIT_SILENCE_S:
                        break  # no base there (or it does not answer): nothing more to wait for
                    time.sleep(0.05)
        finally:  # also after a second Ctrl+C in the wait
            self._closing.set()
            self._wake.set()
            self._thread.join(timeout=2)
            self.sender.close()


class NetworkRoles:
    """The roles a server runs (any may be None), and what the 60 Hz loop does with them."""

    def __init__(
        self,
        moog_base: MoogBaseService | None = None,
        frames: FrameInputService | None = None,
        output: MoogOutput | None = None,
    ) -> None:
        self.moog_base, self.frames, self.output = moog_base, frames, output

    @classmethod
    def open(
        cls,
        platform: Platform,
        net_host: str = "127.0.0.1",
        moog_port: int | None = None,
        moog_revision: str = "E11",
        engage_delay: float = ENGAGE_DELAY,
        moog_watchdog: float = WATCHDOG_S,
        net_port: int | None = None,
        moog_output: tuple[str, int] | None = None,
        operator_token: str | None = None,
    ) -> NetworkRoles:
        """Each role only with its option; listeners bind net_host. OSError: a port could not be
        opened (the roles opened so far are closed again)."""
        roles = cls()
        try:
            if moog_port is not None:
                roles.moog_base = MoogBaseService(
                    platform, net_host, moog_port, revision=moog_revision, engage_delay=engage_delay,
                    watchdog_s=moog_watchdog,
                )  # fmt: skip
            if net_port is not None:
                roles.frames = FrameInputService(platform, net_host, net_port)
            if moog_output is not None:
                roles.output = MoogOutput(platform, *moog_output, revision=moog_revision, token=operator_token)
        except OSError:
            roles.close()
            raise
        return roles

    @property
    def sources(self) -> list[MoogBaseService | FrameInputService]:
        return [s for s in (self.moog_base, self.frames) if s is not None]

    def before_step(self) -> None:
        base = self.moog_base
        if base is None:
            return
        if base.follower is None:
            base.tick()  # nobody follows the virtual base now: it moves its own model

    def after_step(self, now: float, sessions: list[Session], displayed: list[np.ndarray]) -> None:
        """Offer the armed session's displayed pose to the output (its thread sends it)."""
        armed = None if self.output is None else self.output.session
        if armed is not None:  # nothing to look up on the ticks nobody is armed
            desired = next((d for s, d in zip(sessions, displayed, strict=True) if s is armed), None)
            self.output.offer(now, desired)

    def release(self, session: Session) -> None:
        """A tab closed."""
        if self.moog_base is not None:
            self.moog_base.release(session)
        if self.output is not None:
            self.output.forget(session)  # parks if this tab was armed

    def close(self, park_timeout: float = PARK_ON_EXIT_S) -> None:
        # The output first: while it parks a base (possibly this server's own virtual one) the
        # listeners are still there to answer it.
        try:
            if self.output is not None:
                self.output.close(park_timeout)
        finally:
            for role in (self.moog_base, self.frames):
                if role is not None:
                    role.close()
