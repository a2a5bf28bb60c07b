"""The small device interface between NVMP and whatever reads joysticks (pygame, or a script).

Everything above this interface (mapping axes to DOFs, hot-plug handling, which platform a
device drives) is tested with `ScriptedBackend`; `nvmp.io.joystick_pygame.PygameBackend` is the
real one. Devices are keyed by SDL *instance id*, never by index: a device unplugged and
plugged back gets a new instance id, and indices shift when another device leaves.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """One connected joystick as the backend sees it."""

    instance_id: int
    name: str
    guid: str  # SDL's GUID string: the same for the same model, so mappings can be keyed by it
    axes: int
    buttons: int
    hats: int = 0


@dataclass(frozen=True, slots=True)
class DeviceState:
    """One device's inputs at one instant: axes in [-1, 1], buttons pressed or not."""

    axes: tuple[float, ...]
    buttons: tuple[bool, ...]


@dataclass(frozen=True, slots=True)
class DeviceEvent:
    kind: Literal["added", "removed"]
    device: DeviceInfo


class JoystickBackend(Protocol):
    """What the joystick service needs from a backend. Every call comes from one thread."""

    def poll(self) -> list[DeviceEvent]:
        """Process pending input and hot-plug events; return devices added/removed since last poll."""
        ...

    def devices(self) -> list[DeviceInfo]:
        """Devices connected now."""
        ...

    def state(self, instance_id: int) -> DeviceState | None:
        """The device's current inputs, or None if it is not connected."""
        ...

    def close(self) -> None: ...


class ScriptedBackend:
    """A backend driven by the test (or an example): plug, move, press, unplug."""

    def __init__(self) -> None:
        self._next_id = 0
        self._devices: dict[int, DeviceInfo] = {}
        self._axes: dict[int, list[float]] = {}
        self._buttons: dict[int, list[bool]] = {}
        self._events: list[DeviceEvent] = []
        self.closed = False

    def plug(self, name: str = "Scripted stick", axes: int = 2, buttons: int = 4, guid: str = "scripted") -> int:
        """Connect a device; returns its instance id (a new one on every plug, like SDL)."""
        instance_id = self._next_id
        self._next_id += 1
        info = DeviceInfo(instance_id, name, guid, axes, buttons)
        self._devices[instance_id] = info
        self._axes[instance_id] = [0.0] * axes
        self._buttons[instance_id] = [False] * buttons
        self._events.append(DeviceEvent("added", info))
        return instance_id

    def unplug(self, instance_id: int) -> None:
        info = self._devices.pop(instance_id)
        del self._axes[instance_id], self._buttons[instance_id]
        self._events.append(DeviceEvent("removed", info))

    def set_axis(self, instance_id: int, axis: int, value: float) -> None:
        self._axes[instance_id][axis] = float(value)

    def set_button(self, instance_id: int, button: int, pressed: bool) -> None:
        self._buttons[instance_id][button] = bool(pressed)

    def poll(self) -> list[DeviceEvent]:
        events, self._events = self._events, []
        return events

    def devices(self) -> list[DeviceInfo]:
        return list(self._devices.values())

    def state(self, instance_id: int) -> DeviceState | None:
        if instance_id not in self._devices:
            return None
        return DeviceState(tuple(self._axes[instance_id]), tuple(self._buttons[instance_id]))

    def close(self) -> None:
        self.closed = True
