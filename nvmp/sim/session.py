"""Trainee sessions and the per-tick simulation step, without any GUI or network.

A `Session` is one browser tab's platform: what its inputs ask for (the target pose and the
machine state that produces it), the settings of its panel (scaling on/off and method, colour
coding, step size) and its motion state. `Simulation.step` advances every session by one frame
in a handful of vectorised calls: targets -> velocity/acceleration limiter -> clamp + DOF
scaling -> inverse kinematics -> scene transforms. The viser shell (nvmp/web/server.py) only
forwards GUI events into sessions and the frame reports out to the browsers.
"""

from __future__ import annotations

import itertools
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from nvmp.core.demo_motion import demo_pose
from nvmp.core.kinematics import positions
from nvmp.core.limits import clamp_dofs, leg_bounds
from nvmp.core.motion import limit_step
from nvmp.core.platform import Platform
from nvmp.core.scaling import scale
from nvmp.core.scene_pose import ScenePose, scene_pose
from nvmp.formats.joystick_device import DeviceInfo, DeviceState
from nvmp.formats.joystick_mapping import JoystickCommand, Mapping, dof_commands
from nvmp.sim.playback import Playback
from nvmp.sim.telemetry import DOFS, History, frame_telemetry, rest_row

# Machine states of the paper (keyboard, joystick, ride file) plus network and the built-in demo.
MACHINE_STATES: tuple[str, ...] = ("keyboard", "demo", "joystick", "ride file", "network")
SCALING_METHODS: tuple[str, ...] = ("heuristic", "exact")
DEFAULT_STEP_M = 0.05
DEFAULT_STEP_RAD = 0.05  # 2.9 deg: about the same fraction of the rotational range as 0.05 m of surge
# "Proceed to neutral" and "Park" move at this fraction of the velocity limits: brisk, not violent.
RETURN_SPEED = 0.5
# A joystick unplugged mid-ride: hold the pose this long (a loose cable may come back), then
# glide to neutral at RETURN_SPEED.
JOYSTICK_HOLD_S = 1.0

_ids = itertools.count(1)


@dataclass(slots=True)
class FrameReport:
    """What one frame did for one session (read by the GUI and the tests)."""

    commanded: np.ndarray  # (6,) limiter output, clamped to the software limits
    dofs: np.ndarray  # (6,) pose displayed (scaled if scaling is on)
    lengths: np.ndarray  # (6,) leg lengths of the displayed pose
    input_lengths: np.ndarray  # (6,) leg lengths of the commanded pose, before scaling
    out_of_range: np.ndarray  # (6,) bool: legs out of range before scaling (drawn red)
    violated: bool  # the commanded pose had a leg out of range
    cycles: int
    dml: float
    excess: bool
    factor: float
    danger: bool  # colour coding on and a leg is (or had to be scaled) out of range
    moved: bool  # the displayed pose differs from the previous frame's
    telemetry: np.ndarray  # (telemetry.WIDTH,) this frame's row: rates, leg forces, rider head
    force_over: bool  # a leg force is beyond the actuator limits (nvmp.core.dynamics)


