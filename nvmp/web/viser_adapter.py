"""The one place NVMP reaches into viser's private names (viser is pinned exactly: 1.1.1).

Everything here exists because viser's public API is either too slow for 60 Hz at 30 tabs (the
per-frame scene and chart messages, the shared flush) or leaves a tab able to hurt the others
(inbound floods, upload sizes that lie). `check_internals()` names what a viser upgrade moved;
the test suite calls it, so an upgrade fails loudly here instead of quietly somewhere else.

Inbound limits (`install_inbound_limits`): viser reads every websocket message of a tab on the
shared event loop and hands each GUI update to a shared pool of 32 threads, with no bound. One
raw client sending 10,000 slider updates a second took every other tab from 59 to 2 frames/s.
Here each connection's messages pass two token buckets: one on reading (past it the socket is
simply not read, so TCP pushes back on the sender alone) and one on delivery, where updates of
the same control (and camera moves) are coalesced, the latest value winning. A person never
reaches either rate.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import inspect
import itertools
import math
import threading
import time
from collections.abc import Callable, Hashable, Iterator

import msgspec
import numpy as np
import viser
import viser._gui_api
import viser._gui_handles
import viser._scene_api
import zstandard
from viser import _messages
from viser.infra import _infra
from viser.infra import _messages as _infra_messages
from websockets.protocol import State

# ---- inbound limits per connection ------------------------------------------------------------
READ_RATE, READ_BURST = 1000.0, 2000.0  # websocket messages read per second (file parts included)
READ_BYTES, READ_BYTES_BURST = 16.0 * 2**20, 32.0 * 2**20  # and bytes: a 32 MB upload takes ~2 s
MAX_MESSAGE = 2**20 + 2**16  # the largest message a browser sends: a 512 KiB upload part, framed
DELIVER_RATE, DELIVER_BURST = 200.0, 400.0  # messages handed to viser per second, after coalescing
MAX_PENDING = 256  # distinct undelivered messages before reading stops


class TokenBucket:
    """`rate` events a second on average, bursts up to `burst`; time is passed in."""

    def __init__(self, rate: float, burst: float, now: float) -> None:
        self.rate, self.burst = rate, burst
        self.tokens, self.stamp = burst, now

    def _refill(self, now: float) -> None:
        self.tokens = min(self.burst, self.tokens + (now - self.stamp) * self.rate)
        self.stamp = now

    def wait(self, now: float, amount: float = 1.0) -> float:
        """Seconds until `amount` may pass (0: now)."""
        self._refill(now)
        return 0.0 if self.tokens >= amount else (amount - self.tokens) / self.rate

    def take(self, now: float, amount: float = 1.0) -> None:
        self._refill(now)
        self.tokens -= amount


_unique = itertools.count()


def coalesce_key(message: object) -> Hashable | None:
    """Messages with one key are merged, the newest winning; None: hand through unmerged.

    A number (a slider's value) replaces an older one of the same control and property. A click
    or a choice (a bool or a string: a button, a button group's option, a checkbox, a text box)
    merges only with the same click or choice, so a flood of Export clicks is one click but
    Stop then Play stays both. A camera message replaces the older camera. File transfer parts go
    straight through: their bytes are counted by `guard_uploads`. Anything else keeps its place
    and is never merged."""
    if isinstance(message, _messages.GuiUpdateMessage):
        values = message.updates if isinstance(message.updates, dict) else {}
        events = tuple((k, v) for k, v in sorted(values.items()) if isinstance(v, bool | str))
        return ("gui", message.uuid, tuple(sorted(values)), events)
    if isinstance(message, _messages.ViewerCameraMessage):
        return ("camera",)
    if isinstance(message, _messages.FileTransferStartUpload | _messages.FileTransferPart):
        return None
    return ("once", next(_unique))


class InboundQueue:
    """One connection's undelivered messages: coalesced, delivered at DELIVER_RATE."""

    def __init__(self, deliver: Callable[[object], None], now: float) -> None:
        self.deliver = deliver
        self.pending: dict[Hashable, object] = {}
        self.bucket = TokenBucket(DELIVER_RATE, DELIVER_BURST, now)
        self.merged = 0  # messages replaced by a newer one of the same key

    def put(self, message: object, now: float) -> None:
        key = coalesce_key(message)
        if key is None:
            self.deliver(message)
            return
        if key in self.pending:
            self.merged += 1
            del self.pending[key]  # the newest goes after what was sent before it
        elif not self.pending and self.bucket.wait(now) == 0.0:
            self.bucket.take(now)  # the usual case, a person's pace: no queue at all
            self.deliver(message)
            return
        self.pending[key] = message

    def drain(self, now: float) -> float:
        """Deliver what the bucket allows; returns seconds until the next may go (0: none left)."""
        while self.pending:
            wait = self.bucket.wait(now)
            if wait > 0:
                return wait
            key = next(iter(self.pending))
            self.bucket.take(now)
            self.deliver(self.pending.pop(key))
        return 0.0


async def _limited_consumer(websocket: object, handle_message: Callable, message_class: type) -> None:
    """viser's `_message_consumer`, with the limits of the module docstring."""
    loop_time = time.monotonic
    # viser lets a message be 50 MiB (and websockets queues several): nothing a browser sends
    # comes near MAX_MESSAGE, so a bigger one closes this connection alone (1009, too big).
    protocol = getattr(websocket, "protocol", None)
    if protocol is not None and hasattr(protocol, "max_message_size"):
        protocol.max_message_size = MAX_MESSAGE
    reading = TokenBucket(READ_RATE, READ_BURST, loop_time())
    reading_bytes = TokenBucket(READ_BYTES, READ_BYTES_BURST, loop_time())
    queue = InboundQueue(handle_message, loop_time())
    wake = asyncio.Event()
    room = asyncio.Event()
    room.set()

    async def deliver() -> None:
        while True:
            await wake.wait()
            wake.clear()
            while True:
                wait = queue.drain(loop_time())
                if len(queue.pending) < MAX_PENDING:
                    room.set()
                if wait <= 0:
                    break
                await asyncio.sleep(wait)

    task = asyncio.get_running_loop().create_task(deliver())
    try:
        while True:
            wait = reading.wait(loop_time())
            if wait > 0:
                await asyncio.sleep(wait)  # not reading: the sender's socket fills, not ours
            reading.take(loop_time())
            raw = await websocket.recv()
            reading_bytes.take(loop_time(), len(raw))
            wait = reading_bytes.wait(loop_time(), 0.0)  # in debt: wait before the next read
            if wait > 0:
                await asyncio.sleep(wait)
            message = message_class.deserialize(raw)
            queue.put(message, loop_time())
            if queue.pending:
                wake.set()
                if len(queue.pending) >= MAX_PENDING:
                    room.clear()
                    await room.wait()
    finally:
        task.cancel()


def install_inbound_limits() -> None:
    """Put the per-connection limits in front of every viser server of this process."""
    _infra._message_consumer = _limited_consumer


# ---- uploads ---------------------------------------------------------------------------------
UPLOAD_PART_BYTES = 512 * 1024  # what viser's browser client sends per part


def guard_uploads(client: viser.ClientHandle, limit: int, refuse: Callable[[str, str], None]) -> Callable[[], None]:
    """Refuse an upload over `limit` bytes at its start AND as its bytes really arrive.

    viser assembles an upload in memory without a bound and believes the size a tab declares;
    a tab declaring 1,200 bytes in 100,000 parts and then sending 400 parts of 1 MB grew the
    server by 400 MB. Here the start is checked (declared size, a part count that fits it) and
    every part's actual bytes are counted; a transfer that lies is forgotten at once (its parts
    already held are freed) and `refuse(filename, reason)` is called. Runs after viser's own
    handlers. Returns a function that unregisters the guard."""
    gui = client.gui
    states = gui._current_file_upload_states
    received: dict[str, int] = {}
    connection = client._websock_connection

    def drop(transfer: str, reason: str) -> None:
        state = states.pop(transfer, None)
        received.pop(transfer, None)
        if state is not None:
            refuse(str(state["filename"]), reason)

    def start(client_id: int, message: _messages.FileTransferStartUpload) -> None:
        transfer = message.transfer_uuid
        if not isinstance(transfer, str) or transfer not in states:
            return
        size, parts = message.size_bytes, message.part_count
        # Fail closed: viser checks no field's type, and a size that is not a number got past
        # every comparison below (each raised) while viser kept the parts.
        if type(size) is not int or type(parts) is not int:
            drop(transfer, "the upload's size or part count is not a whole number")
        elif size > limit:
            drop(transfer, f"{size / 2**20:.1f} MB is over the {limit >> 20} MB limit")
        elif size < 0 or not math.ceil(size / UPLOAD_PART_BYTES) <= parts <= math.ceil(size / UPLOAD_PART_BYTES) + 1:
            drop(transfer, "the upload's size and its number of parts do not agree")
        else:
            # One upload at a time per tab (a browser sends one file at a time): the bytes held
            # for a tab are bounded by one limit, not by how many transfers it starts.
            for older in [t for t in received if t != transfer]:
                drop(older, "another upload started before it finished")
            for stray in [t for t in states if t != transfer and t not in received]:
                drop(stray, "another upload started before it finished")
            received[transfer] = 0

    def part(client_id: int, message: _messages.FileTransferPart) -> None:
        transfer = message.transfer_uuid
        if not isinstance(transfer, str):
            return
        state = states.get(transfer)
        if state is None:
            received.pop(transfer, None)
            return
        content, index = message.content, message.part_index
        if not isinstance(content, bytes | bytearray) or type(index) is not int:
            drop(transfer, "a part of the upload is not bytes")
            return
        total = received.get(transfer, 0) + len(content)
        received[transfer] = total
        if total > min(limit, int(state["total_bytes"])) or not 0 <= index < int(state["part_count"]):
            drop(transfer, "more data arrived than the upload declared")

    connection.register_handler(_messages.FileTransferStartUpload, start)
    connection.register_handler(_messages.FileTransferPart, part)

    def remove() -> None:
        for cls, cb in ((_messages.FileTransferStartUpload, start), (_messages.FileTransferPart, part)):
            try:
                connection.unregister_handler(cls, cb)
            except (AssertionError, ValueError):
                pass
        received.clear()

    return remove


def forget_upload(handle: viser.GuiUploadButtonHandle) -> None:
    """Drop the uploaded file viser keeps in the button's state until the next upload (32 MB a tab)."""
    handle._impl.value = None


def handle_uuid(handle: object) -> str:
    """The id viser's messages use for a GUI control (tests address controls by it)."""
    return handle._impl.uuid


# ---- the per-frame fast paths ----------------------------------------------------------------
def message_buffer(client: viser.ClientHandle) -> object:
    """The client's outgoing message buffer (see FrameSender)."""
    return client._websock_connection.get_message_buffer()


def connection_done(buffer: object) -> bool:
    """The tab closed (viser may not have called the disconnect callback yet)."""
    return bool(buffer.done)


# A tab whose socket holds more unsent bytes than this (it reads slowly, or not at all) gets no
# direct pose frames until it catches up: its poses go through viser's buffer, where a newer update
# of a node replaces an older one still queued, so nothing grows without bound.
DIRECT_BACKLOG_BYTES = 64 * 1024
_OPEN = State.OPEN


class DirectPoses:
    """One tab's per-frame pose updates written straight to its websocket, not through viser.

    viser sends every message through a per-tab window loop on its event loop (a generator, a
    task and a timed wait per window, the messages serialised field by field): measured, the
    scene's two messages a frame are ~40 % of a web worker's CPU. Here they are serialised by
    viser's own `as_serializable_dict` (stamped with the scene's owner, as `_queue_scene_message`
    does), framed exactly as viser frames a window (bench/viser_wire.py reads both alike) and
    written as one websocket message per frame from the event loop, between viser's own writes.
    Used only once viser has sent the tab everything queued up to `armed()` (the nodes these
    update exist then), while the connection is open and not backed up; otherwise `ready` is
    False and the caller queues the updates the usual way."""

    def __init__(self, server: viser.ViserServer, client: viser.ClientHandle, scene: viser.SceneApi) -> None:
        self._connection = server._websock_server._live_connections.get(client.client_id)
        self._buffer = message_buffer(client)
        self._client_id = client.client_id
        self._owner = scene._owner_id
        self._after = None  # viser must have sent up to this message id first
        self._pending: list[object] = []

    def armed(self) -> None:
        """The tab's scene is built: direct frames may follow once viser has sent all of it."""
        self._after = self._buffer.message_counter - 1

    @property
    def ready(self) -> bool:
        c = self._connection
        if c is None or self._after is None or c.protocol.state is not _OPEN:
            return False
        if self._buffer.generator_cursors.get(self._client_id, -1) < self._after:
            return False
        return c.transport is not None and c.transport.get_write_buffer_size() < DIRECT_BACKLOG_BYTES

    def add(self, name: str, updates: dict) -> None:
        """A SceneNodeUpdateMessage of numpy arrays (the poses), held for `take`."""
        self._pending.append((name, updates))

    def take(self, compressor: object) -> tuple[object, bytes] | None:
        """(connection, the websocket frame of this frame's updates), or None if none."""
        if not self._pending:
            return None
        messages, self._pending = self._pending, []
        buffers: list[memoryview] = []
        wire = []
        for name, updates in messages:
            # What SceneNodeUpdateMessage.as_serializable_dict gives for numpy values (its wire
            # fields, each array a placeholder for a binary buffer), without its generic walk of
            # type hints: the test compares the two.
            fields = {}
            for key, array in updates.items():
                fields[key] = {"__binary_index": len(buffers), "dtype": array.dtype.str}
                buffers.append(np.ascontiguousarray(array).data)
            wire.append({"name": name, "updates": fields, "owner": self._owner, "type": "SceneNodeUpdateMessage"})
        inner = msgspec.msgpack.encode(
            {
                "messages": wire,
                "timestampSec": time.perf_counter(),
                "binaryBufferLengths": tuple(b.nbytes for b in buffers),
            }
        )
        compressed = compressor.compress(inner)
        parts: list = [len(inner).to_bytes(8, "little"), len(compressed).to_bytes(8, "little"), compressed]
        _infra._append_aligned_buffers(parts, buffers, 16 + len(compressed))
        return self._connection, _binary_frame(b"".join(parts))


def _binary_frame(payload: bytes) -> bytes:
    """One unmasked, unfragmented binary websocket frame (RFC 6455 5.2: a server never masks)."""
    n = len(payload)
    if n < 126:
        head = bytes((0x82, n))
    elif n < 1 << 16:
        head = bytes((0x82, 126)) + n.to_bytes(2, "big")
    else:
        head = bytes((0x82, 127)) + n.to_bytes(8, "big")
    return head + payload


def _write_direct(frames: list[tuple[object, bytes]]) -> None:
    for connection, data in frames:
        # Checked again on the loop: a close frame may have gone out since the frame was made.
        if connection.protocol.state is _OPEN and connection.transport is not None:
            connection.transport.write(data)


class FrameSender:
    """Queue every client's frame, then wake viser's event loop ONCE for all of them.

    client.atomic() + client.flush() per client cost two cross-thread wake-ups (a socket write
    each) per client per tick: 60 per tick at 30 tabs, the largest single cost of the loop. Here
    each client's buffer is held atomic while its messages are queued (so viser's sender cannot
    split a frame), released without a wake-up, and one call_soon_threadsafe then sets every
    buffer's message and flush events.
    """

    def __init__(self) -> None:
        self._pending: list = []
        self._direct: list[tuple[object, bytes]] = []
        self._compressor = zstandard.ZstdCompressor(level=1)  # viser's level; this thread's alone

    def begin(self, buffer: object) -> None:
        buffer.atomic_start()

    def direct(self, poses: DirectPoses | None) -> None:
        """This tab's direct pose frame (if it has one this frame) goes out with the others."""
        frame = poses.take(self._compressor) if poses is not None else None
        if frame is not None:
            self._direct.append(frame)

    def end(self, buffer: object) -> None:
        with buffer.buffer_lock:
            buffer.atomic_counter -= 1
        self._pending.append(buffer)

    def send(self) -> None:
        if not self._pending:
            return
        pending, self._pending = self._pending, []
        direct, self._direct = self._direct, []
        try:
            pending[0].event_loop.call_soon_threadsafe(_release, pending, direct)
        except RuntimeError:  # viser's loop already closed (shutting down)
            pass


def _release(buffers: list, direct: list[tuple[object, bytes]]) -> None:
    _write_direct(direct)
    for buffer in buffers:
        buffer.message_event.set()
        buffer.flush_event.set()


def queue_node_update(scene: viser.SceneApi, name: str, updates: dict) -> None:
    """A scene node's properties, queued as the one message viser's setters would send, without
    their per-call comparisons (~39 us a setter; this path runs 60 times a second per tab)."""
    scene._queue_scene_message(_messages.SceneNodeUpdateMessage(name, updates))


def queue_background(scene: viser.SceneApi, png: bytes | None) -> None:
    """The background image (a tiny solid PNG: viser has no background colour); None: the default."""
    message = _messages.BackgroundImageMessage(format="png", rgb_data=png, depth_data=None)
    scene._websock_interface.queue_message(message)


def solid_png(rgb: tuple[int, int, int]) -> bytes:
    """A 4x4 PNG of one colour, encoded the way viser encodes images."""
    return viser._scene_api._encode_image_binary(np.full((4, 4, 3), rgb, dtype=np.uint8), "png")[1]


def send_uplot_data(handle: viser.GuiUplotHandle, data: tuple[np.ndarray, ...]) -> None:
    """`handle.data = data` without viser's generic setter: it casts and compares every element
    of every array (measured: ~1/3 of the charts' cost at 30 tabs). The message is the one the
    setter would queue."""
    handle._impl.props.data = data
    handle._queue_update("data", data)


# ---- what this module relies on -----------------------------------------------------------------
_serve_lock = threading.Lock()


@contextlib.contextmanager
def reuse_port_while_starting() -> Iterator[None]:
    """Servers started within this bind their port with SO_REUSEPORT, so several web worker
    processes can listen on one port and the kernel hands each new connection (a tab's websocket,
    a page request) to one of them. viser has no option for it: its websockets server is made
    with the `serve` of websockets.asyncio.server, whose extra keywords reach the event loop's
    create_server."""
    import websockets.asyncio.server as ws_server

    original = ws_server.serve
    with _serve_lock:
        ws_server.serve = functools.partial(original, reuse_port=True)  # type: ignore[assignment]
        try:
            yield
        finally:
            ws_server.serve = original


def show_value(handle: viser.GuiInputHandle, value: object, force: bool = False) -> None:
    """Set a control's value from the server without running its update callbacks.

    viser's setter calls every update callback with `client=None`, and schedules each async one
    onto its event loop (a cross-thread wake-up and a task per write); NVMP's callbacks ignore the
    server's own writes, and a panel showing a ride's pose writes 12 values a second per tab:
    measured, the largest GUI cost of a web worker at 60 tabs."""
    impl = handle._impl
    if impl.value == value and not force:
        return
    impl.gui_api._websock_interface.queue_message(_messages.GuiUpdateMessage(impl.uuid, {"value": value}))
    impl.value = value
    impl.update_timestamp = time.time()


def check_internals() -> list[str]:
    """What of viser's internals this module uses has moved (empty: all there)."""
    problems = []
    consumer = getattr(_infra, "_message_consumer", None)
    if consumer is None or list(inspect.signature(consumer).parameters) != [
        "websocket",
        "handle_message",
        "message_class",
    ]:
        problems.append("viser.infra._infra._message_consumer(websocket, handle_message, message_class)")
    for cls, fields in (
        (_messages.GuiUpdateMessage, ("uuid", "updates")),
        (_messages.FileTransferStartUpload, ("transfer_uuid", "filename", "part_count", "size_bytes")),
        (_messages.FileTransferPart, ("transfer_uuid", "part_index", "content")),
        (_messages.SceneNodeUpdateMessage, ("name", "updates")),
        (_messages.BackgroundImageMessage, ("format", "rgb_data", "depth_data")),
    ):
        names = set(getattr(cls, "__dataclass_fields__", {}))
        missing = [f for f in fields if f not in names]
        if missing:
            problems.append(f"viser._messages.{cls.__name__} fields {missing}")
    for owner, names in (
        (viser._gui_api.GuiApi, ("_handle_file_transfer_start", "_handle_file_transfer_part")),
        (viser._scene_api.SceneApi, ("_queue_scene_message",)),
    ):
        for name in names:
            if not hasattr(owner, name):
                problems.append(f"{owner.__module__}.{owner.__name__}.{name}")
    impl = getattr(viser._gui_handles, "_GuiHandleState", None)
    impl_fields = set(getattr(impl, "__dataclass_fields__", {}))
    for name in ("value", "uuid", "gui_api", "update_timestamp", "update_cb", "is_button"):
        if name not in impl_fields:
            problems.append(f"viser._gui_handles._GuiHandleState.{name}")
    if "_websock_interface" not in viser._gui_api.GuiApi.__init__.__code__.co_names:  # set in __init__
        problems.append("viser._gui_api.GuiApi._websock_interface")
    if not has_run_javascript():
        problems.append("viser._messages.RunJavascriptMessage(source)")
    if not callable(getattr(viser._scene_api, "_encode_image_binary", None)):
        problems.append("viser._scene_api._encode_image_binary")
    # DirectPoses: viser's window framing, the live connections, the buffer's cursors, the owner stamp.
    if not callable(getattr(_infra, "_append_aligned_buffers", None)):
        problems.append("viser.infra._infra._append_aligned_buffers")
    if "_live_connections" not in _infra.WebsockServer.__init__.__code__.co_names:
        problems.append("viser.infra._infra.WebsockServer._live_connections")
    if "_owner_id" not in viser._scene_api.SceneApi.__init__.__code__.co_names:
        problems.append("viser._scene_api.SceneApi._owner_id")
    if _infra_messages.wire_field_names(_messages.SceneNodeUpdateMessage) != ("name", "updates", "owner"):
        problems.append("viser._messages.SceneNodeUpdateMessage wire fields (name, updates, owner)")
    buffer_fields = set(getattr(_infra.AsyncMessageBuffer, "__dataclass_fields__", {}))
    for name in ("message_counter", "generator_cursors"):
        if name not in buffer_fields:
            problems.append(f"viser.infra.AsyncMessageBuffer.{name}")
    for name in ("atomic_counter", "buffer_lock", "message_event", "flush_event", "event_loop", "done"):
        if name not in buffer_fields:
            problems.append(f"viser.infra.AsyncMessageBuffer.{name}")
    return problems


# ---- scripts in a tab ----------------------------------------------------------------------------
def run_javascript(client: viser.ClientHandle, source: str) -> None:
    """Run `source` once in this tab (viser's RunJavascriptMessage, which viser itself uses to set
    up plotly). NVMP's number boxes use it for blur and focus (nvmp/web/gui.py NUMBER_BOX_JS)."""
    client._websock_connection.queue_message(_messages.RunJavascriptMessage(source=source))


def has_run_javascript() -> bool:
    """viser still has the message `run_javascript` sends (a check for an upgrade)."""
    return "source" in getattr(getattr(_messages, "RunJavascriptMessage", None), "__dataclass_fields__", {})
