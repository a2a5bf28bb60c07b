"""A virtual Moog 6DOF2000E base: the machine state seen from the host, driving an NVMP platform.

`VirtualMoogBase.receive(datagram, now)` handles one host datagram and returns the reply;
`update(now, actual)` returns the pose the simulated platform should head for. Pure: no sockets,
no clocks (every time is an explicit `now`, in seconds), deterministic given the calls.

States (moog_interface constants), as a host sees them:

    POWER_UP --power_up_delay--> IDLE --START/ENGAGE--> STANDBY (engaging) --engage_delay--> ENGAGED
    ENGAGED --NEW_POSITION--> ENGAGED (new commanded pose, validated)
    STANDBY/ENGAGED --PARK--> PARKING --settled--> IDLE
    STANDBY/ENGAGED --no valid packet for watchdog_s--> FAULT2 + WATCHDOG bit, the platform parks
    any --DISABLE--> DISABLED, any --INHIBIT--> INHIBITED (the platform parks, commands ignored)
    FAULT*/DISABLED/INHIBITED --RESET--> IDLE; RESET also clears the latched fault bits

Decisions (the real base's exact behaviour is not public; [A] = NVMP's assumption):
- Reply policy: every 32-byte datagram gets a reply, even an invalid one (unknown word, NaN), so
  the host sees INVALID_FRAME; datagrams of any other size are counted and get no reply: they do
  not come from a Moog host, and replying would let any sender make the base talk [A].
- A position outside the interface's command range latches CMD_RANGE_ERR; one inside it but
  outside the DOF software limits or the legs latches ENVELOPE. Both are refused: the base holds
  its last valid commanded pose and stays in its state [A; the issue's "holds and reports"].
- Watchdog 0.1 s by default: six frames at 60 Hz, so a few late or lost frames pass but a host
  that stopped is caught within about 0.1 s of motion on stale data [A]. Only valid packets feed it.
  It is judged by when datagrams ARRIVED, not by when they were handled: `receive`'s `now` is the
  arrival (a shell passes the kernel's stamp), and `update`'s `heard` says up to when every
  datagram has been handed over. A shell whose listener lags (its process stalled) passes an
  earlier `heard`, so a host that sent on time is not faulted for NVMP's stall: the late
  datagrams, handled later with their arrival times, show the host was on time. The fault
  fires when heard (or a datagram's arrival) is more than watchdog_s past the last valid
  arrival.
- STANDBY is reported while engaging [A]. ENGAGED needs both engage_delay (11 s on hardware,
  short in tests) and the platform risen to neutral, so the host's stream never starts below the
  heave range.
- DOF mode only: the state word always carries MODE_DOF; LENGTH_MODE and MDA_MODE are refused
  with INVALID_FRAME. DOF_MODE is accepted but not required before ENGAGE [A].
- NEW_POSITION outside STANDBY/ENGAGED is ignored (hosts send neutral while IDLE to keep contact).
- Motion phases use the session's names so the shell can map them onto `Session.mode`: the
  platform rises from park to neutral and settles from neutral to park by pure heave (the settled
  pose lies below the heave software range), "normal" follows the commanded pose.
"""

from __future__ import annotations

import numpy as np

from nvmp.core.dofs import HEAVE
from nvmp.core.motion import limit_step
from nvmp.core.platform import Platform
from nvmp.formats import moog_interface as mi

ENGAGE_DELAY = 11.0  # s, observed on hardware [S: MCIS]
WATCHDOG_S = 0.1
# The caller's actual pose counts as arrived at a phase's target this close (rad, m).
ARRIVED = 1e-6
# DOF software limits accept float32 rounding of a pose on the limit (rad, m).
DOF_TOLERANCE = 1e-6
_STOPPED = frozenset({mi.FAULT1, mi.FAULT2, mi.FAULT3, mi.DISABLED, mi.INHIBITED})


