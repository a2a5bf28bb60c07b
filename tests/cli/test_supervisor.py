"""`nvmp serve --workers N` (nvmp/cli/supervisor.py) as a user runs it: one real-time core and N
web workers on one port (SO_REUSEPORT), real processes, raw websocket tabs.

Which worker a tab landed on is read from the kernel: the worker process holding (in
/proc/<pid>/fd) the server side of the tab's TCP connection (in /proc/net/tcp, the socket whose
remote port is the tab's local port). Every process a test starts carries a marker in its
environment (children inherit it), so "no process left" is checked, and cleaned up, by that
marker: orphans re-parented away from the supervisor are found too, and other tests running on
the machine at the same time are never touched.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
import uuid
from pathlib import Path

import pytest
from conftest import NVMP, RawTab, free_port, wait_for

from nvmp import default_platform
from nvmp.formats.ride import read_ride

START_S = 60.0  # the serve process to print its URL (three cold processes on a loaded 2-core machine)
MARK = "NVMP_TEST_SUPERVISOR"  # the environment variable every process a test starts carries
RATE_HZ = 60.0


# ---- processes, from /proc -----------------------------------------------------------------------
def _stat(pid: int) -> tuple[str, int] | None:
    """(state, ppid) of a process, or None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()
    return fields[0], int(fields[1])


def alive(pid: int) -> bool:
    stat = _stat(pid)
    return stat is not None and stat[0] not in ("Z", "X")


def children(pid: int) -> list[int]:
    """The live children of `pid` (as `ps --ppid` lists them)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            stat = _stat(int(entry))
            if stat is not None and stat[1] == pid and stat[0] not in ("Z", "X"):
                out.append(int(entry))
    return sorted(out)


def argv(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")[:-1]
    except OSError:
        return []


def marked(marker: str) -> list[int]:
    """Live processes whose environment carries `marker` (everything one test started)."""
    needle = f"{MARK}={marker}".encode()
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            env = Path(f"/proc/{entry}/environ").read_bytes()
        except OSError:
            continue
        if needle in env.split(b"\0") and alive(int(entry)):
            out.append(int(entry))
    return sorted(out)


def option(args: list[str], flag: str) -> str | None:
    return args[args.index(flag) + 1] if flag in args and args.index(flag) + 1 < len(args) else None


# ---- sockets, from /proc -------------------------------------------------------------------------
def _tcp_rows() -> list[tuple[int, int, str, int]]:
    """(local port, remote port, state, inode) of every TCP socket of this machine."""
    rows = []
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        with contextlib.suppress(OSError):
            for line in Path(name).read_text().splitlines()[1:]:
                f = line.split()
                rows.append((int(f[1].rsplit(":", 1)[1], 16), int(f[2].rsplit(":", 1)[1], 16), f[3], int(f[9])))
    return rows


def socket_inodes(pid: int) -> set[int]:
    out = set()
    with contextlib.suppress(OSError):
        for fd in os.listdir(f"/proc/{pid}/fd"):
            with contextlib.suppress(OSError):
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
                if link.startswith("socket:["):
                    out.add(int(link[8:-1]))
    return out


ESTABLISHED, LISTEN = "01", "0A"


def listens(pid: int, port: int) -> bool:
    """`pid` holds a socket listening on `port`."""
    inodes = socket_inodes(pid)
    return any(lp == port and st == LISTEN and ino in inodes for lp, _, st, ino in _tcp_rows())


def worker_of(tab: RawTab, port: int, workers: list[int]) -> int | None:
    """The worker pid holding the server side of `tab`'s connection."""
    mine = tab.ws.local_address[1]
    conns = {ino for lp, rp, st, ino in _tcp_rows() if lp == port and rp == mine and st == ESTABLISHED}
    return next((pid for pid in workers if socket_inodes(pid) & conns), None)


def established(pid: int, port: int) -> int:
    """How many established connections to `port` the process `pid` holds (its tabs)."""
    inodes = socket_inodes(pid)
    return sum(1 for lp, _, st, ino in _tcp_rows() if lp == port and st == ESTABLISHED and ino in inodes)


