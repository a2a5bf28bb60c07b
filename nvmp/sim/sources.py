"""Input sources: what drives a platform, one per machine state (the paper's keyboard, joystick
and ride file, plus the built-in demo and the network).

Every source has one interface. Each frame the tick calls `advance(now, dt, pose, driving)`:
the source moves on by dt (a ride's clock, a stick's rate integration, the network's newest
frame) and settles this frame's `target()` (a pose, NVMP order, SI units) and `speed` (the
fraction of the velocity limits to go there at). `done` says a source has nothing more to give
(a ride at its end); `broken` says why it cannot drive now (a device unplugged). A `Session`
holds one current source; switching machine state means switching source.

Sources are plain state and arithmetic: no locks (their session's lock covers them), no I/O.
A source kind whose targets are cheaper computed together (`batched`) gives them for all its
sessions at once through `targets`.
"""

from __future__ import annotations

from enum import StrEnum
from typing import ClassVar, Protocol

import numpy as np

from nvmp.core.demo_motion import demo_pose
from nvmp.core.limits import clamp_dofs
from nvmp.core.platform import Platform
from nvmp.formats.joystick_device import DeviceInfo, DeviceState
from nvmp.formats.joystick_mapping import JoystickCommand, dof_commands
from nvmp.sim.park import RETURN_SPEED
from nvmp.sim.playback import Playback

# A joystick unplugged mid-ride: hold the pose this long (a loose cable may come back), then
# glide to neutral at RETURN_SPEED.
JOYSTICK_HOLD_S = 1.0


class MachineState(StrEnum):
    """The input that drives a platform; the value is the name the panel shows."""

    KEYBOARD = "keyboard"
    DEMO = "demo"
    JOYSTICK = "joystick"
    RIDE = "ride file"
    NETWORK = "network"


MACHINE_STATES: tuple[str, ...] = tuple(m.value for m in MachineState)


class Source:
    """The interface (and the defaults) of every input source."""

    state: ClassVar[MachineState]
    batched: ClassVar[bool] = False

    def __init__(self, hold: np.ndarray) -> None:
        self._target = np.array(hold, dtype=float)
        self.speed = 1.0
        # A source may ask the platform to park (True) or rise (False): the virtual Moog base's
        # phase. None: it has no say.
        self.parking: bool | None = None

    def advance(self, now: float, dt: float, pose: np.ndarray, driving: bool) -> None:
        """Move on by dt at simulation time `now`. `driving` is False while the platform parks
        or rises: a ride's clock and a stick's integration wait; the pose is the feedback."""

    def target(self) -> np.ndarray:
        """This frame's target pose (after `advance`)."""
        return self._target

    @property
    def done(self) -> bool:
        return False

    @property
    def broken(self) -> str | None:
        return None

    @classmethod
    def targets(cls, platform: Platform, sources: list[Source]) -> np.ndarray:
        """This frame's targets of several sources of this kind, (n, 6)."""
        return np.array([s.target() for s in sources], dtype=float)


class KeyboardSource(Source):
    """Hotkeys, sliders and number boxes: a held target the panel moves."""

    state = MachineState.KEYBOARD

    def __init__(self, target: np.ndarray, speed: float = 1.0) -> None:
        super().__init__(target)
        self.speed = speed

    def set(self, target: np.ndarray, speed: float = 1.0) -> None:
        self._target, self.speed = target, speed


class DemoSource(Source):
    """The built-in demo motion (`nvmp.core.demo_motion`) at the session's simulation time."""

    state = MachineState.DEMO
    batched = True

    def __init__(self, platform: Platform, hold: np.ndarray, phase: float = 0.0) -> None:
        super().__init__(hold)
        self.platform, self.phase, self.time = platform, phase, None

    def advance(self, now: float, dt: float, pose: np.ndarray, driving: bool) -> None:
        self.time = now + self.phase

    def target(self) -> np.ndarray:
        return self._target if self.time is None else demo_pose(self.platform, self.time)

    @classmethod
    def targets(cls, platform: Platform, sources: list[Source]) -> np.ndarray:
        if any(s.time is None for s in sources):
            return super().targets(platform, sources)
        return demo_pose(platform, np.array([s.time for s in sources]))


