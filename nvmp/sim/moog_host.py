"""NVMP as the host of a real Moog 6DOF2000E: the command sequence and the safety gate.

`MoogHost.step(now, desired, reply)` is called once per frame (60 Hz) and returns the 32-byte
command to send, or None to send nothing. Pure: no sockets, no clocks.

Phases (the host sequence that works on hardware, ../shared/reference/domain.md section 2):

    disarmed --arm()--> connecting: DOF_MODE holding neutral until a reply arrives
      -> engaging: ENGAGE holding neutral until the base reports ENGAGED (engage_timeout: park)
      -> ramp: NEW_POSITION toward the desired pose at ramp_speed of the velocity limits, until
         caught up (or ramp_timeout)
      -> streaming: NEW_POSITION at the full limits
    park() (the stop button), a FAULT state, any latched fault bit, the base leaving ENGAGED or
    no reply for reply_timeout, or a reply whose feedback is not finite -> parking: PARK until
    IDLE -> disarmed (again only by arm()), or fault (PARK, forever) when the base is in a FAULT
    state or has latched faults; reset() (an operator action) sends RESET until they clear ->
    disarmed.
    The ramp starts from the pose the base reports when it engages (its neutral may not be exactly
    NVMP's: domain.md gives -0.2286 m and -0.220775 m), not from NVMP's neutral, so the first
    NEW_POSITION is one limited step from where the base really is. A base that reports ENGAGED
    already on connecting (another host is driving it, or its state is unknown) is parked, not
    taken over: its velocity is unknown, so no first command could be known to be safe. So is a
    base engaged in any mode but DOF mode.

Before arm() nothing is sent: only an operator starts talking to a real base.

The safety gate (`SafetyGate`) decides every pose sent. A desired pose is taken as the new target
only if it is finite, fresh (desired_time no older than stale_s), within the DOF software limits,
the interface's command range and every leg within its limits, with a small margin; otherwise the
last accepted target holds and the reason is counted. The pose sent each frame is one
nvmp.core.motion.limit_step toward the target (velocity and acceleration limits relative to the
previous command: never a jump), rounded to float32 as the base will read it, and accepted only if
it is legal AND the platform could still stop from it through legal poses. Otherwise the gate
brakes: along a straight line, every DOF slowed in proportion (so the direction holds), as hard as
the acceleration limits allow. "Could still stop" is checked on that line: from (pose, velocity)
the poses pose + velocity * s for s up to about T / (2 RHO), T the time the slowest DOF needs to
stop at its limit, must be legal. Whatever the later gaps are (one period to MAX_GAP), braking along
the line stops within that stretch, and every braking command's own stretch lies inside the one
checked before it (the proof is at RHO), so a target whose path leaves the legs stops at the
boundary instead of crossing it, and no gap pattern can push the brake out of the legal stretch.
The price: the stretch is longer than a per-period braking path (about 1.5x the slowest DOF's
stopping distance at full speed, less when slower; the other DOFs go straight on with it), so
near the legs the gate may brake earlier. No two commands go out within one period.

Real send times: each step is reckoned over the real gap since the previous command (the caller's
`elapsed`, from when that command really left), so the base's view holds whatever the jitter: the
velocity it sees (pose change / real gap) stays within the velocity limits, and the acceleration
it sees (velocity change between consecutive commands / the time between the middles of their
two gaps, and also / the later gap) within the acceleration limits. The velocity change per step
is therefore limited by the acceleration limits times min(gap, mean of this gap and the one
before): after a short gap a long one may not change the velocity by its own length's worth. The
velocity the gate keeps is always the one the base saw: the sent (float32) pose change over the
real gap, never a rate of its own. A gap longer than MAX_GAP (four periods: the host's thread
stalled) is not caught up: the step moves as over MAX_GAP, so the base sees a slow-down over that
gap. The caller's `now` should be when the command will leave (nvmp.io.network.MoogOutput adds
its measured step-to-send delay); the error of that guess is the remaining error of the guarantee
in real time.
"""

