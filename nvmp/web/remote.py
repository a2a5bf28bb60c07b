"""A web worker's stand-ins for what lives in the real-time core: a tab's session, the joystick
service, the network sources and the motion base output.

Each offers the panels (nvmp/web/gui.py and its folders) the same names as the real object, so
one panel serves both the one-process server and a worker. Reads come from the newest
`SessionView` or status the core sent; every action is one call over the core link
(nvmp/io/core_link.py) whose answer brings the session's fresh view, so a panel reading the
session right after acting sees the result. The tab's chart history and recording are kept here,
fed by the frames the core publishes: the files a trainee records and downloads stay on the
machine that serves the tab.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import numpy as np

from nvmp.core.limits import clamp_dofs
from nvmp.core.platform import Platform
from nvmp.formats.joystick_device import DeviceInfo, DeviceState
from nvmp.formats.joystick_mapping import Mapping
from nvmp.io.core_link import WorkerLink
from nvmp.sim.park import Phase
from nvmp.sim.recorder import record_frame
from nvmp.sim.session import FrameReport, Settings
from nvmp.sim.session_view import PlaybackView, SessionView, StickView
from nvmp.sim.sources import MachineState
from nvmp.sim.telemetry import History


class RemoteSession:
    """A tab's session as its worker sees it (see the module docstring)."""

    def __init__(self, link: WorkerLink, platform: Platform, session_id: int, view: SessionView) -> None:
        self.link, self.platform, self.id = link, platform, session_id
        self.lock = threading.Lock()  # the panels take it around reading the history and recorder
        self.history = History()
        self.last: FrameReport | None = None
        self.recorder = None  # a nvmp.sim.recorder.Recorder while recording (fed in `take_frame`)
        self.notices: list[str] = []
        self.sources: dict[str, RemoteNetworkSource] = {}  # by label, set by the worker
        self._missed = 0  # frames this tab's recording missed (the worker fell behind)
        # Slider moves and hotkeys wait here, the latest value of a DOF replacing an older one,
        # until the frame reader posts them (once a frame) or an action takes them along: a
        # flooding tab costs the core one small batch a frame, and no thread waits for the core.
        self._input_lock = threading.Lock()
        self._ops: list[list] = []  # [op, dof, value or direction, seq]
        self._seq = 0  # inputs are numbered; the core drops one older than what it applied
        self._overlay: dict[int, tuple[float, int]] = {}  # dof -> (target shown meanwhile, seq)
        self._apply(view)

    # ---- reads, from the newest view -----------------------------------------------------------
    def _apply(self, view: SessionView) -> None:
        """Take a view from a call's answer or a frame message; one older than the view held (a
        frame message made before a call's answer, arriving after it) brings only its notices."""
        if view.notices:
            self.notices.extend(view.notices)
        current = getattr(self, "_view", None)
        if current is not None and view.seq <= current.seq:
            return
        self._view = view
        self._input_at = time.perf_counter() - view.input_age

    @property
    def machine_state(self) -> MachineState:
        return self._view.machine_state

    @property
    def phase(self) -> Phase:
        return self._view.phase

    @property
    def target(self) -> np.ndarray:
        """The core's target, with the inputs not yet applied there laid over it."""
        target, overlay = self._view.target, self._overlay
        if not overlay:
            return target
        target = target.copy()
        for dof, (value, _) in list(overlay.items()):
            target[dof] = value
        return target

    @property
    def settings(self) -> Settings:
        return self._view.settings

    @property
    def sim_time(self) -> float:
        return self._view.sim_time

    @property
    def demo_phase(self) -> float:
        return self._view.demo_phase

    @property
    def last_input(self) -> float:
        return self._input_at

    @property
    def playback(self) -> PlaybackView | None:
        return self._view.playback

    @property
    def stick(self) -> StickView:
        return self._view.stick

    @property
    def network(self) -> RemoteNetworkSource | None:
        label = self._view.network
        return self.sources.get(label) if label is not None else None

    # ---- actions, one call each ----------------------------------------------------------------
    def _call(self, method: str, *args: object) -> None:
        """One action, answered with the fresh view; the inputs waiting go first, in order."""
        ops, upto = self.take_inputs()
        view = self.link.call(self.id, method, ops, upto, *args)
        self.inputs_applied(view, upto)

    def refresh_view(self) -> None:
        self._call("view")

    def press(self, dof: int, direction: int) -> None:
        dof, direction = int(dof), 1 if direction > 0 else -1
        step = self.settings.step_rad if dof < 3 else self.settings.step_m
        shown = self.target.copy()
        shown[dof] += direction * step
        with self._input_lock:
            self._seq += 1
            self._ops.append(["press", dof, direction, self._seq])
            self._overlay[dof] = (float(clamp_dofs(self.platform, shown)[dof]), self._seq)

    def set_dof(self, dof: int, value: float) -> None:
        dof, value = int(dof), float(value)
        if not np.isfinite(value):
            return
        with self._input_lock:
            self._seq += 1
            last = self._ops[-1] if self._ops else None
            if last is not None and last[0] == "set_dof" and last[1] == dof:
                last[2], last[3] = value, self._seq  # a newer position of the same DOF replaces it
            else:
                self._ops.append(["set_dof", dof, value, self._seq])
            self._overlay[dof] = (value, self._seq)

    def take_inputs(self) -> tuple[list[list], int]:
        """The inputs waiting (emptied) and the number of the newest one given so far."""
        with self._input_lock:
            ops, self._ops = self._ops, []
            return ops, self._seq

    def inputs_applied(self, view: SessionView, upto: int) -> None:
        """The core's view after it applied the inputs up to number `upto`."""
        self._apply(view)
        with self._input_lock:
            for dof in [d for d, (_, seq) in self._overlay.items() if seq <= upto]:
                del self._overlay[dof]

    def proceed_to_neutral(self) -> None:
        self._call("proceed_to_neutral")

    def park(self) -> None:
        self._call("park")

    def set_machine_state(self, state: str) -> None:
        self._call("set_machine_state", str(state))

    def set_scaling(self, on: bool, method: str | None = None) -> None:
        self._call("set_scaling", bool(on), method)

    def set_setting(self, name: str, value: bool | float) -> None:
        self._call("set_setting", str(name), value)

    def set_joystick_mapping(self, mapping: Mapping) -> None:
        self._call("set_joystick_mapping", mapping)

    def joystick_button(self, action: str) -> None:
        self._call("joystick_button", str(action))

    def follow_network(self, source: RemoteNetworkSource) -> None:
        self._call("follow_network", source.label)

    def unfollow_network(self) -> None:
        self._call("unfollow_network")

    def load_ride(self, playback: object, play: bool = False) -> None:
        self._call("load_ride", playback, bool(play))

    def ride(self, action: str, value: float | bool | None = None) -> None:
        self._call("ride", str(action), value)

    # ---- this worker's own: frames, history, recording -----------------------------------------
    def take_frame(self, t: float, report: FrameReport, missed: int = 0) -> None:
        """A frame from the core (`missed`: frames before it this worker never got)."""
        with self.lock:
            self.last = report
            self.history.append(t, report.telemetry)
            recorder = self.recorder
            if recorder is not None and missed:
                self._missed += missed
        if recorder is not None:
            record_frame(self, recorder, report.dofs)

    def start_recording(self, recorder: object) -> None:
        with self.lock:
            if self.recorder is None:
                self.recorder, self._missed = recorder, 0

    def stop_recording(self) -> object | None:
        with self.lock:
            recorder, self.recorder = self.recorder, None
            missed = self._missed
        if recorder is not None:
            recorder.stop()
            if missed:
                self.notices.append(f"the recording missed {missed} frames: this web worker fell behind")
        return recorder

    def close(self) -> None:
        with self.lock:
            self.history = History(seconds=1.0)