class RideSource(Source):
    """A loaded ride file played by its `Playback` clock; without a ride it holds."""

    state = MachineState.RIDE

    def __init__(self, playback: Playback | None, hold: np.ndarray) -> None:
        super().__init__(hold)
        self.playback = playback

    def advance(self, now: float, dt: float, pose: np.ndarray, driving: bool) -> None:
        if self.playback is not None:
            if driving:
                self.playback.advance(dt)
            self._target = self.playback.pose()

    @property
    def done(self) -> bool:
        return self.playback is not None and self.playback.finished


class JoystickSource(Source):
    """A joystick or wheel through its mapping (`JoystickCommand`).

    It outlives the joystick machine state: the device stays claimed (and its inputs arrive)
    while another machine state drives, and choosing joystick again starts from where the
    platform is. Unplugged, it holds the pose JOYSTICK_HOLD_S, then glides to neutral."""

    state = MachineState.JOYSTICK

    def __init__(self, platform: Platform, hold: np.ndarray) -> None:
        super().__init__(hold)
        self.platform = platform
        self.command: JoystickCommand | None = None
        self.device: DeviceInfo | None = None
        self.inputs: DeviceState | None = None  # the device's latest report
        self.lost: tuple[float, np.ndarray] | None = None  # (sim time, pose) when it vanished
        self._now = 0.0

    def attach(self, command: JoystickCommand, device: DeviceInfo, pose: np.ndarray) -> None:
        self.command, self.device, self.inputs, self.lost = command, device, None, None
        self.start(pose)

    def start(self, pose: np.ndarray) -> None:
        """Drive from `pose` on (no jump): rate mode integrates on from here."""
        self._target = clamp_dofs(self.platform, pose)
        if self.command is not None:
            self.command.start(pose)
        self.speed = 1.0

    def detach(self) -> None:
        self.device = self.inputs = self.lost = None

    def unplug(self, now: float, pose: np.ndarray) -> DeviceInfo | None:
        """The device vanished; returns it (None if none was held)."""
        device, self.device, self.inputs = self.device, None, None
        if device is not None:
            self.lost = (now, pose.copy())
        return device

    def feed(self, inputs: DeviceState, driving: bool) -> None:
        """New inputs from the device; a stick moved after a neutral glide takes over at full speed."""
        self.inputs = inputs
        if driving and self.command is not None and dof_commands(self.command.mapping, inputs.axes).any():
            self.speed = 1.0

    def glide_to_neutral(self) -> None:
        """Rate mode's neutral button: the integrated pose glides back, the stick keeps control."""
        if self.command is not None:
            self.command.reset_to_neutral()
            self.speed = RETURN_SPEED

    @property
    def connected(self) -> bool:
        """A device is selected, connected and has reported its inputs."""
        return self.command is not None and self.device is not None and self.inputs is not None

    def advance(self, now: float, dt: float, pose: np.ndarray, driving: bool) -> None:
        self._now = now
        if driving and self.connected:
            self.command.update(self.inputs.axes, dt)
        if self.command is not None and self.device is not None:
            self._target = self.command.target
        elif self.lost is not None:
            lost_at, held = self.lost
            if now - lost_at < JOYSTICK_HOLD_S:
                self._target = clamp_dofs(self.platform, held)
            else:
                self._target, self.speed = self.platform.neutral, RETURN_SPEED
        # else: joystick chosen but no device selected yet: hold

    @property
    def broken(self) -> str | None:
        if self.device is None and self.lost is not None:
            return "unplugged, holding then to neutral"
        return None


class NetworkFollower(Protocol):
    """What a network source (nvmp/io/network.py) offers a session."""

    label: str

    def follow(self, pose: np.ndarray) -> tuple[np.ndarray | None, str | None]: ...


class NetworkSource(Source):
    """A network source's newest target (NVMP frames, or the virtual Moog base's target and
    phase); a source with nothing fresh holds where the platform is."""

    state = MachineState.NETWORK

    def __init__(self, platform: Platform, follower: NetworkFollower | None, hold: np.ndarray) -> None:
        super().__init__(clamp_dofs(platform, hold))
        self.platform, self.follower = platform, follower
        self._fresh = False

    def advance(self, now: float, dt: float, pose: np.ndarray, driving: bool) -> None:
        if self.follower is None:
            return
        target, phase = self.follower.follow(pose)
        self.parking = None if phase is None else phase in ("to_park", "settling", "parked")
        if target is not None:
            self._target = np.asarray(target, dtype=float)
        elif self._fresh:
            self._target = clamp_dofs(self.platform, pose)  # the stream went quiet: hold here
        self._fresh = target is not None
