"""Minimal viser 1.1.1 wire-protocol helpers for raw websocket load clients (no viser import needed).

What the server sends (viser/infra/_infra.py, `_message_producer`): ONE websocket binary frame per
"window" of messages (viser groups everything queued in ~1/60 s, or one `client.atomic()` block):

    [8 bytes]  decompressed size of the msgpack payload (little-endian uint64)
    [8 bytes]  compressed size C of the msgpack payload (little-endian uint64)
    [C bytes]  zstd-compressed msgpack map {"messages": [...], "timestampSec": float,
               "binaryBufferLengths": [int, ...]}
    [padding]  to an 8-byte boundary, then each raw binary buffer (numpy arrays), each 8-byte aligned

Each element of "messages" is a msgpack map holding the message dataclass's fields plus
"type": the Python class name ("SetPositionMessage", "SceneNodeUpdateMessage", ...). A numpy array
inside a message is replaced by the placeholder map {"__binary_index": i, "dtype": "<f4"} and its bytes
are binary buffer i (length binaryBufferLengths[i]).

What the client sends: plain (uncompressed, unframed) msgpack of one message map with its "type".
The websocket subprotocol must be "viser-v<version>" or the server closes with 1002. The server only
counts the connection as a client (on_client_connect) after its first ViewerCameraMessage.

Decoding here is deliberately shallow: msgspec decodes each message's "type" as a str, and "name",
"position" and the values of "updates" as msgspec.Raw (undecoded byte slices); every other field
(props, meshes, GUI configs) is skipped in C without building Python objects.
"""

from __future__ import annotations

import importlib.metadata

import msgspec
import zstandard


def viser_subprotocol() -> str:
    """`viser-v<installed viser version>` (1.1.1 here), read without importing viser."""
    try:
        return "viser-v" + importlib.metadata.version("viser")
    except importlib.metadata.PackageNotFoundError:
        return "viser-v1.1.1"


def raw_of(value: object) -> msgspec.Raw:
    """msgpack encoding of `value` as msgspec.Raw, to compare against undecoded fields."""
    return msgspec.Raw(msgspec.msgpack.encode(value))


_NO_RAW = msgspec.Raw(b"")  # "field absent" (a Raw field cannot be Optional in msgspec)


class WireMessage(msgspec.Struct):
    type: str
    name: msgspec.Raw = _NO_RAW
    updates: dict[str, msgspec.Raw] | None = None
    position: msgspec.Raw = _NO_RAW


class WireWindow(msgspec.Struct):
    messages: list[WireMessage]
    timestampSec: float = 0.0  # noqa: N815  (wire field name)
    binaryBufferLengths: list[int] = msgspec.field(default_factory=list)  # noqa: N815


_window_decoder = msgspec.msgpack.Decoder(WireWindow)
_zstd = zstandard.ZstdDecompressor()


def decode_window(data: bytes) -> WireWindow:
    """Decode one server->client websocket frame (header + zstd + shallow msgpack)."""
    ulen = int.from_bytes(data[0:8], "little")
    clen = int.from_bytes(data[8:16], "little")
    inner = _zstd.decompress(memoryview(data)[16 : 16 + clen], max_output_size=ulen)
    return _window_decoder.decode(inner)


def decode_window_full(data: bytes) -> dict:
    """Fully decode the msgpack part of one frame (for inspection/validation only, not per frame)."""
    ulen = int.from_bytes(data[0:8], "little")
    clen = int.from_bytes(data[8:16], "little")
    return msgspec.msgpack.decode(_zstd.decompress(memoryview(data)[16 : 16 + clen], max_output_size=ulen))


def binary_buffer(data: bytes, lengths: list[int], index: int) -> memoryview:
    """The raw bytes of binary buffer `index` in a frame (layout as in `_append_aligned_buffers`)."""
    offset = 16 + int.from_bytes(data[8:16], "little")
    view = memoryview(data)
    for i, length in enumerate(lengths):
        offset += (8 - offset % 8) % 8
        if i == index:
            return view[offset : offset + length]
        offset += length
    raise IndexError(index)


def placeholder(raw: msgspec.Raw) -> tuple[int, str] | None:
    """(binary index, dtype str) if `raw` is a binary-array placeholder, else None."""
    value = msgspec.msgpack.decode(raw)
    if isinstance(value, dict) and "__binary_index" in value and "dtype" in value:
        return int(value["__binary_index"]), str(value["dtype"])
    return None


def camera_message(width: int = 1280, height: int = 800) -> bytes:
    """A ViewerCameraMessage as a browser sends it (plain msgpack, no framing, no compression)."""
    return msgspec.msgpack.encode(
        {
            "type": "ViewerCameraMessage",
            "wxyz": (1.0, 0.0, 0.0, 0.0),
            "position": (3.0, 3.0, 2.0),
            "fov": 1.0,
            "near": 0.01,
            "far": 1000.0,
            "image_height": height,
            "image_width": width,
            "look_at": (0.0, 0.0, 0.5),
            "up_direction": (0.0, 0.0, 1.0),
        }
    )
