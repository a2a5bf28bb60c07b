"""Load benchmark of the NVMP server: N simulated trainees (raw websocket clients, no browser).

    python bench/bench_serve.py                       # 30 clients x 30 s against `nvmp serve --demo`
    python bench/bench_serve.py --standin -d 15       # against the built-in stand-in viser server
    python bench/bench_serve.py --clients 10 --json   # results as JSON on stdout (progress on stderr)

Each phase starts a FRESH server subprocess (default `.venv/bin/nvmp serve --host 127.0.0.1 --port P
--demo --stats-file F`), waits for it to print `http://127.0.0.1:P`, measures its idle CPU and RSS, then
connects the clients gradually (5 per 0.5 s), waits until every client receives pose frames, lets it
settle and measures for --duration seconds. A baseline phase with ONE client runs first (--no-baseline
skips it), so the N-client figures can be compared with the single-client ones of the same run.

All clients run in this one process (asyncio + `websockets`), separate from the server. Per client and
per websocket frame they only read the 16-byte header, zstd-decompress the msgpack part and decode it
shallowly with msgspec (message "type" as str; "name" and the keys of "updates" kept as raw msgpack
bytes); binary buffers (numpy arrays) are never decoded, except once per client per second for the
"is it moving" check. See bench/viser_wire.py for the wire format.

A pose frame is one SceneNodeUpdateMessage for "/legs" whose `updates` has "batched_positions"; if a
client never sees one, its SetPositionMessage for "/platform" are counted instead (reported as basis).

Reported per phase: per-client pose frames/s (min / p5 / median / max, clients >= 57), the largest gap
between two pose frames, wire latency (server serialisation -> client decode, perf_counter is the
system-wide CLOCK_MONOTONIC on Linux so both processes share it), bytes/s, messages/s and websocket
frames/s per client, and messages/s and KiB/s per client by kind: scene (node updates, poses,
background), gui (every GUI message but a chart's data), chart (a uPlot's data) and other
(notifications, camera, scripts); a message's bytes are its own binary arrays plus its share (by
msgpack size) of its frame's header and compressed msgpack, so the kinds add up to the total. GUI
updates are also counted by the property they set ("value", "content", "data"). Then the server's
tick lateness / work / rate from its STATS.json (its ~10 s window, read at the end of the
measurement) and the tick count over the window; server CPU from /proc/<pid>/stat utime+stime
deltas (100 % = one core, also given as % of all cores); server RSS (VmRSS) before clients and at
the end, and its peak (VmHWM); this load-client process's own CPU (getrusage), so a reader knows
how much of the machine the clients took.

Goal checked (main phase): every client >= 57 pose frames/s, tick lateness p99 < 4 ms, server CPU
< 60 % (of ONE core; the %-of-machine figure is printed alongside).

`--standin` replaces the server with a tiny viser server defined below (same CLI contract, same
STATS.json), so the client side can be checked before the real server exists.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import re
import resource
import shlex
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path

import msgspec
import numpy as np
import zstandard

sys.path.insert(0, str(Path(__file__).resolve().parent))
import viser_wire as wire  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SERVER_CMD = (
    f"{REPO / '.venv' / 'bin' / 'nvmp'} serve --host 127.0.0.1 --port {{port}} --demo --stats-file {{stats}}"
)
RATE_HZ = 60
GOAL_FPS = 57.0
GOAL_LATENESS_P99_MS = 4.0
GOAL_CPU_PCT = 60.0
CLK_TCK = os.sysconf("SC_CLK_TCK")
NCPU = os.cpu_count() or 1

LEGS = wire.raw_of("/legs")
PLATFORM = wire.raw_of("/platform")
KINDS = ("scene", "gui", "chart", "other")
# Messages that are not the 3D scene nor a GUI control: notifications, the camera, scripts, commands.
OTHER_PREFIXES = ("Notification", "RemoveNotification", "SetCamera", "RunJavascript", "Register", "Command",
                  "RemoveCommand", "ThemeConfiguration", "FileTransfer", "ShareUrl", "SetGuiPanelLabel")  # fmt: skip


def kind_of(m: wire.WireMessage) -> str:
    """scene (node updates, poses, background), chart (a uPlot's data), gui (every other GUI
    message) or other."""
    ty = m.type
    if ty == "GuiUpdateMessage":
        return "chart" if m.updates is not None and "data" in m.updates else "gui"
    if ty.startswith("Gui"):
        return "gui"
    if ty.startswith(OTHER_PREFIXES):
        return "other"
    return "scene"


def gui_key(m: wire.WireMessage) -> str | None:
    """What a GuiUpdateMessage updates ("value", "content", "data", ...), for the GUI breakdown."""
    if m.type != "GuiUpdateMessage" or m.updates is None:
        return None
    return ",".join(sorted(m.updates))


class _RawWindow(msgspec.Struct):
    messages: list[msgspec.Raw]
    timestampSec: float = 0.0  # noqa: N815  (wire field name)
    binaryBufferLengths: list[int] = msgspec.field(default_factory=list)  # noqa: N815


_raw_window_decoder = msgspec.msgpack.Decoder(_RawWindow)
_message_decoder = msgspec.msgpack.Decoder(wire.WireMessage)
_zstd = zstandard.ZstdDecompressor()
_PLACEHOLDER = b"__binary_index"


def decode_window_sized(data: bytes) -> tuple[wire.WireWindow, list[int]]:
    """`wire.decode_window`, plus the bytes of the frame each message accounts for: its binary
    buffers exactly (viser appends them in message order), and the rest of the frame (header,
    compressed msgpack, padding) shared in proportion to each message's msgpack size. The
    sizes add up to len(data)."""
    ulen = int.from_bytes(data[0:8], "little")
    clen = int.from_bytes(data[8:16], "little")
    raw = _raw_window_decoder.decode(_zstd.decompress(memoryview(data)[16 : 16 + clen], max_output_size=ulen))
    lengths = raw.binaryBufferLengths
    messages, own, packed = [], [], []
    index = 0
    for r in raw.messages:
        messages.append(_message_decoder.decode(r))
        k = bytes(r).count(_PLACEHOLDER) if lengths else 0
        own.append(sum(lengths[index : index + k]))
        index += k
        packed.append(len(r))
    rest = len(data) - sum(own)
    total = sum(packed) or 1
    sizes = [o + rest * p / total for o, p in zip(own, packed, strict=True)]
    return wire.WireWindow(messages, raw.timestampSec, lengths), sizes


URL_RE = re.compile(r"http://(?:127\.0\.0\.1|localhost):(\d+)")


def log(*parts: object) -> None:
    print(*parts, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------------------
# /proc helpers for the server process (and any children it spawned)


def _proc_tree(pid: int) -> list[int]:
    pids, todo = [], [pid]
    while todo:
        p = todo.pop()
        pids.append(p)
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    todo.extend(int(c) for c in f.read().split())
        except OSError:
            pass
    return pids


def proc_cpu_seconds(pid: int) -> float:
    """utime + stime of pid and its descendants, in seconds."""
    total = 0
    for p in _proc_tree(pid):
        try:
            with open(f"/proc/{p}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])  # fields 14, 15 of stat(5): utime, stime
        except (OSError, IndexError, ValueError):
            pass
    return total / CLK_TCK


def proc_mem_mb(pid: int, key: str = "VmRSS") -> float | None:
    total, seen = 0, False
    for p in _proc_tree(pid):
        try:
            with open(f"/proc/{p}/status") as f:
                for line in f:
                    if line.startswith(key + ":"):
                        total += int(line.split()[1])
                        seen = True
        except OSError:
            pass
    return total / 1024 if seen else None


def self_cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def read_stats(path: Path) -> dict | None:
    for _ in range(5):  # the server rewrites it; retry a torn read
        try:
            return json.loads(path.read_text())
        except FileNotFoundError:
            return None
        except (json.JSONDecodeError, OSError):
            time.sleep(0.02)
    return None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ----------------------------------------------------------------------------------------------------
# One simulated client


class Client:
    """Counters are cumulative; the measurement window is the difference of two snapshots."""

    def __init__(self, idx: int) -> None:
        self.idx = idx
        self.connected = False
        self.error: str | None = None
        self.legs = 0  # /legs SceneNodeUpdateMessage with batched_positions
        self.plat = 0  # /platform SetPositionMessage
        self.ws_frames = 0
        self.msgs = 0
        self.nbytes = 0
        self.types: dict[str, int] = {}
        self.kind_msgs = dict.fromkeys(KINDS, 0)
        self.kind_bytes = dict.fromkeys(KINDS, 0.0)
        self.gui_keys: dict[str, int] = {}
        self.first_pose: float | None = None
        self.recording = False
        self.last_pose = 0.0
        self.max_gap = 0.0
        self.latencies: list[float] = []
        self.instances: int | None = None  # from the first /legs frame
        self.next_sample = 0.0
        self.last_legs_bytes: bytes | None = None
        self.last_plat_raw: bytes | None = None
        self.legs_changes = 0
        self.legs_samples = 0
        self.plat_changes = 0
        self.plat_samples = 0
        self.ws = None

    def snapshot(self) -> tuple:
        return (
            self.legs, self.plat, self.ws_frames, self.msgs, self.nbytes, dict(self.types),
            dict(self.kind_msgs), dict(self.kind_bytes), dict(self.gui_keys),
        )  # fmt: skip

    async def run(self, uri: str, stop: asyncio.Event) -> None:
        from websockets.asyncio.client import connect

        try:
            async with connect(
                uri,
                subprotocols=[wire.viser_subprotocol()],
                compression=None,
                max_size=None,
                ping_interval=None,
                open_timeout=30,
            ) as ws:
                self.ws = ws
                await ws.send(wire.camera_message())  # makes the server count us as a client
                self.connected = True
                await self._receive(ws)
        except asyncio.CancelledError:
            raise
        except Exception as e:  # noqa: BLE001
            if not stop.is_set():
                self.error = f"{type(e).__name__}: {e}"
        finally:
            self.connected = False

    async def _receive(self, ws) -> None:
        decode = decode_window_sized
        perf = time.perf_counter
        types, kind_msgs, kind_bytes, gui_keys = self.types, self.kind_msgs, self.kind_bytes, self.gui_keys
        async for data in ws:
            t = perf()
            self.ws_frames += 1
            self.nbytes += len(data)
            window, sizes = decode(data)
            legs = plat = 0
            legs_msg = plat_msg = None
            for m, size in zip(window.messages, sizes, strict=True):
                ty = m.type
                types[ty] = types.get(ty, 0) + 1
                kind = kind_of(m)
                kind_msgs[kind] += 1
                kind_bytes[kind] += size
                key = gui_key(m)
                if key is not None:
                    gui_keys[key] = gui_keys.get(key, 0) + 1
                if ty == "SceneNodeUpdateMessage":
                    if m.name == LEGS and m.updates is not None and "batched_positions" in m.updates:
                        legs += 1
                        legs_msg = m
                    elif m.name == PLATFORM and m.updates is not None and "batched_positions" in m.updates:
                        plat += 1  # the flying frame: a one-instance batched GLB
                        plat_msg = m
                elif ty == "SetPositionMessage" and m.name == PLATFORM:
                    plat += 1
                    plat_msg = m
            self.msgs += len(window.messages)
            if not (legs or plat):
                continue
            self.legs += legs
            self.plat += plat
            if self.first_pose is None:
                self.first_pose = t
            if self.recording:
                gap = t - self.last_pose
                if gap > self.max_gap:
                    self.max_gap = gap
                self.latencies.append(t - window.timestampSec)
            self.last_pose = t
            if t >= self.next_sample:  # once a second: is the platform actually moving?
                self.next_sample = t + 1.0
                self._sample(data, window, legs_msg, plat_msg)

    def _sample(self, data: bytes, window: wire.WireWindow, legs_msg, plat_msg) -> None:
        if legs_msg is not None:
            ph = wire.placeholder(legs_msg.updates["batched_positions"])
            if ph is not None:
                buf = bytes(wire.binary_buffer(data, window.binaryBufferLengths, ph[0]))
                if self.instances is None:
                    self.instances = len(buf) // (np.dtype(ph[1]).itemsize * 3)
                if self.last_legs_bytes is not None:
                    self.legs_samples += 1
                    self.legs_changes += buf != self.last_legs_bytes
                self.last_legs_bytes = buf
        if plat_msg is not None:
            if getattr(plat_msg, "updates", None) is not None:
                ph = wire.placeholder(plat_msg.updates["batched_positions"])
                raw = bytes(wire.binary_buffer(data, window.binaryBufferLengths, ph[0])) if ph else b""
            else:
                raw = bytes(plat_msg.position)
            if self.last_plat_raw is not None:
                self.plat_samples += 1
                self.plat_changes += raw != self.last_plat_raw
            self.last_plat_raw = raw


# ----------------------------------------------------------------------------------------------------
# Statistics helpers


def pct(values: list[float] | np.ndarray, q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def summary(values: list[float]) -> dict:
    if not values:
        return {"min": None, "p5": None, "median": None, "max": None, "mean": None}
    a = np.asarray(values, dtype=float)
    return {
        "min": float(a.min()),
        "p5": float(np.percentile(a, 5)),
        "median": float(np.median(a)),
        "max": float(a.max()),
        "mean": float(a.mean()),
    }


def r(x: float | None, nd: int = 1) -> float | None:
    return None if x is None else round(x, nd)


# ----------------------------------------------------------------------------------------------------
# One phase: fresh server, N clients, one measurement window


class ServerProc:
    def __init__(self, cmd: list[str], log_path: Path) -> None:
        self.cmd = cmd
        self.log_path = log_path
        self.log_file = open(log_path, "wb")  # noqa: SIM115  (closed in stop())
        self.proc = subprocess.Popen(
            cmd, stdout=self.log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True
        )
        self.pid = self.proc.pid

    def tail(self, n: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    async def wait_url(self, timeout: float) -> int:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = URL_RE.search(self.log_path.read_text(errors="replace"))
            if m:
                return int(m.group(1))
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with code {self.proc.returncode}:\n{self.tail()}")
            await asyncio.sleep(0.05)
        raise RuntimeError(f"server printed no http://127.0.0.1:PORT line within {timeout:.0f} s:\n{self.tail()}")

    def stop(self) -> int | None:
        # Only the process group we started (start_new_session=True), by its id.
        if self.proc.poll() is None:
            for sig, wait in ((signal.SIGINT, 5.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.pid, sig)
                try:
                    self.proc.wait(wait)
                    break
                except subprocess.TimeoutExpired:
                    continue
        self.log_file.close()
        return self.proc.returncode


async def run_phase(n: int, duration: float, args: argparse.Namespace, workdir: Path, label: str) -> dict:
    port = args.port or free_port()
    stats_path = workdir / f"stats_{label}.json"
    with contextlib.suppress(FileNotFoundError):
        stats_path.unlink()
    template = standin_cmd(args.standin_flush) if args.standin else args.server_cmd
    cmd = shlex.split(template.format(port=port, stats=str(stats_path), python=sys.executable))
    log(f"[{label}] starting server: {shlex.join(cmd)}")
    server = ServerProc(cmd, workdir / f"server_{label}.log")
    res: dict = {"label": label, "clients": n, "server_cmd": shlex.join(cmd), "server_log": str(server.log_path)}
    clients: list[Client] = []
    tasks: list[asyncio.Task] = []
    stop = asyncio.Event()
    try:
        actual_port = await server.wait_url(args.start_timeout)
        if actual_port != port:
            log(f"[{label}] WARNING: asked for port {port}, server reports {actual_port}; using {actual_port}")
        res["port"] = actual_port
        uri = f"ws://127.0.0.1:{actual_port}"

        # Idle server (no clients): RSS and CPU.
        await asyncio.sleep(1.0)
        res["server_rss_start_mb"] = proc_mem_mb(server.pid)
        c0, w0 = proc_cpu_seconds(server.pid), time.perf_counter()
        await asyncio.sleep(args.idle)
        res["server_idle_cpu_pct"] = 100 * (proc_cpu_seconds(server.pid) - c0) / (time.perf_counter() - w0)

        # Gradual connect.
        t_ramp = time.perf_counter()
        for i in range(n):
            c = Client(i)
            clients.append(c)
            tasks.append(asyncio.create_task(c.run(uri, stop)))
            if (i + 1) % args.ramp_batch == 0 and i + 1 < n:
                await asyncio.sleep(args.ramp_interval)
        deadline = time.monotonic() + args.connect_timeout
        while time.monotonic() < deadline:
            if all(c.first_pose is not None or c.error for c in clients):
                break
            if server.proc.poll() is not None:
                raise RuntimeError(f"server exited during ramp-up:\n{server.tail()}")
            await asyncio.sleep(0.05)
        receiving = sum(c.first_pose is not None for c in clients)
        res["ramp_s"] = time.perf_counter() - t_ramp
        res["clients_receiving_before_window"] = receiving
        if receiving < n:
            errs = [c.error for c in clients if c.error]
            log(f"[{label}] WARNING: only {receiving}/{n} clients receive pose frames; errors: {errs[:3]}")
        log(f"[{label}] {receiving}/{n} clients receiving after {res['ramp_s']:.1f} s; settling {args.settle:.0f} s")
        await asyncio.sleep(args.settle)

        # Measurement window.
        st0 = read_stats(stats_path)
        snaps0 = [c.snapshot() for c in clients]
        for c in clients:
            c.max_gap = 0.0
            c.last_pose = time.perf_counter()
            c.latencies = []
            c.recording = True
        w0, sc0, cc0 = time.perf_counter(), proc_cpu_seconds(server.pid), self_cpu_seconds()
        per_second = []
        prev = (w0, sc0, cc0, sum(c.legs or c.plat for c in clients))
        log(f"[{label}] measuring {duration:.0f} s ...")
        while True:
            now = time.perf_counter()
            end = w0 + duration
            if now >= end:
                break
            await asyncio.sleep(min(1.0, end - now))
            t, sc, cc = time.perf_counter(), proc_cpu_seconds(server.pid), self_cpu_seconds()
            frames = sum(c.legs or c.plat for c in clients)
            dt = t - prev[0]
            per_second.append(
                {
                    "t": r(t - w0, 2),
                    "server_cpu_pct": r(100 * (sc - prev[1]) / dt),
                    "client_cpu_pct": r(100 * (cc - prev[2]) / dt),
                    "pose_fps_per_client": r((frames - prev[3]) / dt / max(n, 1)),
                }
            )
            prev = (t, sc, cc, frames)
            if server.proc.poll() is not None:
                raise RuntimeError(f"server exited during the measurement:\n{server.tail()}")
        w1, sc1, cc1 = time.perf_counter(), proc_cpu_seconds(server.pid), self_cpu_seconds()
        snaps1 = [c.snapshot() for c in clients]
        for c in clients:
            c.recording = False
        st1 = read_stats(stats_path)
        res["server_rss_end_mb"] = proc_mem_mb(server.pid)
        res["server_rss_peak_mb"] = proc_mem_mb(server.pid, "VmHWM")
        wall = w1 - w0
        res["duration_s"] = wall
        res.update(summarise_clients(clients, snaps0, snaps1, wall))
        res["server_cpu_pct"] = 100 * (sc1 - sc0) / wall
        res["server_cpu_pct_machine"] = res["server_cpu_pct"] / NCPU
        res["client_cpu_pct"] = 100 * (cc1 - cc0) / wall
        res["client_cpu_pct_machine"] = res["client_cpu_pct"] / NCPU
        res["per_second"] = per_second
        res["stats_end"] = st1
        if st0 and st1 and "ticks" in st0 and "ticks" in st1:
            res["server_ticks_in_window"] = st1["ticks"] - st0["ticks"]
            res["server_tick_rate_hz_from_ticks"] = (st1["ticks"] - st0["ticks"]) / wall  # +-1 s stats refresh
        if st1 is None:
            log(f"[{label}] WARNING: no readable stats file {stats_path}")
    finally:
        stop.set()
        for c in clients:
            if c.ws is not None:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(c.ws.close(), 2.0)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        res["server_exit_code"] = server.stop()
    return res


def summarise_clients(clients: list[Client], snaps0: list, snaps1: list, wall: float) -> dict:
    fps, basis, bps, mps, wps, gaps, lats = [], [], [], [], [], [], []
    type_rates: dict[str, list[float]] = {}
    kind_mps: dict[str, list[float]] = {k: [] for k in KINDS}
    kind_bps: dict[str, list[float]] = {k: [] for k in KINDS}
    key_rates: dict[str, list[float]] = {}
    for c, s0, s1 in zip(clients, snaps0, snaps1, strict=True):
        for k in KINDS:
            kind_mps[k].append((s1[6][k] - s0[6][k]) / wall)
            kind_bps[k].append((s1[7][k] - s0[7][k]) / wall)
        for key, count in s1[8].items():
            key_rates.setdefault(key, []).append((count - s0[8].get(key, 0)) / wall)
        use_legs = c.legs > 0
        basis.append("legs" if use_legs else ("platform" if c.plat else "none"))
        fps.append(((s1[0] - s0[0]) if use_legs else (s1[1] - s0[1])) / wall)
        wps.append((s1[2] - s0[2]) / wall)
        mps.append((s1[3] - s0[3]) / wall)
        bps.append((s1[4] - s0[4]) / wall)
        gaps.append(1000 * c.max_gap)
        lats.extend(c.latencies)
        for ty, k in s1[5].items():
            type_rates.setdefault(ty, []).append((k - s0[5].get(ty, 0)) / wall)
    lat_ms = np.asarray(lats) * 1000
    n_basis = {b: basis.count(b) for b in sorted(set(basis))}
    return {
        "pose_basis": n_basis,
        "clients_connected_end": sum(c.connected for c in clients),
        "client_errors": [c.error for c in clients if c.error][:5],
        "fps": summary(fps),
        "fps_per_client": [round(f, 2) for f in fps],
        "clients_ge_goal": sum(f >= GOAL_FPS for f in fps),
        "max_gap_ms": summary(gaps),
        "wire_latency_ms": {"p50": pct(lat_ms, 50), "p99": pct(lat_ms, 99), "max": pct(lat_ms, 100)},
        "bytes_per_s_per_client": summary(bps),
        "msgs_per_s_per_client": summary(mps),
        "ws_frames_per_s_per_client": summary(wps),
        "msg_types_per_s_median": {
            ty: round(float(np.median(v + [0.0] * (len(clients) - len(v)))), 2) for ty, v in sorted(type_rates.items())
        },
        "by_kind_per_client_median": {
            k: {
                "msgs_per_s": round(float(np.median(kind_mps[k])), 2),
                "kib_per_s": round(float(np.median(kind_bps[k])) / 1024, 2),
            }
            for k in KINDS
        },
        "gui_updates_per_s_median": {
            key: round(float(np.median(v + [0.0] * (len(clients) - len(v)))), 2) for key, v in sorted(key_rates.items())
        },
        "legs_instances": sorted({c.instances for c in clients if c.instances is not None}),
        "moving": {
            "legs_changed_samples": sum(c.legs_changes for c in clients),
            "legs_samples": sum(c.legs_samples for c in clients),
            "platform_changed_samples": sum(c.plat_changes for c in clients),
            "platform_samples": sum(c.plat_samples for c in clients),
            "clients_legs_always_moving": sum(c.legs_samples > 0 and c.legs_changes == c.legs_samples for c in clients),
        },
    }


# ----------------------------------------------------------------------------------------------------
# Report


def fmt(x: float | None, nd: int = 1, unit: str = "") -> str:
    return "n/a" if x is None else f"{x:.{nd}f}{unit}"


def print_phase(p: dict) -> None:
    f = p["fps"]
    st = p.get("stats_end") or {}
    lat = st.get("tick_lateness_ms") or {}
    work = st.get("tick_work_ms") or {}
    print(f"--- {p['label']}: N={p['clients']}, window {p['duration_s']:.1f} s (port {p.get('port')})")
    print(
        f"  pose frames/s per client: min {fmt(f['min'])}  p5 {fmt(f['p5'])}  median {fmt(f['median'])}"
        f"  max {fmt(f['max'])}   clients >= {GOAL_FPS:.0f}: {p['clients_ge_goal']}/{p['clients']}"
        f"   (basis {p['pose_basis']}, connected at end {p['clients_connected_end']}/{p['clients']})"
    )
    g = p["max_gap_ms"]
    wl = p["wire_latency_ms"]
    print(
        f"  largest gap between pose frames: median client {fmt(g['median'])} ms, worst {fmt(g['max'])} ms;"
        f"  wire latency p50 {fmt(wl['p50'], 2)} / p99 {fmt(wl['p99'], 2)} / max {fmt(wl['max'], 1)} ms"
    )
    b, m, w = p["bytes_per_s_per_client"], p["msgs_per_s_per_client"], p["ws_frames_per_s_per_client"]
    print(
        f"  per client: {fmt(b['median'] / 1024 if b['median'] is not None else None)} KiB/s median"
        f" ({fmt(b['min'] / 1024 if b['min'] is not None else None)}-{fmt(b['max'] / 1024 if b['max'] else None)}),"
        f" {fmt(m['median'])} msgs/s, {fmt(w['median'])} websocket frames/s"
    )
    steady = {k: v for k, v in p["msg_types_per_s_median"].items() if v >= 0.5}
    print(f"  message types per client per s (median, >= 0.5/s): {steady}")
    kinds = p["by_kind_per_client_median"]
    print(
        "  by kind per client (median): "
        + ", ".join(f"{k} {v['msgs_per_s']:.1f} msgs/s {v['kib_per_s']:.1f} KiB/s" for k, v in kinds.items())
    )
    keys = {k: v for k, v in p["gui_updates_per_s_median"].items() if v >= 0.1}
    print(f"  GUI updates per client per s by property (median, >= 0.1/s): {keys}")
    mv = p["moving"]
    print(
        f"  moving: /legs changed in {mv['legs_changed_samples']}/{mv['legs_samples']} 1-s samples,"
        f" /platform in {mv['platform_changed_samples']}/{mv['platform_samples']};"
        f" /legs instances {p['legs_instances']}"
    )
    print(
        f"  server tick lateness p50 {fmt(lat.get('p50'), 2)} / p99 {fmt(lat.get('p99'), 2)}"
        f" / max {fmt(lat.get('max'), 2)} ms;  tick work p50 {fmt(work.get('p50'), 2)}"
        f" / p99 {fmt(work.get('p99'), 2)} ms;  rate {fmt(st.get('rate_hz'), 2)} Hz"
        f" (ticks/window {fmt(p.get('server_tick_rate_hz_from_ticks'), 1)} Hz); sessions {st.get('sessions')}"
    )
    cpu_s = [s["server_cpu_pct"] for s in p["per_second"]]
    print(
        f"  server CPU {p['server_cpu_pct']:.1f} % of one core = {p['server_cpu_pct_machine']:.1f} % of the"
        f" {NCPU}-core machine (idle before clients {p['server_idle_cpu_pct']:.1f} %);"
        f" per-second range {fmt(min(cpu_s, default=None))}-{fmt(max(cpu_s, default=None))} %"
    )
    print(
        f"  server RSS {fmt(p['server_rss_start_mb'])} MB before clients -> {fmt(p['server_rss_end_mb'])} MB"
        f" at end (peak {fmt(p['server_rss_peak_mb'])} MB)"
    )
    print(
        f"  load-client process CPU {p['client_cpu_pct']:.1f} % of one core"
        f" = {p['client_cpu_pct_machine']:.1f} % of the machine"
    )
    fps_s = [s["pose_fps_per_client"] for s in p["per_second"]]
    print(
        f"  per-second mean frames/s per client: min {fmt(min(fps_s, default=None))},"
        f" max {fmt(max(fps_s, default=None))}"
    )
    if p["client_errors"]:
        print(f"  client errors: {p['client_errors']}")


def goal_check(p: dict) -> dict:
    st = p.get("stats_end") or {}
    p99 = (st.get("tick_lateness_ms") or {}).get("p99")
    return {
        "all_clients_ge_57_fps": p["clients_ge_goal"] == p["clients"],
        "tick_lateness_p99_lt_4ms": p99 is not None and p99 < GOAL_LATENESS_P99_MS,
        "server_cpu_lt_60pct_one_core": p["server_cpu_pct"] < GOAL_CPU_PCT,
    }


# ----------------------------------------------------------------------------------------------------
# Stand-in server (--standin): same CLI contract and STATS.json as `nvmp serve --demo`


def standin_cmd(flush: bool = False) -> str:
    cmd = f"{{python}} {Path(__file__).resolve()} --_standin-serve --port {{port}} --stats-file {{stats}}"
    return cmd + (" --_standin-flush" if flush else "")


def standin_serve(host: str, port: int, stats_file: Path, flush: bool = False) -> None:
    import viser

    server = viser.ViserServer(host=host, port=port, verbose=False)
    lock = threading.Lock()
    sessions: dict[int, tuple] = {}
    box_v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float32) * 0.02
    box_f = np.array(
        [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]],
        np.uint32,
    )  # fmt: skip
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    base = np.stack([0.6 * np.cos(ang), 0.6 * np.sin(ang), np.full(12, 0.4)], axis=1).astype(np.float32)
    ident = np.tile(np.array([1, 0, 0, 0], np.float32), (12, 1))

    @server.on_client_connect
    def _(client) -> None:
        frame = client.scene.add_frame("/platform", axes_length=0.3, axes_radius=0.01, position=(0, 0, 1))
        legs = client.scene.add_batched_meshes_simple("/legs", box_v, box_f, ident, base)
        with lock:
            sessions[client.client_id] = (client, frame, legs, len(sessions) * 0.37)

    @server.on_client_disconnect
    def _(client) -> None:
        with lock:
            sessions.pop(client.client_id, None)

    stop = threading.Event()
    stats_lock = threading.Lock()
    window: deque = deque(maxlen=RATE_HZ * 10)  # (t, lateness_s, work_s)
    ticks = 0

    def tick_loop() -> None:
        nonlocal ticks
        period = 1.0 / RATE_HZ
        next_t = time.perf_counter()
        while not stop.is_set():
            now = time.perf_counter()
            if now < next_t:
                time.sleep(next_t - now)
            start = time.perf_counter()
            lateness = start - next_t
            t = start
            with lock:
                current = list(sessions.values())
            for client, frame, legs, phase in current:
                a = 1.3 * t + phase
                half = 0.5 * 0.15 * np.sin(a)
                z = 0.06 * np.sin(3 * a + ang)[:, None]
                pos = base + np.concatenate([np.zeros((12, 2), np.float32), z.astype(np.float32)], axis=1)
                wx = np.tile(np.array([np.cos(half), np.sin(half), 0, 0], np.float32), (12, 1))
                try:
                    with client.atomic():
                        frame.position = (0.05 * np.sin(a), 0.05 * np.cos(a), 1.0 + 0.1 * np.sin(2 * a))
                        frame.wxyz = (np.cos(half), np.sin(half), 0.0, 0.0)
                        legs.batched_positions = pos
                        legs.batched_wxyzs = wx
                    if flush:  # wake viser's window producer now instead of at its next 1/60 s poll
                        client.flush()
                except Exception:  # noqa: BLE001  (client went away mid-tick)
                    pass
            work = time.perf_counter() - start
            with stats_lock:
                window.append((start, lateness, work))
                ticks += 1
            next_t += period
            if time.perf_counter() > next_t + period:  # more than a period behind: resynchronise
                next_t = time.perf_counter()

    def stats_loop() -> None:
        while not stop.wait(1.0):
            with stats_lock:
                w = np.array(window) if window else np.zeros((0, 3))
                n_ticks = ticks
            with lock:
                n_sessions = len(sessions)
            span = float(w[-1, 0] - w[0, 0]) if len(w) > 1 else 0.0
            lat_ms, work_ms = w[:, 1] * 1000, w[:, 2] * 1000
            stats = {
                "ticks": n_ticks,
                "sessions": n_sessions,
                "tick_lateness_ms": {
                    "p50": pct(lat_ms, 50) or 0.0,
                    "p99": pct(lat_ms, 99) or 0.0,
                    "max": pct(lat_ms, 100) or 0.0,
                },
                "tick_work_ms": {"p50": pct(work_ms, 50) or 0.0, "p99": pct(work_ms, 99) or 0.0},
                "rate_hz": (len(w) - 1) / span if span > 0 else 0.0,
            }
            tmp = stats_file.with_suffix(".tmp")
            tmp.write_text(json.dumps(stats))
            os.replace(tmp, stats_file)

    threads = [threading.Thread(target=f, daemon=True) for f in (tick_loop, stats_loop)]
    for th in threads:
        th.start()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"NVMP bench stand-in listening on http://{host}:{server.get_port()}", flush=True)
    while not stop.wait(0.5):
        pass
    for th in threads:
        th.join(2.0)
    server.stop()


# ----------------------------------------------------------------------------------------------------


async def amain(args: argparse.Namespace) -> dict:
    workdir = Path(tempfile.mkdtemp(prefix="nvmp-bench-serve-"))
    phases = []
    if args.baseline:
        phases.append(await run_phase(1, args.baseline_duration or args.duration, args, workdir, "baseline"))
    phases.append(await run_phase(args.clients, args.duration, args, workdir, "main"))
    main_phase = phases[-1]
    for view in args.compare_charts:
        # The same N clients with every tab's charts in another view (e.g. off): the cost of the charts.
        base = args.server_cmd
        args.server_cmd = f"{base} --charts {view}"
        try:
            phases.append(await run_phase(args.clients, args.duration, args, workdir, f"charts-{view}"))
        finally:
            args.server_cmd = base
    return {
        "config": {
            "clients": args.clients,
            "duration_s": args.duration,
            "standin": args.standin,
            "server_cmd_template": standin_cmd(args.standin_flush) if args.standin else args.server_cmd,
            "ramp": f"{args.ramp_batch} per {args.ramp_interval} s",
            "settle_s": args.settle,
            "cpus": NCPU,
            "python": sys.version.split()[0],
            "workdir": str(workdir),
        },
        "phases": phases,
        "goal": goal_check(main_phase),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--clients", "-n", type=int, default=30)
    ap.add_argument("--duration", "-d", type=float, default=30.0, help="measurement window, s (default 30)")
    ap.add_argument("--baseline-duration", type=float, default=None, help="window of the N=1 phase (default: -d)")
    ap.add_argument("--no-baseline", dest="baseline", action="store_false", help="skip the N=1 baseline phase")
    ap.add_argument("--port", type=int, default=0, help="server port (default: a free one per phase)")
    ap.add_argument(
        "--server-cmd",
        default=DEFAULT_SERVER_CMD,
        help="server command; {port}, {stats} and {python} are substituted (default: %(default)s)",
    )
    ap.add_argument("--standin", action="store_true", help="use the built-in stand-in viser server")
    ap.add_argument(
        "--standin-flush", action="store_true", help="stand-in calls client.flush() after each client's tick"
    )
    ap.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    ap.add_argument(
        "--compare-charts",
        nargs="*",
        default=[],
        metavar="VIEW",
        help="extra N-client phases with `nvmp serve --charts VIEW` (off, large); the main phase has the "
        "default corner chart open in every tab",
    )
    ap.add_argument("--ramp-batch", type=int, default=5, help="clients connected at once (default 5)")
    ap.add_argument("--ramp-interval", type=float, default=0.5, help="pause between batches, s (default 0.5)")
    ap.add_argument("--settle", type=float, default=3.0, help="wait after all receive, before measuring (s)")
    ap.add_argument("--idle", type=float, default=2.0, help="idle CPU measurement before clients (s)")
    ap.add_argument("--connect-timeout", type=float, default=60.0)
    ap.add_argument("--start-timeout", type=float, default=60.0)
    ap.add_argument("--_standin-serve", dest="standin_serve", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--_standin-flush", dest="standin_flush_serve", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--stats-file", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--host", default="127.0.0.1", help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.standin_serve:
        standin_serve(args.host, args.port or 8080, args.stats_file, args.standin_flush_serve)
        return

    try:
        result = asyncio.run(amain(args))
    except RuntimeError as e:  # server failed to start / died; the message carries its log tail
        log(f"bench_serve: FAILED: {e}")
        sys.exit(2)
    if args.json:
        print(json.dumps(result, indent=2, default=float))
        return
    cfg = result["config"]
    print(
        f"NVMP serve benchmark: {'stand-in' if cfg['standin'] else 'nvmp serve --demo'}, {NCPU} CPUs,"
        f" ramp {cfg['ramp']}, settle {cfg['settle_s']:.0f} s, workdir {cfg['workdir']}"
    )
    for p in result["phases"]:
        print_phase(p)
    g = result["goal"]
    print(
        "goal (main phase): "
        + ", ".join(f"{k} {'PASS' if v else 'FAIL'}" for k, v in g.items())
        + f"  => {'PASS' if all(g.values()) else 'FAIL'}"
    )


if __name__ == "__main__":
    main()
