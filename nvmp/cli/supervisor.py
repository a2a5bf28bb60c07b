"""`nvmp serve --workers N`: one real-time core and N web workers on one port, one command.

The serve process starts `nvmp core` on a private ipc link (a 0700 directory) and N `nvmp web`
processes sharing the port (SO_REUSEPORT: the kernel gives each new connection to one of them),
passes on the options each takes, and watches them: a web worker that dies is started again
(its tabs reconnect to whichever worker the kernel picks); a core that dies ends the server,
since every tab's platform died with it. SIGINT, SIGTERM and SIGHUP stop the workers first
(their recordings are completed), then the core (which parks an engaged motion base).
"""

from __future__ import annotations

import argparse
import ctypes
import fcntl
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

from nvmp.io import ports
from nvmp.io.ports import lan_addresses, url_of
from nvmp.io.signals import SHUTDOWN_SIGNALS

PR_SET_PDEATHSIG = 1  # prctl(2)
START_TIMEOUT_S = 60.0  # a cold start compiles the IK kernel (numba) and may build the meshes
RESTART_PAUSE_S = 1.0
STOP_WAIT_S = 10.0

# Options of `serve` handed to the core, to each web worker (flag, argparse attribute).
CORE_OPTIONS = (
    "--platform", "--stats-file", "--ride", "--moog-port", "--moog-revision", "--engage-delay",
    "--moog-watchdog", "--net-port", "--net-host", "--moog-output", "--operator-token", "--joystick-mappings",
)  # fmt: skip
CORE_FLAGS = ("--demo", "--no-ride", "--play", "--no-joystick")
WEB_OPTIONS = ("--recordings", "--charts")


def _forwarded(args: argparse.Namespace, options: tuple[str, ...], flags: tuple[str, ...] = ()) -> list[str]:
    out: list[str] = []
    for flag in options:
        value = getattr(args, flag[2:].replace("-", "_"), None)
        if value is None:
            continue
        if isinstance(value, tuple):  # --moog-output HOST:PORT
            value = f"{value[0]}:{value[1]}"
        out += [flag, str(value)]
    out += [flag for flag in flags if getattr(args, flag[2:].replace("-", "_"), False)]
    return out


def _end_with_parent(parent: int) -> Callable[[], None] | None:
    """Run in the child before it starts: SIGTERM it when the supervisor dies, even by SIGKILL
    (Linux's PR_SET_PDEATHSIG), so no core or worker outlives it holding the port. libc is looked
    up here, in the parent: the child of a threaded process should only make plain calls."""
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None  # not Linux: the children outlive a killed supervisor

    def set_up() -> None:
        prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # it died before the line above
            os.kill(os.getpid(), signal.SIGTERM)

    return set_up


class Child:
    """One child process; its output lines are echoed, the first matching `ready` is waited for."""

    def __init__(self, name: str, argv: list[str], ready: str) -> None:
        self.name, self.argv, self.ready_text = name, argv, ready
        self.ready = threading.Event()
        self.process = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=None, text=True, bufsize=1, start_new_session=True,
            preexec_fn=_end_with_parent(os.getpid()),
        )  # fmt: skip
        threading.Thread(target=self._echo, name=f"nvmp-{name}-out", daemon=True).start()

    def _echo(self) -> None:
        for line in self.process.stdout:
            if self.ready_text in line:
                self.ready.set()
            else:
                print(line, end="", flush=True)

    def wait_ready(self) -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not self.ready.wait(0.1):
            if self.process.poll() is not None:
                raise RuntimeError(f"the {self.name} exited while starting (status {self.process.returncode})")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the {self.name} did not start within {START_TIMEOUT_S:g} s")

    def signal(self, signum: int) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signum)

    def wait(self, timeout: float) -> None:
        try:
            self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