# ---- the server ----------------------------------------------------------------------------------
class Serve:
    """`nvmp serve --workers 2 --demo --no-joystick --port P --stats-file F *extra` (the console
    script, in its own session, stdout and stderr read in threads), ready once it printed its URL."""

    def __init__(self, tmp_path: Path, *extra: str, port: int | None = None, wait: bool = True) -> None:
        self.port = free_port() if port is None else port
        self.marker = uuid.uuid4().hex
        # Its own TMPDIR, so its link directory (tempfile.mkdtemp) is found and checked; short,
        # as an ipc:// path must fit a unix socket address (107 bytes).
        self.tmp = Path(tempfile.mkdtemp(prefix="nvs-"))
        self.stats_file = tmp_path / "core-stats.json"
        self.cmd = [
            str(NVMP), "serve", "--workers", "2", "--demo", "--no-joystick", "--port", str(self.port),
            "--stats-file", str(self.stats_file), *extra,
        ]  # fmt: skip
        env = {**os.environ, "PYTHONUNBUFFERED": "1", MARK: self.marker, "TMPDIR": str(self.tmp)}
        self.popen = subprocess.Popen(
            self.cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path,
            start_new_session=True,
        )  # fmt: skip
        self.out: list[str] = []
        self.err: list[str] = []
        self._readers = [
            threading.Thread(target=self._read, args=(self.popen.stdout, self.out), daemon=True),
            threading.Thread(target=self._read, args=(self.popen.stderr, self.err), daemon=True),
        ]
        for reader in self._readers:
            reader.start()
        if wait:
            self.url_line = self.wait_out(f"NVMP: open http://127.0.0.1:{self.port} ", "the URL")

    @staticmethod
    def _read(stream, lines: list[str]) -> None:
        for line in stream:
            lines.append(line.rstrip("\n"))

    def output(self) -> str:
        return "stdout:\n" + "\n".join(self.out[-60:]) + "\nstderr:\n" + "\n".join(self.err[-60:])

    def wait_out(self, text: str, what: str, timeout: float = START_S) -> str:
        def found() -> str | None:
            line = next((x for x in list(self.out) if text in x), None)
            if line is None and self.popen.poll() is not None:
                raise AssertionError(f"nvmp serve exited ({self.popen.returncode}) before {what}:\n{self.output()}")
            return line

        try:
            return wait_for(found, timeout, what)
        except AssertionError as exc:
            raise AssertionError(f"{exc}\n{self.output()}") from None

    def roles(self) -> tuple[list[int], dict[int, int]]:
        """(core pids, {worker index: pid}) among the serve process's children, from their argv."""
        cores, webs = [], {}
        for pid in children(self.popen.pid):
            args = argv(pid)
            sub = args[args.index("nvmp.cli") + 1] if "nvmp.cli" in args else None
            if sub == "core":
                cores.append(pid)
            elif sub == "web":
                webs[int(option(args, "--worker-index"))] = pid
        return cores, webs

    def workers(self) -> dict[int, int]:
        """{worker index: pid} once both web workers are there."""
        return wait_for(lambda: (w := self.roles()[1]) and len(w) == 2 and w, 20, "two web workers")

    def stats(self) -> dict:
        try:
            return json.loads(self.stats_file.read_text())
        except (OSError, ValueError):
            return {}

    def wait_exit(self, timeout: float) -> tuple[int, float]:
        """(exit status, seconds taken); AssertionError if it is still running after `timeout`."""
        start = time.monotonic()
        try:
            status = self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"nvmp serve still running {timeout} s on:\n{self.output()}") from None
        for reader in self._readers:
            reader.join(timeout=5)
        return status, time.monotonic() - start

    def kill_all(self) -> None:
        """Every process this server started (by the marker, orphans too) and itself, SIGKILLed."""
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.popen.pid, signal.SIGKILL)
        for pid in marked(self.marker):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.popen.wait(timeout=10)
        shutil.rmtree(self.tmp, ignore_errors=True)

    def link_dirs(self) -> list[Path]:
        return sorted(self.tmp.glob("nvmp-link-*"))


