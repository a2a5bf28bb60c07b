"""`nvmp web`: a web worker, one viser server for the tabs that connect to it, fed by the
real-time core (nvmp/io/rt_core.py) over the core link.

A tab's whole life stays on its worker: on connect the worker opens the tab's session in the
core (its id is the worker's index * ID_SPAN + a count, so workers never collide), builds its
scene and panel (the same TraineePanel as the one-process server, bound to a RemoteSession),
and on each frame message from the core pushes every tab's frame (`server.push_frames`). A
worker that falls behind reads what queued, keeps each tab's history and recording complete,
and shows only the newest frame. If the worker dies its tabs go with it (they reconnect, to a
fresh session); the core and the other workers' tabs go on.
"""

from __future__ import annotations

import gc
import itertools
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import viser

from nvmp.formats.platform_file import loads_platform
from nvmp.io.core_link import LinkError, WorkerLink
from nvmp.io.heap import give_back_memory, keep_large_blocks_separate
from nvmp.io.jobs import JobPool
from nvmp.io.meshes import MESH_ROOT, load_or_build, slug
from nvmp.io.ports import url_of
from nvmp.io.signals import Shutdown, ShutdownSignals
from nvmp.web.gui import TraineePanel
from nvmp.web.plot_panel import ChartBudget
from nvmp.web.remote import RemoteJoystick, RemoteNetworkSource, RemoteOutput, RemoteSession
from nvmp.web.scene import PlatformScene
from nvmp.web.server import ServeError, View, open_viser, push_frames
from nvmp.web.viser_adapter import DirectPoses, FrameSender, install_inbound_limits, message_buffer

ID_SPAN = 1_000_000  # session ids of worker k: k * ID_SPAN + 1, + 2, ...
HEARTBEAT_S = 1.0  # how often a worker tells the core it is alive (see rt_core.WORKER_TIMEOUT_S)