from __future__ import annotations

import numpy as np

from nvmp.core.dofs import HEAVE, as_dofs
from nvmp.core.limits import clamp_dofs, leg_bounds
from nvmp.core.motion import limit_step
from nvmp.core.platform import Platform
from nvmp.formats import moog_interface as mi

# Margin (m of leg, rad or m of DOF) kept from every limit by accepted targets and poses: far below
# anything mechanical, far above float32 rounding of the sent values (~3e-8).
GATE_MARGIN = 1e-5
RAMP_SPEED = 0.25  # fraction of the velocity limits on the way from neutral to the stream
STALE_S = 0.1  # a desired pose older than this holds: six frames at 60 Hz
REPLY_TIMEOUT = 1.0  # s without a reply while engaging or engaged: park
ENGAGE_TIMEOUT = 20.0  # s [S: MCIS]
RAMP_TIMEOUT = 20.0  # s [S: MCIS ramps 20 s]
CAUGHT_UP = 1e-4  # rad, m: the ramp has reached the target
MAX_GAP_PERIODS = 4  # a longer gap between two commands (a stall) is not caught up
MIN_GAP_PERIODS = 0.999  # the host sends no two commands closer (clock rounding below a period)
# Braking along the line at speed lam * v0 (lam = 1 now; A = 1 / T, T the time the slowest DOF
# needs to stop at its limit), a command after a gap g sets lam' = max(lam - A w, 0) and moves
# lam' g (in units of v0). Its window w = min(g, (g_prev + g) / 2) is at least W_MIN (MIN_GAP
# periods) and RHO * g (a long gap after a short one) for gaps of MIN_GAP..MAX_GAP periods. The stretch checked,
# D(lam) = max(lam^2 - (A W_MIN)^2, 0) / (2 RHO A) (from a speed the next command stops at once:
# nothing), holds that command's move and the stretch it checks in turn, whatever the gaps:
# lam' g + D(lam') <= D(lam' + A w), the difference being >= 0 at lam' = 0 and growing with lam'
# (slope >= w / RHO - g >= 0). A stall moves as over MAX_GAP and leaves a slower lam: inside too.
RHO = 0.5 * (1 + MIN_GAP_PERIODS / MAX_GAP_PERIODS)
_HALTED = mi.FAULT_STATES | {mi.DISABLED, mi.INHIBITED}


def _describe(r: mi.Reply) -> str:
    """'base FAULT2 WATCHDOG', with the feedback's state when it is not finite."""
    text = f"base {r.state_name} {' '.join(r.fault_names())}".strip()
    return text if np.all(np.isfinite(r.feedback)) else f"{text}, feedback not finite"


class _Limits:
    """The limits limit_step reads of a platform, the accelerations scaled (a shorter window)."""

    __slots__ = ("acceleration_max", "acceleration_min", "velocity_max", "velocity_min")

    def __init__(self, platform: Platform, acceleration_scale: float) -> None:
        self.velocity_min, self.velocity_max = platform.velocity_min, platform.velocity_max
        self.acceleration_min = platform.acceleration_min * acceleration_scale
        self.acceleration_max = platform.acceleration_max * acceleration_scale