@dataclass
class Session:
    """One trainee's platform and panel settings. GUI callbacks mutate it under `lock`."""

    platform: Platform
    id: int = field(default_factory=lambda: next(_ids))
    scaling: bool = True
    method: str = "heuristic"
    color_coding: bool = True
    step_m: float = DEFAULT_STEP_M
    step_rad: float = DEFAULT_STEP_RAD
    demo_phase: float = 0.0
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def machine_state(self) -> str:
        """The input that drives the platform: one of MACHINE_STATES."""
        return self._machine_state

    @machine_state.setter
    def machine_state(self, state: str) -> None:
        # Leaving the network machine state, by whatever input, lets go of the network source
        # (the virtual base may then follow another tab) and of its held target.
        if state != "network":
            self.network = None
            self.network_target = None
        self._machine_state = state

    def __post_init__(self) -> None:
        self._machine_state = "keyboard"
        # A new trainee's platform starts settled and rises to neutral, as the hardware does.
        self.pose = self.platform.park.copy()
        self.start_row = rest_row(self.platform, self.pose)  # the telemetry "before" the first frame
        self.target_broken = False  # the input's target is not finite (held; reported once)
        self.velocity = np.zeros(6)
        self.target = self.platform.neutral.copy()  # what the keyboard inputs ask for
        self.speed = RETURN_SPEED
        self.mode = "rising"
        self.last: FrameReport | None = None
        self.sim_time = 0.0  # seconds of simulation this session has run
        self.last_input = -1e9  # time.perf_counter() of the trainee's last input (panel refresh rate)
        self.playback: Playback | None = None  # the loaded ride file, if any
        self.recorder = None  # a nvmp.sim.recorder.Recorder while recording
        self.notices: list[str] = []  # problems to tell the trainee (the GUI pops them)
        # Joystick machine state: the device this platform holds, its latest inputs (set by the
        # joystick service's thread) and the command that turns them into a target pose.
        self.joystick: JoystickCommand | None = None
        self.joystick_device: DeviceInfo | None = None
        self.joystick_state: DeviceState | None = None
        self.joystick_lost: tuple[float, np.ndarray] | None = None  # (sim time, pose) at unplug
        # Network machine state: the source followed (nvmp/io/network.py) and its latest target.
        self.network = None  # an object with follow(pose) -> (target | None, phase | None) and label
        self.network_target: np.ndarray | None = None
        # The charts' data: the last 60 s of telemetry rows; the displayed pose's DOF rates (the
        # next frame's backward differences take the rest from this frame's row, `last.telemetry`).
        self.history = History()
        self.dof_rates = np.zeros(6)

    # ---- park and neutral ------------------------------------------------------------------
    # The settled (park) pose lies below the heave software range (heave 0 vs 0.0506 m), so the
    # platform only ever goes there by pure heave from neutral, the way the hardware settles:
    #   normal --Park--> to_park (to neutral, full pipeline) --> settling (pure heave down) --> parked
    #   parked/settling --any input--> rising (pure heave up to neutral) --> normal
    # Pure heave between park and neutral is legal by construction of the geometry, and on that
    # stretch clamping and scaling are bypassed (they would lift heave to the software minimum).
    PARK_MODES = ("rising", "settling", "parked")

    def _leave_park(self) -> None:
        if self.mode in ("settling", "parked"):
            self.mode = "rising"
            self.speed = RETURN_SPEED
        elif self.mode == "to_park":
            self.mode = "normal"

    def advance(self) -> None:
        """Move on to the next phase of a park/rise once the current one has arrived."""
        if self.mode == "normal":
            return
        arrived = np.array_equal(self.pose, self.current_target()) and not self.velocity.any()
        if not arrived:
            return
        if self.mode == "to_park":
            self.mode = "settling"
        elif self.mode == "settling":
            self.mode = "parked"
        elif self.mode == "rising":
            self.mode = "normal"
            # Full speed for whatever drives the platform now (a ride, the demo, a stick: their
            # targets must not lag at half speed); only the keyboard's "stay at neutral" glides.
            at_neutral = self.machine_state == "keyboard" and np.array_equal(self.target, self.platform.neutral)
            self.speed = RETURN_SPEED if at_neutral else 1.0

    @property
    def bypass_limits(self) -> bool:
        """True on the pure-heave stretch between park and neutral (see the note above)."""
        return self.mode in self.PARK_MODES

    # ---- inputs (called from GUI callbacks) ------------------------------------------------
    def _set_target(self, target: np.ndarray, speed: float = 1.0) -> None:
        self.last_input = time.perf_counter()
        self.target = clamp_dofs(self.platform, target)
        self.speed = speed
        self._leave_park()

    def _take_over(self) -> None:
        """Keyboard input while another machine state drives: continue from where it is."""
        if self.machine_state != "keyboard":
            self.machine_state = "keyboard"
            self.target = clamp_dofs(self.platform, self.pose)

    def press(self, dof: int, direction: int) -> None:
        """A hotkey: one step of the DOF, positive (lower case) or negative (Shift)."""
        with self.lock:
            self._take_over()
            step = self.step_rad if dof < 3 else self.step_m
            target = self.target.copy()
            target[dof] += direction * step
            self._set_target(target)

    def set_dof(self, dof: int, value: float) -> None:
        """A slider or number box moved: the DOF's new input value."""
        with self.lock:
            if not np.isfinite(value):
                return
            self._take_over()
            target = self.target.copy()
            target[dof] = value
            self._set_target(target)

    def proceed_to_neutral(self) -> None:
        with self.lock:
            self.machine_state = "keyboard"
            self._set_target(self.platform.neutral, RETURN_SPEED)

    def park(self) -> None:
        with self.lock:
            self.last_input = time.perf_counter()
            self.machine_state = "keyboard"
            self.target = self.platform.neutral.copy()
            if self.mode == "rising":
                self.mode = "settling"
            elif self.mode not in ("settling", "parked"):
                self.mode = "to_park"
            self.speed = RETURN_SPEED

    def set_machine_state(self, state: str) -> None:
        if state not in MACHINE_STATES:
            raise ValueError(f"unknown machine state {state!r}")
        with self.lock:
            if state == self.machine_state:
                return  # choosing the current state again (or a GUI echo of it) changes nothing
            self.last_input = time.perf_counter()
            self.machine_state = state
            if state == "keyboard":
                # Hold where the platform is; it never jumps on a switch.
                self.target = clamp_dofs(self.platform, self.pose)
            elif state == "joystick" and self.joystick is not None:
                self.joystick.start(self.pose)  # rate mode integrates on from here
            self.speed = 1.0
            self._leave_park()

    def set_scaling(self, on: bool, method: str | None = None) -> None:
        with self.lock:
            if method is not None:
                if method not in SCALING_METHODS:
                    raise ValueError(f"unknown scaling method {method!r}")
                self.method = method
            self.scaling = bool(on)

    # ---- joystick --------------------------------------------------------------------------
    def attach_joystick(self, device: DeviceInfo, mapping: Mapping) -> None:
        """This platform follows `device` from now on, starting from where it is (no jump)."""
        with self.lock:
            self.last_input = time.perf_counter()
            self.joystick = JoystickCommand(self.platform, mapping)
            self.joystick.start(self.pose)
            self.joystick_device, self.joystick_state, self.joystick_lost = device, None, None
            self.machine_state = "joystick"
            self.speed = 1.0
            self._leave_park()

    def detach_joystick(self) -> None:
        """The trainee let go of the device; a joystick machine state holds the pose."""
        with self.lock:
            self.joystick_device = self.joystick_state = None
            self.joystick_lost = None
            if self.machine_state == "joystick":
                self.target = clamp_dofs(self.platform, self.pose)
                self.machine_state = "keyboard"

    def joystick_unplugged(self) -> None:
        """The device vanished: hold the pose, then glide to neutral (see JOYSTICK_HOLD_S)."""
        with self.lock:
            device = self.joystick_device
            self.joystick_device = self.joystick_state = None
            if device is None:
                return
            self.joystick_lost = (self.sim_time, self.pose.copy())
            effect = (
                "the platform holds, then returns to neutral"
                if self.machine_state == "joystick"
                else f"the platform goes on in the {self.machine_state} machine state"
            )
            self.notices.append(
                f"Joystick {device.name!r} was unplugged: {effect}. Plug it back in and select it to continue."
            )

    def feed_joystick(self, state: DeviceState) -> list[str]:
        """New inputs from the device (the joystick service's thread); returns button actions pressed."""
        with self.lock:
            previous, self.joystick_state = self.joystick_state, state
            if self.joystick is None:
                return []
            if previous is None or previous.axes != state.axes or previous.buttons != state.buttons:
                if self.machine_state == "joystick":
                    self.last_input = time.perf_counter()
                    if (
                        self.speed != 1.0
                        and self.mode == "normal"
                        and dof_commands(self.joystick.mapping, state.axes).any()
                    ):
                        self.speed = 1.0  # the stick takes over from a neutral glide at full speed
            pressed = []
            for action, button in self.joystick.mapping.buttons.items():
                down = button < len(state.buttons) and state.buttons[button]
                was = previous is not None and button < len(previous.buttons) and previous.buttons[button]
                if down and not was:
                    pressed.append(action)
            return pressed

    def set_joystick_mapping(self, mapping: Mapping) -> None:
        with self.lock:
            if self.joystick is not None:
                self.joystick.mapping = mapping

    def joystick_button(self, action: str) -> None:
        """A mapped button was pressed (record is the shell's business: it owns the files)."""
        if action == "park":
            self.park()
        elif action == "neutral":
            with self.lock:
                if self.joystick is not None and self.joystick.mapping.mode == "rate":
                    # Rate mode: the integrated pose glides back and the stick keeps control.
                    self.joystick.reset_to_neutral()
                    self.speed = RETURN_SPEED
                    self.last_input = time.perf_counter()
                    return
            # Position mode: the stick's centre already is neutral; this hands over to keyboard.
            self.proceed_to_neutral()
        elif action == "recenter":
            with self.lock:
                if self.joystick is not None and self.joystick_state is not None:
                    self.joystick.mapping = self.joystick.mapping.recentred(self.joystick_state.axes)

    @property
    def joystick_driving(self) -> bool:
        """A device is selected, connected and has reported its inputs."""
        return self.joystick is not None and self.joystick_device is not None and self.joystick_state is not None

    def _joystick_target(self) -> np.ndarray:
        if self.joystick is not None and self.joystick_device is not None:
            return self.joystick.target
        if self.joystick_lost is not None:
            lost_at, held = self.joystick_lost
            if self.sim_time - lost_at < JOYSTICK_HOLD_S:
                return clamp_dofs(self.platform, held)
            self.speed = RETURN_SPEED
            return self.platform.neutral
        return self.target  # joystick chosen but no device selected yet: hold

    # ---- network ---------------------------------------------------------------------------
    def follow_network(self, source: object) -> None:
        """Follow a network source from where the platform is (no jump)."""
        with self.lock:
            self.last_input = time.perf_counter()
            self.network = source
            self.network_target = clamp_dofs(self.platform, self.pose)
            self.machine_state = "network"
            self.speed = 1.0
            self._leave_park()

    def unfollow_network(self) -> None:
        with self.lock:
            self.network = None
            if self.machine_state == "network":
                self.target = clamp_dofs(self.platform, self.pose)
                self.machine_state = "keyboard"

    def _follow(self) -> None:
        """This frame's network target; a source with nothing fresh holds where the platform is."""
        target, phase = self.network.follow(self.pose)
        if phase is not None:
            self._follow_phase(phase)
        if target is not None:
            self.network_target = np.asarray(target, dtype=float)
        elif self.network_target is None or self._network_fresh:
            self.network_target = clamp_dofs(self.platform, self.pose)
        self._network_fresh = target is not None

    _network_fresh = False

    def _follow_phase(self, phase: str) -> None:
        """Follow the Moog base's park/rise phase through our own: never a jump.

        Parking goes to neutral with the full pipeline and then settles by pure heave; rising goes
        by pure heave to neutral. The base sees our pose as its feedback and advances its own
        phase as we arrive, so both stay in step.
        """
        parking = phase in ("to_park", "settling", "parked")
        if parking and self.mode == "normal":
            self.mode, self.speed = "to_park", RETURN_SPEED
        elif parking and self.mode == "rising":
            self.mode, self.speed = "settling", RETURN_SPEED  # already on the pure-heave stretch
        elif not parking and self.mode in ("to_park", "settling", "parked"):
            self._leave_park()

    # ---- ride files ------------------------------------------------------------------------
    def load_ride(self, playback: Playback, play: bool = False) -> None:
        """Load a ride: the machine state becomes "ride file"; the platform moves to its first frame."""
        with self.lock:
            self.last_input = time.perf_counter()
            self.playback = playback
            self.machine_state = "ride file"
            self.speed = 1.0
            self._leave_park()
            if play:
                playback.play()

    def ride(self, action: str, value: float | bool | None = None) -> None:
        """Playback controls: play, pause, stop, loop (bool), speed (x), seek (s)."""
        with self.lock:
            p = self.playback
            if p is None:
                return
            self.last_input = time.perf_counter()
            if action == "play":
                self.machine_state = "ride file"
                self.speed = 1.0
                self._leave_park()
                p.play()
            elif action == "pause":
                p.pause()
            elif action == "stop":
                p.stop()
            elif action == "loop":
                p.loop = bool(value)
            elif action == "speed":
                p.set_speed(float(value))
            elif action == "seek":
                p.seek(float(value))
            else:
                raise ValueError(f"unknown playback action {action!r}")

    def start_recording(self, recorder: object) -> None:
        with self.lock:
            if self.recorder is None:
                self.recorder = recorder

    def stop_recording(self) -> object | None:
        """Stop and return the recorder (its file is complete and closed)."""
        with self.lock:
            recorder, self.recorder = self.recorder, None
        if recorder is not None:
            recorder.stop()
        return recorder

    def close(self) -> None:
        """The tab closed: let go of what it holds at once (its ride, its 60 s chart history) rather
        than when the cyclic garbage collector next reaches the GUI closures that refer to it."""
        with self.lock:
            self.playback = None
            if self._machine_state == "ride file":
                self._machine_state = "keyboard"
            self.history = History(seconds=1.0)  # a tick under way may still append a row
            self.network = self.network_target = None
            self.joystick = self.joystick_state = self.joystick_device = None

    def current_target(self) -> np.ndarray:
        """The pose the platform is heading for now: park/rise phases first, then the machine state."""
        if self.mode in ("rising", "to_park"):
            return self.platform.neutral
        if self.mode in ("settling", "parked"):
            return self.platform.park
        if self.machine_state == "demo":
            return demo_pose(self.platform, self.sim_time, self.demo_phase)
        if self.machine_state == "ride file" and self.playback is not None:
            return self.playback.pose()
        if self.machine_state == "joystick":
            return self._joystick_target()
        if self.machine_state == "network" and self.network_target is not None:
            return self.network_target
        return self.target

    @property
    def follows_demo(self) -> bool:
        return self.mode == "normal" and self.machine_state == "demo"


