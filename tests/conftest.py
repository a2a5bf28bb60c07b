"""Shared test helpers: free ports, waiting, and a tab without a browser (a raw websocket client)."""

from __future__ import annotations

import contextlib
import socket
import threading
import time

import msgspec
import zstandard


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout=20.0, what="condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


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
