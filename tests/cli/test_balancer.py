"""HAProxy in front of web workers (deploy/haproxy.cfg, docs/deploy.md): one `nvmp core` on tcp,
two `nvmp web` workers, haproxy with the shipped config (its ports and faster checks substituted),
four raw tabs through the front. The tabs spread 2/2 and move; one worker is SIGKILLed: its
tabs are closed, the other's go on, the core keeps ticking and drops the dead worker's sessions
(only those), new tabs land on the live worker, haproxy marks the dead one DOWN.

Which worker a tab landed on is read from haproxy's own log (`option httplog` with `option
logasap`: one line per websocket when its 101 arrives, with the client's port and the server).
Skipped when haproxy is not installed (the README's test command installs it).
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
import sys
import threading
import time
import urllib.request
from pathlib import Path

import msgspec
import pytest
from conftest import ROOT, RawTab, free_port, listening, wait_for

HAPROXY = shutil.which("haproxy") or shutil.which("haproxy", path="/usr/sbin:/sbin")
CONFIG = ROOT / "deploy" / "haproxy.cfg"
CLI = [sys.executable, "-m", "nvmp.cli"]
START_S = 90.0  # a process to be ready (a loaded 2-core machine starts viser slowly)
BACKEND = "nvmp_web"

pytestmark = pytest.mark.skipif(
    HAPROXY is None, reason="haproxy is not installed (apt-get install haproxy; the README's test command does)"
)


# ---- the config ----------------------------------------------------------------------------------
def generated_config(text: str, front: int, workers: list[int], sock: Path) -> str:
    """deploy/haproxy.cfg for this test: its front and workers on loopback ports, logs on stdout,
    the runtime API at `sock`, no chroot/user/daemon (foreground, any user), checks every 200 ms.
    Each substitution must match as often as expected: the test runs the shipped file, not a copy
    of it that drifts."""
    assert len(workers) == 2
    subs = [
        (r"^[ \t]*log /dev/log\b.*$", "    log stdout format raw local0", 1),
        (r"^[ \t]*(chroot|user|group|daemon)\b.*$", "", 4),
        (r"^([ \t]*stats socket )\S+", rf"\g<1>{sock}", 1),
        (r"^([ \t]*bind )\S+$", rf"\g<1>127.0.0.1:{front}", 1),
        (r"\binter \S+ fall \d+ rise \d+", "inter 200ms fall 1 rise 1", 1),
        (r"^([ \t]*server web1 )\S+", rf"\g<1>127.0.0.1:{workers[0]}", 1),
        (r"^([ \t]*server web2 )\S+", rf"\g<1>127.0.0.1:{workers[1]}", 1),
    ]
    for pattern, replacement, count in subs:
        text, n = re.subn(pattern, replacement, text, flags=re.M)
        assert n == count, f"deploy/haproxy.cfg: {pattern!r} matched {n} times, not {count}"
    return text


def test_the_shipped_config_is_valid():
    check = subprocess.run([HAPROXY, "-c", "-f", str(CONFIG)], capture_output=True, text=True, timeout=30)
    assert check.returncode == 0, check.stdout + check.stderr


# ---- processes -----------------------------------------------------------------------------------
class Proc:
    """A child process whose output (stdout and stderr) is read line by line in a thread."""

    def __init__(self, name: str, cmd: list[str], cwd: Path) -> None:
        self.name = name
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.popen = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=cwd, start_new_session=True
        )
        self.lines: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.popen.stdout:
            self.lines.append(line.rstrip("\n"))

    def output(self) -> str:
        return "\n".join(self.lines)

    def wait_line(self, predicate, what: str, timeout: float = START_S) -> str:
        def found() -> str | None:
            line = next((x for x in list(self.lines) if predicate(x)), None)
            if line is None and self.popen.poll() is not None:
                raise AssertionError(f"{self.name} exited ({self.popen.returncode}):\n{self.output()}")
            return line

        try:
            return wait_for(found, timeout, what)
        except AssertionError as exc:
            raise AssertionError(f"{exc}; {self.name} said:\n{self.output()}") from None

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after 10 s; whatever it started in its session goes too."""
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.popen.pid, signal.SIGTERM)
            try:
                self.popen.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.popen.pid, signal.SIGKILL)  # its own children, if any are left
        self.popen.wait(timeout=10)
        self.reader.join(timeout=5)