@dataclass
class StepResult:
    """Per-session reports and the batch of scene transforms of one tick (same order).

    A session whose part of the tick failed is absent (it holds and was told, see
    `Simulation.step`), so `sessions` may be fewer than were connected."""

    sessions: list[Session]
    reports: list[FrameReport]
    scene: ScenePose | None


@dataclass
class Gathered:
    """The sessions' inputs to one tick as (N, ...) arrays: what the batched stages read.

    The batched stages only read this (never a Session), so a tick can be re-run for any subset
    of sessions, which is how one session's failure is kept from the others."""

    pose: np.ndarray  # (N, 6)
    velocity: np.ndarray  # (N, 6)
    target: np.ndarray  # (N, 6)
    speed: np.ndarray  # (N, 1)
    bypass: np.ndarray  # (N,) bool: the pure-heave stretch between park and neutral
    scaling: list[str | None]  # scaling method, None: off
    previous: np.ndarray  # (N, telemetry.WIDTH) the previous frame's telemetry row
    dof_rates: np.ndarray  # (N, 6)

    def take(self, rows: list[int]) -> Gathered:
        return Gathered(
            self.pose[rows], self.velocity[rows], self.target[rows], self.speed[rows], self.bypass[rows],
            [self.scaling[i] for i in rows], self.previous[rows], self.dof_rates[rows],
        )  # fmt: skip


