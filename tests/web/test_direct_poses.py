"""The per-frame poses written straight to a tab's websocket (viser_adapter.DirectPoses): the
same bytes viser's own sender would frame, the poses the tick computed, and a tab that stops
reading backs up nothing but its own socket."""

from __future__ import annotations

import socket
import time

import msgspec
import numpy as np
import pytest
import zstandard
from conftest import CAMERA, RawTab, new_view, running_app, session_ids, wait_for
from websockets.sync.client import connect

from nvmp.web.viser_adapter import DIRECT_BACKLOG_BYTES

ZSTD = zstandard.ZstdDecompressor()


def decode(data: bytes) -> tuple[list[dict], list[bytes]]:
    """A viser window as the browser reads it: messages, and the binary buffers in order."""
    ulen, clen = int.from_bytes(data[:8], "little"), int.from_bytes(data[8:16], "little")
    window = msgspec.msgpack.decode(ZSTD.decompress(data[16 : 16 + clen], max_output_size=ulen))
    offset, buffers = 16 + clen, []
    for n in window["binaryBufferLengths"]:
        offset += (8 - offset % 8) % 8
        buffers.append(data[offset : offset + n])
        offset += n
    return window["messages"], buffers


@pytest.fixture(scope="module")
def app(platform):
    with running_app(platform, demo=True, charts="off") as server:
        yield server


def test_direct_frames_carry_the_tick_s_poses_as_viser_would_frame_them(app):
    before = session_ids(app)
    ws = connect(f"ws://127.0.0.1:{app.port}", subprotocols=["viser-v1.1.1"], max_size=None, compression=None)
    try:
        ws.send(msgspec.msgpack.encode(CAMERA))
        view = new_view(app, before)
        wait_for(lambda: view.scene.direct.ready, what="the direct path to open (the scene sent first)")
        found = None
        deadline = time.monotonic() + 10
        while found is None and time.monotonic() < deadline:
            messages, buffers = decode(ws.recv(timeout=5))
            for m in messages:
                if (
                    m.get("type") == "SceneNodeUpdateMessage"
                    and m["name"] == "/legs"
                    and "batched_positions" in m["updates"]
                ):
                    found = m, buffers
        assert found is not None, "no legs update arrived"
        m, buffers = found
        ph = m["updates"]["batched_positions"]
        assert ph["dtype"] == "<f4" and m["owner"] == view.client.scene._owner_id
        legs = np.frombuffer(buffers[ph["__binary_index"]], dtype="<f4").reshape(12, 3)
        assert np.isfinite(legs).all() and np.abs(legs).max() < 2.0  # metres, inside the platform's reach
        assert legs[:6, 2].max() < 0.2  # the cylinders start at the base joints, near the floor
    finally:
        ws.close()


def test_the_frame_is_the_one_viser_s_sender_would_write(app):
    # One message framed both ways: our window decodes to what viser's serialisation gives.
    from viser import _messages

    from nvmp.web.viser_adapter import DirectPoses

    poses = DirectPoses.__new__(DirectPoses)
    poses._pending, poses._owner, poses._connection = [], "owner-1", object()
    arrays = {
        "batched_positions": np.arange(36, dtype=np.float32).reshape(12, 3),
        "batched_wxyzs": np.linspace(-1, 1, 48, dtype=np.float32).reshape(12, 4),
    }
    poses.add("/legs", dict(arrays))
    _, frame = poses.take(zstandard.ZstdCompressor(level=1))
    assert frame[0] == 0x82  # FIN, binary
    n = frame[1]
    assert n in (126, 127) or n == len(frame) - 2
    payload = frame[4:] if n == 126 else frame[10:] if n == 127 else frame[2:]
    messages, buffers = decode(payload)
    viser_side = _messages.SceneNodeUpdateMessage("/legs", dict(arrays))
    viser_side.owner = "owner-1"
    viser_buffers: list = []
    expected = viser_side.as_serializable_dict(viser_buffers)
    assert messages == [msgspec.msgpack.decode(msgspec.msgpack.encode(expected))]
    assert [bytes(b) for b in buffers] == [bytes(b) for b in viser_buffers]


def test_a_tab_that_stops_reading_backs_up_only_its_own_socket(app):
    before = session_ids(app)
    raw = socket.socket()
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # its kernel buffer fills at once
    raw.connect(("127.0.0.1", app.port))
    # websockets' sync client stops reading the socket once max_queue messages wait unread.
    lazy = connect(f"ws://127.0.0.1:{app.port}", sock=raw, subprotocols=["viser-v1.1.1"], max_size=None,
                   compression=None, max_queue=2)  # fmt: skip
    other = None
    try:
        lazy.send(msgspec.msgpack.encode(CAMERA))
        view = new_view(app, before)
        # The server's kernel buffer made small too, so the backlog reaches the process in seconds.
        transport = view.scene.direct._connection.transport
        transport.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
        other = RawTab(app.port)
        time.sleep(8.0)  # 480 frames of ~700 bytes: ~330 KB if nothing held them back
        assert not view.scene.direct.ready  # backed up: its poses wait in viser's buffer, merged
        assert transport.get_write_buffer_size() < DIRECT_BACKLOG_BYTES + 64 * 1024
        frames = other.frames
        time.sleep(1.0)
        assert other.frames - frames >= 50  # the other tab goes on at frame rate
    finally:
        if other is not None:
            other.close()
        lazy.close()
