"""Shared fixtures and helpers for every test folder (tests/<layer>/ and tests/ itself).

Fixtures: `platform` (the default platform), `browser` and `page` (headless Chromium), `nvmp_serve`
(`nvmp serve` as a process). Helpers, imported as `from conftest import ...`: the repository's
places (ROOT, RIDES, NVMP), the paper's Table 2 poses, `with_fields`, `free_port`, `wait_for`, an
in-process server (`start_app`, `running_app`) and its tabs' sessions (`new_view`), and a tab
without a browser (`RawTab`, a raw websocket client).

pytest puts this folder on sys.path, so the other helpers here (moog_test_peer.py, sdl_virtual.py)
are importable from every test folder. There is no __init__.py: test file names must be unique.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
import zstandard

from nvmp import Platform, default_platform

ROOT = Path(__file__).resolve().parent.parent  # the repository
RIDES = ROOT / "rides"  # the sample rides
NVMP = Path(sys.executable).with_name("nvmp")  # the console script, next to the interpreter running the tests
# The paper's Table 2 poses (roll, pitch, yaw, heave, surge, sway).
TABLE2 = np.array(
    [
        [-0.175, 0.035, 0.148, 0.251, 0.035, -0.013],
        [0.131, -0.105, -0.218, 0.260, -0.092, 0.006],
        [-0.087, -0.340, 0.061, 0.254, -0.114, 0.035],
    ]
)
TABLE2.setflags(write=False)


@pytest.fixture(scope="session")
def platform() -> Platform:
    """The default platform, the Moog 6DOF2000E. One for the session: a Platform is immutable (its
    arrays are read-only), and hypothesis tests may use a session fixture."""
    return default_platform()


def with_fields(platform: Platform, **changes) -> Platform:
    """`platform` with some of its fields changed (a Platform is immutable)."""
    fields = {f.name: getattr(platform, f.name) for f in dataclasses.fields(platform) if f.init}
    return Platform(**{**fields, **changes})


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port: int) -> bool:
    """Something accepts TCP connections on 127.0.0.1:`port`."""
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def wait_for(predicate, timeout=20.0, what="condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def record_calls(monkeypatch, obj, name: str) -> list[tuple]:
    """Spy on `obj.name` for the test: each call's arguments are appended to the list returned,
    and the call goes on to the original."""
    calls: list[tuple] = []
    original = getattr(obj, name)
    monkeypatch.setattr(obj, name, lambda *a: (calls.append(a), original(*a))[1])
    return calls


# ---- a running server -----------------------------------------------------------------------------
def start_app(platform: Platform | None = None, port: int | None = None, **options):
    """An in-process server (nvmp.web.server.App, what `nvmp serve` runs) on 127.0.0.1, by default
    the default platform on a free port, quiet and without joystick support; `options` are App's
    (each may be overridden, `joystick` too). The caller stops it: see `running_app`."""
    from nvmp.web.server import App  # not at import: most tests need no viser

    options = {"verbose": False, "joystick": None, **options}
    return App(platform or default_platform(), "127.0.0.1", free_port() if port is None else port, **options)


@contextlib.contextmanager
def running_app(platform: Platform | None = None, **options):
    """`start_app(platform, **options)`, stopped when the block ends (a fixture: `with running_app(...)
    as app: yield app`)."""
    app = start_app(platform, **options)
    try:
        yield app
    finally:
        app.stop()


def session_ids(app) -> set[int]:
    """The ids of the sessions of the tabs `app` serves now."""
    return {v.session.id for v in app.views}


def new_view(app, before: set[int], what: str = "a session"):
    """The view (tab and session) of `app` whose session is not one of `before`, once it is there."""
    return wait_for(lambda: next((v for v in app.views if v.session.id not in before), None), what=what)


@pytest.fixture
def nvmp_serve(tmp_path):
    """Factory: `nvmp_serve(*args)` runs `nvmp serve --port <a free port> *args` as a process (the
    console script, as a user runs it; unbuffered, in tmp_path), waits until it listens and returns
    (process, port). Whatever is still running at the end of the test is killed."""
    procs: list[subprocess.Popen] = []

    def start(*args: str) -> tuple[subprocess.Popen, int]:
        port = free_port()
        cmd = [str(NVMP), "serve", "--port", str(port), *args]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
        procs.append(proc)
        wait_for(lambda: listening(port) or proc.poll() is not None, timeout=60, what="the server to listen")
        assert proc.poll() is None, proc.communicate()
        return proc, port

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


# ---- a browser ------------------------------------------------------------------------------------
CHROMIUM = Path(os.environ.get("NVMP_CHROMIUM", "/usr/bin/chromium"))  # Debian's, never Playwright's download
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VIEWPORT = {"width": 1280, "height": 800}


@pytest.fixture(scope="module")
def browser():
    """Headless Chromium driven by Playwright, one per test module. A missing Chromium FAILS the
    test: the README's test command installs it."""
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} is missing: install Debian's chromium (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


