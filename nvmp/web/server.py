"""`nvmp serve`: the viser server, one independent platform per browser tab, one 60 Hz loop.

Threads: viser runs its web server and GUI callbacks on its own threads; NVMP runs ONE
simulation thread that, every 1/60 s, steps all sessions in a few vectorised calls
(nvmp/sim/session.py) and queues each client's frame (two scene messages when it moved) inside
client.atomic(). Work per tick is kept far below the period because viser's event loop shares
the GIL with it: when the tick keeps a core busy, delivery collapses (viser-notes).
"""

from __future__ import annotations

import contextlib
import gc
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import viser

from nvmp.core.platform import Platform
from nvmp.core.scene_pose import ScenePose
from nvmp.formats.joystick_device import DeviceInfo, JoystickBackend
from nvmp.formats.ride import Ride
from nvmp.io import ports
from nvmp.io.files import write_atomically
from nvmp.io.heap import give_back_memory, keep_large_blocks_separate
from nvmp.io.jobs import JobPool
from nvmp.io.joystick import JoystickService, pygame_backend
from nvmp.io.meshes import MESH_ROOT, load_or_build, slug
from nvmp.io.network import NetworkRoles
from nvmp.io.ports import lan_addresses, url_of
from nvmp.io.signals import SHUTDOWN_SIGNALS, Shutdown, ShutdownSignals  # noqa: F401 - tests
from nvmp.sim.moog_base import ENGAGE_DELAY, WATCHDOG_S
from nvmp.sim.session import FrameReport, Session, tab_session
from nvmp.sim.simulation import Simulation
from nvmp.sim.tick_loop import STATS_WINDOW, TickStats, print_summary, run_at, stats_document  # noqa: F401 - STATS_WINDOW: tests
from nvmp.web.gui import CAMERA_HOME, TraineePanel
from nvmp.web.plot_panel import ChartBudget
from nvmp.web.scene import PlatformScene
from nvmp.web.viser_adapter import (
    DirectPoses,
    FrameSender,
    connection_done,
    install_inbound_limits,
    message_buffer,
    reuse_port_while_starting,
)

RATE_HZ = 60.0
RIDES_ROOT = Path(__file__).resolve().parents[2] / "rides"  # the repository's rides/
DEMO_RIDE = RIDES_ROOT / "daytona.ride"  # the ride every tab is offered (a race car is fun to watch)
# How long shutting down waits for an engaged motion base to park: the PARK goes out at once; the
# base then settles by itself. Short enough that a service manager's stop never has to kill us.
EXIT_PARK_WAIT_S = 6.0


class ServeError(Exception):
    """A problem starting the server (busy port, bad host): one line, exit status 2."""


def check_port_free(host: str, port: int) -> None:
    """Fail clearly on a busy port: viser would silently move to the next free one."""
    try:
        ports.check_port_free(host, port)
    except ports.PortBusyError as exc:
        raise ServeError(str(exc)) from exc


def open_viser(host: str, port: int, reuse_port: bool = False) -> viser.ViserServer:
    """NVMP's viser server on exactly host:port (ServeError if it cannot be), share button off,
    camera home. `reuse_port`: share the port with the other web workers (SO_REUSEPORT)."""
    if not reuse_port:
        check_port_free(host, port)
    with reuse_port_while_starting() if reuse_port else contextlib.nullcontext():
        server = viser.ViserServer(host=host, port=port, label="NVMP", verbose=False)
    if server.get_port() != port:
        server.stop()
        raise ServeError(f"port {port} on {host} was taken while starting; nothing is listening there")
    # The share button asks the server to open a public tunnel to an outside relay: hide it
    # and refuse the request server-side too (a tab could still send the message).
    server.gui.configure_theme(show_share_button=False, dark_mode=False, brand_color=(38, 74, 128))
    server.request_share_url = _refuse_share  # type: ignore[method-assign]
    server.initial_camera.position = CAMERA_HOME["position"]
    server.initial_camera.look_at = CAMERA_HOME["look_at"]
    server.initial_camera.up = CAMERA_HOME["up_direction"]
    return server


