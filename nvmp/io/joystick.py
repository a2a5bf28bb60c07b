"""The joystick service: one thread that owns the device backend and routes inputs to platforms.

SDL must be touched from one thread only (viser-notes), so the backend is created, polled and
closed on this service's own thread, at 60 Hz (an input is at most ~17 ms old when a frame uses
it; at 120 Hz it took ~4 % of the server's py-spy samples under the 30-tab load, for no visible
gain). Each device drives at most one platform (the session that selected it); a device unplugged makes that platform
hold and then return to neutral (`Session.joystick_unplugged`), a device plugged in appears in
every tab's list.

Mappings are saved per device model in a folder (`--joystick-mappings`), one small TOML file
each (format in nvmp/formats/joystick_mapping.py); a device without a saved mapping gets the preset its
name and shape suggest.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable
from pathlib import Path

from nvmp.formats.joystick_device import DeviceEvent, DeviceInfo, DeviceState, JoystickBackend
from nvmp.formats.joystick_mapping import (
    MAX_FILE_BYTES,
    Mapping,
    MappingError,
    dumps_mapping,
    file_stem,
    loads_mapping,
    preset_for,
    validate_mapping,
)
from nvmp.io.files import write_atomically
from nvmp.sim.session import Session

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
        self._pending: dict[int, object] = {}  # id(session) -> token of its claim in progress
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
            # Under the service lock, like claim()'s attach: an unplug is never told to a session
            # that has meanwhile attached another device, nor missed by one still attaching.
            for session in lost:
                session.joystick_unplugged()
        states = {}
        for instance_id, session in claims:
            state = backend.state(instance_id)
            if state is None:
                continue
            states[instance_id] = state
            with self._lock:  # released meanwhile (a tab closed, another device chosen): not its input
                if self._claims.get(instance_id) is not session:
                    continue
                actions = session.feed_joystick(state)
            for action in actions:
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
    def _claimable(self, session: Session, instance_id: int) -> DeviceInfo:
        """The device, if `session` may drive it (call under the lock); else LookupError."""
        device = self._devices.get(instance_id)
        if device is None:
            raise LookupError("that joystick is no longer connected")
        holder = self._claims.get(instance_id)
        if holder is not None and holder is not session:
            raise LookupError(f"{device.name} is driving trainee #{holder.id}'s platform")
        return device

    def claim(self, session: Session, instance_id: int) -> Mapping:
        """Let `session` drive the device; returns the mapping it starts with.

        Raises LookupError if the device is gone or drives another platform (checked again after
        the mapping file is read: it may be unplugged or taken meanwhile), or if `release(session)`
        came while the file was read (a closing tab does not take a device back).
        A mapping file that cannot be used never fails the claim: the preset is used and the
        session gets a notice saying why.
        """
        token = object()
        with self._lock:
            device = self._claimable(session, instance_id)
            self._pending[id(session)] = token
        try:
            mapping, problem = self.load_mapping(device)  # file I/O: outside the lock
            with self._lock:
                if self._pending.get(id(session)) is not token:
                    raise LookupError("joystick selection cancelled: the device was released meanwhile")
                device = self._claimable(session, instance_id)
                # Attached and recorded under the lock the poll thread handles unplugs under, so
                # an unplug is either seen before this (LookupError above) or after it (the
                # session's joystick_unplugged: hold, then neutral, and a notice).
                session.attach_joystick(device, mapping)
                for other, s in list(self._claims.items()):
                    if s is session:
                        del self._claims[other]  # one device per platform
                self._claims[instance_id] = session
        finally:
            with self._lock:
                if self._pending.get(id(session)) is token:
                    del self._pending[id(session)]
        if problem:
            session.notices.append(problem)
        return mapping

    def release(self, session: Session) -> None:
        with self._lock:
            self._pending.pop(id(session), None)  # a claim still reading its file is cancelled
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
        """The saved mapping for this device model, else a preset; and a problem to report.

        Never raises: a file that cannot be read or used is reported (one line) and ignored.
        """
        path = self.mapping_path(device)
        preset = preset_for(device.name, device.axes, device.buttons)
        if path is None:
            return preset, None
        try:
            try:
                with path.open("rb") as file:
                    data = file.read(MAX_FILE_BYTES + 1)  # a huge file is not read into memory whole
            except FileNotFoundError:
                return preset, None  # nothing saved for this model yet
            if len(data) > MAX_FILE_BYTES:
                raise MappingError(f"{path}: larger than {MAX_FILE_BYTES // 1024} KiB, not a mapping")
            try:
                text = data.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise MappingError(f"{path}: not UTF-8 text (byte {exc.start})") from None
            return loads_mapping(text, source=str(path)), None
        except (OSError, MappingError) as exc:
            problem = exc
        except Exception as exc:  # loads_mapping raises MappingError only; this is a backstop
            problem = f"{type(exc).__name__}: {exc}"
        reason = " ".join(str(problem).split())  # one line
        return preset, f"saved joystick mapping not used ({reason}); using the {preset.name!r} preset"

    def save_mapping(self, device: DeviceInfo, mapping: Mapping) -> Path:
        """Write the mapping for this device model, atomically: a reader (or a crash) sees the old
        file or the new one, never a mix, also when several tabs save at once.

        Raises MappingError for a mapping that is not valid, OSError if the file cannot be written.
        """
        path = self.mapping_path(device)
        if path is None:
            raise OSError("this server was started without a joystick mappings folder")
        text = dumps_mapping(validate_mapping(mapping))
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomically(path, text, durable=True)
        return path


def pygame_backend() -> JoystickBackend:
    """The real backend (imported late: importing nvmp never starts SDL)."""
    from nvmp.io.joystick_pygame import PygameBackend

    return PygameBackend()
