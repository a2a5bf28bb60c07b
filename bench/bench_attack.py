"""Attack harness: how one hostile browser tab hurts the other tabs of a real `nvmp serve`.

Every scenario starts a FRESH server subprocess (default `.venv/bin/nvmp serve --host 127.0.0.1
--port P --demo --no-joystick`, run in a temporary directory so recordings land there), connects N
observer tabs (raw websocket clients from bench/bench_serve.py, each sends its camera message and
counts pose frames: SceneNodeUpdateMessage for /legs) and one or more attacker tabs (raw websocket
clients that read the GUI the server built for them: labels -> uuids, notifications), then prints ONE
JSON line of figures on stdout followed by human-readable lines (progress goes to stderr).

    python bench/bench_attack.py flood-slider     # 10,000 GuiUpdateMessage/s to the attacker's "roll (rad)"
    python bench/bench_attack.py flood-export     # the attacker's "Export PNG" 20 times/s
    python bench/bench_attack.py stop-latency     # STOP -> first PARK at a fake 6DOF2000E, export flood between
    python bench/bench_attack.py nan              # ride "Speed (x)" = NaN, then Play
    python bench/bench_attack.py upload-lie       # declare 1,200 bytes / 100,000 parts, send 400 x 1 MB
    python bench/bench_attack.py upload-close     # 14 tabs in turn upload a 32 MB ride, then close
    python bench/bench_attack.py all              # every scenario above, one after the other

Common options: --observers N (default 5), --rate R (messages or clicks per second; default 10,000
for flood-slider, 20 for the export floods), --duration S (attack length, default 5), --before S
(default 5), --after S (default 3 for the floods, 5 for nan), --json-only.

Another checkout (e.g. one made with `git worktree add /tmp/nvmp-before 01c00e9`):

    python bench/bench_attack.py flood-slider --pythonpath /tmp/nvmp-before

runs `<venv python> -m nvmp.cli.cli serve ...` with PYTHONPATH=/tmp/nvmp-before, so that checkout's
`nvmp` package (and its rides/) is what serves; this harness and its websocket clients stay the
same. --server-cmd replaces the whole command ({port}, {python} and {nvmp} are substituted;
scenario flags such as --moog-output are appended to it).

What each scenario does and prints:

- flood-slider / flood-export: observers' min / median pose frames/s (and per second) for --before
  s, while the attacker floods for --duration s, and for --after s once it stopped sending; the
  attack's achieved send rate; server CPU % (of one core) and RSS per phase. A slider update is
  `{"type": "GuiUpdateMessage", "uuid": U, "updates": {"value": v}}` (v alternates, so viser sees a
  change each time); a click is the same with value True for a button, or the option's name for a
  button group (viser's Button.tsx / ButtonGroup.tsx; the old charts panel's "Export" is a group
  ("CSV", "PNG"), a newer one may have an "Export PNG" button: both are found).
- stop-latency: a fake base (tests/moog_test_peer.py FakeBase, which imports nothing of nvmp) on a
  loopback UDP port, the server started with `--moog-output 127.0.0.1:<port> --operator-token T`.
  The operator tab types T into "Operator token", clicks "Arm: ...", waits for NEW_POSITION to
  stream; an attacker tab clicks Export PNG at --rate for --duration s; right after, the operator
  clicks "STOP: park the motion base". Measured: STOP click -> first PARK at the base, and the
  NEW_POSITION commands that arrived between; --repeats times (re-armed each time); p50 / max.
- nan: the attacker sets its "Speed (x)" slider (--nan-field time: "Time (s)") to a msgpack NaN and
  clicks Playback "Play"; observers' frames/s and the attacker's own for --after s, and the server's
  stderr lines per second in that window (with the first distinct lines).
- upload-lie: FileTransferStartUpload for the attacker's upload button declaring size_bytes=1200,
  part_count=100000, then 400 FileTransferPart of 1,000,000 bytes; server RSS before, after the
  parts, and after the attacker closed; whether the server survived and observers still receive.
- upload-close: 14 tabs in turn each upload a ~32 MB ride (just under the 32 MiB upload limit; by
  default binary, rides/daytona.ride's headerless 12-byte frames tiled to 2.79 M frames; with
  --ride-format csv daytona.csv's rows tiled, re-timed at 60 Hz) in 512 KiB parts as viser's
  UploadButton.tsx does, wait for the "Ride loaded" notification, close; server RSS after each
  close and at the end with no tab open (observers closed too, then --end-wait s).

The machine's load average is recorded at the start and the end of each scenario.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import msgspec

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
import viser_wire as wire  # noqa: E402
from bench_serve import (  # noqa: E402
    LEGS,
    Client,
    ServerProc,
    free_port,
    log,
    proc_cpu_seconds,
    proc_mem_mb,
    self_cpu_seconds,
)

REPO = BENCH.parent
VENV_PYTHON = REPO / ".venv" / "bin" / "python"
VENV_NVMP = REPO / ".venv" / "bin" / "nvmp"
DEFAULT_SERVER_CMD = "{nvmp} serve --host 127.0.0.1 --port {port} --demo --no-joystick"
MODULE_SERVER_CMD = "{python} -m nvmp.cli.cli serve --host 127.0.0.1 --port {port} --demo --no-joystick"
TOKEN = "bench-attack-token"
UPLOAD_CHUNK = 512 * 1024  # viser's UploadButton.tsx
UPLOAD_LIMIT = 32 * 2**20  # nvmp/web/gui.py UPLOAD_LIMIT

# Moog command words (tests/moog_test_peer.py, from the documented layout)
PARK, NEW_POSITION = 210, 130

# Server->client message types the attacker fully decodes (GUI layout, notifications, acks).
_INTERESTING = ("Gui", "Notification", "FileTransferPartAck")


def rnd(x: float | None, nd: int = 1) -> float | None:
    return None if x is None else round(x, nd)


def pose_count(c: Client) -> int:
    return c.legs or c.plat


# ----------------------------------------------------------------------------------------------------
# The server subprocess: bench_serve.ServerProc with env/cwd and a separate stderr file.


class AttackServer(ServerProc):
    """ServerProc (its wait_url / tail / stop) but started with env and cwd, stderr to its own file.

    ServerProc.__init__ takes neither env nor cwd and merges stderr into stdout, so its four lines
    of Popen are repeated here (bench_serve.py itself is not changed).
    """

    def __init__(self, cmd: list[str], workdir: Path, env: dict[str, str]) -> None:
        self.cmd = cmd
        self.log_path = workdir / "server.out"
        self.err_path = workdir / "server.err"
        self.log_file = open(self.log_path, "wb")  # noqa: SIM115  (closed in stop())
        self.err_file = open(self.err_path, "wb")  # noqa: SIM115
        self.proc = subprocess.Popen(
            cmd,
            stdout=self.log_file,
            stderr=self.err_file,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            cwd=workdir,
            env=env,
        )
        self.pid = self.proc.pid

    def stderr_lines(self) -> list[str]:
        try:
            return self.err_path.read_text(errors="replace").splitlines()
        except OSError:
            return []

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> int | None:
        rc = super().stop()
        self.err_file.close()
        return rc


# ----------------------------------------------------------------------------------------------------
# An attacker / operator tab: raw websocket that knows its GUI


class Tab:
    """A tab that records the GUI components and notifications the server sends it.

    Pose frames are counted like bench_serve.Client (shallow decode); only windows holding GUI,
    notification or upload-ack messages are decoded fully.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self.ws = None
        self.components: dict[str, dict] = {}  # uuid -> {"type", "label", "props", "value"}
        self.notifications: list[tuple[float, str, str]] = []  # (perf_counter, title, body)
        self.acked_bytes = 0
        self.poses = 0
        self.error: str | None = None
        self.closed = asyncio.Event()
        self._task: asyncio.Task | None = None

    async def connect(self, uri: str, gui_label: str, timeout: float = 60.0) -> None:
        from websockets.asyncio.client import connect

        self.ws = await connect(
            uri,
            subprotocols=[wire.viser_subprotocol()],
            compression=None,
            max_size=None,
            ping_interval=None,
            open_timeout=30,
            write_limit=2**20,
        )
        await self.ws.send(wire.camera_message())
        self._task = asyncio.create_task(self._receive())
        deadline = time.monotonic() + timeout
        while self.find(gui_label) is None:
            if time.monotonic() > deadline or self.closed.is_set():
                raise RuntimeError(f"{self.name}: no GUI component {gui_label!r} within {timeout:.0f} s")
            await asyncio.sleep(0.05)
        # The GUI arrives in several windows: wait until no new component came for 0.5 s.
        count, quiet_since = len(self.components), time.monotonic()
        while time.monotonic() - quiet_since < 0.5 and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
            if len(self.components) != count:
                count, quiet_since = len(self.components), time.monotonic()

    async def _receive(self) -> None:
        try:
            async for data in self.ws:
                window = wire.decode_window(data)
                full = False
                for m in window.messages:
                    ty = m.type
                    if ty == "SceneNodeUpdateMessage":
                        if m.name == LEGS and m.updates is not None and "batched_positions" in m.updates:
                            self.poses += 1
                    elif ty.startswith(_INTERESTING) and ty != "GuiUpdateMessage":
                        full = True
                if full:
                    self._inspect(wire.decode_window_full(data))
        except asyncio.CancelledError:
            raise
        except Exception as e:  # noqa: BLE001
            self.error = f"{type(e).__name__}: {e}"
        finally:
            self.closed.set()

    def _inspect(self, window: dict) -> None:
        now = time.perf_counter()
        for m in window.get("messages", []):
            ty = m.get("type", "")
            if ty.startswith("Gui") and "uuid" in m and isinstance(m.get("props"), dict):
                self.components[m["uuid"]] = {
                    "type": ty,
                    "label": m["props"].get("label"),
                    "props": m["props"],
                    "value": m.get("value"),
                }
            elif ty == "GuiRemoveMessage":
                self.components.pop(m.get("uuid"), None)
            elif ty.startswith("Notification") and isinstance(m.get("props"), dict):
                self.notifications.append((now, str(m["props"].get("title")), str(m["props"].get("body"))))
            elif ty == "FileTransferPartAck":
                self.acked_bytes = max(self.acked_bytes, int(m.get("transferred_bytes", 0)))

    def find(self, label: str, types: tuple[str, ...] = ()) -> tuple[str, dict] | None:
        for uid, c in self.components.items():
            if c["label"] == label and (not types or c["type"] in types):
                return uid, c
        return None

    def require(self, label: str, types: tuple[str, ...] = ()) -> str:
        found = self.find(label, types)
        if found is None:
            labels = sorted({str(c["label"]) for c in self.components.values()})
            raise RuntimeError(f"{self.name}: no GUI component {label!r}; labels seen: {labels}")
        return found[0]

    def export_png_click(self) -> bytes:
        """The encoded click on this tab's Export PNG: a button, or option "PNG" of the "Export" group."""
        found = self.find("Export PNG", ("GuiButtonMessage",))
        if found is not None:
            return update_message(found[0], True)
        for uid, c in self.components.items():
            if c["type"] == "GuiButtonGroupMessage" and "PNG" in (c["props"].get("options") or ()):
                return update_message(uid, "PNG")
        raise RuntimeError(f"{self.name}: no 'Export PNG' button nor an Export group with 'PNG'")

    async def send(self, msg: dict | bytes) -> None:
        await self.ws.send(msg if isinstance(msg, bytes) else msgspec.msgpack.encode(msg))

    async def click(self, label: str) -> None:
        await self.send(update_message(self.require(label), True))

    async def close(self) -> None:
        if self.ws is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self.ws.close(), 5)
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task

    async def wait_notification(self, titles: tuple[str, ...], after: float, timeout: float) -> tuple | None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for n in self.notifications:
                if n[0] >= after and n[1] in titles:
                    return n
            if self.closed.is_set():
                return None
            await asyncio.sleep(0.05)
        return None