@pytest.fixture
def procs(tmp_path):
    """Factory: `procs(name, cmd)` starts a Proc in tmp_path; all are stopped at the end."""
    started: list[Proc] = []

    def start(name: str, cmd: list[str]) -> Proc:
        proc = Proc(name, cmd, tmp_path)
        started.append(proc)
        return proc

    yield start
    for proc in reversed(started):
        proc.stop()


def free_link_port() -> int:
    """A port P with P + 1 free as well: a tcp link uses both (calls on P, frames on P + 1)."""
    for _ in range(100):
        port = free_port()
        if port < 65535 and not listening(port + 1):
            with socket.socket() as s:
                try:
                    s.bind(("127.0.0.1", port + 1))
                except OSError:
                    continue
            return port
    raise AssertionError("no two consecutive free ports")


# ---- tabs ----------------------------------------------------------------------------------------
class PoseTab(RawTab):
    """A raw tab that counts its pose frames: the /legs update a moving frame carries (as in
    tests/web/test_tab_cost.py)."""

    def __init__(self, port: int) -> None:
        self.poses = 0
        super().__init__(port, decode=True)
        self.local_port = self.ws.local_address[1]

    def _read(self, data: bytes) -> None:
        ulen = int.from_bytes(data[0:8], "little")
        clen = int.from_bytes(data[8:16], "little")
        window = msgspec.msgpack.decode(self._zstd.decompress(data[16 : 16 + clen], max_output_size=ulen))
        for m in window.get("messages", []):
            updates = m.get("updates") if isinstance(m.get("updates"), dict) else {}
            legs = m.get("type") == "SceneNodeUpdateMessage" and m.get("name") == "/legs"
            if legs and "batched_positions" in updates:
                self.poses += 1

    @property
    def open(self) -> bool:
        return self.thread.is_alive()


def assert_moving(tabs: list[PoseTab], what: str, seconds: float = 2.0, at_least: int = 10) -> None:
    """Every tab gets at least `at_least` pose frames in the next `seconds` (loose: a loaded
    machine sends fewer than 60 a second, never none)."""
    before = [t.poses for t in tabs]
    time.sleep(seconds)
    got = [t.poses - b for t, b in zip(tabs, before, strict=True)]
    print(f"{what}: pose frames per tab in {seconds} s: {got}")
    assert all(n >= at_least for n in got), f"{what}: pose frames per tab in {seconds} s: {got}"


def landed(haproxy: Proc, tab: PoseTab) -> str:
    """The worker (server name) haproxy sent `tab`'s websocket to, from its 101's log line."""
    pattern = re.compile(rf"127\.0\.0\.1:{tab.local_port} \[[^]]*\] \S+ {BACKEND}/(\S+) \S+ 101 ")
    line = haproxy.wait_line(lambda x: pattern.search(x) is not None, f"the log line of tab :{tab.local_port}", 20)
    return pattern.search(line).group(1)


def server_status(sock: Path) -> dict[str, str]:
    """Each worker's status in haproxy's runtime API (`show stat`): UP, DOWN, ..."""
    with socket.socket(socket.AF_UNIX) as s:
        s.connect(str(sock))
        s.sendall(b"show stat\n")
        data = b"".join(iter(lambda: s.recv(65536), b"")).decode()
    lines = data.splitlines()
    header = lines[0].lstrip("# ").split(",")
    rows = [dict(zip(header, line.split(","), strict=False)) for line in lines[1:] if line]
    return {r["svname"]: r["status"] for r in rows if r["pxname"] == BACKEND and r["svname"] != "BACKEND"}


def stats(stats_file: Path) -> dict:
    """The core's --stats-file ({} until it is first written)."""
    try:
        return json.loads(stats_file.read_text())
    except (OSError, ValueError):
        return {}


def ticks(stats_file: Path) -> int:
    return int(stats(stats_file).get("ticks", -1))