class SafetyGate:
    """Velocity-, acceleration-, DOF- and leg-limited poses toward a target; see the module docstring."""

    def __init__(self, platform: Platform, dt: float, revision: str = "E11") -> None:
        self.platform = platform
        self.dt = float(dt)
        self.revision = revision
        self._neutral_heave = float(platform.neutral[HEAVE])
        self._brake = np.minimum(-platform.acceleration_min, platform.acceleration_max)
        self._range = mi.command_range(revision, self._neutral_heave)
        self.reset(platform.neutral)

    def reset(self, pose: np.ndarray) -> None:
        """Start at rest at `pose` (which must be legal: neutral, or the feedback of an engaged base)."""
        self.moog = mi.to_float32(mi.to_moog(pose, self.revision, self._neutral_heave))
        self.pose = mi.from_moog(self.moog, self.revision, self._neutral_heave)
        self.velocity = np.zeros(6)
        self.target = self.pose.copy()
        self.gap = self.dt  # real time between the last two commands (at rest before: one period)

    def legal(self, poses: np.ndarray, margin: float = GATE_MARGIN) -> np.ndarray:
        """(...,) True where poses (..., 6) are finite, inside the DOF limits, the interface's
        command range (a custom platform may reach further than the base accepts) and the legs,
        with `margin`."""
        p = self.platform
        poses = as_dofs(poses)
        finite = np.all(np.isfinite(poses), axis=-1)
        poses = np.where(finite[..., None], poses, p.neutral)
        inside = np.all((poses >= p.dof_min + margin) & (poses <= p.dof_max - margin), axis=-1)
        moog = mi.to_moog(poses, self.revision, self._neutral_heave)
        lo_cmd, hi_cmd = self._range
        accepted = np.all((moog >= lo_cmd + margin) & (moog <= hi_cmd - margin), axis=-1)
        lengths = p.leg_lengths(poses)
        lo, hi = leg_bounds(p)
        legs = np.all((lengths >= lo + margin) & (lengths <= hi - margin), axis=-1)
        return finite & inside & accepted & legs

    def accept(self, desired: object) -> str | None:
        """Take `desired` (NVMP DOFs) as the target; returns the reason if refused (the target holds)."""
        try:
            pose = np.asarray(desired, dtype=np.float64)
        except (TypeError, ValueError):
            return "invalid"
        if pose.shape != (6,) or not np.all(np.isfinite(pose)):
            return "invalid"
        if not self.legal(pose):
            if not self.legal(pose, margin=0.0):
                return "illegal"
            # Legal, but inside the margin band (a slider at its limit, a scaled pose on a leg's
            # limit): take the nearest point that keeps the margin, not a frozen base.
            p = self.platform
            pose = clamp_dofs(p, pose, margin=GATE_MARGIN)
            if not self.legal(pose):
                s = np.linspace(1.0, 0.0, 65)[:, None]
                candidates = self.target + s * (pose - self.target)  # the target is legal with the margin
                ok = self.legal(candidates)
                pose = candidates[int(np.argmax(ok))]
        self.target = pose.copy()
        return None

    def _time_to_stop(self, velocity: np.ndarray) -> float:
        """T: the time the slowest DOF needs to stop from `velocity` at its (weaker) acceleration limit."""
        return float(np.max(np.abs(velocity) / self._brake))

    def _stopping_path(self, pose: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Poses (k, 6) on the line braking from (pose, velocity) may cover before rest whatever
        the gaps: pose + velocity * s for s up to D = (T^2 - W_MIN^2) / (2 RHO T) (see RHO), at
        most a period's travel apart (as far apart as the commands themselves: the margin
        covers between)."""
        t_stop, w_min = self._time_to_stop(velocity), MIN_GAP_PERIODS * self.dt
        reach = max(t_stop**2 - w_min**2, 0.0) / (2 * RHO * t_stop) if t_stop > 0 else 0.0
        s = np.linspace(0.0, reach, int(np.ceil(reach / self.dt)) + 1)[1:]
        return pose + s[:, None] * velocity

    def _brake_step(self, dt: float, window: float) -> np.ndarray:
        """The pose one command of braking along the line reaches over `dt`: the velocity scaled
        down by as much as `window` of the acceleration limits allows (the DOF that needs the
        longest to stop sets the scale; every other DOF brakes below its limit)."""
        t_stop = self._time_to_stop(self.velocity)
        scale = max(1.0 - window / t_stop, 0.0) if t_stop > 0 else 0.0
        return self.pose + scale * self.velocity * dt

    def _take(self, pose: np.ndarray, elapsed: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`pose` as the base will read it: float32 Moog values, the NVMP pose from them, and the
        velocity the base sees: that pose's change over the real gap."""
        moog = mi.to_float32(mi.to_moog(pose, self.revision, self._neutral_heave))
        nvmp = mi.from_moog(moog, self.revision, self._neutral_heave)
        return moog, nvmp, (nvmp - self.pose) / elapsed

    def step(self, speed: float = 1.0, elapsed: float | None = None) -> tuple[np.ndarray, str]:
        """Advance one command; returns (the Moog DOFs to send, float32 values; 'moved'|'braked'|'stopped').

        `elapsed` is the real time since the previous command left (default: one period; the
        host never sends sooner). The command moves as far as the limits allow over that time
        (up to MAX_GAP_PERIODS periods: a stall is not caught up), its velocity change limited
        over min(gap, mean of this gap and the previous one), and the velocity kept is the one
        the base sees over the real gap (see the module docstring).
        """
        p = self.platform
        # At least a millisecond: a caller's clock that did not advance must not divide by zero.
        elapsed = self.dt if elapsed is None else max(float(elapsed), 1e-3)
        dt = min(elapsed, MAX_GAP_PERIODS * self.dt)
        window = min(dt, 0.5 * (self.gap + dt))  # the acceleration's time base (both conventions)
        limits = p if window == dt else _Limits(p, window / dt)
        candidate, _ = limit_step(limits, self.pose, self.velocity, self.target, dt, speed)
        moog, pose, velocity = self._take(candidate, elapsed)
        verdict = "moved"
        if not self._safe(pose, velocity):
            verdict = "braked"
            # This pose lies on the stretch the previous command checked (see RHO), so it is
            # not checked again with the margin: between the checked poses it may eat into it.
            moog, pose, velocity = self._take(self._brake_step(dt, window), elapsed)
            if not self.legal(pose, margin=0.0):  # only if float32 rounding defeated the margin
                moog, pose, velocity = self.moog, self.pose, np.zeros(6)
                verdict = "stopped"
        self.moog, self.pose, self.velocity, self.gap = moog, pose, velocity, dt
        return moog.copy(), verdict

    def _safe(self, pose: np.ndarray, velocity: np.ndarray) -> bool:
        """Legal, and so is every pose braking from it may pass (`_stopping_path`)."""
        return bool(np.all(self.legal(np.vstack([pose[None], self._stopping_path(pose, velocity)]))))