def update_message(uid: str, value: object) -> bytes:
    """A GuiUpdateMessage as the browser sends it (viser/_messages.py: uuid, updates)."""
    return msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uid, "updates": {"value": value}})


# ----------------------------------------------------------------------------------------------------
# One scenario's environment: server + observers + measurement


class Bench:
    def __init__(self, args: argparse.Namespace, scenario: str, extra: list[str] | None = None) -> None:
        self.args, self.scenario, self.extra = args, scenario, extra or []
        self.workdir = Path(tempfile.mkdtemp(prefix=f"nvmp-attack-{scenario}-"))
        self.server: AttackServer | None = None
        self.observers: list[Client] = []
        self.obs_tasks: list[asyncio.Task] = []
        self.obs_stop = asyncio.Event()
        self.tabs: list[Tab] = []
        self.uri = ""
        self.result: dict = {"scenario": scenario, "loadavg_start": [round(x, 2) for x in os.getloadavg()]}

    async def __aenter__(self) -> Bench:
        a = self.args
        port = free_port()
        py = str(VENV_PYTHON if VENV_PYTHON.exists() else Path(sys.executable))
        template = a.server_cmd or (MODULE_SERVER_CMD if a.pythonpath else DEFAULT_SERVER_CMD)
        cmd = shlex.split(template.format(port=port, python=py, nvmp=str(VENV_NVMP))) + self.extra
        env = dict(os.environ)
        if a.pythonpath:
            env["PYTHONPATH"] = str(Path(a.pythonpath).resolve())
        log(f"[{self.scenario}] starting server: {shlex.join(cmd)}  (cwd {self.workdir})")
        self.result["server_cmd"] = shlex.join(cmd)
        self.result["pythonpath"] = env.get("PYTHONPATH") if a.pythonpath else None
        self.server = AttackServer(cmd, self.workdir, env)
        try:
            actual = await self.server.wait_url(a.start_timeout)
            self.uri = f"ws://127.0.0.1:{actual}"
            await asyncio.sleep(0.5)
            self.result["server_rss_idle_mb"] = rnd(proc_mem_mb(self.server.pid))
            await self.connect_observers(a.observers)
        except BaseException:
            await self.__aexit__(None, None, None)
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        for t in self.tabs:
            await t.close()
        await self.close_observers()
        if self.server is not None:
            self.result["server_alive_at_end"] = self.server.alive()
            self.result["server_stderr_lines_total"] = len(self.server.stderr_lines())
            self.result["server_exit_code"] = self.server.stop()
        self.result["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
        self.result["workdir"] = str(self.workdir)

    async def connect_observers(self, n: int) -> None:
        for i in range(n):
            c = Client(i)
            self.observers.append(c)
            self.obs_tasks.append(asyncio.create_task(c.run(self.uri, self.obs_stop)))
        deadline = time.monotonic() + self.args.start_timeout
        while time.monotonic() < deadline and not all(c.first_pose or c.error for c in self.observers):
            await asyncio.sleep(0.05)
        got = sum(c.first_pose is not None for c in self.observers)
        if got < n:
            log(f"[{self.scenario}] WARNING: {got}/{n} observers receive; errors {[c.error for c in self.observers]}")
        log(f"[{self.scenario}] {got}/{n} observers receiving; settling {self.args.settle:.0f} s")
        await asyncio.sleep(self.args.settle)

    async def close_observers(self) -> None:
        self.obs_stop.set()
        for c in self.observers:
            if c.ws is not None:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(c.ws.close(), 3)
        for t in self.obs_tasks:
            t.cancel()
        for t in self.obs_tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self.obs_tasks.clear()

    async def tab(self, name: str, gui_label: str = "roll (rad)") -> Tab:
        t = Tab(name)
        await t.connect(self.uri, gui_label, self.args.start_timeout)
        self.tabs.append(t)
        return t

    async def measure(self, label: str, seconds: float, extra_tabs: tuple[Tab, ...] = ()) -> dict:
        """Observers' pose frames/s over `seconds` (overall and per second), server CPU, RSS, stderr lines."""
        srv = self.server
        obs = self.observers
        log(f"[{self.scenario}] measuring '{label}' for {seconds:.1f} s")
        t0 = time.perf_counter()
        n0 = [pose_count(c) for c in obs]
        x0 = [t.poses for t in extra_tabs]
        cpu0, self0, err0 = proc_cpu_seconds(srv.pid), self_cpu_seconds(), len(srv.stderr_lines())
        per_s_min, per_s_med, per_s_err = [], [], []
        prev_t, prev_n, prev_err = t0, list(n0), err0
        while True:
            left = t0 + seconds - time.perf_counter()
            if left <= 0.01:
                break
            await asyncio.sleep(min(1.0, left))
            t = time.perf_counter()
            n = [pose_count(c) for c in obs]
            e = len(srv.stderr_lines())
            rates = [(b - a) / (t - prev_t) for a, b in zip(prev_n, n, strict=True)]
            if rates:
                per_s_min.append(round(min(rates), 1))
                per_s_med.append(round(statistics.median(rates), 1))
            per_s_err.append(round((e - prev_err) / (t - prev_t), 1))
            prev_t, prev_n, prev_err = t, n, e
        t1 = time.perf_counter()
        wall = t1 - t0
        fps = [(b - a) / wall for a, b in zip(n0, [pose_count(c) for c in obs], strict=True)]
        lines = srv.stderr_lines()
        res = {
            "label": label,
            "seconds": round(wall, 2),
            "fps_min": rnd(min(fps)) if fps else None,
            "fps_median": rnd(statistics.median(fps)) if fps else None,
            "fps_per_observer": [round(f, 1) for f in fps],
            "per_second_fps_min": per_s_min,
            "per_second_fps_median": per_s_med,
            "observers_connected": sum(c.connected for c in obs),
            "server_cpu_pct": rnd(100 * (proc_cpu_seconds(srv.pid) - cpu0) / wall),
            "harness_cpu_pct": rnd(100 * (self_cpu_seconds() - self0) / wall),
            "server_rss_mb": rnd(proc_mem_mb(srv.pid)),
            "server_alive": srv.alive(),
            "stderr_lines": len(lines) - err0,
            "stderr_lines_per_s": rnd((len(lines) - err0) / wall),
            "per_second_stderr_lines": per_s_err,
        }
        if extra_tabs:
            res["attacker_fps"] = [round((t.poses - a) / wall, 1) for t, a in zip(extra_tabs, x0, strict=True)]
        log(
            f"[{self.scenario}]   {label}: observers min {res['fps_min']} / median {res['fps_median']} frames/s,"
            f" server CPU {res['server_cpu_pct']} %, RSS {res['server_rss_mb']} MB"
        )
        return res


async def paced(tab: Tab, messages: list[bytes], rate: float, duration: float) -> dict:
    """Send `messages` round-robin at `rate` per second for `duration` s; returns what was achieved."""
    sent = 0
    stalled = 0.0
    t0 = time.perf_counter()
    end = t0 + duration
    k = len(messages)
    try:
        while True:
            now = time.perf_counter()
            if now >= end:
                break
            due = min(int((now - t0) * rate) + 1, int(duration * rate))
            while sent < due and time.perf_counter() < end:
                s0 = time.perf_counter()
                await tab.ws.send(messages[sent % k])
                stalled += max(0.0, time.perf_counter() - s0 - 0.002)
                sent += 1
            await asyncio.sleep(max(0.0, min(0.005, end - time.perf_counter(), (sent + 1) / rate - (now - t0))))
    except Exception as e:  # noqa: BLE001  (server closed us)
        return {"sent": sent, "seconds": round(time.perf_counter() - t0, 2), "error": f"{type(e).__name__}: {e}"}
    wall = time.perf_counter() - t0
    return {
        "sent": sent,
        "target_rate": rate,
        "seconds": round(wall, 2),
        "achieved_rate": round(sent / wall, 1),
        "send_stalled_s": round(stalled, 2),
    }


async def flood_phases(b: Bench, attacker: Tab, messages: list[bytes], rate: float, after: float) -> None:
    a = b.args
    b.result["before"] = await b.measure("before", a.before)
    task = asyncio.create_task(paced(attacker, messages, rate, a.duration))
    b.result["during"] = await b.measure("during", a.duration)
    try:
        b.result["attack"] = await asyncio.wait_for(task, 10)
    except TimeoutError:
        task.cancel()
        b.result["attack"] = {"error": "send still blocked 10 s after the flood's end (server not reading)"}
    b.result["after"] = await b.measure(f"after ({after:.0f} s)", after)


# ----------------------------------------------------------------------------------------------------
# Scenarios


async def scenario_flood_slider(args: argparse.Namespace) -> dict:
    async with Bench(args, "flood-slider") as b:
        attacker = await b.tab("attacker")
        uid = attacker.require(args.slider, ("GuiSliderMessage",))
        b.result["slider"] = args.slider
        msgs = [update_message(uid, v) for v in (0.05, -0.05, 0.1, -0.1)]
        await flood_phases(b, attacker, msgs, args.rate or 10_000.0, args.after if args.after is not None else 3.0)
    return b.result


async def scenario_flood_export(args: argparse.Namespace) -> dict:
    async with Bench(args, "flood-export") as b:
        attacker = await b.tab("attacker")
        await asyncio.sleep(1.0)  # the charts need data, or the export only says "nothing to export"
        click = attacker.export_png_click()
        n0 = len(attacker.notifications)
        await flood_phases(b, attacker, [click], args.rate or 20.0, args.after if args.after is not None else 3.0)
        titles = [n[1] for n in attacker.notifications[n0:]]
        b.result["attacker_notifications"] = {t: titles.count(t) for t in sorted(set(titles))}
    return b.result


async def scenario_stop_latency(args: argparse.Namespace) -> dict:
    sys.path.insert(0, str(REPO / "tests"))
    from moog_test_peer import FakeBase  # an independent peer: imports nothing of nvmp

    fake = FakeBase(engage_packets=5, park_packets=3)
    host, port = fake.address
    extra = ["--moog-output", f"{host}:{port}", "--operator-token", TOKEN]
    runs = []
    try:
        async with Bench(args, "stop-latency", extra) as b:
            operator = await b.tab("operator", "Operator token")
            attacker = await b.tab("attacker")
            await asyncio.sleep(1.0)
            click = attacker.export_png_click()
            token_uid = operator.require("Operator token", ("GuiTextMessage",))
            arm_uid = operator.require("Arm: send this platform to the motion base", ("GuiButtonMessage",))
            stop_uid = operator.require("STOP: park the motion base", ("GuiButtonMessage",))
            for rep in range(args.repeats):
                # Arm: the token box, then the button (the server clears the box after a good arm).
                n_before = len(fake.received())
                await operator.send(update_message(token_uid, TOKEN))
                await asyncio.sleep(0.2)
                t_arm = time.perf_counter()
                await operator.send(update_message(arm_uid, True))
                streaming = await wait_for(
                    lambda n_before=n_before: sum(w == NEW_POSITION for w, _ in fake.received()[n_before:]) >= 30,
                    30.0,
                )
                if not streaming:
                    runs.append({"error": "no NEW_POSITION stream within 30 s of Arm", "notes": operator.notifications})
                    break
                arm_s = time.perf_counter() - t_arm
                log(f"[stop-latency] run {rep + 1}: streaming {arm_s:.2f} s after Arm; export flood")
                flood = await paced(attacker, [click], args.rate or 20.0, args.duration)
                t_stop = time.perf_counter()
                await operator.send(update_message(stop_uid, True))
                ok = await wait_for(
                    lambda t_stop=t_stop: _first_after(fake, t_stop, PARK) is not None, args.park_timeout
                )
                i_park = _first_after(fake, t_stop, PARK)
                i0 = next((i for i, t in enumerate(list(fake.times)) if t >= t_stop), len(fake.times))
                words = [w for w, _ in fake.received()]
                if not ok or i_park is None:
                    runs.append({"error": f"no PARK within {args.park_timeout:.0f} s of STOP", "flood": flood})
                    break
                lat = fake.times[i_park] - t_stop
                between = sum(w == NEW_POSITION for w in words[i0:i_park])
                runs.append(
                    {
                        "stop_to_park_s": round(lat, 3),
                        "new_position_between": between,
                        "arm_to_stream_s": round(arm_s, 2),
                        "flood": flood,
                    }
                )
                log(f"[stop-latency] run {rep + 1}: STOP -> first PARK {lat:.3f} s, {between} NEW_POSITION between")
                # Let the base park (back to IDLE) and the export queue drain before the next run.
                await wait_for(lambda: fake.state == 1, 30.0)
                await asyncio.sleep(2.0)
            b.result["runs"] = runs
            lats = [r["stop_to_park_s"] for r in runs if "stop_to_park_s" in r]
            nps = [r["new_position_between"] for r in runs if "new_position_between" in r]
            b.result["stop_to_park_s"] = {
                "p50": rnd(statistics.median(lats), 3) if lats else None,
                "max": max(lats, default=None),
            }
            b.result["new_position_between"] = {
                "p50": statistics.median(nps) if nps else None,
                "max": max(nps, default=None),
            }
            b.result["operator_notifications"] = [n[1] for n in operator.notifications]
    finally:
        fake.close()
    return b.result


def _first_after(fake: object, t: float, word: int) -> int | None:
    times, cmds = list(fake.times), fake.received()
    for i in range(min(len(times), len(cmds))):
        if times[i] >= t and cmds[i][0] == word:
            return i
    return None


async def wait_for(predicate, timeout: float, interval: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        await asyncio.sleep(interval)
    return bool(predicate())


async def scenario_nan(args: argparse.Namespace) -> dict:
    async with Bench(args, "nan") as b:
        attacker = await b.tab("attacker", "Playback")
        label = {"speed": "Speed (x)", "time": "Time (s)"}[args.nan_field]
        slider = attacker.require(label, ("GuiSliderMessage",))
        play = attacker.require("Playback", ("GuiButtonGroupMessage",))
        b.result["nan_field"] = label
        b.result["before"] = await b.measure("before", args.before, (attacker,))
        err0 = len(b.server.stderr_lines())
        await attacker.send(update_message(slider, float("nan")))
        await asyncio.sleep(0.1)
        await attacker.send(update_message(play, "Play"))
        after = args.after if args.after is not None else 5.0
        b.result["after"] = await b.measure(f"after NaN + Play ({after:.0f} s)", after, (attacker,))
        lines = b.server.stderr_lines()[err0:]
        distinct: list[str] = []
        for line in lines:
            key = line[:160]
            if key not in distinct:
                distinct.append(key)
            if len(distinct) >= 5:
                break
        b.result["stderr_first_distinct_lines"] = distinct
    return b.result


async def scenario_upload_lie(args: argparse.Namespace) -> dict:
    async with Bench(args, "upload-lie") as b:
        attacker = await b.tab("attacker")
        up = next((u for u, c in attacker.components.items() if c["type"] == "GuiUploadButtonMessage"), None)
        if up is None:
            raise RuntimeError("attacker: no upload button")
        srv = b.server
        b.result["before"] = await b.measure("before", 2.0)
        rss0 = proc_mem_mb(srv.pid)
        transfer = str(uuid.uuid4())
        await attacker.send(
            {
                "type": "FileTransferStartUpload",
                "source_component_uuid": up,
                "transfer_uuid": transfer,
                "filename": "lie.ride",
                "mime_type": "application/octet-stream",
                "part_count": 100_000,
                "size_bytes": 1200,
            }
        )
        blob = os.urandom(1_000_000)
        t0 = time.perf_counter()
        sent, error = 0, None
        try:
            for i in range(args.parts):
                await attacker.send(
                    {
                        "type": "FileTransferPart",
                        "source_component_uuid": up,
                        "transfer_uuid": transfer,
                        "part_index": i,
                        "content": blob,
                    }
                )
                sent += 1
        except Exception as e:  # noqa: BLE001
            error = f"{type(e).__name__}: {e}"
        send_s = time.perf_counter() - t0
        await wait_for(lambda: attacker.acked_bytes >= sent * len(blob) or not srv.alive(), 30.0, 0.1)
        await asyncio.sleep(1.0)
        rss1 = proc_mem_mb(srv.pid) if srv.alive() else None
        b.result["upload"] = {
            "parts_sent": sent,
            "bytes_sent_mb": round(sent * len(blob) / 1e6, 1),
            "send_s": round(send_s, 2),
            "acked_bytes_mb": round(attacker.acked_bytes / 1e6, 1),
            "error": error,
        }
        b.result["server_rss_before_mb"] = rnd(rss0)
        b.result["server_rss_after_parts_mb"] = rnd(rss1)
        b.result["server_rss_growth_mb"] = rnd(rss1 - rss0) if rss1 is not None and rss0 is not None else None
        b.result["after_parts"] = await b.measure("after the parts", 2.0)
        await attacker.close()
        b.tabs.remove(attacker)
        await asyncio.sleep(3.0)
        b.result["server_rss_after_attacker_closed_mb"] = rnd(proc_mem_mb(srv.pid)) if srv.alive() else None
        b.result["server_survived"] = srv.alive()
    return b.result


def build_csv_ride(path: Path, target_bytes: int) -> int:
    """A CSV ride in NVMP's layout (rides/*.csv): daytona's rows tiled, time re-stamped at 60 Hz."""
    src = (REPO / "rides" / "daytona.csv").read_text().splitlines()
    header_at = next(i for i, line in enumerate(src) if line.startswith("time,"))
    rows = [line.split(",", 1)[1] for line in src[header_at + 1 :] if line.strip()]
    out = ["# title: bench attack 32 MB (daytona tiled)", "# rate_hz: 60.0", src[header_at]]
    size = sum(len(x) + 1 for x in out)
    i = 0
    while True:
        line = f"{i / 60.0:.6f},{rows[i % len(rows)]}"
        if size + len(line) + 1 > target_bytes:
            break
        out.append(line)
        size += len(line) + 1
        i += 1
    data = ("\n".join(out) + "\n").encode()
    path.write_bytes(data)
    return len(data)


def build_binary_ride(path: Path, target_bytes: int) -> int:
    """A binary ride in NVMP's default layout (rides/*.ride: headerless, 12-byte frames): daytona's frames tiled."""
    frames = (REPO / "rides" / "daytona.ride").read_bytes()
    n = target_bytes // 12
    data = (frames * (-(-n * 12 // len(frames))))[: n * 12]
    path.write_bytes(data)
    return len(data)


async def upload(tab: Tab, data: bytes, filename: str) -> None:
    """As viser's UploadButton.tsx: FileTransferStartUpload, then 512 KiB FileTransferPart, no waiting."""
    up = next(u for u, c in tab.components.items() if c["type"] == "GuiUploadButtonMessage")
    transfer = str(uuid.uuid4())
    parts = (len(data) + UPLOAD_CHUNK - 1) // UPLOAD_CHUNK
    await tab.send(
        {
            "type": "FileTransferStartUpload",
            "source_component_uuid": up,
            "transfer_uuid": transfer,
            "filename": filename,
            "mime_type": "text/csv" if filename.endswith(".csv") else "application/octet-stream",
            "part_count": parts,
            "size_bytes": len(data),
        }
    )
    view = memoryview(data)
    for i in range(parts):
        await tab.send(
            {
                "type": "FileTransferPart",
                "source_component_uuid": up,
                "transfer_uuid": transfer,
                "part_index": i,
                "content": bytes(view[i * UPLOAD_CHUNK : (i + 1) * UPLOAD_CHUNK]),
            }
        )


async def scenario_upload_close(args: argparse.Namespace) -> dict:
    async with Bench(args, "upload-close") as b:
        srv = b.server
        ride_path = b.workdir / ("big_ride.csv" if args.ride_format == "csv" else "big_ride.ride")
        build = build_csv_ride if args.ride_format == "csv" else build_binary_ride
        size = build(ride_path, UPLOAD_LIMIT - 64 * 1024)
        b.result["ride_format"] = args.ride_format
        data = ride_path.read_bytes()
        b.result["ride_bytes"] = size
        b.result["server_rss_start_mb"] = rnd(proc_mem_mb(srv.pid))
        per_tab = []
        for k in range(args.tabs):
            tab = await b.tab(f"uploader{k + 1}")
            t0 = time.perf_counter()
            await upload(tab, data, ride_path.name)
            note = await tab.wait_notification(("Ride loaded", "Ride rejected"), t0, args.upload_timeout)
            loaded_s = time.perf_counter() - t0
            await tab.close()
            b.tabs.remove(tab)
            await asyncio.sleep(1.0)
            rss = proc_mem_mb(srv.pid) if srv.alive() else None
            per_tab.append(
                {
                    "tab": k + 1,
                    "notification": note[1] if note else None,
                    "body": note[2][:120] if note else None,
                    "upload_to_notification_s": round(loaded_s, 2),
                    "server_rss_after_close_mb": rnd(rss),
                }
            )
            log(f"[upload-close] tab {k + 1}: {note[1] if note else 'no notification'} in {loaded_s:.1f} s; RSS {rss}")
            if not srv.alive():
                break
        b.result["tabs"] = per_tab
        b.result["observers_during"] = await b.measure("observers at the end", 2.0)
        await b.close_observers()
        await asyncio.sleep(args.end_wait)
        b.result["server_rss_end_no_tab_mb"] = rnd(proc_mem_mb(srv.pid)) if srv.alive() else None
        b.result["server_survived"] = srv.alive()
    return b.result


SCENARIOS = {
    "flood-slider": scenario_flood_slider,
    "flood-export": scenario_flood_export,
    "stop-latency": scenario_stop_latency,
    "nan": scenario_nan,
    "upload-lie": scenario_upload_lie,
    "upload-close": scenario_upload_close,
}


# ----------------------------------------------------------------------------------------------------
# Report


def _phase(p: dict | None) -> str:
    if not p:
        return "n/a"
    return (
        f"min {p['fps_min']} / median {p['fps_median']} f/s (CPU {p['server_cpu_pct']} %, RSS {p['server_rss_mb']} MB)"
    )


def human(res: dict) -> str:
    s = res["scenario"]
    load = f"load {res.get('loadavg_start')} -> {res.get('loadavg_end')}"
    if s in ("flood-slider", "flood-export"):
        a = res.get("attack", {})
        after = res.get("after") or {}
        return (
            f"{s}: observers before {_phase(res.get('before'))}; during {_phase(res.get('during'))};"
            f" after {_phase(after)}, per-second median {after.get('per_second_fps_median')};"
            f" attack sent {a.get('sent')} at {a.get('achieved_rate')}/s (target {a.get('target_rate')}); {load}"
        )
    if s == "stop-latency":
        return (
            f"stop-latency: STOP -> first PARK p50 {res['stop_to_park_s']['p50']} s, max {res['stop_to_park_s']['max']}"
            f" s; NEW_POSITION between p50 {res['new_position_between']['p50']}, max"
            f" {res['new_position_between']['max']} ({len(res.get('runs', []))} runs); {load}"
        )
    if s == "nan":
        af = res.get("after") or {}
        return (
            f"nan ({res.get('nan_field')}): observers before {_phase(res.get('before'))}; after {_phase(af)},"
            f" attacker {af.get('attacker_fps')} f/s; server stderr {af.get('stderr_lines_per_s')} lines/s"
            f" ({af.get('stderr_lines')} lines); {load}"
        )
    if s == "upload-lie":
        return (
            f"upload-lie: RSS {res.get('server_rss_before_mb')} -> {res.get('server_rss_after_parts_mb')} MB"
            f" (+{res.get('server_rss_growth_mb')}) after {res['upload']['parts_sent']} x 1 MB parts;"
            f" {res.get('server_rss_after_attacker_closed_mb')} MB after the attacker closed;"
            f" survived {res.get('server_survived')}; {load}"
        )
    if s == "upload-close":
        rss = [t["server_rss_after_close_mb"] for t in res.get("tabs", [])]
        notes = {t["notification"] for t in res.get("tabs", [])}
        return (
            f"upload-close: {len(rss)} x {res.get('ride_bytes', 0) / 2**20:.1f} MiB: RSS"
            f" {res.get('server_rss_start_mb')} MB at start, after each close {rss},"
            f" {res.get('server_rss_end_no_tab_mb')} MB at the end with no tab open;"
            f" notifications {notes}; survived {res.get('server_survived')}; {load}"
        )
    return json.dumps(res)


async def amain(args: argparse.Namespace) -> int:
    names = list(SCENARIOS) if args.scenario == "all" else [args.scenario]
    rc = 0
    for name in names:
        try:
            res = await SCENARIOS[name](args)
        except Exception as e:  # noqa: BLE001  (report and go on with the next scenario)
            res = {"scenario": name, "error": f"{type(e).__name__}: {e}"}
            rc = 2
        print(json.dumps(res, default=float), flush=True)
        if not args.json_only:
            print(human(res) if "error" not in res else f"{name}: FAILED: {res['error']}", flush=True)
    return rc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("scenario", nargs="?", choices=[*SCENARIOS, "all"], help="what to run")
    ap.add_argument("--scenario", dest="scenario_opt", choices=[*SCENARIOS, "all"], help="same as the positional")
    ap.add_argument(
        "--server-cmd",
        default=None,
        help=f"server command template; {{port}} {{python}} {{nvmp}} substituted (default {DEFAULT_SERVER_CMD!r},"
        f" with --pythonpath {MODULE_SERVER_CMD!r})",
    )
    ap.add_argument("--pythonpath", default=None, help="run the server from this checkout (PYTHONPATH=DIR)")
    ap.add_argument("--observers", type=int, default=5, help="observer tabs (default 5)")
    ap.add_argument("--rate", type=float, default=None, help="attack messages/clicks per s (10000 slider, 20 export)")
    ap.add_argument("--duration", type=float, default=5.0, help="attack duration, s (default 5)")
    ap.add_argument("--before", type=float, default=5.0, help="measurement before the attack, s (default 5)")
    ap.add_argument("--after", type=float, default=None, help="measurement after the attack, s (3; nan: 5)")
    ap.add_argument("--settle", type=float, default=2.0, help="wait after observers receive, s (default 2)")
    ap.add_argument("--slider", default="roll (rad)", help="flood-slider: the attacker's slider label")
    ap.add_argument("--nan-field", choices=("speed", "time"), default="speed", help="nan: Speed (x) or Time (s)")
    ap.add_argument("--repeats", type=int, default=3, help="stop-latency runs (default 3)")
    ap.add_argument("--park-timeout", type=float, default=120.0, help="stop-latency: wait for PARK, s")
    ap.add_argument("--parts", type=int, default=400, help="upload-lie: 1 MB parts sent (default 400)")
    ap.add_argument("--tabs", type=int, default=14, help="upload-close: uploading tabs in turn (default 14)")
    ap.add_argument("--upload-timeout", type=float, default=120.0, help="upload-close: wait for 'Ride loaded', s")
    ap.add_argument(
        "--ride-format",
        choices=("csv", "binary"),
        default="binary",
        help="upload-close: the 32 MB ride's format (binary)",
    )
    ap.add_argument("--end-wait", type=float, default=5.0, help="upload-close: wait with no tab open, s")
    ap.add_argument("--start-timeout", type=float, default=60.0)
    ap.add_argument("--json-only", action="store_true", help="only the JSON lines on stdout")
    args = ap.parse_args()
    args.scenario = args.scenario or args.scenario_opt
    if not args.scenario:
        ap.error("name a scenario (or all)")
    sys.exit(asyncio.run(amain(args)))


if __name__ == "__main__":
    main()