@pytest.fixture
def serve(tmp_path):
    """Factory: `serve(*extra, port=None, wait=True)` starts a Serve; all are killed at the end
    (after a failed test too), with their tabs."""
    started: list[Serve] = []

    def start(*extra: str, port: int | None = None, wait: bool = True) -> Serve:
        server = Serve(tmp_path, *extra, port=port, wait=wait)
        started.append(server)
        return server

    yield start
    for server in started:
        server.kill_all()
    for server in started:  # SIGKILLed processes take a moment to be gone
        with contextlib.suppress(AssertionError):
            wait_for(lambda s=server: not marked(s.marker), 10, "the killed processes to be gone")
        assert marked(server.marker) == [], f"processes left: {[argv(p) for p in marked(server.marker)]}"


@pytest.fixture
def tabs():
    """Factory: `tabs(port, n, decode=False)` opens n RawTabs; all are closed at the end."""
    opened: list[RawTab] = []

    def open_tabs(port: int, n: int, decode: bool = False) -> list[RawTab]:
        new = [RawTab(port, decode=decode) for _ in range(n)]
        opened.extend(new)
        return new

    yield open_tabs
    for tab in opened:
        with contextlib.suppress(Exception):
            tab.close()


def is_open(tab: RawTab) -> bool:
    return tab.thread.is_alive()


def assert_streaming(tabs: list[RawTab], what: str, at_least: int = 50, seconds: float = 2.0) -> None:
    """Every tab has its first frame, then gets >= `at_least` more in `seconds` (60 Hz: 120)."""
    wait_for(lambda: all(t.frames > 0 for t in tabs), 30, f"{what}: every tab's first frame")
    before = [t.frames for t in tabs]
    time.sleep(seconds)
    got = [t.frames - b for t, b in zip(tabs, before, strict=True)]
    assert all(n >= at_least for n in got), f"{what}: frames per tab in {seconds} s: {got}"


def spread_tabs(server: Serve, open_tabs, n: int, workers: dict[int, int], limit: int = 14) -> dict[RawTab, int]:
    """n tabs, then more (up to `limit`) until each worker has at least one: SO_REUSEPORT hashes
    each connection's addresses, six tabs all land on one worker 1 time in 32. {tab: worker pid}."""
    pids = list(workers.values())
    where: dict[RawTab, int] = {}
    tabs = open_tabs(server.port, n)
    while True:
        for tab in tabs:
            where[tab] = wait_for(lambda t=tab: worker_of(t, server.port, pids), 20, "the tab's worker")
        if set(where.values()) == set(pids) or len(where) >= limit:
            return where
        tabs = open_tabs(server.port, 1)


def link_dir(server: Serve) -> Path:
    """The supervisor's private link directory, from the core's --link ipc://DIR/link."""
    (core,) = server.roles()[0]
    link = option(argv(core), "--link")
    assert link is not None and link.startswith("ipc://"), argv(core)
    path = Path(link[len("ipc://") :]).parent
    assert server.link_dirs() == [path] and path.stat().st_mode & 0o777 == 0o700, (path, server.link_dirs())
    return path