class VirtualMoogBase:
    """The 6DOF2000E state machine with a platform that follows it (see the module docstring)."""

    def __init__(
        self,
        platform: Platform,
        *,
        revision: str = "E11",
        engage_delay: float = ENGAGE_DELAY,
        power_up_delay: float = 0.0,
        watchdog_s: float = WATCHDOG_S,
        rate_hz: float = 60.0,
    ) -> None:
        mi.to_moog(platform.neutral, revision)  # validates the revision
        self.platform = platform
        self.revision = revision
        self.engage_delay = float(engage_delay)
        self.power_up_delay = float(power_up_delay)
        self.watchdog_s = float(watchdog_s)
        self.dt = 1.0 / rate_hz
        self._neutral_heave = float(platform.neutral[HEAVE])
        self._range = mi.command_range(revision, self._neutral_heave)
        self._state = mi.POWER_UP
        self._faults = 0
        self.phase = "parked"  # parked, rising, normal, to_park, settling (as nvmp.sim.session's modes)
        self._commanded = platform.neutral.copy()
        self._pose = platform.park.copy()  # the platform's actual pose (feedback)
        self._velocity = np.zeros(6)
        self._t_start: float | None = None  # first `now` seen: power-up starts
        self._t_engage = 0.0
        self._t_valid = 0.0  # arrival of the last valid packet (watchdog)
        self._heard = -np.inf  # every datagram that arrived before this has been received (watchdog)
        self._t_update: float | None = None
        self._now = -np.inf
        self._reply: tuple[tuple, bytes] | None = None  # (faults, io, state) and the encoded reply
        self.last_error = ""
        self.counters: dict[str, int] = dict.fromkeys(
            ("packets", "valid", "size", "unknown word", "nan", "unsupported", "command range", "envelope",
             "ignored", "watchdog"), 0,
        )  # fmt: skip

    # ---- what the host and the GUI see ------------------------------------------------------
    @property
    def state(self) -> int:
        return self._state

    @property
    def state_name(self) -> str:
        return mi.STATE_NAMES[self._state]

    @property
    def faults(self) -> int:
        return self._faults

    @property
    def feedback(self) -> np.ndarray:
        """The actual pose, Moog order and convention (the reply's six floats)."""
        return mi.to_moog(self._pose, self.revision, self._neutral_heave)

    @property
    def pose(self) -> np.ndarray:
        """The actual pose, NVMP order and convention."""
        return self._pose.copy()

    @property
    def target(self) -> np.ndarray:
        """The pose the platform heads for now (always park, neutral or a validated pose)."""
        if self.phase in ("rising", "to_park"):
            return self.platform.neutral.copy()
        if self.phase in ("settling", "parked"):
            return self.platform.park.copy()
        return self._commanded.copy()

    def reply(self) -> bytes:
        io = mi.INFO_BASE_AT_HOME if self.phase == "parked" else 0
        key = (self._faults, io, self._state)
        # Encoded once per change: a flood of bad 32-byte packets each gets a reply, cheaply.
        if self._reply is None or self._reply[0] != key:
            self._reply = (key, mi.encode_reply(self._faults, io, self._state | mi.MODE_DOF, self.feedback))
        return self._reply[1]

    # ---- host datagrams -----------------------------------------------------------------------
    def receive(self, data: bytes, now: float) -> bytes | None:
        """Handle one datagram that arrived at `now`; the reply to send back, or None for a
        datagram of the wrong size. Datagrams come in arrival order; an arrival earlier than a
        previous `update`'s time (a lagging listener) is fine: the watchdog uses the arrival."""
        arrived = float(now)
        self._tick(arrived, arrived)
        self.counters["packets"] += 1
        try:
            cmd = mi.decode_command(data)
        except mi.PacketError as exc:
            self.counters[exc.kind] += 1
            self.last_error = str(exc)
            if exc.kind == "size":
                return None
            self._faults |= mi.INVALID_FRAME
            return self.reply()
        self.counters["valid"] += 1
        self._t_valid = max(self._t_valid, arrived)
        self._handle(cmd)
        return self.reply()

    def _handle(self, cmd: mi.Command) -> None:
        word, state = cmd.word, self._state
        if word == mi.RESET:
            self._faults = 0
            if state in _STOPPED:
                self._state = mi.IDLE
        elif state == mi.POWER_UP:
            self.counters["ignored"] += 1
        elif word in (mi.DISABLE, mi.INHIBIT):
            self._state = mi.DISABLED if word == mi.DISABLE else mi.INHIBITED
            self._settle()
        elif state in _STOPPED:
            self.counters["ignored"] += 1  # only RESET leaves these (PARK from a host is expected here)
        elif word in (mi.LENGTH_MODE, mi.MDA_MODE):
            self.counters["unsupported"] += 1
            self.last_error = f"{cmd.name} not supported (DOF mode only)"
            self._faults |= mi.INVALID_FRAME
        elif word == mi.DOF_MODE:
            pass  # already in DOF mode; the only mode
        elif word in (mi.START, mi.ENGAGE):
            if state == mi.IDLE:
                self._commanded = self.platform.neutral.copy()
                self._state, self._t_engage = mi.STANDBY, self._now
                self.phase = "rising" if self.phase in ("parked", "settling") else "normal"
            if self._state in (mi.STANDBY, mi.ENGAGED):
                self._command(cmd.dofs)  # the position an engage carries is the first commanded one
        elif word == mi.NEW_POSITION:
            if state in (mi.STANDBY, mi.ENGAGED):
                self._command(cmd.dofs)
        elif word == mi.PARK:
            if state in (mi.STANDBY, mi.ENGAGED):
                self._state = mi.PARKING
                self._settle()

    def _command(self, moog: np.ndarray) -> None:
        """Take a commanded position if it is within the command range, the DOF limits and the legs."""
        lo, hi = self._range
        if not (np.all(moog >= lo) and np.all(moog <= hi)):
            self._faults |= mi.CMD_RANGE_ERR
            self.counters["command range"] += 1
            self.last_error = "command outside the interface's range"
            return
        pose = mi.from_moog(moog, self.revision, self._neutral_heave)
        p = self.platform
        inside = np.all(pose >= p.dof_min - DOF_TOLERANCE) and np.all(pose <= p.dof_max + DOF_TOLERANCE)
        pose = p.clamp(pose)  # inside within float32 rounding: exactly inside from here
        if not (inside and p.is_legal(pose)):
            self._faults |= mi.ENVELOPE
            self.counters["envelope"] += 1
            self.last_error = "command outside the envelope"
            return
        self._commanded = pose

    def _settle(self) -> None:
        """Start parking: to neutral, then down by pure heave (from the pure-heave stretch: straight down)."""
        if self.phase == "normal":
            self.phase = "to_park"
        elif self.phase == "rising":
            self.phase = "settling"

    # ---- time ---------------------------------------------------------------------------------
    def _tick(self, now: float, heard: float | None = None) -> None:
        """Timers: power-up, watchdog (at `heard`, default now), end of engage, end of park.
        Time never runs backwards."""
        self._now = now = max(float(now), self._now)
        self._heard = max(float(now if heard is None else min(heard, now)), self._heard)
        if self._t_start is None:
            self._t_start = now
        state = self._state
        if state == mi.POWER_UP and now - self._t_start >= self.power_up_delay:
            self._state = mi.IDLE
        elif state in (mi.STANDBY, mi.ENGAGED) and self._heard - self._t_valid > self.watchdog_s:
            self._faults |= mi.WATCHDOG
            self._state = mi.FAULT2
            self.counters["watchdog"] += 1
            self.last_error = f"watchdog: no valid packet for {self.watchdog_s:g} s"
            self._settle()
        elif state == mi.STANDBY and now - self._t_engage >= self.engage_delay and self.phase == "normal":
            self._state = mi.ENGAGED
        elif state == mi.PARKING and self.phase == "parked":
            self._state = mi.IDLE

    def _advance_phase(self) -> None:
        if self.phase in ("normal", "parked") or np.max(np.abs(self._pose - self.target)) > ARRIVED:
            return
        self.phase = {"rising": "normal", "to_park": "settling", "settling": "parked"}[self.phase]

    def update(self, now: float, actual: np.ndarray | None = None, heard: float | None = None) -> np.ndarray:
        """Advance to `now`; return the target pose (NVMP) the simulated platform should head for.

        `actual` is the simulated platform's pose (NVMP) for the feedback and the park/rise phases.
        Without it the base moves its own model of the platform at the velocity and acceleration
        limits (nvmp.core.motion.limit_step), so it also works stand-alone. Pass it always or never.
        `heard`: every datagram that arrived before this time has been passed to `receive`
        (default `now`: a caller that delivers as datagrams come); the watchdog is judged there.
        """
        self._tick(now, heard)
        if actual is not None:
            actual = np.asarray(actual, dtype=np.float64)
            if actual.shape == (6,) and np.all(np.isfinite(actual)):
                self._pose = actual.copy()
            self._advance_phase()
        else:
            # Sub-steps of at most one frame; a long gap (a paused caller) moves at most 1 s.
            elapsed = 0.0 if self._t_update is None else min(max(now - self._t_update, 0.0), 1.0)
            while elapsed > 1e-12:
                dt = min(self.dt, elapsed)
                elapsed -= dt
                self._pose, self._velocity = limit_step(self.platform, self._pose, self._velocity, self.target, dt)
                self._advance_phase()
        self._t_update = self._now
        self._reply = None  # the pose may have moved
        self._tick(self._now, self._heard)
        return self.target