# ---- the test ------------------------------------------------------------------------------------
def test_tabs_through_haproxy_survive_a_worker_killed(procs, tmp_path):
    t_start = time.monotonic()
    link = f"tcp://127.0.0.1:{free_link_port()}"
    stats_file = tmp_path / "core-stats.json"
    core = procs(
        "nvmp core", [*CLI, "core", "--link", link, "--demo", "--no-joystick", "--stats-file", str(stats_file)]
    )
    core.wait_line(lambda x: "NVMP core" in x and link in x, "the core to be ready")

    worker_ports = [free_port(), free_port()]
    workers = {
        f"web{k}": procs(
            f"nvmp web {k}",
            [*CLI, "web", "--core", link, "--host", "127.0.0.1", "--port", str(port), "--worker-index", str(k)],
        )
        for k, port in enumerate(worker_ports, start=1)
    }
    for (name, worker), port in zip(workers.items(), worker_ports, strict=True):
        worker.wait_line(lambda x, port=port: f"open http://127.0.0.1:{port}" in x, f"{name} to be ready")

    front = free_port()
    sock = tmp_path / "haproxy.sock"
    cfg = tmp_path / "haproxy.cfg"
    cfg.write_text(generated_config(CONFIG.read_text(), front, worker_ports, sock))
    check = subprocess.run([HAPROXY, "-c", "-f", str(cfg)], capture_output=True, text=True, timeout=30)
    assert check.returncode == 0, check.stdout + check.stderr
    haproxy = procs("haproxy", [HAPROXY, "-f", str(cfg), "-db"])
    wait_for(lambda: listening(front) or haproxy.popen.poll() is not None, 20, "haproxy to listen")
    assert haproxy.popen.poll() is None, haproxy.output()
    wait_for(lambda: sock.exists() and set(server_status(sock).values()) == {"UP"}, 20, "both workers UP")
    t_ready = time.monotonic()

    # The page, as `curl http://<front>/` gets it (docs/deploy.md#check-that-it-works).
    with urllib.request.urlopen(f"http://127.0.0.1:{front}/", timeout=20) as page:
        assert page.status == 200 and b"<!doctype html>" in page.read(4096).lower()

    tabs: list[PoseTab] = []
    try:
        # Four tabs, one after the other: leastconn sends each to the worker with fewer tabs.
        where: dict[PoseTab, str] = {}
        for _ in range(4):
            tab = PoseTab(front)
            tabs.append(tab)
            where[tab] = landed(haproxy, tab)
        spread = sorted(where.values())
        assert spread == ["web1", "web1", "web2", "web2"], spread
        wait_for(lambda: all(t.poses > 0 for t in tabs), 30, "every tab's first pose frame")
        assert_moving(tabs, "4 tabs on 2 workers")
        wait_for(lambda: stats(stats_file).get("sessions") == 4, 10, "the core's 4 sessions")

        # One worker dies without a word.
        dead = where[tabs[0]]
        live = "web2" if dead == "web1" else "web1"
        workers[dead].popen.send_signal(signal.SIGKILL)
        workers[dead].popen.wait(timeout=10)
        on_dead = [t for t in tabs if where[t] == dead]
        on_live = [t for t in tabs if where[t] == live]
        # Its tabs' websockets are closed by haproxy (a browser's tab then reconnects through it).
        wait_for(lambda: not any(t.open for t in on_dead), 10, "the dead worker's tabs to be closed")
        # A tab opened right away lands on the live worker: the check has marked the dead one
        # down, or the refused connection is redispatched.
        right_away = PoseTab(front)
        tabs.append(right_away)
        assert landed(haproxy, right_away) == live
        wait_for(lambda: server_status(sock).get(dead, "").startswith("DOWN"), 10, f"{dead} to be marked DOWN")
        after_down = PoseTab(front)
        tabs.append(after_down)
        assert landed(haproxy, after_down) == live
        assert server_status(sock)[live] == "UP"

        # The live worker's tabs, old and new, go on; the core keeps ticking.
        before = ticks(stats_file)
        assert before > 0, f"the core's stats file: {stats_file.read_text() if stats_file.exists() else 'missing'}"
        assert all(t.open for t in on_live)
        assert_moving([*on_live, right_away, after_down], "the live worker's tabs after the kill")
        wait_for(lambda: ticks(stats_file) >= before + 60, 10, "the core's ticks to go on counting")
        print(f"core ticks: {before} before, {ticks(stats_file)} after")
        assert core.popen.poll() is None and workers[live].popen.poll() is None
        # The core frees the dead worker's sessions when its heartbeat stops (5 s), no others.
        k = dead.removeprefix("web")
        core.wait_line(lambda x: f"worker {k} gone: its 2 tab(s) closed" in x, "the core to drop the dead worker", 20)
        wait_for(lambda: stats(stats_file).get("sessions") == 4, 10, "the core's 4 sessions left")
        assert re.search(rf"Server {BACKEND}/{dead} is DOWN", haproxy.output()), haproxy.output()
    finally:
        for tab in tabs:
            with contextlib.suppress(Exception):
                tab.close()
    print(f"ready in {t_ready - t_start:.1f} s, test in {time.monotonic() - t_ready:.1f} s")
