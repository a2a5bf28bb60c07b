"""A trainee's session: one browser tab's platform, without any GUI or network.

A `Session` holds what drives its platform (one current input source, `nvmp/sim/sources.py`),
where it is in the park/neutral cycle (`nvmp/sim/park.py`), its panel's settings and its motion
state. GUI callbacks call its methods under `lock`; none of them moves the platform: they change
the source or its target. `nvmp/sim/simulation.py` steps all sessions at once.
"""

from __future__ import annotations

import itertools
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from nvmp.core.limits import clamp_dofs
from nvmp.core.platform import Platform
from nvmp.formats.joystick_device import DeviceInfo, DeviceState
from nvmp.formats.joystick_mapping import JoystickCommand, Mapping
from nvmp.sim import park
from nvmp.sim.park import RETURN_SPEED, Phase
from nvmp.sim.pipeline import SCALING_METHODS
from nvmp.sim.playback import Playback
from nvmp.sim.sources import (
    JOYSTICK_HOLD_S,
    MACHINE_STATES,
    DemoSource,
    JoystickSource,
    KeyboardSource,
    MachineState,
    NetworkFollower,
    NetworkSource,
    RideSource,
    Source,
)
from nvmp.sim.telemetry import History, rest_row

__all__ = [
    "DEFAULT_STEP_M", "DEFAULT_STEP_RAD", "JOYSTICK_HOLD_S", "MACHINE_STATES", "RETURN_SPEED",
    "SCALING_METHODS", "FrameReport", "MachineState", "Phase", "Session", "Settings",
]  # fmt: skip

DEFAULT_STEP_M = 0.05
DEFAULT_STEP_RAD = 0.05  # 2.9 deg: about the same fraction of the rotational range as 0.05 m of surge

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
class Settings:
    """A trainee's panel settings: DOF scaling, colour coding, hotkey step sizes."""

    scaling: bool = True
    method: str = "heuristic"  # one of SCALING_METHODS
    color_coding: bool = True
    step_m: float = DEFAULT_STEP_M
    step_rad: float = DEFAULT_STEP_RAD