class Supervisor:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.python = [sys.executable, "-m", "nvmp.cli"]
        self.dir = Path(tempfile.mkdtemp(prefix="nvmp-link-"))  # 0700: only this user reaches the link
        self.link = f"ipc://{self.dir}/link"
        self.core: Child | None = None
        self.webs: dict[int, Child] = {}
        self._stopping = threading.Event()

    def start(self) -> None:
        self._hold_port()
        ports.check_port_free(self.args.host, self.args.port)
        core_argv = [*self.python, "core", "--link", self.link, *_forwarded(self.args, CORE_OPTIONS, CORE_FLAGS)]
        self.core = Child("real-time core", core_argv, "NVMP core")
        self.core.wait_ready()
        for index in range(self.args.workers):
            self.webs[index] = self._web(index)
        for web in self.webs.values():
            web.wait_ready()

    def _hold_port(self) -> None:
        """One `serve --workers` per port: the workers share the port with SO_REUSEPORT, so a
        second server started on it before the first one's workers listen would pass the port
        check and split the tabs between two classrooms. A lock file per port says it is taken."""
        name = f"nvmp-serve-{self.args.host.replace(':', '_')}-{self.args.port}.lock"
        self._port_lock = open(Path(tempfile.gettempdir()) / name, "a")  # noqa: SIM115 - held until exit
        try:
            fcntl.flock(self._port_lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            raise ports.PortBusyError(
                f"cannot listen on {self.args.host}:{self.args.port}: another nvmp serve is starting or running there"
            ) from exc

    def _web(self, index: int) -> Child:
        argv = [
            *self.python, "web", "--core", self.link, "--worker-index", str(index), "--host", self.args.host,
            "--port", str(self.args.port), "--reuse-port", *_forwarded(self.args, WEB_OPTIONS),
        ]  # fmt: skip
        return Child(f"web worker {index}", argv, "NVMP web worker")

    def watch(self) -> int:
        """Until a signal: restart dead web workers; a dead core ends the server (status 1)."""
        while not self._stopping.wait(0.5):
            if self.core.process.poll() is not None:
                print(f"nvmp: the real-time core exited (status {self.core.process.returncode})", file=sys.stderr)
                return 1
            for index, web in list(self.webs.items()):
                if web.process.poll() is not None and not self._stopping.is_set():
                    print(
                        f"nvmp: web worker {index} exited (status {web.process.returncode}): starting it again; "
                        "its tabs reconnect",
                        file=sys.stderr,
                    )
                    time.sleep(RESTART_PAUSE_S)
                    self.webs[index] = self._web(index)
        return 0

    def stop(self) -> None:
        """All at once: the core parks an engaged base first thing, each worker completes its
        tabs' recordings; then wait for them all."""
        self._stopping.set()
        children = [c for c in (self.core, *self.webs.values()) if c is not None]
        for child in children:
            child.signal(signal.SIGTERM)
        for child in children:
            child.wait(STOP_WAIT_S)
        shutil.rmtree(self.dir, ignore_errors=True)

    def again(self) -> None:
        """A second signal: the core stops waiting for the base to park (as `nvmp serve` does)."""
        if self.core is not None:
            self.core.signal(signal.SIGTERM)


def supervise(args: argparse.Namespace) -> int:
    supervisor = Supervisor(args)
    stop_now = threading.Event()

    def handle(signum: int, frame: object) -> None:
        if stop_now.is_set():
            supervisor.again()
        stop_now.set()
        supervisor._stopping.set()

    for signum in SHUTDOWN_SIGNALS:
        signal.signal(signum, handle)
    status = 0
    try:
        supervisor.start()
        url = url_of(args.host, args.port)
        print(f"NVMP: open {url} in a browser (one tab per trainee); {args.workers} web worker(s)", flush=True)
        if args.host in ("0.0.0.0", ""):
            for address in lan_addresses():
                print(f"  on the LAN: http://{address}:{args.port}", flush=True)
        status = supervisor.watch()
    except (RuntimeError, ports.PortBusyError) as exc:
        print(f"nvmp: {exc}", file=sys.stderr)
        status = 2
    finally:
        if stop_now.is_set():
            print("nvmp: shutting down: the core parks, the workers complete recordings", file=sys.stderr, flush=True)
        supervisor.stop()
    return status