class MoogHost:
    """The host sequence and safety gate for a real 6DOF2000E (see the module docstring)."""

    def __init__(
        self,
        platform: Platform,
        *,
        revision: str = "E11",
        rate_hz: float = 60.0,
        ramp_speed: float = RAMP_SPEED,
        stale_s: float = STALE_S,
        reply_timeout: float = REPLY_TIMEOUT,
        engage_timeout: float = ENGAGE_TIMEOUT,
        ramp_timeout: float = RAMP_TIMEOUT,
    ) -> None:
        self.platform = platform
        self.revision = revision
        self.ramp_speed = float(ramp_speed)
        self.stale_s = float(stale_s)
        self.reply_timeout = float(reply_timeout)
        self.engage_timeout = float(engage_timeout)
        self.ramp_timeout = float(ramp_timeout)
        self.gate = SafetyGate(platform, 1.0 / rate_hz, revision)
        self._neutral_moog = mi.to_float32(mi.to_moog(platform.neutral, revision, float(platform.neutral[HEAVE])))
        self.phase = "disarmed"
        self._park_requested = False
        self.reply: mi.Reply | None = None  # the last reply
        self._t_phase = 0.0
        self._t_reply = -np.inf
        self._t_command = -np.inf  # the last NEW_POSITION
        self._now = -np.inf
        self.last_event = ""
        self.counters: dict[str, int] = dict.fromkeys(
            ("frames", "sent", "missing", "stale", "invalid", "illegal", "braked", "stopped", "base fault",
             "reply timeout", "engage timeout", "engaged elsewhere", "too soon"), 0,
        )  # fmt: skip

    # ---- operator actions -----------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return self.phase != "disarmed"

    def arm(self) -> None:
        """Start the sequence (operator only). Ignored unless disarmed."""
        if self.phase == "disarmed":
            self._park_requested = False
            self.gate.reset(self.platform.neutral)
            self._enter("connecting", "armed")

    def park(self) -> None:
        """The stop button: park the base now, whatever it is doing.

        Safe to call from another thread than step(): the request is also a flag that the next
        step() honours, so a step running at the same moment cannot lose it.
        """
        if self.phase not in ("disarmed", "fault", "resetting"):
            self._park_requested = True
            self._enter("parking", "park requested")

    def reset(self) -> None:
        """Clear the base's latched faults (operator only, from the fault phase)."""
        if self.phase == "fault":
            self._enter("resetting", "reset requested")

    def disarm(self) -> None:
        """Stop talking to the base; while it is engaged, engaging or parking this parks instead
        (commands must go on until the base reports IDLE)."""
        if self.phase in ("engaging", "ramp", "streaming", "parking"):
            self.park()
        else:
            self._enter("disarmed", "disarmed")

    def command_sent(self, t: float) -> None:
        """The command of the last step really left at `t` (the caller's clock; the step's `now`
        was the caller's guess of it): the next step's motion spans the real gap from then, the
        one the base sees. A send delayed after its step would otherwise make the next command
        come sooner than the gate assumed."""
        if np.isfinite(self._t_command):
            self._t_command = float(t)

    def reply_age(self, now: float) -> float:
        """Seconds since the base last answered (inf: never)."""
        return now - self._t_reply

    def _enter(self, phase: str, event: str) -> None:
        self.phase, self._t_phase, self.last_event = phase, max(self._now, self._t_phase), event
        if phase in ("engaging", "ramp", "streaming"):
            self._t_reply = max(self._t_reply, self._now)  # the reply timeout counts from here

    # ---- one frame ------------------------------------------------------------------------------
    def step(
        self,
        now: float,
        desired: np.ndarray | None = None,
        reply: mi.Reply | None = None,
        desired_time: float | None = None,
    ) -> bytes | None:
        """The command for this frame (None: send nothing).

        `desired` is the pose (NVMP) the chosen platform wants, `desired_time` when it was produced
        (default: now); `reply` the base's newest decoded reply since the last frame, or None.
        """
        self._now = now = max(float(now), self._now)
        self.counters["frames"] += 1
        if reply is not None:
            self.reply, self._t_reply = reply, now
        if self.phase == "disarmed":
            return None
        if self._park_requested:
            self._park_requested = False
            if self.phase not in ("parking", "fault", "resetting"):
                self._enter("parking", "park requested")
        self._react(now, reply)
        if self.phase == "disarmed":  # parked or reset just now
            return None
        self._take_desired(now, desired, desired_time)
        if self.phase in ("ramp", "streaming") and now - self._t_command < MIN_GAP_PERIODS * self.gate.dt:
            self.counters["too soon"] += 1
            return None  # called faster than the rate: never two commands within a period
        word, moog = self._command(now)
        self.counters["sent"] += 1
        return mi.encode_command(word, moog)

    def _react(self, now: float, reply: mi.Reply | None) -> None:
        """Phase changes from the base's reply and the timers."""
        phase, r = self.phase, reply
        # A base that faulted, latched a fault bit, or was disabled or inhibited must not move.
        # A reply whose feedback is not finite says the base does not know where it is.
        faulty = r is not None and (r.state in _HALTED or r.faults != 0 or not np.all(np.isfinite(r.feedback)))
        if phase == "connecting" and r is not None:
            if faulty:
                self._enter("fault", _describe(r))
            elif r.state == mi.ENGAGED:
                self.counters["engaged elsewhere"] += 1
                self._enter("parking", "the base was engaged already (another host?): parking; arm again once parked")
            elif r.state == mi.IDLE:
                self._enter("engaging", "engaging")
        elif phase in ("engaging", "ramp", "streaming"):
            if faulty or (r is not None and phase != "engaging" and r.state != mi.ENGAGED):
                self.counters["base fault"] += 1
                self._enter("parking", _describe(r))
            elif now - self._t_reply > self.reply_timeout:
                self.counters["reply timeout"] += 1
                self._enter("parking", f"no reply for {self.reply_timeout:g} s")
            elif phase == "engaging" and r is not None and r.state == mi.ENGAGED:
                self._start_ramp(r)
            elif phase == "engaging" and now - self._t_phase > self.engage_timeout:
                self.counters["engage timeout"] += 1
                self._enter("parking", f"not engaged after {self.engage_timeout:g} s")
        elif phase == "parking" and r is not None:
            if r.state in _HALTED or (r.state == mi.IDLE and r.faults):
                self._enter("fault", _describe(r))
            elif r.state == mi.IDLE:
                self._enter("disarmed", "parked")
        elif phase == "resetting" and r is not None and not faulty:
            self._enter("disarmed", "reset")

    def _start_ramp(self, r: mi.Reply) -> None:
        """The base engaged: the ramp starts at rest where it reports to be, if that is legal and
        in DOF mode; otherwise it is parked."""
        if r.state_word & mi.MODE_MASK != mi.MODE_DOF:
            self.counters["base fault"] += 1
            self._enter("parking", f"the base engaged in a mode other than DOF (state word {r.state_word:#x})")
            return
        pose = mi.from_moog(r.feedback, self.revision, float(self.platform.neutral[HEAVE]))
        if not self.gate.legal(pose):
            self.counters["base fault"] += 1
            self._enter("parking", "the base engaged at a pose outside NVMP's limits")
            return
        self.gate.reset(pose)
        off = float(np.max(np.abs(self.gate.pose - self.platform.neutral)))
        self._t_command = -np.inf
        self._enter("ramp", "engaged" if off < 1e-3 else f"engaged {off * 1000:.1f} mm/mrad from NVMP's neutral")

    def _take_desired(self, now: float, desired: np.ndarray | None, desired_time: float | None) -> None:
        if self.phase not in ("ramp", "streaming"):
            return
        if desired is None:
            self.counters["missing"] += 1
        elif desired_time is not None and not now - desired_time <= self.stale_s:
            self.counters["stale"] += 1
        else:
            reason = self.gate.accept(desired)
            if reason is not None:
                self.counters[reason] += 1

    def _command(self, now: float) -> tuple[int, np.ndarray]:
        phase = self.phase
        if phase == "connecting":
            return mi.DOF_MODE, self._neutral_moog
        if phase == "engaging":
            return mi.ENGAGE, self._neutral_moog
        if phase in ("ramp", "streaming"):
            elapsed = now - self._t_command
            self._t_command = now
            elapsed = elapsed if np.isfinite(elapsed) else self.gate.dt  # the first command: one period
            moog, verdict = self.gate.step(self.ramp_speed if phase == "ramp" else 1.0, elapsed)
            if verdict != "moved":
                self.counters[verdict] += 1
            caught_up = np.max(np.abs(self.gate.target - self.gate.pose)) < CAUGHT_UP
            if phase == "ramp" and (caught_up or now - self._t_phase > self.ramp_timeout):
                self._enter("streaming", "streaming")
            return mi.NEW_POSITION, moog
        # parking, fault, resetting: the last pose sent rides along (a base reads no position then).
        return (mi.RESET if phase == "resetting" else mi.PARK), self.gate.moog

    def status(self) -> dict:
        """Plain-Python snapshot for the GUI."""
        r = self.reply
        return {
            "phase": self.phase,
            "event": self.last_event,
            "base_state": None if r is None else r.state_name,
            "base_faults": [] if r is None else r.fault_names(),
            "sent_pose": self.gate.pose.tolist(),
            "target": self.gate.target.tolist(),
            "counters": dict(self.counters),
        }