class RemoteJoystick:
    """The core's joystick service as the joystick folder uses it."""

    def __init__(self, link: WorkerLink, info: dict) -> None:
        self.link = link
        self.unavailable: str | None = info.get("unavailable")
        self._devices: list[DeviceInfo] = list(info.get("devices", []))

    def devices(self) -> list[DeviceInfo]:
        return list(self._devices)

    def devices_changed(self, devices: list[DeviceInfo]) -> None:
        self._devices = list(devices)

    def claim(self, session: RemoteSession, instance_id: int) -> Mapping:
        mapping = self.link.call("joystick", "claim", session.id, int(instance_id))
        session.refresh_view()
        return mapping

    def release(self, session: RemoteSession) -> None:
        self.link.call("joystick", "release", session.id)
        session.refresh_view()

    def state(self, instance_id: int) -> DeviceState | None:
        return self.link.call("joystick", "state", int(instance_id))

    def save_mapping(self, device: DeviceInfo, mapping: Mapping) -> Path:
        return Path(self.link.call("joystick", "save_mapping", device, mapping))


class RemoteNetworkSource:
    """A network source of the core (the virtual Moog base, NVMP frames in)."""

    def __init__(self, link: WorkerLink, label: str, kind: str, status: dict) -> None:
        self.link, self.label, self.kind = link, label, kind
        self._status = status

    def status(self) -> dict:
        return self._status

    def update(self, status: dict) -> None:
        self._status = status

    def claim(self, session: RemoteSession) -> None:
        self.link.call("network", "claim", self.label, session.id)

    def release(self, session: RemoteSession) -> None:
        self.link.call("network", "release", self.label, session.id)


class RemoteOutput:
    """The core's Moog output gate: arming, STOP (on a socket of its own) and its status."""

    def __init__(self, link: WorkerLink, status: dict) -> None:
        self.link = link
        self._status = status

    def status(self) -> dict:
        return self._status

    def update(self, status: dict) -> None:
        self._status = status

    def arm(self, session: RemoteSession, token: str) -> str | None:
        return self.link.call("output", "arm", session.id, str(token))

    def stop(self) -> None:
        try:
            self.link.call_now("output", "stop")
        except Exception as exc:
            print(f"nvmp web: STOP did not reach the core: {exc}", file=sys.stderr)
            raise

    def reset(self, token: str, session: RemoteSession | None = None) -> str | None:
        if session is None:
            return self.link.call("output", "reset", str(token))
        return self.link.call("output", "reset", str(token), session.id)