@dataclass
class Frame:
    """What the batched stages computed for N sessions (arrays in Gathered's order)."""

    new_pose: np.ndarray
    new_velocity: np.ndarray
    commanded: np.ndarray
    shown: np.ndarray
    scaled: tuple[list, list, list, list]  # cycles, dml, excess, factor per session
    input_lengths: np.ndarray
    lengths: np.ndarray
    out_of_range: np.ndarray
    violated: list[bool]
    moved: list[bool]
    rows: np.ndarray
    dof_rates: np.ndarray
    force_over: list[bool]
    scene: ScenePose


# How often a session's failure is printed to the server log: the first one of each kind, then a
# count at most this often (a failure repeating every frame must not print 60 lines a second).
FAULT_LOG_S = 10.0


class Simulation:
    """All sessions of one server on one platform; `step` advances them all by one frame."""

    @staticmethod
    def _record(session: Session, recorder: object, dofs: np.ndarray) -> None:
        """Append a frame to the session's recording; a failing disk stops it, never the loop.

        Called outside the session's lock: a slow disk's write must not hold up the GUI
        callbacks that take that lock (some run on viser's event loop, which every tab shares)."""
        try:
            recorder.add(dofs)
        except (OSError, ValueError) as exc:
            with session.lock:
                if session.recorder is not recorder:
                    return  # stopped meanwhile (Stop recording, a tab closing): nothing lost, nothing to say
                session.recorder = None
                session.notices.append(f"recording stopped: {exc}; frames so far are in {recorder.path}")
            try:
                recorder.stop()
            except (OSError, ValueError):
                pass

    def __init__(self, platform: Platform, rate_hz: float = 60.0) -> None:
        self.platform = platform
        self.dt = 1.0 / rate_hz
        self._sessions: dict[int, Session] = {}
        self._lock = threading.Lock()
        self.faults = 0  # session failures contained since start (each one held that session)
        self._fault_log: dict[tuple[int, str, str], list[float]] = {}  # key -> [last printed, count since]

    def add(self, session: Session | None = None) -> Session:
        session = session or Session(self.platform)
        with self._lock:
            self._sessions[session.id] = session
        return session

    def remove(self, session_id: int) -> None:
        with self._lock:
            self._sessions.pop(session_id, None)
            for key in [k for k in self._fault_log if k[0] == session_id]:
                del self._fault_log[key]

    @property
    def sessions(self) -> list[Session]:
        with self._lock:
            return list(self._sessions.values())

    def step(self) -> StepResult:
        """One frame for every session: gather -> guard -> clamp -> limit -> scale -> IK ->
        telemetry -> report.

        A failure in one session's part (its input source, its report) or in a batched stage
        because of one session's data costs that session alone: it holds where it is, is told
        (a notice in its tab) and is left out of this frame; the others' frame goes on."""
        sessions, rows = [], []
        for s in self.sessions:
            row = self._contained(s, "input", self._gather, s)
            if row is not None:
                sessions.append(s)
                rows.append(row)
        if not sessions:
            return StepResult([], [], None)
        sessions, gathered = self._targets(sessions, rows)
        try:
            frame = self._frame(gathered)
        except Exception:
            # One session's state broke a batched stage: find it by stepping each alone (pure,
            # so re-running is harmless), hold it, and step the rest together.
            keep = []
            for i, s in enumerate(sessions):
                try:
                    self._frame(gathered.take([i]))
                except Exception as exc:
                    self._fault(s, "motion", exc, reset=True)
                else:
                    keep.append(i)
            sessions, gathered = [sessions[i] for i in keep], gathered.take(keep)
            if not sessions:
                return StepResult([], [], None)
            frame = self._frame(gathered)
        kept, reports = [], []
        for i, s in enumerate(sessions):
            report = self._contained(s, "report", self._report, s, frame, i)
            if report is not None:
                kept.append(i)
                reports.append(report)
        scene = frame.scene if len(kept) == len(sessions) else frame.scene.take(kept)
        return StepResult([sessions[i] for i in kept], reports, scene)

    # ---- stage 1: gather (per session, under its lock) ---------------------------------------
    def _gather(self, s: Session) -> tuple:
        """Advance the session's input source by dt and read what the batched stages need."""
        with s.lock:
            s.sim_time += self.dt
            if s.machine_state == "network" and s.network is not None:
                s._follow()
            if s.machine_state == "ride file" and s.playback is not None and s.mode == "normal":
                s.playback.advance(self.dt)
            elif s.machine_state == "joystick" and s.mode == "normal" and s.joystick_driving:
                s.joystick.update(s.joystick_state.axes, self.dt)
            demo = s.sim_time + s.demo_phase if s.follows_demo else None
            target = None if demo is not None else np.asarray(s.current_target(), dtype=float)
            previous = s.last.telemetry if s.last is not None else s.start_row
            # s.speed is read after the target: a lost joystick's glide sets it there.
            return (
                s.pose, s.velocity, target, demo, s.speed,
                s.bypass_limits, s.method if s.scaling else None, previous, s.dof_rates,
            )  # fmt: skip

    def _targets(self, sessions: list[Session], rows: list[tuple]) -> tuple[list[Session], Gathered]:
        """Stack the gathered rows; compute the demo targets at once; guard non-finite targets."""
        p = self.platform
        pose, velocity, targets, demos, speed, bypass, scaling, previous, dof_rates = zip(*rows, strict=True)
        n = len(sessions)
        target = np.empty((n, 6))
        demo = [i for i in range(n) if demos[i] is not None]
        for i in range(n):
            if targets[i] is not None:
                target[i] = targets[i]
        if demo:
            target[demo] = demo_pose(p, np.array([demos[i] for i in demo]))
        g = Gathered(
            np.array(pose, dtype=float), np.array(velocity, dtype=float), target,
            np.array(speed, dtype=float).reshape(n, 1), np.array(bypass, dtype=bool), list(scaling),
            np.array(previous, dtype=float), np.array(dof_rates, dtype=float),
        )  # fmt: skip
        # A target that is not finite (a bug in any source; inf as much as NaN) holds the pose:
        # NaN in the limiter's state would freeze the platform for good, and inf clamped would
        # drive it to a limit. A speed that is not a finite fraction in (0, 1] holds as well.
        broken = ~np.isfinite(g.target).all(axis=1) | ~((g.speed[:, 0] > 0) & (g.speed[:, 0] <= 1))
        if broken.any():
            g.target[broken] = g.pose[broken]
            g.speed[broken] = RETURN_SPEED
        for i in np.flatnonzero(broken != [s.target_broken for s in sessions]):
            s = sessions[i]
            with s.lock:
                s.target_broken = bool(broken[i])  # one notice per spell, not one per frame
                if s.target_broken:
                    if not np.isfinite(s.target).all():  # the keyboard's own target: held from here
                        s.target = clamp_dofs(p, g.pose[i])
                    s.notices.append(f"the {s.machine_state} input gave a pose that is not a finite number; holding")
        return sessions, g

    # ---- stages 2-6: batched over the sessions, pure (arrays in, arrays out) -----------------
    def _frame(self, g: Gathered) -> Frame:
        p = self.platform
        bypass = g.bypass[:, None]
        # Targets beyond the software limits (a ride file, a network stream: both may ask for
        # more) are clamped BEFORE the limiter, so it brakes toward the limit in time; clamping
        # only its output would stop the pose dead at the limit (an acceleration spike) and let
        # the internal pose run on past it.
        target = np.where(bypass, g.target, clamp_dofs(p, g.target))
        new_pose, new_velocity = limit_step(p, g.pose, g.velocity, target, self.dt, g.speed)
        commanded = np.where(bypass, new_pose, clamp_dofs(p, new_pose))
        shown = commanded.copy()
        n = len(shown)
        # Per-session scaling report as plain lists (cycles, dml, excess, factor); legal or
        # unscaled sessions keep the defaults.
        cycles, dml, excess, factor = [0] * n, [0.0] * n, [False] * n, [1.0] * n
        for method in SCALING_METHODS:
            idx = [i for i in range(n) if g.scaling[i] == method and not g.bypass[i]]
            if idx:
                result = scale(p, commanded[idx], method=method)
                shown[idx] = result.dofs
                for i, c, d, e, f in zip(
                    idx,
                    result.cycles.tolist(),
                    result.dml.tolist(),
                    result.excess.tolist(),
                    result.factor.tolist(),
                    strict=True,
                ):
                    cycles[i], dml[i], excess[i], factor[i] = c, d, e, f
        input_lengths = p.leg_lengths(commanded)
        ik = p.inverse(shown)
        lo, hi = leg_bounds(p)
        out_of_range = (input_lengths < lo) | (input_lengths > hi)
        moved = (g.previous[:, DOFS] != shown).any(axis=1).tolist()
        origins = positions(p, shown)
        transforms = scene_pose(ik, shown, origins)
        rows, dof_rates, force_over = frame_telemetry(
            p, commanded, shown, ik, origins, g.previous, g.dof_rates, self.dt
        )
        if not all(np.isfinite(a).all() for a in (new_pose, new_velocity, shown, rows)):
            bad = np.flatnonzero(~(np.isfinite(shown).all(axis=1) & np.isfinite(rows).all(axis=1)))
            raise FloatingPointError(f"non-finite pose or telemetry for {len(bad)} platform(s)")
        return Frame(
            new_pose, new_velocity, commanded, shown, (cycles, dml, excess, factor), input_lengths, ik.lengths,
            out_of_range, out_of_range.any(axis=1).tolist(), moved, rows, dof_rates, force_over.tolist(), transforms,
        )  # fmt: skip

    # ---- stage 7: report (per session, under its lock) ----------------------------------------
    def _report(self, s: Session, f: Frame, i: int) -> FrameReport:
        cycles, dml, excess, factor = f.scaled
        report = FrameReport(
            commanded=f.commanded[i],
            dofs=f.shown[i],
            lengths=f.lengths[i],
            input_lengths=f.input_lengths[i],
            out_of_range=f.out_of_range[i],
            violated=f.violated[i],
            cycles=cycles[i],
            dml=dml[i],
            excess=excess[i],
            factor=factor[i],
            danger=s.color_coding and f.violated[i],
            moved=f.moved[i],
            telemetry=f.rows[i],
            force_over=f.force_over[i],
        )
        with s.lock:
            s.pose, s.velocity = f.new_pose[i], f.new_velocity[i]
            s.last = report
            s.dof_rates = f.dof_rates[i]
            s.history.append(s.sim_time, f.rows[i])
            s.advance()
            recorder = s.recorder
        if recorder is not None:
            self._record(s, recorder, f.shown[i])
        return report

    # ---- containment ---------------------------------------------------------------------------
    def _contained(self, s: Session, stage: str, fn: Callable, *args: object) -> object | None:
        try:
            return fn(*args)
        except Exception as exc:
            self._fault(s, stage, exc)
            return None

    def _fault(self, s: Session, stage: str, exc: Exception, reset: bool = False) -> None:
        """Hold a session whose part of a tick failed, tell its tab, log it without flooding."""
        self.faults += 1
        p = self.platform
        with s.lock:
            state = s.machine_state
            if reset or not np.isfinite(s.pose).all() or not np.isfinite(s.velocity).all():
                # Its motion state broke a batched stage: back to the last pose it showed, at rest.
                s.pose = (s.last.commanded if s.last is not None else p.park).copy()
                s.velocity = np.zeros(6)
            s.machine_state = "keyboard"  # the failing source is let go: it cannot fail every frame
            # On the pure-heave stretch between park and neutral (a new tab rising, a park) the
            # session goes on along it: clamping its pose into the software range there would
            # lift heave in one frame. Elsewhere it holds where it is.
            s.target = p.neutral.copy() if s.bypass_limits else clamp_dofs(p, s.pose)
            s.speed = RETURN_SPEED
            s.notices.append(
                f"the {state} input failed ({type(exc).__name__}: {exc}); the platform holds where it is "
                "(machine state keyboard)"
            )
        key = (s.id, stage, type(exc).__name__)
        now = time.monotonic()
        last = self._fault_log.get(key)
        if last is None or now - last[0] >= FAULT_LOG_S:
            again = f" ({last[1]} more since)" if last is not None and last[1] else ""
            print(f"nvmp: trainee #{s.id}'s {stage} failed, held: {exc!r}{again}", file=sys.stderr)
            self._fault_log[key] = [now, 0]
        else:
            last[1] += 1