def new_page(browser):
    """A new tab (1280 x 800) in `browser`; the caller closes it."""
    return browser.new_page(viewport=VIEWPORT)


@pytest.fixture
def page(browser):
    """A new browser tab (1280 x 800), closed after the test."""
    p = new_page(browser)
    yield p
    p.close()


CAMERA = {
    "type": "ViewerCameraMessage",
    "wxyz": (1.0, 0.0, 0.0, 0.0),
    "position": (3.0, 3.0, 2.0),
    "fov": 1.0,
    "near": 0.01,
    "far": 1000.0,
    "image_height": 800,
    "image_width": 1280,
    "look_at": (0.0, 0.0, 0.5),
    "up_direction": (0.0, 0.0, 1.0),
}


class RawTab:
    """A tab without a browser: a websocket client that says what a browser says first (its
    camera), then reads everything in a thread. It counts the frames received and, with
    `decode=True`, keeps the notifications the server sent it; `send` sends any message map, as
    a hostile client may."""

    def __init__(self, port: int, decode: bool = False) -> None:
        from websockets.sync.client import connect

        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["viser-v1.1.1"], max_size=None, compression=None)
        self.decode = decode
        self.frames = 0
        self.notifications: list[str] = []
        self.controls: dict[str, str] = {}  # GUI label -> uuid (decode=True)
        self._zstd = zstandard.ZstdDecompressor()
        self.send(CAMERA)
        self.thread = threading.Thread(target=self._drain, daemon=True)
        self.thread.start()

    def send(self, message: dict) -> None:
        self.ws.send(msgspec.msgpack.encode(message))

    def _drain(self) -> None:
        with contextlib.suppress(Exception):
            while True:
                data = self.ws.recv()
                self.frames += 1
                if self.decode:
                    self._read(data)

    def _read(self, data: bytes) -> None:
        ulen = int.from_bytes(data[0:8], "little")
        clen = int.from_bytes(data[8:16], "little")
        window = msgspec.msgpack.decode(self._zstd.decompress(data[16 : 16 + clen], max_output_size=ulen))
        for m in window.get("messages", []):
            props = m.get("props")
            if str(m.get("type", "")).startswith("Gui") and "uuid" in m and isinstance(props, dict):
                if props.get("label"):
                    self.controls.setdefault(str(props["label"]), m["uuid"])
            if m.get("type") == "NotificationShowMessage":
                props = m.get("props", {})
                self.notifications.append(f"{props.get('title')}: {props.get('body')}")

    def set(self, label: str, value: object) -> None:
        """Set a control (found by its label) as a browser would; a button: value True."""
        uid = wait_for(lambda: self.controls.get(label), what=f"the control {label!r}")
        self.send({"type": "GuiUpdateMessage", "uuid": uid, "updates": {"value": value}})

    def close(self) -> None:
        self.ws.close()
        self.thread.join(timeout=5)