class WebWorker:
    """One web worker process's server: its tabs, their panels, the frames from the core."""

    def __init__(
        self,
        link: str,
        index: int,
        host: str = "127.0.0.1",
        port: int = 8080,
        reuse_port: bool = False,
        recordings: Path | None = None,
        charts: str = "corner",
        verbose: bool = True,
    ) -> None:
        if not 0 <= index < 2000:
            raise ServeError(f"a worker index is from 0 to 1999, not {index}")
        self.index, self.recordings, self.charts, self.verbose = index, recordings, charts, verbose
        self.link = WorkerLink(link, index)
        try:
            hello = self.link.call("core", "hello", timeout=10.0)
        except LinkError as exc:
            self.link.close()
            raise ServeError(f"no real-time core answers at {link}: {exc}") from exc
        self.platform = loads_platform(hello["platform"], "the core's platform")
        self.sources = {label: RemoteNetworkSource(self.link, label, kind, st) for label, kind, st in hello["network"]}
        self.output = RemoteOutput(self.link, hello["output"]) if hello["output"] is not None else None
        self.joystick = RemoteJoystick(self.link, hello["joystick"]) if hello["joystick"] is not None else None
        self.parts = load_or_build(self.platform, MESH_ROOT / slug(self.platform.name))
        self.chart_budget = ChartBudget()
        self._summary: dict = {}
        self._views: dict[int, View] = {}
        self._session_of_client: dict[int, int] = {}
        self._views_lock = threading.Lock()
        self._ids = itertools.count(index * ID_SPAN + 1)
        self._stop = threading.Event()
        self._sender = FrameSender()
        self._last_tick: int | None = None
        self.lost_core = threading.Event()  # the core forgot this worker (it restarted): start afresh
        self.frames = 0  # frame messages taken from the core
        keep_large_blocks_separate()
        self.jobs = JobPool()
        install_inbound_limits()
        try:
            self.server = open_viser(host, port, reuse_port)
        except ServeError:
            self.jobs.close()
            self.link.close()
            raise
        self.host, self.port = host, port
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        gc.collect()
        gc.freeze()  # what lives for the whole run leaves the collector's generations (see server.App)
        self._reader = threading.Thread(target=self._read, name="nvmp-web-frames", daemon=True)
        self._reader.start()
        self._beat = threading.Thread(target=self._heartbeat, name="nvmp-web-heartbeat", daemon=True)
        self._beat.start()

    @property
    def url(self) -> str:
        return url_of(self.host, self.port)

    @property
    def views(self) -> list[View]:
        with self._views_lock:
            return list(self._views.values())

    # ---- tabs ----------------------------------------------------------------------------------
    def _connect(self, client: viser.ClientHandle) -> None:
        session_id = next(self._ids)
        try:
            view = self.link.call("core", "open", session_id)
        except (LinkError, ValueError) as exc:
            print(f"nvmp web: a tab got no session: {exc}", file=sys.stderr)
            client.add_notification("NVMP", f"The simulator's core is not answering: {exc}. Reload later.")
            return
        session = RemoteSession(self.link, self.platform, session_id, view)
        session.sources = self.sources
        scene = PlatformScene(client, self.platform, self.parts)
        scene.direct = DirectPoses(self.server, client, client.scene)
        panel = TraineePanel(
            client, session, scene, lambda: self._summary, self.recordings, self.joystick,
            (list(self.sources.values()), self.output), self.chart_budget, self.jobs,
        )  # fmt: skip
        panel.set_chart_view(self.charts)
        scene.direct.armed()  # after everything the tab is first sent
        with self._views_lock:
            self._views[session_id] = View(client, session, scene, panel, message_buffer(client))
            self._session_of_client[client.client_id] = session_id

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._views_lock:
            session_id = self._session_of_client.pop(client.client_id, None)
            view = self._views.pop(session_id, None) if session_id is not None else None
        if view is None:
            return
        try:
            self.link.call("core", "close", session_id)
        except LinkError as exc:  # the core forgets it when this worker's heartbeat stops
            print(f"nvmp web: closing a tab's session: {exc}", file=sys.stderr)
        if view.session.recorder is not None:
            path = view.session.stop_recording().path
            print(f"nvmp web: a tab closed while recording; its recording is in {path}", file=sys.stderr)
        view.panel.close()
        view.session.close()
        threading.Thread(target=give_back_memory, name="nvmp-trim", daemon=True).start()

    # ---- frames from the core ------------------------------------------------------------------
    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                message = self.link.frame(0.2)
            except Exception as exc:  # a message the link refused: logged, the next one is read
                print(f"nvmp web: a frame message refused: {exc!r}", file=sys.stderr)
                continue
            if message is None:
                continue
            queued = [message]
            while (more := self.link.frame(0.0)) is not None:  # fell behind: take all, show the newest
                queued.append(more)
            for m in queued[:-1]:
                self._absorb(m)
            self._absorb(queued[-1], show=True)

    def _absorb(self, message: dict, show: bool = False) -> None:
        self.frames += 1
        tick = int(message.get("tick", 0))
        missed = 0 if self._last_tick is None else max(0, tick - self._last_tick - 1)
        self._last_tick = tick
        status = message.get("status")
        if status is not None:
            self._take_status(status)
        for event in message.get("events", ()):
            self._take_event(event)
        rows = message.get("rows")
        if rows is None:
            return
        with self._views_lock:
            views = dict(self._views)
        for sid, session_view in message.get("views", {}).items():
            view = views.get(sid)
            if view is not None:
                view.session._apply(session_view)
        ids = [int(i) for i in rows.ids]
        reports = [rows.report(i) for i in range(len(ids))]
        for i, sid in enumerate(ids):
            view = views.get(sid)
            if view is not None:
                view.session.take_frame(float(rows.times[i]), reports[i], missed)
        if show:
            self._post_inputs(views)
            self.chart_budget.new_tick()
            push_frames(views, ids, message["scene"], reports, time.perf_counter(), tick, self._sender)

    def _post_inputs(self, views: dict[int, View]) -> None:
        """This frame's slider moves and hotkeys of every tab, in one post to the core."""
        batch = []
        for sid, view in views.items():
            ops, upto = view.session.take_inputs()
            if ops:
                batch.append((sid, ops, upto))
        if batch:
            self.link.post("core", "inputs", batch, on_answer=self._inputs_applied)

    def _inputs_applied(self, views: dict) -> None:
        with self._views_lock:
            mine = dict(self._views)
        for sid, (session_view, upto) in views.items():
            view = mine.get(sid)
            if view is not None:
                view.session.inputs_applied(session_view, upto)

    def _take_status(self, status: dict) -> None:
        self._summary = status.get("stats") or self._summary
        for label, st in (status.get("network") or {}).items():
            source = self.sources.get(label)
            if source is not None:
                source.update(st)
        if self.output is not None and status.get("output") is not None:
            self.output.update(status["output"])

    def _take_event(self, event: tuple) -> None:
        kind = event[0]
        if kind == "devices" and self.joystick is not None:
            self.joystick.devices_changed(event[1])
            for view in self.views:
                _quietly(view.panel.joystick.devices_changed, event[1])
        elif kind == "action" and event[2] == "record":
            with self._views_lock:
                view = self._views.get(event[1])
            if view is not None:
                _quietly(view.panel.toggle_recording)

    def _heartbeat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            try:
                self.link.call("core", "heartbeat")
            except LinkError as exc:
                print(f"nvmp web: the core does not answer: {exc}", file=sys.stderr)
            except KeyError:
                print("nvmp web: the core no longer knows this worker (it restarted)", file=sys.stderr)
                self.lost_core.set()

    # ---- shutdown ------------------------------------------------------------------------------
    def stop(self) -> None:
        """Every recording completed, the core told this worker's tabs are gone, then the server."""
        for view in self.views:
            if view.session.recorder is not None:
                recorder = view.session.stop_recording()
                print(f"nvmp web: recording completed: {recorder.path} ({recorder.frames} frames)", file=sys.stderr)
        self._stop.set()
        self._reader.join(timeout=2)
        self._beat.join(timeout=2)
        try:
            self.link.call("core", "bye", timeout=1.0)
        except (LinkError, KeyError):
            pass
        try:
            self.jobs.close()
        finally:
            self.server.stop()
            self.link.close()


def _quietly(action: Callable, *args: object) -> None:
    try:
        action(*args)
    except Exception as exc:  # a tab closing meanwhile
        print(f"nvmp web: a tab's update failed: {exc!r}", file=sys.stderr)


def run_web(link: str, index: int, host: str, port: int, reuse_port: bool, recordings: Path | None, charts: str) -> int:
    """`nvmp web`: run until a signal (exit 0) or until the core forgets this worker (exit 3, so
    whoever started it starts it afresh)."""
    signals = ShutdownSignals()
    signals.install()
    worker = None
    status = 0
    try:
        with signals.held():
            worker = WebWorker(link, index, host, port, reuse_port, recordings, charts)
            print(f"NVMP web worker {index}: open {worker.url} in a browser (pid {os.getpid()})", flush=True)
        while not worker.lost_core.wait(1.0):
            pass
        status = 3
    except Shutdown as exc:
        print(f"nvmp web {index}: {exc}: shutting down", file=sys.stderr, flush=True)
    finally:
        if worker is not None:
            try:
                with signals.held():
                    worker.stop()
            except Shutdown:
                pass
    return status
