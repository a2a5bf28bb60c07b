"""The real-time core: every tab's session, the 60 Hz tick, the network roles and the joystick
service, in a process of its own (`nvmp core`, or started by `nvmp serve --workers N`).

No web work shares this process's GIL, so no tab can delay the tick, the virtual base or the
Moog output gate. Web workers (nvmp/web/worker.py) reach it over the core link
(nvmp/io/core_link.py): each GUI action of a tab is one call answered on the link's thread
(under the session's lock, as the one-process server's GUI callbacks do), and each tick publishes
one message per worker with its tabs' frames. A worker that goes silent for WORKER_TIMEOUT_S
loses its sessions (its tabs are gone with it); one that says hello again starts afresh.
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from nvmp.core.platform import Platform
from nvmp.formats.joystick_device import DeviceInfo, JoystickBackend
from nvmp.formats.joystick_mapping import Mapping
from nvmp.formats.platform_file import dumps_platform
from nvmp.formats.ride import Ride
from nvmp.io.core_link import Call, CoreLink
from nvmp.io.files import write_atomically
from nvmp.io.joystick import JoystickService
from nvmp.io.network import NetworkRoles
from nvmp.io.signals import Shutdown, ShutdownSignals
from nvmp.sim.playback import Playback
from nvmp.sim.session import Session, tab_session
from nvmp.sim.session_view import FrameRows, SessionView, view_of
from nvmp.sim.simulation import Simulation
from nvmp.sim.telemetry import History
from nvmp.sim.tick_loop import TickStats, print_summary, run_at, stats_document

RATE_HZ = 60.0
WORKER_TIMEOUT_S = 5.0  # a worker silent this long (no call, no heartbeat) has died: its sessions go
VIEW_EVERY = 6  # ticks between a session's fresh views when nothing changed (10 per second)
STATUS_EVERY_S = 0.5  # how often workers get the network roles' status

# What a worker may call on one of its sessions; each answer is the session's fresh view.
SESSION_CALLS = frozenset(
    {
        "proceed_to_neutral", "park", "set_machine_state", "set_scaling", "set_setting",
        "set_joystick_mapping", "joystick_button", "unfollow_network", "ride", "view",
    }
)  # fmt: skip


class RealtimeCore:
    """Sessions, the tick and the outside-world services of a whole classroom, for its workers."""

    def __init__(
        self,
        platform: Platform,
        link: str,
        demo: bool = False,
        ride: Ride | None = None,
        play: bool = False,
        stats_file: Path | None = None,
        verbose: bool = True,
        joystick: Callable[[], JoystickBackend] | None = None,
        joystick_mappings: Path | None = None,
        **network: object,
    ) -> None:
        self.platform, self.link_address = platform, link
        self.demo, self.ride, self.play = demo, ride, play
        self.stats_file, self.verbose = stats_file, verbose
        self.simulation = Simulation(platform, RATE_HZ, keep_history=False)
        self.stats = TickStats()
        self._summary: dict = {}
        self._lock = threading.Lock()
        self._owner: dict[int, int] = {}  # session id -> worker index
        self._workers: dict[int, float] = {}  # worker index -> when it was last heard
        self._events: dict[int, list[tuple]] = {}  # worker index -> events for its next frame
        self._sent: dict[int, SessionView] = {}  # session id -> the view last sent
        self._applied: dict[int, int] = {}  # session id -> the number of the last input applied
        self._last_status = 0.0
        self._started = self._last_print = time.perf_counter()
        self._stop = threading.Event()
        self.network = NetworkRoles.open(platform, **network)
        self.joystick: JoystickService | None = None
        if joystick is not None:
            self.joystick = JoystickService(joystick, joystick_mappings)
            self.joystick.on_devices(self._devices_changed)
            self.joystick.on_action(self._joystick_action)
            self.joystick.start()
        try:
            self.link = CoreLink(link, self._handle)
        except Exception:
            self._close_services()
            raise
        gc.collect()
        gc.freeze()  # what lives for the whole run leaves the collector's generations (see server.App)
        self._thread = threading.Thread(target=self._run, name="nvmp-core-60hz", daemon=True)
        self._thread.start()

    # ---- calls from workers (the link's thread) --------------------------------------------------
    def _handle(self, call: Call) -> object:
        now = time.perf_counter()
        with self._lock:
            known = call.worker in self._workers
            self._workers[call.worker] = now
        if call.target == "core":
            return self._core_call(call)
        if not known:
            raise KeyError(f"worker {call.worker} has not said hello")
        if call.target == "joystick":
            return self._joystick_call(call)
        if call.target == "network":
            return self._network_call(call)
        if call.target == "output":
            return self._output_call(call)
        session = self._session(call.worker, call.target)
        if len(call.args) < 2:
            raise ValueError("a session call is (inputs, their last number, *arguments)")
        self._apply_inputs(session, call.args[0], call.args[1])
        args = call.args[2:]
        if call.method == "follow_network":
            self._follow(session, str(args[0]))
        elif call.method == "load_ride":
            self._load_ride(session, *args)
        elif call.method in SESSION_CALLS:
            if call.method != "view":
                getattr(session, call.method)(*args)
        else:
            raise ValueError(f"no such session call: {call.method!r}")
        return self._view(session, now)

    def _apply_inputs(self, session: Session, ops: object, upto: object) -> None:
        """A tab's slider moves and hotkeys, in order; one numbered at or below what this session
        has applied already (a batch overtaken by an action) is dropped."""
        applied = self._applied.get(session.id, 0)
        for op in ops if isinstance(ops, list) else ():
            kind, dof, value, seq = op
            if not isinstance(seq, int) or seq <= applied or not (isinstance(dof, int) and 0 <= dof < 6):
                continue
            if kind == "set_dof":
                session.set_dof(dof, float(value))
            elif kind == "press" and value in (1, -1):
                session.press(dof, value)
            else:
                raise ValueError(f"no such input: {kind!r}")
            applied = seq
        if isinstance(upto, int):
            applied = max(applied, upto)
        self._applied[session.id] = applied

    def _inputs(self, worker: int, batch: object) -> dict[int, tuple[SessionView, int]]:
        """One frame's inputs of a worker's tabs: [(session id, inputs, last number), ...]."""
        now, views = time.perf_counter(), {}
        for sid, ops, upto in batch if isinstance(batch, list) else ():
            try:
                session = self._session(worker, sid)
                self._apply_inputs(session, ops, upto)
            except (KeyError, ValueError, TypeError) as exc:  # that tab's bad input, or it closed
                print(f"nvmp core: inputs of session {sid!r} refused: {exc}", file=sys.stderr)
                continue
            views[sid] = (self._view(session, now), upto)
        return views

    def _core_call(self, call: Call) -> object:
        method, args = call.method, call.args
        if method == "hello":
            self._drop_worker(call.worker)  # a worker saying hello again has restarted: its old tabs are gone
            with self._lock:
                self._workers[call.worker] = time.perf_counter()
            return self._hello()
        if method == "heartbeat":
            return None
        if method == "inputs":
            return self._inputs(call.worker, args[0] if args else None)
        if method == "open":
            return self._open(call.worker, int(args[0]))
        if method == "close":
            self._close(int(args[0]), call.worker)
            return None
        if method == "bye":
            self._drop_worker(call.worker)
            return None
        raise ValueError(f"no such core call: {method!r}")

    def _hello(self) -> dict:
        service = self.joystick
        return {
            "platform": dumps_platform(self.platform),
            "rate_hz": RATE_HZ,
            "network": [(s.label, s.kind, s.status()) for s in self.network.sources],
            "output": self.network.output.status() if self.network.output is not None else None,
            "joystick": None if service is None else {"unavailable": service.unavailable, "devices": service.devices()},
        }

    def _session(self, worker: int, session_id: object) -> Session:
        if not isinstance(session_id, int) or self._owner.get(session_id) != worker:
            raise KeyError(f"no session {session_id!r} of worker {worker}")
        session = self.simulation.get(session_id)
        if session is None:
            raise KeyError(f"no session {session_id!r}")
        return session

    def _open(self, worker: int, session_id: int) -> SessionView:
        with self._lock:
            if session_id in self._owner:
                raise ValueError(f"session {session_id} exists")
            self._owner[session_id] = worker
        session = tab_session(self.platform, self.ride, self.play, self.demo, session_id)
        session.history = History(seconds=1.0 / RATE_HZ)  # unused here: the worker keeps the tab's
        self.simulation.add(session)
        return self._view(session, time.perf_counter())

    def _close(self, session_id: int, worker: int | None = None) -> None:
        with self._lock:
            if worker is not None and self._owner.get(session_id) != worker:
                return
            self._owner.pop(session_id, None)
            self._sent.pop(session_id, None)
            self._applied.pop(session_id, None)
        session = self.simulation.get(session_id)
        self.simulation.remove(session_id)
        if session is None:
            return
        if self.joystick is not None:
            self.joystick.release(session)
        self.network.release(session)
        session.close()

    def _drop_worker(self, worker: int) -> None:
        with self._lock:
            ids = [sid for sid, w in self._owner.items() if w == worker]
            self._workers.pop(worker, None)
            self._events.pop(worker, None)
        for sid in ids:
            self._close(sid)
        if ids:
            print(f"nvmp core: worker {worker} gone: its {len(ids)} tab(s) closed", file=sys.stderr)

    def _view(self, session: Session, now: float) -> SessionView:
        with session.lock:
            view = view_of(session, now)
        self._sent[session.id] = view
        return view

    def _follow(self, session: Session, label: str) -> None:
        source = next((s for s in self.network.sources if s.label == label), None)
        if source is None:
            raise ValueError(f"no network source {label!r}")
        session.follow_network(source)

    def _load_ride(self, session: Session, playback: object, play: bool = False) -> None:
        if not isinstance(playback, Playback):
            raise ValueError("a ride is a Playback")
        # Built again, not trusted as unpickled: its checks (finite frames, shape) run here.
        fresh = Playback(np.asarray(playback.dofs, dtype=float), rate_hz=float(playback.rate_hz),
                         title=str(playback.title), loop=bool(playback.loop))  # fmt: skip
        session.load_ride(fresh, play=bool(play))

    def _joystick_call(self, call: Call) -> object:
        service = self.joystick
        if service is None:
            raise LookupError("joystick input is off on this server")
        if call.method == "claim":
            return service.claim(self._session(call.worker, call.args[0]), int(call.args[1]))
        if call.method == "release":
            service.release(self._session(call.worker, call.args[0]))
            return None
        if call.method == "state":
            return service.state(int(call.args[0]))
        if call.method == "devices":
            return service.devices()
        if call.method == "save_mapping":
            device, mapping = call.args
            if not isinstance(device, DeviceInfo) or not isinstance(mapping, Mapping):
                raise ValueError("save_mapping takes a device and a mapping")
            return str(service.save_mapping(device, mapping))
        raise ValueError(f"no such joystick call: {call.method!r}")

    def _network_call(self, call: Call) -> object:
        label, session = str(call.args[0]), self._session(call.worker, call.args[1])
        source = next((s for s in self.network.sources if s.label == label), None)
        if source is None:
            raise ValueError(f"no network source {label!r}")
        if call.method == "claim":
            source.claim(session)
        elif call.method == "release":
            source.release(session)
        else:
            raise ValueError(f"no such network call: {call.method!r}")
        return None

    def _output_call(self, call: Call) -> object:
        output = self.network.output
        if output is None:
            raise LookupError("the motion base output is off on this server")
        if call.method == "stop":  # first: nothing is looked up before the PARK goes
            output.stop()
            return None
        if call.method == "arm":
            return output.arm(self._session(call.worker, call.args[0]), str(call.args[1]))
        if call.method == "reset":
            session = self._session(call.worker, call.args[1]) if len(call.args) > 1 else None
            return output.reset(str(call.args[0]), session)
        raise ValueError(f"no such output call: {call.method!r}")

    # ---- events from the joystick service ------------------------------------------------------
    def _devices_changed(self, devices: list[DeviceInfo]) -> None:
        with self._lock:
            for events in self._events_of(list(self._workers)):
                events.append(("devices", devices))

    def _joystick_action(self, session: Session, action: str) -> None:
        with self._lock:
            worker = self._owner.get(session.id)
            if worker is not None:
                self._events_of([worker])[0].append(("action", session.id, action))

    def _events_of(self, workers: list[int]) -> list[list[tuple]]:
        return [self._events.setdefault(w, []) for w in workers]

    # ---- the tick ------------------------------------------------------------------------------
    def _run(self) -> None:
        run_at(RATE_HZ, self._stop, self._tick, self.stats, self._every_second, lambda: len(self.simulation.sessions))

    def _tick(self, now: float) -> int:
        self.network.before_step()
        result = self.simulation.step()
        self.network.after_step(now, result.sessions, [r.dofs for r in result.reports])
        with self._lock:
            owner = dict(self._owner)
            workers = list(self._workers)
            events, self._events = self._events, {}
        groups: dict[int, list[int]] = {w: [] for w in workers}
        for i, s in enumerate(result.sessions):
            worker = owner.get(s.id)
            if worker in groups:
                groups[worker].append(i)
        status = self._status(now)
        tick = self.stats.ticks
        ids = [s.id for s in result.sessions]
        rows = FrameRows.stack(ids, [s.sim_time for s in result.sessions], result.reports) if ids else None
        for worker, idx in groups.items():
            message: dict = {"tick": tick}
            if idx:
                message["rows"] = rows.take(idx)
                message["scene"] = result.scene.take(idx)
                message["views"] = self._fresh_views([result.sessions[i] for i in idx], now, tick)
            if status is not None:
                message["status"] = status
            if worker in events:
                message["events"] = events[worker]
            self.link.publish(worker, message)
        return len(result.sessions)

    def _fresh_views(self, sessions: list[Session], now: float, tick: int) -> dict[int, SessionView]:
        """The views a worker gets this tick: a session's with news (a notice, a changed state)
        at once, every session's at VIEW_EVERY ticks (staggered, so a tick builds few)."""
        views = {}
        for s in sessions:
            due = (tick + s.id) % VIEW_EVERY == 0
            if not (due or s.notices):
                continue
            with s.lock:
                view = view_of(s, now)
            if due or view.notices or not view.same_state(self._sent.get(s.id)):
                views[s.id] = view
                self._sent[s.id] = view
        return views

    def _status(self, now: float) -> dict | None:
        if now - self._last_status < STATUS_EVERY_S:
            return None
        self._last_status = now
        output = self.network.output
        return {
            "stats": self._summary,
            "network": {s.label: s.status() for s in self.network.sources},
            "output": output.status() if output is not None else None,
        }

    def _every_second(self, end: float) -> None:
        self._summary = self.stats.summary()
        self._expire_workers(end)
        if self.stats_file is not None:
            write_atomically(
                self.stats_file, stats_document(self._summary, end - self._started, self.simulation.faults)
            )
        if self.verbose and end - self._last_print >= 10.0 and self._summary.get("sessions"):
            self._last_print = end
            print_summary(self._summary)

    def _expire_workers(self, now: float) -> None:
        with self._lock:
            silent = [w for w, heard in self._workers.items() if now - heard > WORKER_TIMEOUT_S]
        for worker in silent:
            self._drop_worker(worker)

    # ---- shutdown ------------------------------------------------------------------------------
    def stop(self, park_timeout: float = 6.0, hold: Callable = contextlib.nullcontext) -> None:
        """The first PARK to an engaged base at once, then the tick and the link, then the base's
        parking waited for (at most `park_timeout` s; within `hold()` only the first two run, so a
        second signal can cut the wait short, as in the one-process server)."""
        with hold():
            output = self.network.output
            if output is not None and output.moving:
                output.stop()
            self._stop.set()
            self._thread.join(timeout=2)
            self.link.close()
        self._close_services(park_timeout)

    def _close_services(self, park_timeout: float = 6.0) -> None:
        try:
            self.network.close(park_timeout)
        finally:
            if self.joystick is not None:
                self.joystick.stop()


