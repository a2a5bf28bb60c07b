"""The joystick service: one thread that owns the device backend and routes inputs to platforms.

SDL must be touched from one thread only (viser-notes), so the backend is created, polled and
closed on this service's own thread, at 60 Hz (an input is at most ~17 ms old when a frame uses
it; at 120 Hz it took ~4 % of the server's py-spy samples under the 30-tab load, for no visible
gain). Each device drives at most one platform (the session that selected it); a device unplugged makes that platform
hold and then return to neutral (`Session.joystick_unplugged`), a device plugged in appears in
every tab's list.

Mappings are saved per device model in a folder (`--joystick-mappings`), one small TOML file
each (format in nvmp/joystick_mapping.py); a device without a saved mapping gets the preset its
name and shape suggest.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable
from pathlib import Path

from nvmp.joystick_device import DeviceEvent, DeviceInfo, DeviceState, JoystickBackend
from nvmp.joystick_mapping import Mapping, MappingError, dumps_mapping, file_stem, loads_mapping, preset_for
from nvmp.session import Session

POLL_HZ = 60.0

# What a listener hears: the service's device list changed, or a button action on a session.
DevicesListener = Callable[[list[DeviceInfo]], None]
ActionListener = Callable[[Session, str], None]


class JoystickService:
    """Owns the backend (on its thread, or polled by hand in tests) and the device claims."""

    def __init__(
        self,
        backend_factory: Callable[[], JoystickBackend],
        mappings_dir: Path | None = None,
        poll_hz: float = POLL_HZ,
    ) -> None:
        self._factory = backend_factory
        self.mappings_dir = mappings_dir
        self.poll_hz = poll_hz
        self.backend: JoystickBackend | None = None
        self.unavailable: str | None = None  # why there is no joystick input at all
        self._devices: dict[int, DeviceInfo] = {}
        self._states: dict[int, DeviceState] = {}
        self._claims: dict[int, Session] = {}  # instance id -> the session it drives
        self._lock = threading.Lock()
        self._devices_listeners: list[DevicesListener] = []
        self._action_listeners: list[ActionListener] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._started = threading.Event()

    # ---- lifecycle ---------------------------------------------------------------------------
    def open(self) -> None:
        """Create the backend on the calling thread (the thread that will poll it)."""
        try:
            self.backend = self._factory()
        except Exception as exc:  # no SDL, no joystick subsystem: the simulator runs without
            self.unavailable = str(exc) or type(exc).__name__
            print(f"nvmp: joystick input unavailable: {self.unavailable}", file=sys.stderr)

    def start(self) -> None:
        """Run open() and the poll loop on the service's own thread."""
        self._thread = threading.Thread(target=self._run, name="nvmp-joystick", daemon=True)
        self._thread.start()
        self._started.wait(timeout=10)

    def _run(self) -> None:
        self.open()
        if self.backend is not None:
            self._poll_safely()  # devices present at start are listed at once
        self._started.set()
        period = 1.0 / self.poll_hz
        while self.backend is not None and not self._stop.wait(period):
            self._poll_safely()
        self._close_backend()

    def _poll_safely(self) -> None:
        try:
            self.poll_once()
        except Exception as exc:  # a backend hiccup must not end joystick input for good
            print(f"nvmp: joystick poll failed: {exc!r}", file=sys.stderr)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        else:
            self._close_backend()

    def _close_backend(self) -> None:
        if self.backend is not None:
            try:
                self.backend.close()
            except Exception as exc:
                print(f"nvmp: closing the joystick backend failed: {exc!r}", file=sys.stderr)
            self.backend = None

    # ---- listeners -----------------------------------------------------------------------------
    def on_devices(self, listener: DevicesListener) -> None:
        self._devices_listeners.append(listener)

    def on_action(self, listener: ActionListener) -> None:
        self._action_listeners.append(listener)

    # ---- polling -------------------------------------------------------------------------------
    def poll_once(self) -> None:
        """One poll: hot-plug events, then every claimed device's inputs to its session."""
        backend = self.backend
        if backend is None:
            return
        events = backend.poll()
        lost: list[Session] = []
        with self._lock:
            for event in events:
                self._apply(event, lost)
            claims = list(self._claims.items())
        for session in lost:
            session.joystick_unplugged()
        states = {}
        for instance_id, session in claims:
            state = backend.state(instance_id)
            if state is None:
                continue
            states[instance_id] = state
            for action in session.feed_joystick(state):
                self._act(session, action)
        for instance_id in {d for d in self._devices if d not in states}:
            state = backend.state(instance_id)  # unclaimed devices: for the live view only
            if state is not None:
                states[instance_id] = state
        with self._lock:
            self._states = states
        if events:
            devices = self.devices()
            for listener in self._devices_listeners:
                listener(devices)

    def _apply(self, event: DeviceEvent, lost: list[Session]) -> None:
        instance_id = event.device.instance_id
        if event.kind == "added":
            self._devices[instance_id] = event.device
        else:
            self._devices.pop(instance_id, None)
            session = self._claims.pop(instance_id, None)
            if session is not None:
                lost.append(session)

    def _act(self, session: Session, action: str) -> None:
        if action != "record":
            session.joystick_button(action)
        for listener in self._action_listeners:
            listener(session, action)

    # ---- queries (any thread) -------------------------------------------------------------------
    def devices(self) -> list[DeviceInfo]:
        with self._lock:
            return sorted(self._devices.values(), key=lambda d: d.instance_id)

    def state(self, instance_id: int) -> DeviceState | None:
        with self._lock:
            return self._states.get(instance_id)

    def holder(self, instance_id: int) -> Session | None:
        with self._lock:
            return self._claims.get(instance_id)

    # ---- claims -------------------------------------------------------------------------------
    def claim(self, session: Session, instance_id: int) -> Mapping:
        """Let `session` drive the device; returns the mapping it starts with.

        Raises LookupError if the device is gone or drives another platform.
        """
        with self._lock:
            device = self._devices.get(instance_id)
            if device is None:
                raise LookupError("that joystick is no longer connected")
            holder = self._claims.get(instance_id)
            if holder is not None and holder is not session:
                raise LookupError(f"{device.name} is driving trainee #{holder.id}'s platform")
            for other, s in list(self._claims.items()):
                if s is session:
                    del self._claims[other]  # one device per platform
            self._claims[instance_id] = session
        mapping, problem = self.load_mapping(device)
        if problem:
            session.notices.append(problem)
        session.attach_joystick(device, mapping)
        return mapping

    def release(self, session: Session) -> None:
        with self._lock:
            for instance_id, s in list(self._claims.items()):
                if s is session:
                    del self._claims[instance_id]
        session.detach_joystick()

    # ---- mapping files -------------------------------------------------------------------------
    def mapping_path(self, device: DeviceInfo) -> Path | None:
        if self.mappings_dir is None:
            return None
        return self.mappings_dir / f"{file_stem(device.name)}.toml"

    def load_mapping(self, device: DeviceInfo) -> tuple[Mapping, str | None]:
        """The saved mapping for this device model, else a preset; and a problem to report."""
        path = self.mapping_path(device)
        preset = preset_for(device.name, device.axes, device.buttons)
        if path is None or not path.exists():
            return preset, None
        try:
            return loads_mapping(path.read_text(encoding="utf-8"), source=str(path)), None
        except (OSError, UnicodeDecodeError, MappingError) as exc:
            return preset, f"saved joystick mapping not used ({exc}); using the {preset.name!r} preset"

    def save_mapping(self, device: DeviceInfo, mapping: Mapping) -> Path:
        """Write the mapping for this device model (atomically: a crash leaves the old file)."""
        path = self.mapping_path(device)
        if path is None:
            raise OSError("this server was started without a joystick mappings folder")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(dumps_mapping(mapping), encoding="utf-8")
        tmp.replace(path)
        return path


def pygame_backend() -> JoystickBackend:
    """The real backend (imported late: importing nvmp never starts SDL)."""
    from nvmp.joystick_pygame import PygameBackend

    return PygameBackend()