# ---- the tests -----------------------------------------------------------------------------------
def test_one_core_and_two_workers_serve_six_tabs_on_one_port(serve, tabs):
    server = serve()
    assert server.url_line.startswith(f"NVMP: open http://127.0.0.1:{server.port} in a browser")
    assert "2 web worker(s)" in server.url_line

    # The process tree: the core and two web workers, each `python -m nvmp.cli ...`.
    cores, webs = server.roles()
    assert len(children(server.popen.pid)) == 3, [argv(p) for p in children(server.popen.pid)]
    assert len(cores) == 1 and sorted(webs) == [0, 1], [argv(p) for p in children(server.popen.pid)]
    (core,) = cores
    link = option(argv(core), "--link")
    assert link and link.startswith("ipc://") and "--demo" in argv(core) and "--no-joystick" in argv(core)
    assert option(argv(core), "--stats-file") == str(server.stats_file)
    for index, pid in webs.items():
        args = argv(pid)
        assert args[1:3] == ["-m", "nvmp.cli"] and args[3] == "web", args
        assert option(args, "--core") == link and option(args, "--port") == str(server.port), args
        assert "--reuse-port" in args and option(args, "--worker-index") == str(index), args
        assert listens(pid, server.port), f"worker {index} (pid {pid}) does not listen on {server.port}"

    # Six tabs stream at 60 Hz, spread over both workers.
    where = spread_tabs(server, tabs, 6, webs)
    assert_streaming(list(where), f"{len(where)} tabs")
    per_worker = {i: established(pid, server.port) for i, pid in webs.items()}
    assert all(n >= 1 for n in per_worker.values()), f"tabs per worker: {per_worker}"
    assert sum(per_worker.values()) == len(where), f"tabs per worker: {per_worker}, tabs: {len(where)}"

    # The core runs every tab's session at 60 Hz.
    stats = wait_for(lambda: (s := server.stats()).get("sessions") == len(where) and s, 10, "the core's sessions")
    assert stats["pid"] == core
    assert 55.0 <= stats["rate_hz"] <= 65.0, stats
    assert server.popen.poll() is None


def test_a_killed_worker_is_restarted_and_the_other_workers_tabs_go_on(serve, tabs):
    server = serve()
    webs = server.workers()
    where = spread_tabs(server, tabs, 6, webs)
    assert_streaming(list(where), "before the kill")
    wait_for(lambda: server.stats().get("sessions") == len(where), 10, "the core's sessions before the kill")

    # SIGKILL the worker holding the first tab.
    victim = where[next(iter(where))]
    index = next(i for i, pid in webs.items() if pid == victim)
    on_victim = [t for t, pid in where.items() if pid == victim]
    on_live = [t for t, pid in where.items() if pid != victim]
    assert on_victim and on_live, f"tabs per worker pid: {where.values()}"
    ticks_before, t_kill = server.stats()["ticks"], time.monotonic()
    os.kill(victim, signal.SIGKILL)

    # Its tabs' websockets close; the other worker's tabs keep getting frames.
    wait_for(lambda: not any(is_open(t) for t in on_victim), 10, "the killed worker's tabs to close")
    assert all(is_open(t) for t in on_live)
    assert_streaming(on_live, "the live worker's tabs after the kill")

    # The supervisor starts worker `index` again (a new pid, listening on the same port).
    new = wait_for(lambda: (p := server.roles()[1].get(index)) not in (None, victim) and p, 20, "a new worker")
    assert not alive(victim)
    assert option(argv(new), "--worker-index") == str(index) and "--reuse-port" in argv(new)
    wait_for(lambda: listens(new, server.port), START_S, "the new worker to listen")
    assert re.search(rf"web worker {index} exited \(status -9\): starting it again", "\n".join(server.err)), (
        server.output()
    )

    # New tabs get frames, some of them from the new worker.
    live_pid = next(pid for pid in webs.values() if pid != victim)
    fresh = spread_tabs(server, tabs, 3, {index: new, 1 - index: live_pid})
    assert new in fresh.values(), f"no new tab landed on the new worker: {fresh.values()}"
    assert_streaming([*on_live, *fresh], "the old live tabs and the new tabs")

    # The core kept ticking, and forgot the killed worker's sessions.
    still_open = len(on_live) + len(fresh)
    stats = wait_for(lambda: (s := server.stats()).get("sessions") == still_open and s, 15, "the sessions to drop")
    assert stats["ticks"] - ticks_before >= 0.8 * RATE_HZ * (time.monotonic() - t_kill - 1.0), stats
    assert 55.0 <= stats["rate_hz"] <= 65.0, stats
    assert server.popen.poll() is None