@dataclass
class Session:
    """One trainee's platform. GUI callbacks mutate it under `lock`."""

    platform: Platform
    id: int = field(default_factory=lambda: next(_ids))
    settings: Settings = field(default_factory=Settings)
    demo_phase: float = 0.0  # seconds: every trainee's demo motion differs
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def __post_init__(self) -> None:
        # A new trainee's platform starts settled and rises to neutral, as the hardware does.
        self.pose = self.platform.park.copy()
        self.velocity = np.zeros(6)
        self.phase = Phase.RISING
        self.source: Source = KeyboardSource(self.platform.neutral.copy(), RETURN_SPEED)
        self.stick = JoystickSource(self.platform, self.platform.neutral)  # the claimed device, if any
        self.playback: Playback | None = None  # the loaded ride, if any (kept while others drive)
        self.start_row = rest_row(self.platform, self.pose)  # the telemetry "before" the first frame
        self.target_broken = False  # the input's target is not finite (held; reported once)
        self.last: FrameReport | None = None
        self.sim_time = 0.0  # seconds of simulation this session has run
        self.last_input = -1e9  # time.perf_counter() of the trainee's last input (panel refresh rate)
        self.recorder = None  # a nvmp.sim.recorder.Recorder while recording
        self.notices: list[str] = []  # problems to tell the trainee (the GUI pops them)
        # The charts' data: the last 60 s of telemetry rows; the displayed pose's DOF rates (the
        # next frame's backward differences take the rest from this frame's row, `last.telemetry`).
        self.history = History()
        self.dof_rates = np.zeros(6)

    # ---- what drives the platform --------------------------------------------------------------
    @property
    def machine_state(self) -> MachineState:
        """The input that drives the platform: the current source's machine state."""
        return self.source.state

    @property
    def target(self) -> np.ndarray:
        """The keyboard's target; under another machine state, where taking over would hold."""
        if isinstance(self.source, KeyboardSource):
            return self.source.target()
        return clamp_dofs(self.platform, self.pose)

    @property
    def speed(self) -> float:
        """The fraction of the velocity limits the platform moves at now."""
        return self.source.speed if self.phase is Phase.NORMAL else RETURN_SPEED

    @property
    def network(self) -> NetworkFollower | None:
        """The network source followed, while the machine state is network."""
        return self.source.follower if isinstance(self.source, NetworkSource) else None

    def heading_for(self) -> np.ndarray | None:
        """Where the park/neutral cycle takes the platform now; None: the source drives."""
        heads = self.phase.heads_for
        if heads is None:
            return None
        return self.platform.neutral if heads == "neutral" else self.platform.park

    def current_target(self) -> np.ndarray:
        """The pose the platform is heading for now: the park/neutral cycle's, else its source's."""
        heading = self.heading_for()
        return heading if heading is not None else self.source.target()

    def _drive(self, source: Source) -> None:
        """Switch source (called under the lock): an input that drives also ends a park."""
        self.last_input = time.perf_counter()
        self.source = source
        self.phase = park.on_input(self.phase)

    def _hold_here(self, speed: float = 1.0) -> KeyboardSource:
        return KeyboardSource(clamp_dofs(self.platform, self.pose), speed)

    def _source_for(self, state: MachineState) -> Source:
        hold = clamp_dofs(self.platform, self.pose)  # every switch starts from here: no jump
        if state is MachineState.KEYBOARD:
            return KeyboardSource(hold)
        if state is MachineState.DEMO:
            return DemoSource(self.platform, hold, self.demo_phase)
        if state is MachineState.RIDE:
            return RideSource(self.playback, hold)
        if state is MachineState.JOYSTICK:
            self.stick.start(self.pose)
            return self.stick
        return NetworkSource(self.platform, None, hold)

    # ---- park and neutral ----------------------------------------------------------------------
    def advance(self) -> None:
        """Move on to the next phase of a park/rise once the current one has arrived (at rest)."""
        heading = self.heading_for()
        if heading is not None and np.array_equal(self.pose, heading) and not self.velocity.any():
            self.phase = park.on_arrival(self.phase)

    @property
    def bypass_limits(self) -> bool:
        """True on the pure-heave stretch between park and neutral (nvmp/sim/park.py)."""
        return self.phase.pure_heave

    # ---- keyboard inputs (called from GUI callbacks) -------------------------------------------
    def _keyboard(self) -> KeyboardSource:
        """Keyboard input while another machine state drives: take over from where it is."""
        if not isinstance(self.source, KeyboardSource):
            self.source = self._hold_here()
        return self.source

    def _set_target(self, target: np.ndarray, speed: float = 1.0) -> None:
        keyboard = self._keyboard()
        keyboard.set(clamp_dofs(self.platform, target), speed)
        self._drive(keyboard)

    def press(self, dof: int, direction: int) -> None:
        """A hotkey: one step of the DOF, positive (lower case) or negative (Shift)."""
        with self.lock:
            step = self.settings.step_rad if dof < 3 else self.settings.step_m
            target = self._keyboard().target().copy()
            target[dof] += direction * step
            self._set_target(target)

    def set_dof(self, dof: int, value: float) -> None:
        """A slider or number box moved: the DOF's new input value."""
        with self.lock:
            if not np.isfinite(value):
                return
            target = self._keyboard().target().copy()
            target[dof] = value
            self._set_target(target)

    def proceed_to_neutral(self) -> None:
        with self.lock:
            self.source = KeyboardSource(self.platform.neutral.copy(), RETURN_SPEED)
            self._drive(self.source)

    def park(self) -> None:
        with self.lock:
            self.last_input = time.perf_counter()
            self.source = KeyboardSource(self.platform.neutral.copy(), RETURN_SPEED)
            self.phase = park.on_park(self.phase)

    def set_machine_state(self, state: str) -> None:
        if state not in MACHINE_STATES:
            raise ValueError(f"unknown machine state {state!r}")
        state = MachineState(state)
        with self.lock:
            if state is self.machine_state:
                return  # choosing the current state again (or a GUI echo of it) changes nothing
            self._drive(self._source_for(state))

    def set_scaling(self, on: bool, method: str | None = None) -> None:
        with self.lock:
            if method is not None:
                if method not in SCALING_METHODS:
                    raise ValueError(f"unknown scaling method {method!r}")
                self.settings.method = method
            self.settings.scaling = bool(on)

    def set_setting(self, name: str, value: bool | float) -> None:
        """Colour coding (bool) or a hotkey step size (step_m, step_rad: a positive finite number)."""
        if name == "color_coding":
            with self.lock:
                self.settings.color_coding = bool(value)
            return
        if name not in ("step_m", "step_rad"):
            raise ValueError(f"unknown setting {name!r}")
        value = float(value)
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number, not {value!r}")
        with self.lock:
            setattr(self.settings, name, value)

    # ---- joystick ------------------------------------------------------------------------------
    def attach_joystick(self, device: DeviceInfo, mapping: Mapping) -> None:
        """This platform follows `device` from now on, starting from where it is (no jump)."""
        with self.lock:
            self.stick.attach(JoystickCommand(self.platform, mapping), device, self.pose)
            self._drive(self.stick)

    def detach_joystick(self) -> None:
        """The trainee let go of the device; a joystick machine state holds the pose."""
        with self.lock:
            self.stick.detach()
            if self.source is self.stick:
                self.source = self._hold_here()

    def joystick_unplugged(self) -> None:
        """The device vanished: hold the pose, then glide to neutral (see JOYSTICK_HOLD_S)."""
        with self.lock:
            device = self.stick.unplug(self.sim_time, self.pose)
            if device is None:
                return
            effect = (
                "the platform holds, then returns to neutral"
                if self.source is self.stick
                else f"the platform goes on in the {self.machine_state} machine state"
            )
            self.notices.append(
                f"Joystick {device.name!r} was unplugged: {effect}. Plug it back in and select it to continue."
            )

    def feed_joystick(self, state: DeviceState) -> list[str]:
        """New inputs from the device (the joystick service's thread); returns button actions pressed."""
        with self.lock:
            previous = self.stick.inputs
            command = self.stick.command
            if command is None:
                self.stick.inputs = state
                return []
            changed = previous is None or previous.axes != state.axes or previous.buttons != state.buttons
            driving = self.source is self.stick and self.phase is Phase.NORMAL
            if changed and self.source is self.stick:
                self.last_input = time.perf_counter()
            self.stick.feed(state, driving and changed)
            pressed = []
            for action, button in command.mapping.buttons.items():
                down = button < len(state.buttons) and state.buttons[button]
                was = previous is not None and button < len(previous.buttons) and previous.buttons[button]
                if down and not was:
                    pressed.append(action)
            return pressed

    def set_joystick_mapping(self, mapping: Mapping) -> None:
        with self.lock:
            if self.stick.command is not None:
                self.stick.command.mapping = mapping

    def joystick_button(self, action: str) -> None:
        """A mapped button was pressed (record is the shell's business: it owns the files)."""
        if action == "park":
            self.park()
        elif action == "neutral":
            with self.lock:
                if self.stick.command is not None and self.stick.command.mapping.mode == "rate":
                    # Rate mode: the integrated pose glides back and the stick keeps control.
                    self.stick.glide_to_neutral()
                    self.last_input = time.perf_counter()
                    return
            # Position mode: the stick's centre already is neutral; this hands over to keyboard.
            self.proceed_to_neutral()
        elif action == "recenter":
            with self.lock:
                command, inputs = self.stick.command, self.stick.inputs
                if command is not None and inputs is not None:
                    command.mapping = command.mapping.recentred(inputs.axes)

    # ---- network -------------------------------------------------------------------------------
    def follow_network(self, follower: NetworkFollower) -> None:
        """Follow a network source from where the platform is (no jump)."""
        with self.lock:
            self._drive(NetworkSource(self.platform, follower, self.pose))

    def unfollow_network(self) -> None:
        with self.lock:
            if isinstance(self.source, NetworkSource):
                self.source = self._hold_here()

    # ---- ride files ----------------------------------------------------------------------------
    def load_ride(self, playback: Playback, play: bool = False) -> None:
        """Load a ride: the machine state becomes "ride file"; the platform moves to its first frame."""
        with self.lock:
            self.playback = playback
            self._drive(RideSource(playback, clamp_dofs(self.platform, self.pose)))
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
                if not (isinstance(self.source, RideSource) and self.source.playback is p):
                    self.source = RideSource(p, clamp_dofs(self.platform, self.pose))
                self._drive(self.source)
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

    # ---- recording -----------------------------------------------------------------------------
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
            if not isinstance(self.source, KeyboardSource):
                self.source = self._hold_here()
            self.history = History(seconds=1.0)  # a tick under way may still append a row
            self.stick = JoystickSource(self.platform, self.platform.neutral)


def tab_session(
    platform: Platform, ride: object = None, play: bool = False, demo: bool = False, session_id: int | None = None
) -> Session:
    """A new tab's session: offered the server's ride (`ride`, a nvmp.formats.ride.Ride; its frames
    are shared, read-only), playing on a loop at a different point in each tab with `play`; or
    in the demo machine state with `demo`, every tab's demo motion different."""
    session = Session(platform) if session_id is None else Session(platform, id=session_id)
    if ride is not None:
        playback = Playback(ride.dofs, rate_hz=ride.rate_hz, title=ride.title, loop=play)
        if play:
            playback.seek((37.0 * session.id) % max(playback.duration_s, 1.0))
            session.load_ride(playback, play=True)
        else:
            session.playback = playback
    if demo:
        session.demo_phase = 37.0 * session.id  # every trainee's demo differs
        session.set_machine_state("demo")
    return session
