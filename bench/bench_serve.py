"""Load benchmark of the NVMP server: N simulated trainees (raw websocket clients, no browser).

    python bench/bench_serve.py                       # 30 clients x 30 s against `nvmp serve --demo`
    python bench/bench_serve.py --standin -d 15       # against the built-in stand-in viser server
    python bench/bench_serve.py --clients 10 --json   # results as JSON on stdout (progress on stderr)
    python bench/bench_serve.py --workers 2 -n 60 --client-procs 2 --no-baseline   # multi-process server
    python bench/bench_serve.py --curve 10,30,60,100,150 -d 10 --client-procs 3    # load curve, Markdown table

Each phase starts a FRESH server subprocess (default `.venv/bin/nvmp serve --host 127.0.0.1 --port P
--demo --stats-file F`, plus `--workers N` if --workers is given; without it the flag is not passed at
all, so the bench also runs against a server that has no such option), waits for it to print
`http://127.0.0.1:P`, measures its idle CPU and RSS, then connects the clients gradually (5 per 0.5 s),
waits until every client receives pose frames, lets it settle and measures for --duration seconds. A
baseline phase with ONE client runs first (--no-baseline skips it), so the N-client figures can be
compared with the single-client ones of the same run.

--curve N1,N2,... replaces the baseline and main phases by one fresh-server phase per client count
(each --duration long) and ends with a Markdown table per count: min / median pose frames/s, clients
>= 57, tick lateness p50 / p99, server CPU in total and per role (core, web workers summed,
supervisor, jobs), the load clients' CPU, the machine's idle % over the window, messages/s and KiB/s
per tab (median) and the server's RSS; with --json the rows are under "curve" (the table goes to stderr).

The load clients run in this process by default (asyncio + `websockets`), separate from the server.
--client-procs K splits them across K worker processes of this same script (client i in worker i % K;
one JSON line per request on a worker's stdin, one per reply on its stdout; each worker sends its
clients' window counts back at the end), so the clients themselves do not saturate one core at 100+
tabs; this process then only coordinates. Per client and per websocket frame they only read the
16-byte header, zstd-decompress the msgpack part and decode it shallowly with msgspec (message "type"
as str; "name" and the keys of "updates" kept as raw msgpack bytes); binary buffers (numpy arrays) are
never decoded, except once per client per second for the "is it moving" check. See bench/viser_wire.py
for the wire format.

A pose frame is one SceneNodeUpdateMessage for "/legs" whose `updates` has "batched_positions"; if a
client never sees one, its SetPositionMessage for "/platform" are counted instead (reported as basis).

Reported per phase: per-client pose frames/s (min / p5 / median / max, clients >= 57), the largest gap
between two pose frames, wire latency (server serialisation -> client decode, perf_counter is the
system-wide CLOCK_MONOTONIC on Linux so all processes share it), bytes/s, messages/s and websocket
frames/s per client, and messages/s and KiB/s per client by kind: scene (node updates, poses,
background), gui (every GUI message but a chart's data), chart (a uPlot's data) and other
(notifications, camera, scripts); a message's bytes are its own binary arrays plus its share (by
msgpack size) of its frame's header and compressed msgpack, so the kinds add up to the total. GUI
updates are also counted by the property they set ("value", "content", "data"). Then the server's
tick lateness / work / rate from its STATS.json (its ~10 s window, read at the end of the
measurement; with --workers the core writes it) and the tick count over the window.

Server CPU and memory cover the whole server process TREE: the serve process and every descendant,
found by walking the ppid links of /proc/*/stat, re-scanned every second of the window (children start
after the parent; a process that appears between two scans counts from 0, one that exits loses at most
its last second). CPU is the utime+stime deltas (100 % = one core, also given as % of all cores), in
total and by role, the role read from /proc/<pid>/cmdline: `supervisor` (the serve process itself;
with --workers 0 or today's server, the whole server), `core` and `web` (the argument after `nvmp.cli`
or the `nvmp` script is `core` / `web`; each web worker also listed on its own), `jobs` (anything else:
job-pool spawn children, multiprocessing's resource tracker, fork()ed copies). RSS (VmRSS summed over
the tree) before clients and at the end, its peak (VmHWM summed), PSS summed (shared pages split) and
RSS by role. The load clients' CPU is that of this process and every client process (100 % = one
core; the busiest client process is checked: above 85 % the clients may be the bottleneck), and the
machine's idle % comes from /proc/stat over the window.

Goal checked (main phase; every phase with --curve): every client >= 57 pose frames/s, tick lateness
p99 < 4 ms, server CPU < 60 % (of ONE core, whole tree; the %-of-machine figure is printed alongside).

`--standin` replaces the server with a tiny viser server defined below (same CLI contract, same
STATS.json), so the client side can be checked before the real server exists.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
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
# /proc helpers: the server's whole process tree (the serve process and all its descendants)

ROLES = ("supervisor", "core", "web", "jobs")
CLI_MODULES = ("nvmp.cli", "nvmp.cli.cli", "nvmp")


def _scan_proc() -> dict[int, tuple[int, int, int]]:
    """Every process on the machine: pid -> (ppid, utime + stime in clock ticks, starttime)."""
    out = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat", "rb") as f:
                fields = f.read().rsplit(b")", 1)[1].split()
            # stat(5) fields 4 (ppid), 14 + 15 (utime, stime), 22 (starttime); fields[0] is field 3
            out[int(name)] = (int(fields[1]), int(fields[11]) + int(fields[12]), int(fields[19]))
        except (OSError, IndexError, ValueError):
            pass
    return out


def proc_argv(pid: int) -> list[str]:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return [a.decode(errors="replace") for a in f.read().split(b"\0") if a]
    except OSError:
        return []


def cli_role(argv: list[str]) -> str | None:
    """The nvmp subcommand in a command line: the argument after `-m nvmp.cli` or after the `nvmp`
    entry-point script (`serve`, `core`, `web`, ...), or None."""
    for i, a in enumerate(argv[:-1]):
        if (a in CLI_MODULES and i > 0 and argv[i - 1] == "-m") or (i > 0 and os.path.basename(a) == "nvmp"):
            return argv[i + 1]
    return None


class ServerTree:
    """The server process and its descendants, found by walking the ppid links of /proc/*/stat (re-scanned
    at each sample: the children start after the parent). Each process is keyed by (pid, starttime), so a
    reused pid is a new process, and gets a role: `supervisor` (the process we started), `core` / `web`
    (`nvmp.cli core|web` in its command line), or `jobs` (anything else, e.g. a job pool's spawn
    children, multiprocessing's resource tracker, or a forked copy with its parent's command line)."""

    def __init__(self, root: int) -> None:
        self.root = root
        self.known: dict[tuple[int, int], tuple[str, str]] = {}  # key -> (role, command line)

    def sample(self) -> dict[tuple[int, int], tuple[str, int]]:
        """key -> (role, CPU clock ticks so far) for every process of the tree now."""
        procs = _scan_proc()
        children: dict[int, list[int]] = {}
        for pid, (ppid, _, _) in procs.items():
            children.setdefault(ppid, []).append(pid)
        out = {}
        todo = [(self.root, None)] if self.root in procs else []
        while todo:
            pid, parent_argv = todo.pop()
            _, ticks, start = procs[pid]
            key = (pid, start)
            cached = self.known.get(key)
            if cached is not None and cached[0] != "jobs":  # exec'd roles are final; `jobs` may still exec
                role, argv = cached[0], None
            else:
                argv = proc_argv(pid)
                if pid == self.root:
                    role = "supervisor"
                elif argv and argv == parent_argv:  # fork()ed, not exec'd: a helper of its parent
                    role = "jobs"
                else:
                    role = cli_role(argv) or "jobs"
                    role = role if role in ("core", "web") else "jobs"
                self.known[key] = (role, shlex.join(argv)[:160])
            out[key] = (role, ticks)
            if children.get(pid):
                if argv is None:
                    argv = proc_argv(pid)
                todo.extend((c, argv) for c in children[pid])
        return out


class TreeCpu:
    """CPU of a process tree over a window, from successive samples: a process that appears between two
    samples started in between (it counts from 0); one that exited since the last sample loses at most
    its last sample interval."""

    def __init__(self, tree: ServerTree) -> None:
        self.tree = tree
        self.prev = tree.sample()
        self.t_prev = time.perf_counter()
        self.used: dict[tuple[int, int], int] = {}  # ticks since the first sample
        self.roles: dict[tuple[int, int], str] = {}

    def step(self) -> tuple[float, dict[str, float]]:
        """Sample again; returns (seconds since the last step, CPU seconds per role since the last step)."""
        cur, t = self.tree.sample(), time.perf_counter()
        by_role = dict.fromkeys(ROLES, 0.0)
        for key, (role, ticks) in cur.items():
            d = ticks - (self.prev[key][1] if key in self.prev else 0)
            self.used[key] = self.used.get(key, 0) + d
            self.roles[key] = role
            by_role[role] += d / CLK_TCK
        dt, self.prev, self.t_prev = t - self.t_prev, cur, t
        return dt, by_role

    def total_by_role(self) -> dict[str, float]:
        by_role = dict.fromkeys(ROLES, 0.0)
        for key, ticks in self.used.items():
            by_role[self.roles[key]] += ticks / CLK_TCK
        return by_role

    def per_process(self) -> list[tuple[tuple[int, int], str, float]]:
        return [(key, self.roles[key], ticks / CLK_TCK) for key, ticks in sorted(self.used.items())]


def _status_kib(pid: int, keys: tuple[str, ...]) -> dict[str, int]:
    out = {}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                k = line.split(":", 1)[0]
                if k in keys:
                    out[k] = int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return out


def _pss_kib(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Pss:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def tree_mem(sample: dict[tuple[int, int], tuple[str, int]]) -> dict:
    """Memory of the tree (MB): VmRSS and VmHWM summed over the processes (pages shared between them
    count once per process), PSS summed (shared pages split, so it adds up honestly), RSS per role,
    and VmRSS per process."""
    rss = hwm = 0
    pss: int | None = 0
    by_role = dict.fromkeys(ROLES, 0.0)
    per_pid = {}
    for (pid, _), (role, _) in sample.items():
        st = _status_kib(pid, ("VmRSS", "VmHWM"))
        rss += st.get("VmRSS", 0)
        hwm += st.get("VmHWM", 0)
        by_role[role] += st.get("VmRSS", 0) / 1024
        per_pid[pid] = st.get("VmRSS", 0) / 1024
        p = _pss_kib(pid)
        if p is None and "VmRSS" in st:  # alive but unreadable: no honest sum
            pss = None
        elif pss is not None:
            pss += p or 0  # gone or a zombie: nothing resident
    seen = bool(sample)
    return {
        "rss_mb": rss / 1024 if seen else None,
        "hwm_mb": hwm / 1024 if seen else None,
        "pss_mb": pss / 1024 if seen and pss is not None else None,
        "by_role_rss_mb": {k: round(v, 1) for k, v in by_role.items()},
        "per_pid_rss_mb": per_pid,
    }


def pid_cpu_seconds(pid: int) -> float:
    """utime + stime of one process (all its threads), in seconds; 0 if it is gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / CLK_TCK
    except (OSError, IndexError, ValueError):
        return 0.0


def _tree_pids(pid: int) -> list[int]:
    procs = _scan_proc()
    tree, frontier = [pid], [pid]
    while frontier:
        parent = frontier.pop()
        children = [p for p, (ppid, _, _) in procs.items() if ppid == parent]
        tree += children
        frontier += children
    return tree


def proc_cpu_seconds(pid: int) -> float:
    """utime + stime of pid and its descendants now, in seconds (bench_attack's measure)."""
    return sum(pid_cpu_seconds(p) for p in _tree_pids(pid))


def proc_mem_mb(pid: int) -> float | None:
    """VmRSS of pid and its descendants, MB (None: the process is gone)."""
    kib = [_status_kib(p, ("VmRSS",)).get("VmRSS") for p in _tree_pids(pid)]
    kib = [k for k in kib if k is not None]
    return sum(kib) / 1024 if kib else None


def self_cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def machine_cpu_times() -> tuple[int, int]:
    """(idle + iowait, total) jiffies of all CPUs, from the first line of /proc/stat."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:9]]  # user nice system idle iowait irq softirq steal
    return v[3] + v[4], sum(v)


def idle_pct(t0: tuple[int, int], t1: tuple[int, int]) -> float | None:
    total = t1[1] - t0[1]
    return 100 * (t1[0] - t0[0]) / total if total > 0 else None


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
# The server process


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

    def stop(self, tree_keys: list[tuple[int, int]] = ()) -> tuple[int | None, list[str]]:
        """Stop the process group we started (start_new_session=True), by its id; then any process of
        the server's tree (last sample) that outlived it (e.g. one that left the group), by its pid
        and only if its start time still matches. Returns (exit code, leftovers killed)."""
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
        leftovers = []
        deadline = time.monotonic() + 3.0
        for pid, start in tree_keys:
            if pid == self.pid:
                continue
            while True:
                info = _scan_one(pid)
                if info is None or info[2] != start or info[3] == b"Z":
                    break
                if time.monotonic() > deadline:  # give it the group's signals' grace, then kill it by pid
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(pid, signal.SIGKILL)
                    leftovers.append(f"{pid} {shlex.join(proc_argv(pid))[:100]}")
                    break
                time.sleep(0.1)
        return self.proc.returncode, leftovers


def _scan_one(pid: int) -> tuple[int, int, int, bytes] | None:
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        return int(fields[1]), int(fields[11]) + int(fields[12]), int(fields[19]), fields[0]
    except (OSError, IndexError, ValueError):
        return None


# ----------------------------------------------------------------------------------------------------
# The load clients: in this process (--client-procs 1) or split across K worker processes of this script


class LocalClients:
    """Clients in this process's event loop. Also what each --client-procs worker runs."""

    def __init__(self, uri: str) -> None:
        self.uri = uri
        self.clients: list[Client] = []
        self.tasks: list[asyncio.Task] = []
        self.stop = asyncio.Event()
        self.snaps0: list = []
        self.t0 = 0.0

    def pids(self) -> list[int]:
        return [os.getpid()]

    async def add(self, idxs: list[int]) -> None:
        for i in idxs:
            c = Client(i)
            self.clients.append(c)
            self.tasks.append(asyncio.create_task(c.run(self.uri, self.stop)))

    async def status(self) -> dict:
        cs = self.clients
        return {
            "receiving": sum(c.first_pose is not None for c in cs),
            "done": sum(c.first_pose is not None or c.error is not None for c in cs),
            "frames": sum(c.legs or c.plat for c in cs),
            "errors": [c.error for c in cs if c.error][:3],
        }

    async def start_window(self) -> None:
        self.snaps0 = [c.snapshot() for c in self.clients]
        for c in self.clients:
            c.max_gap = 0.0
            c.last_pose = time.perf_counter()
            c.latencies = []
            c.recording = True
        self.t0 = time.perf_counter()

    async def end_window(self) -> list[dict]:
        wall = time.perf_counter() - self.t0
        snaps1 = [c.snapshot() for c in self.clients]
        for c in self.clients:
            c.recording = False
        return [client_record(c, s0, s1, wall) for c, s0, s1 in zip(self.clients, self.snaps0, snaps1, strict=True)]

    async def close(self) -> None:
        self.stop.set()
        for c in self.clients:
            if c.ws is not None:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(c.ws.close(), 2.0)
        for t in self.tasks:
            t.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)


class RemoteClients:
    """The same interface over K worker processes (`bench_serve.py --_client-worker URI`), one JSON line
    per request on the worker's stdin and one per reply on its stdout. Client i lives in worker i % K."""

    def __init__(self, k: int, uri: str) -> None:
        self.k = k
        self.uri = uri
        self.procs: list[asyncio.subprocess.Process] = []

    def pids(self) -> list[int]:
        return [p.pid for p in self.procs]

    async def open(self) -> None:
        for _ in range(self.k):
            self.procs.append(
                await asyncio.create_subprocess_exec(
                    sys.executable, str(Path(__file__).resolve()), "--_client-worker", self.uri,
                    stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE, limit=1 << 28,
                )
            )  # fmt: skip
        await self._all({"cmd": "ping"})  # imports done, ready

    async def _ask(self, j: int, msg: dict) -> dict:
        p = self.procs[j]
        if p.returncode is None:
            with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                p.stdin.write(json.dumps(msg).encode() + b"\n")
                await p.stdin.drain()
            line = await p.stdout.readline()
            if line:
                return json.loads(line)
        raise RuntimeError(f"load-client process {j} (pid {p.pid}) exited (code {p.returncode}) on {msg['cmd']}")

    async def _all(self, msg: dict) -> list[dict]:
        return await asyncio.gather(*(self._ask(j, msg) for j in range(len(self.procs))))

    async def add(self, idxs: list[int]) -> None:
        parts = [[i for i in idxs if i % self.k == j] for j in range(self.k)]
        await asyncio.gather(*(self._ask(j, {"cmd": "add", "idx": part}) for j, part in enumerate(parts) if part))

    async def status(self) -> dict:
        rs = await self._all({"cmd": "status"})
        out = {k: sum(r[k] for r in rs) for k in ("receiving", "done", "frames")}
        out["errors"] = [e for r in rs for e in r["errors"]][:3]
        return out

    async def start_window(self) -> None:
        await self._all({"cmd": "start"})

    async def end_window(self) -> list[dict]:
        records = [rec for r in await self._all({"cmd": "end"}) for rec in r["records"]]
        for rec in records:
            rec["latencies"] = np.frombuffer(base64.b64decode(rec.pop("latencies_f32")), np.float32).tolist()
        return sorted(records, key=lambda rec: rec["idx"])

    async def close(self) -> None:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self._all({"cmd": "quit"}), 15.0)
        for p in self.procs:
            if p.returncode is None:
                with contextlib.suppress(ProcessLookupError):
                    p.kill()  # by its pid: a worker we started
            with contextlib.suppress(Exception):
                await asyncio.wait_for(p.wait(), 5.0)


async def client_worker(uri: str) -> None:
    """--_client-worker: serve RemoteClients' requests (stdin) with a LocalClients (replies on stdout)."""
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader(limit=1 << 24)
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    group = LocalClients(uri)
    out = sys.stdout.buffer
    while line := await reader.readline():
        msg = json.loads(line)
        cmd, reply = msg["cmd"], {"ok": True}
        if cmd == "add":
            await group.add(msg["idx"])
        elif cmd == "status":
            reply = await group.status()
        elif cmd == "start":
            await group.start_window()
        elif cmd == "end":
            records = await group.end_window()
            for rec in records:
                rec["latencies_f32"] = base64.b64encode(np.asarray(rec.pop("latencies"), np.float32)).decode()
            reply = {"records": records}
        elif cmd == "quit":
            await group.close()
        out.write(json.dumps(reply).encode() + b"\n")
        out.flush()
        if cmd == "quit":
            return
    await group.close()  # the coordinator went away


def client_record(c: Client, s0: tuple, s1: tuple, wall: float) -> dict:
    """One client's counts over the window (JSON-serialisable, so a worker process can send it)."""
    return {
        "idx": c.idx,
        "wall": wall,
        "legs": s1[0] - s0[0],
        "plat": s1[1] - s0[1],
        "use_legs": c.legs > 0,
        "any_plat": c.plat > 0,
        "ws_frames": s1[2] - s0[2],
        "msgs": s1[3] - s0[3],
        "nbytes": s1[4] - s0[4],
        "types": {ty: k - s0[5].get(ty, 0) for ty, k in s1[5].items()},
        "kind_msgs": {k: s1[6][k] - s0[6][k] for k in KINDS},
        "kind_bytes": {k: s1[7][k] - s0[7][k] for k in KINDS},
        "gui_keys": {key: k - s0[8].get(key, 0) for key, k in s1[8].items()},
        "max_gap": c.max_gap,
        "latencies": c.latencies,
        "error": c.error,
        "connected": c.connected,
        "instances": c.instances,
        "legs_changes": int(c.legs_changes),
        "legs_samples": c.legs_samples,
        "plat_changes": int(c.plat_changes),
        "plat_samples": c.plat_samples,
    }


# ----------------------------------------------------------------------------------------------------
# One phase: fresh server, N clients, one measurement window


def cpu_role_pct(by_role: dict[str, float], dt: float) -> dict[str, float]:
    return {k: r(100 * v / dt) for k, v in by_role.items()} if dt > 0 else dict.fromkeys(by_role, 0.0)


async def run_phase(n: int, duration: float, args: argparse.Namespace, workdir: Path, label: str) -> dict:
    port = args.port or free_port()
    stats_path = workdir / f"stats_{label}.json"
    with contextlib.suppress(FileNotFoundError):
        stats_path.unlink()
    template = standin_cmd(args.standin_flush) if args.standin else args.server_cmd
    if args.workers is not None:
        template += f" --workers {args.workers}"
    cmd = shlex.split(template.format(port=port, stats=str(stats_path), python=sys.executable))
    log(f"[{label}] starting server: {shlex.join(cmd)}")
    server = ServerProc(cmd, workdir / f"server_{label}.log")
    tree = ServerTree(server.pid)
    res: dict = {"label": label, "clients": n, "server_cmd": shlex.join(cmd), "server_log": str(server.log_path)}
    group: LocalClients | RemoteClients | None = None
    last_keys: list[tuple[int, int]] = []
    try:
        actual_port = await server.wait_url(args.start_timeout)
        if actual_port != port:
            log(f"[{label}] WARNING: asked for port {port}, server reports {actual_port}; using {actual_port}")
        res["port"] = actual_port
        uri = f"ws://127.0.0.1:{actual_port}"
        if args.client_procs > 1:
            group = RemoteClients(args.client_procs, uri)
            await group.open()
        else:
            group = LocalClients(uri)
        res["client_procs"] = args.client_procs

        # Idle server (no clients): RSS and CPU, of the whole tree.
        await asyncio.sleep(1.0)
        idle = TreeCpu(tree)
        await asyncio.sleep(args.idle)
        dt, idle_roles = idle.step()
        res["server_idle_cpu_pct"] = 100 * sum(idle_roles.values()) / dt
        res["server_idle_cpu_by_role"] = cpu_role_pct(idle_roles, dt)
        mem0 = tree_mem(idle.prev)
        res["server_rss_start_mb"] = mem0["rss_mb"]
        res["server_procs_start"] = {role: sum(v[0] == role for v in idle.prev.values()) for role in ROLES}

        # Gradual connect.
        t_ramp = time.perf_counter()
        for b in range(0, n, args.ramp_batch):
            await group.add(list(range(b, min(n, b + args.ramp_batch))))
            if b + args.ramp_batch < n:
                await asyncio.sleep(args.ramp_interval)
        deadline = time.monotonic() + args.connect_timeout
        while time.monotonic() < deadline:
            status = await group.status()
            if status["done"] >= n:
                break
            if server.proc.poll() is not None:
                raise RuntimeError(f"server exited during ramp-up:\n{server.tail()}")
            await asyncio.sleep(0.05 if args.client_procs == 1 else 0.2)
        status = await group.status()
        receiving = status["receiving"]
        res["ramp_s"] = time.perf_counter() - t_ramp
        res["clients_receiving_before_window"] = receiving
        if receiving < n:
            log(f"[{label}] WARNING: only {receiving}/{n} clients receive pose frames; errors: {status['errors']}")
        log(f"[{label}] {receiving}/{n} clients receiving after {res['ramp_s']:.1f} s; settling {args.settle:.0f} s")
        await asyncio.sleep(args.settle)

        # Measurement window.
        client_pids = group.pids()
        bench_pids = sorted({os.getpid(), *client_pids})  # the coordinator and the client processes
        st0 = read_stats(stats_path)
        await group.start_window()
        cpu = TreeCpu(tree)
        w0, m0 = cpu.t_prev, machine_cpu_times()
        cc0 = {p: pid_cpu_seconds(p) for p in bench_pids}
        per_second = []
        prev = (w0, dict(cc0), m0, (await group.status())["frames"])
        log(f"[{label}] measuring {duration:.0f} s ...")
        while True:
            now = time.perf_counter()
            end = w0 + duration
            if now >= end:
                break
            await asyncio.sleep(min(1.0, end - now))
            dt, roles = cpu.step()
            t, m = cpu.t_prev, machine_cpu_times()
            cc = {p: pid_cpu_seconds(p) for p in bench_pids}
            frames = (await group.status())["frames"]
            per_second.append(
                {
                    "t": r(t - w0, 2),
                    "server_cpu_pct": r(100 * sum(roles.values()) / dt),
                    "server_cpu_by_role": cpu_role_pct(roles, dt),
                    "client_cpu_pct": r(100 * sum(cc[p] - prev[1][p] for p in bench_pids) / (t - prev[0])),
                    "machine_idle_pct": r(idle_pct(prev[2], m)),
                    "pose_fps_per_client": r((frames - prev[3]) / (t - prev[0]) / max(n, 1)),
                }
            )
            prev = (t, cc, m, frames)
            if server.proc.poll() is not None:
                raise RuntimeError(f"server exited during the measurement:\n{server.tail()}")
        cpu.step()
        w1, m1 = cpu.t_prev, machine_cpu_times()
        cc1 = {p: pid_cpu_seconds(p) for p in bench_pids}
        records = await group.end_window()
        st1 = read_stats(stats_path)
        last_keys = list(cpu.prev)
        mem1 = tree_mem(cpu.prev)
        res["server_rss_end_mb"] = mem1["rss_mb"]
        res["server_rss_peak_mb"] = mem1["hwm_mb"]
        res["server_pss_end_mb"] = mem1["pss_mb"]
        res["server_rss_by_role_end_mb"] = mem1["by_role_rss_mb"]
        res["server_procs_end"] = {role: sum(v[0] == role for v in cpu.prev.values()) for role in ROLES}
        wall = w1 - w0
        res["duration_s"] = wall
        res.update(summarise_records(records))
        by_role = cpu.total_by_role()
        res["server_cpu_pct"] = 100 * sum(by_role.values()) / wall
        res["server_cpu_pct_machine"] = res["server_cpu_pct"] / NCPU
        res["server_cpu_by_role"] = cpu_role_pct(by_role, wall)
        res["server_procs"] = [
            {
                "pid": key[0],
                "role": role,
                "cpu_pct": r(100 * s / wall),
                "rss_end_mb": r(mem1["per_pid_rss_mb"].get(key[0])),
                "cmd": tree.known.get(key, ("", ""))[1],
            }
            for key, role, s in cpu.per_process()
        ]
        client_s = {p: cc1[p] - cc0[p] for p in bench_pids}
        res["client_cpu_pct"] = 100 * sum(client_s.values()) / wall
        res["client_cpu_pct_machine"] = res["client_cpu_pct"] / NCPU
        res["client_cpu_pct_by_proc"] = {
            ("coordinator+clients" if p == os.getpid() and args.client_procs == 1 else
             "coordinator" if p == os.getpid() else f"clients-{client_pids.index(p)}"): r(100 * s / wall)
            for p, s in client_s.items()
        }  # fmt: skip
        res["client_cpu_pct_busiest_proc"] = r(max(100 * client_s[p] / wall for p in client_pids))
        res["machine_idle_pct"] = idle_pct(m0, m1)
        res["per_second"] = per_second
        res["stats_end"] = st1
        if st0 and st1 and "ticks" in st0 and "ticks" in st1:
            res["server_ticks_in_window"] = st1["ticks"] - st0["ticks"]
            res["server_tick_rate_hz_from_ticks"] = (st1["ticks"] - st0["ticks"]) / wall  # +-1 s stats refresh
        if st1 is None:
            log(f"[{label}] WARNING: no readable stats file {stats_path}")
        if res["client_cpu_pct_busiest_proc"] > 85:
            log(
                f"[{label}] WARNING: a load-client process used {res['client_cpu_pct_busiest_proc']:.0f} % of a"
                " core: the clients may be the bottleneck (try more --client-procs)"
            )
    finally:
        if group is not None:
            await group.close()
        if server.proc.poll() is None:
            last_keys = list(tree.sample()) or last_keys
        res["server_exit_code"], leftovers = server.stop(last_keys)
        if leftovers:
            res["server_leftovers_killed"] = leftovers
            log(f"[{label}] WARNING: killed server processes that outlived the serve process: {leftovers}")
    return res


def summarise_records(records: list[dict]) -> dict:
    fps, basis, bps, mps, wps, gaps, lats = [], [], [], [], [], [], []
    type_rates: dict[str, list[float]] = {}
    kind_mps: dict[str, list[float]] = {k: [] for k in KINDS}
    kind_bps: dict[str, list[float]] = {k: [] for k in KINDS}
    key_rates: dict[str, list[float]] = {}
    for c in records:
        wall = c["wall"]
        for k in KINDS:
            kind_mps[k].append(c["kind_msgs"][k] / wall)
            kind_bps[k].append(c["kind_bytes"][k] / wall)
        for key, count in c["gui_keys"].items():
            key_rates.setdefault(key, []).append(count / wall)
        use_legs = c["use_legs"]
        basis.append("legs" if use_legs else ("platform" if c["any_plat"] else "none"))
        fps.append((c["legs"] if use_legs else c["plat"]) / wall)
        wps.append(c["ws_frames"] / wall)
        mps.append(c["msgs"] / wall)
        bps.append(c["nbytes"] / wall)
        gaps.append(1000 * c["max_gap"])
        lats.extend(c["latencies"])
        for ty, k in c["types"].items():
            type_rates.setdefault(ty, []).append(k / wall)
    lat_ms = np.asarray(lats) * 1000
    n_basis = {b: basis.count(b) for b in sorted(set(basis))}
    n = len(records)
    return {
        "pose_basis": n_basis,
        "clients_connected_end": sum(c["connected"] for c in records),
        "client_errors": [c["error"] for c in records if c["error"]][:5],
        "fps": summary(fps),
        "fps_per_client": [round(f, 2) for f in fps],
        "clients_ge_goal": sum(f >= GOAL_FPS for f in fps),
        "max_gap_ms": summary(gaps),
        "wire_latency_ms": {"p50": pct(lat_ms, 50), "p99": pct(lat_ms, 99), "max": pct(lat_ms, 100)},
        "bytes_per_s_per_client": summary(bps),
        "msgs_per_s_per_client": summary(mps),
        "ws_frames_per_s_per_client": summary(wps),
        "msg_types_per_s_median": {
            ty: round(float(np.median(v + [0.0] * (n - len(v)))), 2) for ty, v in sorted(type_rates.items())
        },
        "by_kind_per_client_median": {
            k: {
                "msgs_per_s": round(float(np.median(kind_mps[k])), 2),
                "kib_per_s": round(float(np.median(kind_bps[k])) / 1024, 2),
            }
            for k in KINDS
        },
        "gui_updates_per_s_median": {
            key: round(float(np.median(v + [0.0] * (n - len(v)))), 2) for key, v in sorted(key_rates.items())
        },
        "legs_instances": sorted({c["instances"] for c in records if c["instances"] is not None}),
        "moving": {
            "legs_changed_samples": sum(c["legs_changes"] for c in records),
            "legs_samples": sum(c["legs_samples"] for c in records),
            "platform_changed_samples": sum(c["plat_changes"] for c in records),
            "platform_samples": sum(c["plat_samples"] for c in records),
            "clients_legs_always_moving": sum(
                c["legs_samples"] > 0 and c["legs_changes"] == c["legs_samples"] for c in records
            ),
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
        f"  server CPU (whole process tree) {p['server_cpu_pct']:.1f} % of one core"
        f" = {p['server_cpu_pct_machine']:.1f} % of the {NCPU}-core machine"
        f" (idle before clients {p['server_idle_cpu_pct']:.1f} %);"
        f" per-second range {fmt(min(cpu_s, default=None))}-{fmt(max(cpu_s, default=None))} %"
    )
    br = p["server_cpu_by_role"]
    webs = [q for q in p["server_procs"] if q["role"] == "web"]
    print(
        "  server CPU by role (% of one core): "
        + ", ".join(f"{k} {br[k]:.1f}" for k in ROLES)
        + (f"; per web worker {[q['cpu_pct'] for q in webs]}" if len(webs) > 1 else "")
        + f"; processes {len(p['server_procs'])}"
        + f" ({', '.join(f'{k} {v}' for k, v in p['server_procs_end'].items() if v)})"
    )
    rr = p["server_rss_by_role_end_mb"]
    print(
        f"  server RSS (sum over the tree) {fmt(p['server_rss_start_mb'])} MB before clients"
        f" -> {fmt(p['server_rss_end_mb'])} MB at end (peak {fmt(p['server_rss_peak_mb'])} MB,"
        f" PSS {fmt(p['server_pss_end_mb'])} MB); at end by role "
        + ", ".join(f"{k} {v:.0f}" for k, v in rr.items() if v)
    )
    print(
        f"  load clients CPU ({p['client_procs']} client process{'es' if p['client_procs'] > 1 else ''})"
        f" {p['client_cpu_pct']:.1f} % of one core = {p['client_cpu_pct_machine']:.1f} % of the machine"
        f" {p['client_cpu_pct_by_proc']};  machine idle {fmt(p['machine_idle_pct'])} % over the window"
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
    if args.curve:
        for i, n in enumerate(args.curve):
            if i:
                await asyncio.sleep(1.0)  # let the previous server's processes go
            phases.append(await run_phase(n, args.duration, args, workdir, f"curve-{n}"))
    else:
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
    result = {
        "config": {
            "clients": args.clients,
            "curve": args.curve,
            "duration_s": args.duration,
            "standin": args.standin,
            "server_cmd_template": standin_cmd(args.standin_flush) if args.standin else args.server_cmd,
            "workers": args.workers,
            "client_procs": args.client_procs,
            "ramp": f"{args.ramp_batch} per {args.ramp_interval} s",
            "settle_s": args.settle,
            "cpus": NCPU,
            "python": sys.version.split()[0],
            "workdir": str(workdir),
        },
        "phases": phases,
        "goal": goal_check(main_phase),
    }
    if args.curve:
        result["curve"] = [curve_row(p) for p in phases if p["label"].startswith("curve-")]
        result["goal_by_phase"] = {p["label"]: goal_check(p) for p in phases}
    return result


def curve_row(p: dict) -> dict:
    lat = (p.get("stats_end") or {}).get("tick_lateness_ms") or {}
    br = p["server_cpu_by_role"]
    return {
        "tabs": p["clients"],
        "fps_min": r(p["fps"]["min"]),
        "fps_median": r(p["fps"]["median"]),
        "clients_ge_57": p["clients_ge_goal"],
        "tick_lateness_p50_ms": r(lat.get("p50"), 2),
        "tick_lateness_p99_ms": r(lat.get("p99"), 2),
        "server_cpu_pct": r(p["server_cpu_pct"]),
        "core_cpu_pct": br["core"],
        "web_cpu_pct": br["web"],
        "supervisor_cpu_pct": br["supervisor"],
        "jobs_cpu_pct": br["jobs"],
        "web_workers": p["server_procs_end"]["web"],
        "client_cpu_pct": r(p["client_cpu_pct"]),
        "client_cpu_pct_busiest_proc": p["client_cpu_pct_busiest_proc"],
        "machine_idle_pct": r(p["machine_idle_pct"]),
        "msgs_per_s_per_tab": r(p["msgs_per_s_per_client"]["median"]),
        "kib_per_s_per_tab": r(
            None if p["bytes_per_s_per_client"]["median"] is None else p["bytes_per_s_per_client"]["median"] / 1024
        ),
        "server_rss_end_mb": r(p["server_rss_end_mb"], 0),
    }


def print_curve(rows: list[dict]) -> None:
    """The curve as a Markdown table (CPU in % of one core; web = the web workers summed)."""
    cols = (
        "tabs", "pose frames/s min / median", "clients >= 57", "tick lateness p50 / p99 ms", "server CPU total",
        "core", "web", "supervisor", "jobs", "load clients CPU", "machine idle %", "msgs/s per tab",
        "KiB/s per tab", "server RSS MB",
    )  # fmt: skip
    print("| " + " | ".join(cols) + " |")
    print("|" + "---:|" * len(cols))
    for w in rows:
        web = fmt(w["web_cpu_pct"]) + (f" ({w['web_workers']} workers)" if w["web_workers"] else "")
        cells = (
            w["tabs"], f"{fmt(w['fps_min'])} / {fmt(w['fps_median'])}", f"{w['clients_ge_57']}/{w['tabs']}",
            f"{fmt(w['tick_lateness_p50_ms'], 2)} / {fmt(w['tick_lateness_p99_ms'], 2)}",
            fmt(w["server_cpu_pct"]), fmt(w["core_cpu_pct"]), web, fmt(w["supervisor_cpu_pct"]),
            fmt(w["jobs_cpu_pct"]), fmt(w["client_cpu_pct"]), fmt(w["machine_idle_pct"]),
            fmt(w["msgs_per_s_per_tab"]), fmt(w["kib_per_s_per_tab"]), fmt(w["server_rss_end_mb"], 0),
        )  # fmt: skip
        print("| " + " | ".join(str(c) for c in cells) + " |")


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
    ap.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="pass `--workers N` to the server (N web worker processes + a core process; 0 = one process);"
        " not passed at all when not given",
    )
    ap.add_argument(
        "--client-procs",
        type=int,
        default=1,
        metavar="K",
        help="split the load clients across K processes of this script (default 1: all in this process)",
    )
    ap.add_argument(
        "--curve",
        type=lambda s: [int(x) for x in s.split(",") if x.strip()],
        default=None,
        metavar="N1,N2,...",
        help="one fresh server phase per client count (no baseline), then a Markdown table",
    )
    ap.add_argument("--_standin-serve", dest="standin_serve", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--_standin-flush", dest="standin_flush_serve", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--stats-file", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--host", default="127.0.0.1", help=argparse.SUPPRESS)
    ap.add_argument("--_client-worker", dest="client_worker", metavar="URI", help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.standin_serve:
        standin_serve(args.host, args.port or 8080, args.stats_file, args.standin_flush_serve)
        return
    if args.client_worker:
        asyncio.run(client_worker(args.client_worker))
        return
    if args.client_procs < 1:
        ap.error("--client-procs must be >= 1")
    if args.workers is not None and args.standin:
        ap.error("--workers is for `nvmp serve`; the stand-in has no workers")
    if args.curve is not None and (not args.curve or min(args.curve) < 1):
        ap.error("--curve needs client counts >= 1, e.g. 10,30,60")

    try:
        result = asyncio.run(amain(args))
    except RuntimeError as e:  # server failed to start / died; the message carries its log tail
        log(f"bench_serve: FAILED: {e}")
        sys.exit(2)
    if args.json:
        print(json.dumps(result, indent=2, default=float))
        if args.curve:
            with contextlib.redirect_stdout(sys.stderr):
                print_curve(result["curve"])
        return
    cfg = result["config"]
    workers = "" if cfg["workers"] is None else f" --workers {cfg['workers']}"
    print(
        f"NVMP serve benchmark: {'stand-in' if cfg['standin'] else 'nvmp serve --demo' + workers}, {NCPU} CPUs,"
        f" {cfg['client_procs']} load-client process{'es' if cfg['client_procs'] > 1 else ''},"
        f" ramp {cfg['ramp']}, settle {cfg['settle_s']:.0f} s, workdir {cfg['workdir']}"
    )
    for p in result["phases"]:
        print_phase(p)
    if args.curve:
        print()
        print_curve(result["curve"])
        print()
        for label, g in result["goal_by_phase"].items():
            print(f"goal ({label}): " + ", ".join(f"{k} {'PASS' if v else 'FAIL'}" for k, v in g.items()))
        return
    g = result["goal"]
    print(
        "goal (main phase): "
        + ", ".join(f"{k} {'PASS' if v else 'FAIL'}" for k, v in g.items())
        + f"  => {'PASS' if all(g.values()) else 'FAIL'}"
    )


if __name__ == "__main__":
    main()