def test_sigterm_completes_a_recording_and_stops_every_process(serve, tabs, tmp_path):
    recordings = tmp_path / "recordings"
    server = serve("--recordings", str(recordings))
    webs = server.workers()
    ipc_dir = link_dir(server)
    (tab,) = tabs(server.port, 1, decode=True)
    wait_for(lambda: tab.frames > 0, 30, "the tab's first frame")
    clicked = time.monotonic()
    tab.set("Start recording", True)
    (path,) = wait_for(lambda: list(recordings.glob("nvmp-*.csv")), 10, "the recording file")
    seen = time.monotonic()
    time.sleep(1.2)
    everything = marked(server.marker)
    assert len(everything) >= 4, [argv(p) for p in everything]  # serve, core, two workers
    sent = time.monotonic()
    server.popen.send_signal(signal.SIGTERM)
    status, seconds = server.wait_exit(15)
    assert status == 0, server.output()
    assert seconds < 15

    # Nothing is left: not the core, not a worker, not anything they started; no link directory.
    wait_for(lambda: not any(alive(p) for p in everything), 5, "every process to be gone")
    assert marked(server.marker) == [], [argv(p) for p in marked(server.marker)]
    assert not ipc_dir.exists()
    err = "\n".join(server.err)
    assert "nvmp: shutting down" in err
    assert "nvmp core: SIGTERM: shutting down" in err and all(f"nvmp web {i}: SIGTERM" in err for i in webs), err

    # The recording is complete. Its frames are the core's ticks between the click and the
    # worker's stop: at least those from the file's creation to the SIGTERM (less 25%: a busy
    # machine's tick loop runs late and resyncs after 0.25 s behind), at most those from the click
    # to the SIGTERM plus 1 s (the supervisor forwards SIGTERM within its 0.5 s poll, the worker
    # stops the recorder at once) plus 5%.
    (line,) = [x for x in server.err if "recording completed" in x]
    frames = int(re.search(rf"recording completed: {re.escape(str(path))} \((\d+) frames\)", line).group(1))
    ride = read_ride(path, default_platform())
    assert ride.dofs.shape == (frames, 6) and ride.rate_hz == RATE_HZ
    low, high = 0.75 * RATE_HZ * (sent - seen), 1.05 * RATE_HZ * (sent - clicked + 1.0)
    assert low <= frames <= high, f"{frames} frames, expected {low:.0f}..{high:.0f}"
    rows = [x for x in path.read_text().splitlines() if not x.startswith("#")][1:]
    assert len(rows) == frames and all(len(r.split(",")) == 7 for r in rows)


def test_a_killed_core_ends_the_server_and_its_workers(serve):
    server = serve()
    (core,) = server.roles()[0]
    webs = server.workers()
    ipc_dir = link_dir(server)
    everything = marked(server.marker)
    os.kill(core, signal.SIGKILL)
    status, _ = server.wait_exit(20)
    assert status == 1, server.output()
    assert "nvmp: the real-time core exited (status -9)" in "\n".join(server.err), server.output()
    wait_for(lambda: not any(alive(p) for p in [*webs.values(), *everything]), 5, "every process to be gone")
    assert marked(server.marker) == [], [argv(p) for p in marked(server.marker)]
    assert not ipc_dir.exists()


def test_a_busy_port_exits_2_with_one_line_and_starts_nothing(serve):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        server = serve(port=port, wait=False)
        spawned: set[int] = set()
        while server.popen.poll() is None:  # whatever it starts, while it runs
            spawned.update(marked(server.marker))
            time.sleep(0.02)
            assert len(spawned) < 10
        status, _ = server.wait_exit(START_S)
    assert status == 2, server.output()
    lines = [x for x in server.err if x.strip()]
    assert len(lines) == 1, server.output()
    assert re.fullmatch(rf"nvmp: cannot listen on 127\.0\.0\.1:{port}: .+", lines[0]), lines
    assert not any("NVMP: open" in x for x in server.out), server.output()
    assert spawned <= {server.popen.pid}, [argv(p) for p in spawned]
    assert marked(server.marker) == []
    assert server.link_dirs() == []  # its link directory removed