def _refuse_share(*args: object, **kwargs: object) -> None:
    print("nvmp: refused a share-URL (public tunnel) request from a browser tab", file=sys.stderr)
    return None


@dataclass
class View:
    client: viser.ClientHandle
    session: Session
    scene: PlatformScene
    panel: TraineePanel
    buffer: object  # the client's outgoing viser message buffer (see FrameSender)


class App:
    """The running simulator: viser server, sessions, the 60 Hz loop."""

    def __init__(
        self,
        platform: Platform,
        host: str = "127.0.0.1",
        port: int = 8080,
        demo: bool = False,
        stats_file: Path | None = None,
        verbose: bool = True,
        ride: Ride | None = None,
        play: bool = False,
        recordings: Path | None = None,
        joystick: Callable[[], JoystickBackend] | None = pygame_backend,
        joystick_mappings: Path | None = None,
        charts: str = "corner",
        net_host: str = "127.0.0.1",
        moog_port: int | None = None,
        moog_revision: str = "E11",
        engage_delay: float = ENGAGE_DELAY,
        moog_watchdog: float = WATCHDOG_S,
        net_port: int | None = None,
        moog_output: tuple[str, int] | None = None,
        operator_token: str | None = None,
    ) -> None:
        self.platform = platform
        self.demo = demo
        self.ride, self.play, self.recordings = ride, play, recordings
        self.charts = charts  # how new tabs show their charts: corner, large or off
        self.chart_budget = ChartBudget()  # charts sent per tick, all tabs together
        self.stats_file = stats_file
        self.verbose = verbose
        self.parts = load_or_build(platform, MESH_ROOT / slug(platform.name))
        self.simulation = Simulation(platform, RATE_HZ)
        self.stats = TickStats()
        self._summary: dict = {}
        self._views: dict[int, View] = {}
        self._session_of_client: dict[int, int] = {}
        self._views_lock = threading.Lock()
        self._stop = threading.Event()
        self._sender = FrameSender()
        self._started = self._last_print = time.perf_counter()
        keep_large_blocks_separate()  # a closed tab's big ride goes back to the system when freed
        self.jobs = JobPool()  # PNG/CSV exports and ride decoding, off this process's GIL
        install_inbound_limits()  # one tab's message flood slows that tab alone
        self.server = open_viser(host, port)
        self.host, self.port = host, port
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        # Everything built so far lives for the whole run: move it out of the cyclic garbage
        # collector's generations, so its periodic full passes do not rescan it 60 times a
        # minute at 30 tabs (measured: a few % of a core).
        gc.collect()
        gc.freeze()
        # Network roles (nvmp/io/network.py): each only with its option; listeners bind net_host.
        try:
            self.network = NetworkRoles.open(
                platform, net_host, moog_port, moog_revision, engage_delay, moog_watchdog, net_port, moog_output,
                operator_token,
            )  # fmt: skip
        except OSError as exc:
            self.server.stop()
            raise ServeError(f"cannot open a network port: {exc.strerror or exc}") from exc
        self.moog_base, self.frames, self.output = self.network.moog_base, self.network.frames, self.network.output
        # Joystick input (pygame/SDL on its own thread); None: no joystick input at all.
        self.joystick: JoystickService | None = None
        if joystick is not None:
            self.joystick = JoystickService(joystick, joystick_mappings)
            self.joystick.on_devices(self._joysticks_changed)
            self.joystick.on_action(self._joystick_action)
            self.joystick.start()
        self._thread = threading.Thread(target=self._run, name="nvmp-60hz", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return url_of(self.host, self.port)

    # ---- sessions --------------------------------------------------------------------------
    def _connect(self, client: viser.ClientHandle) -> None:
        session = tab_session(self.platform, self.ride, self.play, self.demo)
        scene = PlatformScene(client, self.platform, self.parts)
        scene.direct = DirectPoses(self.server, client, client.scene)
        panel = TraineePanel(
            client, session, scene, lambda: self._summary, self.recordings, self.joystick,
            (self.network.sources, self.output), self.chart_budget, self.jobs,
        )  # fmt: skip
        panel.set_chart_view(self.charts)
        scene.direct.armed()  # after everything the tab is first sent
        buffer = message_buffer(client)
        with self._views_lock:
            self._views[session.id] = View(client, session, scene, panel, buffer)
            self._session_of_client[client.client_id] = session.id
        self.simulation.add(session)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._views_lock:
            session_id = self._session_of_client.pop(client.client_id, None)
        if session_id is None:
            return
        self.simulation.remove(session_id)
        with self._views_lock:
            view = self._views.pop(session_id, None)
        if view is not None and self.joystick is not None:
            self.joystick.release(view.session)  # the device is free for another tab
        if view is not None:
            self.network.release(view.session)
        if view is not None and view.session.recorder is not None:
            # A tab closed while recording: the file is completed and kept, not lost.
            path = view.session.stop_recording().path
            print(f"nvmp: a tab closed while recording; its recording is in {path}", file=sys.stderr)
        if view is not None:
            # Free the tab's data now, not when the cyclic collector next visits its GUI's
            # closures (a closed tab's 32 MB ride used to stay until then), and hand the freed
            # heap back to the system.
            view.panel.close()
            view.session.close()
            threading.Thread(target=give_back_memory, name="nvmp-trim", daemon=True).start()

    @property
    def views(self) -> list[View]:
        with self._views_lock:
            return list(self._views.values())

    def view_of(self, session: object) -> View | None:
        with self._views_lock:
            return next((v for v in self._views.values() if v.session is session), None)

    def _joysticks_changed(self, devices: list[DeviceInfo]) -> None:
        for view in self.views:
            try:
                view.panel.joystick.devices_changed(devices)
            except Exception as exc:  # a tab closing meanwhile
                print(f"nvmp: joystick list not shown in a tab: {exc!r}", file=sys.stderr)

    def _joystick_action(self, session: Session, action: str) -> None:
        if action == "record":  # the recorder lives with the panel (it owns the files and downloads)
            view = self.view_of(session)
            if view is not None:
                view.panel.toggle_recording()

    # ---- the loop --------------------------------------------------------------------------
    def _run(self) -> None:
        run_at(RATE_HZ, self._stop, self._tick, self.stats, self._every_second, lambda: len(self.simulation.sessions))

    def _every_second(self, end: float) -> None:
        self._summary = self.stats.summary()
        self._write_stats()
        if self.verbose and end - self._last_print >= 10.0 and self._summary.get("sessions"):
            self._last_print = end
            print_summary(self._summary)

    def _tick(self, now: float) -> int:
        self.network.before_step()
        result = self.simulation.step()
        self.network.after_step(now, result.sessions, [r.dofs for r in result.reports])
        if not result.sessions:
            return 0
        with self._views_lock:
            views = dict(self._views)
        self.chart_budget.new_tick()
        ids = [session.id for session in result.sessions]
        push_frames(views, ids, result.scene, result.reports, now, self.stats.ticks, self._sender)
        return len(result.sessions)

    def _write_stats(self) -> None:
        if self.stats_file is not None:
            document = stats_document(self._summary, time.perf_counter() - self._started, self.simulation.faults)
            write_atomically(self.stats_file, document)

    def stop(self, park_timeout: float = EXIT_PARK_WAIT_S, hold: Callable = contextlib.nullcontext) -> None:
        """Shut down: the first PARK to an engaged motion base at once, then every recording
        completed, then the base's parking waited for (at most `park_timeout` s), then the workers,
        the joystick thread and the web server. Within `hold()` (the signals' deferral, see
        `serve`) nothing interrupts the first two; only the wait for the base may be cut short."""
        with hold():
            if self.output is not None and self.output.moving:
                self.output.stop()  # sends the first PARK now, from this thread
            self._stop.set()
            self._thread.join(timeout=2)
            for view in self.views:  # nothing a trainee recorded is lost on shutdown
                if view.session.recorder is not None:
                    recorder = view.session.stop_recording()
                    print(f"nvmp: recording completed: {recorder.path} ({recorder.frames} frames)", file=sys.stderr)
        try:
            self.network.close(park_timeout)  # waits for the base to park (a second signal cuts it short)
        finally:
            try:
                if self.joystick is not None:
                    self.joystick.stop()
                self.jobs.close()
            finally:
                self.server.stop()


def push_frames(
    views: dict[int, View],
    ids: list[int],
    scene: ScenePose,
    reports: list[FrameReport],
    now: float,
    tick: int,
    sender: FrameSender,
) -> None:
    """Queue each tab's frame (its scene, its panel's refresh) and flush them all at once."""
    n = len(ids)
    first = tick % n  # who refreshes first rotates: the chart budget is shared fairly
    for i in [*range(first, n), *range(first)]:
        view, report = views.get(ids[i]), reports[i]
        if view is None or connection_done(view.buffer):
            # done: the tab closed and viser has not yet called our disconnect; anything
            # queued now would never be delivered (and viser warns about it).
            continue
        sender.begin(view.buffer)
        try:
            view.scene.update(
                scene.frame_position[i],
                scene.frame_wxyz[i],
                scene.leg_positions[i],
                scene.leg_wxyzs[i],
                report.out_of_range if view.session.settings.color_coding else None,
                report.danger,
                report.moved,
            )
            sender.direct(view.scene.direct)
            view.panel.refresh(report, now)
        except Exception as exc:  # a tab closing mid-frame: drop it, keep the others going
            print(f"nvmp: dropping a trainee's frame: {exc!r}", file=sys.stderr)
        finally:
            sender.end(view.buffer)
    # Flushed at once rather than when viser's 1/60 s window timer next fires: the two clocks
    # drift, and ~4 frames/s would otherwise be merged away (viser-notes).
    sender.send()


def serve(platform: Platform, host: str, port: int, **options: object) -> int:
    """Run until Ctrl+C, SIGTERM or SIGHUP; prints where to point a browser."""
    # Before anything starts a thread or SDL: SDL installs its own SIGTERM handler where it finds
    # the default one, and only the main thread receives Python's signal handlers.
    signals = ShutdownSignals()
    signals.install()
    app = None
    try:
        with signals.held():  # a signal while starting: start completely, then shut down
            app = App(platform, host, port, **options)
            _print_banner(app, platform, host, port)
        while True:
            time.sleep(3600)
    except Shutdown as exc:
        print(f"nvmp: {exc}: shutting down", file=sys.stderr, flush=True)
    finally:
        if app is not None:
            if app.output is not None and app.output.moving:
                print("nvmp: parking the motion base before exit (a second signal leaves it now)", flush=True)
            try:
                app.stop(hold=signals.held)
            except Shutdown as exc:
                print(f"nvmp: {exc} again: not waiting for the motion base to park", file=sys.stderr, flush=True)
    return 0


def _print_banner(app: App, platform: Platform, host: str, port: int) -> None:
    ride, recordings = app.ride, app.recordings
    print(f"NVMP {platform.name}: open {app.url} in a browser (one tab per trainee)", flush=True)
    if ride is not None:
        print(f"  ride offered to every tab: {ride.title} ({ride.duration_s:.0f} s){', playing' if app.play else ''}")
    if recordings is not None:
        print(f"  recordings go to {recordings.resolve()}", flush=True)
    if app.joystick is not None and app.joystick.unavailable is None:
        names = ", ".join(d.name for d in app.joystick.devices()) or "none yet (plug one in any time)"
        print(f"  joysticks: {names}", flush=True)
    if app.moog_base is not None:
        print(f"  virtual Moog base: udp {app.moog_base.status()['address']} ({app.moog_base.base.revision})")
    if app.frames is not None:
        print(f"  NVMP frames in: udp {app.frames.status()['address']}")
    if app.output is not None:
        print(f"  motion base output to udp {app.output.status()['peer']}: off until the operator arms it")
        print(f"  operator token: {app.output.token}", flush=True)
    if host in ("0.0.0.0", ""):
        for address in lan_addresses():
            print(f"  on the LAN: http://{address}:{port}", flush=True)
    elif not host.startswith("127.") and host != "localhost":
        print(f"  listening on {host} only", flush=True)