def run_core(platform: Platform, link: str, **options: object) -> int:
    """`nvmp core`: run until SIGINT, SIGTERM or SIGHUP (the first PARK at once, then exit)."""
    signals = ShutdownSignals()
    signals.install()
    core = None
    try:
        with signals.held():
            core = RealtimeCore(platform, link, **options)
            _print_banner(core)
        while True:
            time.sleep(3600)
    except Shutdown as exc:
        print(f"nvmp core: {exc}: shutting down", file=sys.stderr, flush=True)
    finally:
        if core is not None:
            try:
                core.stop(hold=signals.held)
            except Shutdown as exc:
                print(f"nvmp core: {exc} again: not waiting for the motion base to park", file=sys.stderr, flush=True)
    return 0


def _print_banner(core: RealtimeCore) -> None:
    print(f"NVMP core {core.platform.name}: link {core.link_address}, pid {os.getpid()}", flush=True)
    roles = core.network
    if roles.moog_base is not None:
        print(f"  virtual Moog base: udp {roles.moog_base.status()['address']} ({roles.moog_base.base.revision})")
    if roles.frames is not None:
        print(f"  NVMP frames in: udp {roles.frames.status()['address']}")
    if roles.output is not None:
        print(f"  motion base output to udp {roles.output.status()['peer']}: off until the operator arms it")
        print(f"  operator token: {roles.output.token}")
    if core.joystick is not None and core.joystick.unavailable is None:
        names = ", ".join(d.name for d in core.joystick.devices()) or "none yet (plug one in any time)"
        print(f"  joysticks: {names}")
    sys.stdout.flush()
