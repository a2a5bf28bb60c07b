"""The real joystick backend: pygame 2 (SDL2) joysticks, headless, keyed by SDL instance id.

Implements `nvmp.formats.joystick_device.JoystickBackend`. No window is ever opened: SDL runs on its
dummy video/audio drivers and only the display (needed for SDL's event queue) and joystick
subsystems are initialised.

Threading: SDL is not thread-safe for this use. Construct the backend, and call every method
(poll, devices, state, close), from ONE thread only -- the joystick service's thread.

Process-wide: pygame's event queue and joystick subsystem are global, so use one
`PygameBackend` per process, and nothing else in the process should read pygame events
(`poll()` drains the whole queue).
"""

from __future__ import annotations

import os
from typing import Any

from nvmp.formats.joystick_device import DeviceEvent, DeviceInfo, DeviceState

# Set before pygame is imported: SDL reads these at init. setdefault so a caller can override.
_SDL_ENV = {
    "SDL_VIDEODRIVER": "dummy",  # no X/Wayland on the servers; never open a window
    "SDL_AUDIODRIVER": "dummy",
    "SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS": "1",  # without a focused window SDL would drop joystick input
    "PYGAME_HIDE_SUPPORT_PROMPT": "1",  # no banner on stdout at import
}
# Never setdefault: SDL's own SIGINT/SIGTERM handlers turn the signal into an SDL_QUIT event
# nobody reads, so `kill` and `timeout` could not stop the server (nor park a real base first).
_SDL_FORCED = {"SDL_NO_SIGNAL_HANDLERS": "1"}


class JoystickUnavailable(RuntimeError):  # noqa: N818 - the name the joystick service catches
    """pygame/SDL could not be loaded or initialised, or SDL stopped working under the backend."""


class PygameBackend:
    """Joysticks through pygame 2.6 / SDL 2.28, without a window. One thread only (see module doc)."""

    def __init__(self) -> None:
        for key, value in _SDL_ENV.items():
            os.environ.setdefault(key, value)
        os.environ.update(_SDL_FORCED)
        try:
            # Imported here, not at module level, so importing nvmp never loads or starts SDL.
            import pygame
        except ImportError as exc:
            raise JoystickUnavailable(f"pygame is not installed: {exc}") from exc
        self._pg: Any = pygame
        try:
            # Only these two subsystems: pygame.event needs the (dummy) display, joysticks need theirs.
            pygame.display.init()
            pygame.joystick.init()
        except pygame.error as exc:
            raise JoystickUnavailable(f"SDL joystick init failed: {exc}") from exc
        self._closed = False
        self._joysticks: dict[int, Any] = {}  # instance id -> open pygame.joystick.JoystickType
        self._infos: dict[int, DeviceInfo] = {}
        # Devices present before we started: SDL may or may not still have their JOYDEVICEADDED
        # events queued (someone may have drained it), so open them now and report them on the
        # first poll; duplicates from the queue are dropped by instance id.
        self._pending: list[DeviceEvent] = []
        for index in range(pygame.joystick.get_count()):
            added = self._open(index)
            if added is not None:
                self._pending.append(added)

    def poll(self) -> list[DeviceEvent]:
        """Pump SDL, open added devices, close removed ones; return the hot-plug events since last poll."""
        if self._closed:
            return []
        pg = self._pg
        events, self._pending = self._pending, []
        try:
            # Drain the whole queue, not just joystick events: types nobody reads would otherwise pile
            # up until SDL's queue is full and new hot-plug events are silently dropped. Pumping also
            # runs SDL_JoystickUpdate, which is what refreshes the axis/button state read by state().
            queued = pg.event.get()
        except pg.error as exc:
            raise JoystickUnavailable(f"SDL event pump failed: {exc}") from exc
        for event in queued:
            if event.type == pg.JOYDEVICEADDED:
                added = self._open(event.device_index)
                if added is not None:
                    events.append(added)
            elif event.type == pg.JOYDEVICEREMOVED:
                removed = self._forget(event.instance_id)
                if removed is not None:
                    events.append(removed)
        return events

    def devices(self) -> list[DeviceInfo]:
        """Devices connected as of the last poll()."""
        return list(self._infos.values())

    def state(self, instance_id: int) -> DeviceState | None:
        """Axes (clamped to [-1, 1]) and buttons as of the last poll(); None if not connected."""
        joy = self._joysticks.get(instance_id)
        if joy is None:
            return None
        info = self._infos[instance_id]
        try:
            # pygame divides SDL's Sint16 by 32768: -1.0 .. 0.99997; clamp anyway against drivers.
            axes = tuple(min(1.0, max(-1.0, float(joy.get_axis(i)))) for i in range(info.axes))
            buttons = tuple(bool(joy.get_button(i)) for i in range(info.buttons))
        except self._pg.error:
            # Vanished between polls (its REMOVED event not yet pumped) or SDL shut down under us.
            return None
        return DeviceState(axes, buttons)

    def close(self) -> None:
        """Close all devices and quit SDL's joystick subsystem. Idempotent.

        The dummy display is left initialised: it costs nothing and other pygame code may use it.
        """
        if self._closed:
            return
        self._closed = True
        self._joysticks.clear()
        self._infos.clear()
        self._pending.clear()
        try:
            self._pg.joystick.quit()  # closes every pygame joystick and detaches SDL virtual devices
        except self._pg.error:
            pass

    def _open(self, device_index: int) -> DeviceEvent | None:
        """Open the device at this index; an "added" event unless it is already known or gone."""
        pg = self._pg
        try:
            joy = pg.joystick.Joystick(device_index)
            instance_id = int(joy.get_instance_id())
            if instance_id in self._joysticks:
                # Same device reported twice (initial scan + queued event). pygame hands back the same
                # object for the same device, so it must not be quit here.
                return None
            info = DeviceInfo(
                instance_id=instance_id,
                name=str(joy.get_name()),
                guid=str(joy.get_guid()),
                axes=int(joy.get_numaxes()),
                buttons=int(joy.get_numbuttons()),
                hats=int(joy.get_numhats()),
            )
        except pg.error:
            # Indices are only valid at the moment of the event: the device may have left already
            # (its REMOVED event follows, and is ignored as unknown).
            return None
        self._joysticks[instance_id] = joy
        self._infos[instance_id] = info
        return DeviceEvent("added", info)

    def _forget(self, instance_id: int) -> DeviceEvent | None:
        joy = self._joysticks.pop(instance_id, None)
        info = self._infos.pop(instance_id, None)
        if joy is None or info is None:
            return None
        try:
            joy.quit()
        except self._pg.error:
            pass
        return DeviceEvent("removed", info)
