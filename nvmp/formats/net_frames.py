"""NVMP's own network input: one UDP datagram per DOF frame from another program.

Frame, 32 bytes, big-endian (struct ">4sI6f"):

    offset  size  field
    0       4     magic b"NVMP" (also tells a frame from a Moog command sent to the wrong port)
    4       4     uint32 sequence number, +1 per frame, wrapping from 2**32 - 1 to 0
    8       4     float32 roll (rad)
    12      4     float32 pitch (rad)
    16      4     float32 yaw (rad)
    20      4     float32 heave (m, z up, 0 at the settled pose; neutral 0.2286 m on the Moog)
    24      4     float32 surge (m, + forward)
    28      4     float32 sway (m, + left)

DOFs in NVMP's order, units and conventions (docs/conventions.md). No flags or spare word: a
future layout gets another magic. A frame is only a target: the receiving platform follows it
within its velocity and acceleration limits, clamped and DOF-scaled like every input, so a frame
out of range moves nothing out of range. Pure: bytes in, bytes out.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from nvmp.core.dofs import DOF_NAMES, as_dofs
from nvmp.formats.moog_interface import PacketError, check_finite, float32_values

MAGIC = b"NVMP"
FRAME = struct.Struct(">4sI6f")
FRAME_SIZE = FRAME.size  # 32


@dataclass(frozen=True, eq=False)
class Frame:
    sequence: int
    dofs: np.ndarray  # (6,) NVMP order


def encode_frame(sequence: int, dofs: np.ndarray) -> bytes:
    """One frame; `sequence` is taken modulo 2**32. Non-finite or float32-overflowing DOFs raise ValueError."""
    values = float32_values(as_dofs(dofs), "frame", DOF_NAMES)
    return FRAME.pack(MAGIC, sequence & 0xFFFFFFFF, *values)


def decode_frame(data: bytes) -> Frame:
    """Decode a frame; raises PacketError ('size 31, expected 32', 'bad magic', 'NaN in heave')."""
    if len(data) != FRAME_SIZE:
        raise PacketError(f"size {len(data)}, expected {FRAME_SIZE}", "size")
    magic, sequence, *dofs = FRAME.unpack(data)
    if magic != MAGIC:
        raise PacketError(f"bad magic {magic!r}, expected {MAGIC!r}", "magic")
    check_finite(tuple(dofs), "", DOF_NAMES)
    return Frame(sequence, np.array(dofs))


class SequenceFilter:
    """Drops duplicate and out-of-order frames by serial number arithmetic (RFC 1982, 32 bits).

    A frame is newer when (sequence - last) mod 2**32 is in [1, 2**31); a gap counts its missing
    frames as lost. A sender that restarts (its numbers jump back) would be refused forever, so
    after `resync_s` without an accepted frame any sequence number is accepted again.
    """

    def __init__(self, resync_s: float = 0.5) -> None:
        self.resync_s = float(resync_s)
        self._last: int | None = None
        self._t_last = -math.inf
        self.counters: dict[str, int] = dict.fromkeys(("accepted", "duplicate", "out of order", "lost", "resync"), 0)

    def accept(self, sequence: int, now: float) -> bool:
        """True if the frame is newer than the last accepted one (then it becomes the last)."""
        sequence &= 0xFFFFFFFF
        if self._last is not None:
            ahead = (sequence - self._last) & 0xFFFFFFFF
            if not 0 < ahead < 1 << 31:
                if now - self._t_last <= self.resync_s:
                    self.counters["duplicate" if ahead == 0 else "out of order"] += 1
                    return False
                self.counters["resync"] += 1
            else:
                self.counters["lost"] += ahead - 1
        self._last, self._t_last = sequence, now
        self.counters["accepted"] += 1
        return True

    def reset(self) -> None:
        self._last = None


class NetworkInput:
    """The "network" machine state's input: the newest in-order frame and its age.

    `receive` runs on the listener's thread (a bad datagram raises PacketError, which the UDP
    shell counts); `pose` on the simulation's. A stream that stops is stale after `stale_s` and
    `pose` returns None: the session then holds where it is rather than act on an old frame.
    """

    def __init__(self, stale_s: float = 0.25, resync_s: float = 0.5) -> None:
        self.stale_s = float(stale_s)
        self.filter = SequenceFilter(resync_s)
        self._latest: tuple[np.ndarray, float] | None = None  # replaced whole: safe across threads

    def receive(self, data: bytes, now: float) -> None:
        frame = decode_frame(data)
        if self.filter.accept(frame.sequence, now):
            self._latest = (frame.dofs, now)

    def pose(self, now: float) -> np.ndarray | None:
        """The newest frame's DOFs, or None if there is none or it is older than stale_s."""
        latest = self._latest
        if latest is None or not now - latest[1] <= self.stale_s:
            return None
        return latest[0].copy()
