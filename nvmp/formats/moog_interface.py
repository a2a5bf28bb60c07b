"""The Moog 6DOF2000E Ethernet interface: packet layouts, constants and DOF conventions.

Facts from the public hosts of the interface (document CDS7237, not public itself; see
../shared/reference/domain.md section 2): UDP, one datagram per frame at 60 Hz to the base's port
991, replies to the sender; every word 32-bit big-endian, floats IEEE-754 single.

Command packet, 32 bytes (struct ">I6fI"):

    offset  size  field
    0       4     uint32 command word (DISABLE 220 ... NEW_POSITION 130)
    4       4     float32 roll (rad)
    8       4     float32 pitch (rad)
    12      4     float32 heave (m, z down)
    16      4     float32 surge (m)
    20      4     float32 yaw (rad)
    24      4     float32 lateral (m)
    28      4     uint32 spare (0; ignored)

Reply packet, 40 bytes (struct ">III6fI"):

    0   uint32 latched fault word (bits below)
    4   uint32 discrete I/O word (INFO_BASE_AT_HOME 0x01, ...)
    8   uint32 machine-state word: low 4 bits the state, bits 0x60 the command mode (DOF 0x20)
    12  six float32 feedback, the same order and units as the command
    36  uint32 spare

This module is pure: bytes and arrays in, bytes and arrays out.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from nvmp.core.dofs import as_dofs

# ---- command words [S] ----------------------------------------------------------------------
DISABLE = 220
PARK = 210
ENGAGE = 180
START = 175
LENGTH_MODE = 172
DOF_MODE = 170
RESET = 160
INHIBIT = 150
MDA_MODE = 140
NEW_POSITION = 130
COMMAND_NAMES: dict[int, str] = {
    DISABLE: "DISABLE", PARK: "PARK", ENGAGE: "ENGAGE", START: "START", LENGTH_MODE: "LENGTH_MODE",
    DOF_MODE: "DOF_MODE", RESET: "RESET", INHIBIT: "INHIBIT", MDA_MODE: "MDA_MODE", NEW_POSITION: "NEW_POSITION",
}  # fmt: skip
# MCIS's header also names LOW_LIM_ENABLE 200 and LOW_LIM_DISABLE 190; no host uses them and their
# meaning is not public, so NVMP treats them as unknown words (INVALID_FRAME).

# ---- machine states (low 4 bits of the state word) [S] --------------------------------------
POWER_UP = 0x0
IDLE = 0x1
STANDBY = 0x2
ENGAGED = 0x3
PARKING = 0x7
FAULT1 = 0x8
FAULT2 = 0x9
FAULT3 = 0xA
DISABLED = 0xB
INHIBITED = 0xC
STATE_NAMES: dict[int, str] = {
    POWER_UP: "POWER_UP", IDLE: "IDLE", STANDBY: "STANDBY", ENGAGED: "ENGAGED", PARKING: "PARKING",
    FAULT1: "FAULT1", FAULT2: "FAULT2", FAULT3: "FAULT3", DISABLED: "DISABLED", INHIBITED: "INHIBITED",
}  # fmt: skip
FAULT_STATES = frozenset({FAULT1, FAULT2, FAULT3})
STATE_MASK = 0x0F
MODE_MASK = 0x60
MODE_DOF = 0x20  # command-mode bits of the state word in DOF mode [S: MCIS header]

# ---- latched fault bits [S] -------------------------------------------------------------------
ESTOP = 0x8000
CMD_RANGE_ERR = 0x0200
INVALID_FRAME = 0x0100
WATCHDOG = 0x0080
ENVELOPE = 0x0002
FAULT_NAMES: dict[int, str] = {
    ESTOP: "ESTOP", CMD_RANGE_ERR: "CMD_RANGE_ERR", INVALID_FRAME: "INVALID_FRAME", WATCHDOG: "WATCHDOG",
    ENVELOPE: "ENVELOPE",
}  # fmt: skip
INFO_BASE_AT_HOME = 0x01  # discrete I/O: the base is settled [S: MCIS header]

# ---- layouts ------------------------------------------------------------------------------------
COMMAND = struct.Struct(">I6fI")
REPLY = struct.Struct(">III6fI")
COMMAND_SIZE = COMMAND.size  # 32
REPLY_SIZE = REPLY.size  # 40
MOOG_DOF_NAMES: tuple[str, ...] = ("roll", "pitch", "heave", "surge", "yaw", "lateral")
PORT = 991  # the base's port on real hardware

# ---- DOF conventions ----------------------------------------------------------------------------
REVISIONS = ("E11", "E16")
# The Moog DOF k is NVMP DOF _ORDER[k] times _SIGN[k] (plus the E16 heave offset, see to_moog).
_ORDER = np.array([0, 1, 3, 4, 2, 5])  # NVMP roll, pitch, heave, surge, yaw, sway
_SIGN = np.array([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])
_INVERSE_ORDER = np.argsort(_ORDER)
# Command range of the interface in E11 terms (z down, heave 0 at the settled bottom), Moog order;
# wider than the envelope [S: MCIS MOOG6DOF2000E.h].
_RANGE_E11_LO = np.array([-0.50605, -0.57585, -0.4572, -0.381, -0.50605, -0.381])
_RANGE_E11_HI = np.array([0.50605, 0.57585, 0.0, 0.381, 0.50605, 0.381])
HEAVE_M = 2  # index of heave in Moog order
_FLOAT32_MAX = float(np.finfo(np.float32).max)


class PacketError(ValueError):
    """A datagram that is not a valid packet. `kind` is a short fixed category for counters."""

    def __init__(self, message: str, kind: str) -> None:
        super().__init__(message)
        self.kind = kind
        # A reply whose words are readable but whose feedback is not finite: the fault and state
        # words still matter to the host (an ESTOP must not be lost with the bad feedback).
        self.reply: Reply | None = None


def _check_revision(revision: str) -> None:
    if revision not in REVISIONS:
        raise ValueError(f"unknown Moog software revision {revision!r}; expected one of {', '.join(REVISIONS)}")


def to_moog(dofs: np.ndarray, revision: str = "E11", neutral_heave: float = 0.2286) -> np.ndarray:
    """NVMP DOFs (..., 6) -> Moog DOFs (..., 6): roll, pitch, heave, surge, yaw, lateral.

    Moog's frame is NVMP's rotated 180 deg about x: C = Rx(pi) = diag(1, -1, -1), so X stays
    forward, Y points right and Z down. Positions map as p' = C p: surge' = surge,
    lateral = -sway, z' = -z. An orientation maps as Q' = C Q C^T. With NVMP's
    Q = Rz(yaw) Ry(pitch) Rx(roll) and C a rotation about x itself:
    C Rx(a) C^T = Rx(a) (same axis), C Ry(a) C^T = Ry(-a) and C Rz(a) C^T = Rz(-a) (conjugating by
    a half turn about x flips the y and z axes), hence Q' = Rz(-yaw) Ry(-pitch) Rx(roll): the same
    3-2-1 form with roll unchanged and pitch, yaw negated (+pitch is nose up in Moog's frame; it
    lowers the front in NVMP's). tests/formats/test_moog_interface.py checks this with rotation matrices.
    That Moog uses the same 3-2-1 order and rotation point is NVMP's assumption [A].

    Heave: NVMP's heave is z up from the settled pose. Moog's z down gives, in software revision
    E11 (0 at the settled bottom, -0.4572 m at the top), moog_heave = -heave. Revision E16 puts 0 at
    neutral: moog_heave = E11 heave - E11 heave of neutral = -heave - (-neutral_heave)
    = neutral_heave - heave, with the platform's neutral heave (0.2286 m on the default platform).
    """
    _check_revision(revision)
    out = as_dofs(dofs)[..., _ORDER] * _SIGN
    if revision == "E16":
        out[..., HEAVE_M] += neutral_heave
    return out


def from_moog(moog: np.ndarray, revision: str = "E11", neutral_heave: float = 0.2286) -> np.ndarray:
    """Moog DOFs (..., 6) -> NVMP DOFs (..., 6); the inverse of `to_moog`."""
    _check_revision(revision)
    m = as_dofs(moog).copy()
    if revision == "E16":
        m[..., HEAVE_M] -= neutral_heave
    return (m * _SIGN)[..., _INVERSE_ORDER]


def command_range(revision: str = "E11", neutral_heave: float = 0.2286) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of what the interface accepts, Moog order and units of that revision."""
    _check_revision(revision)
    lo, hi = _RANGE_E11_LO.copy(), _RANGE_E11_HI.copy()
    if revision == "E16":
        lo[HEAVE_M] += neutral_heave
        hi[HEAVE_M] += neutral_heave
    return lo, hi


def to_float32(values: np.ndarray) -> np.ndarray:
    """Values rounded to what a float32 field carries (as float64), the way struct packs them."""
    return np.asarray(values, dtype=np.float64).astype(np.float32).astype(np.float64)


# ---- packets --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Command:
    """A decoded command packet; `dofs` (6,) in Moog order and units."""

    word: int
    dofs: np.ndarray
    spare: int = 0

    @property
    def name(self) -> str:
        return COMMAND_NAMES.get(self.word, str(self.word))


@dataclass(frozen=True, eq=False)
class Reply:
    """A decoded reply packet; `feedback` (6,) in Moog order and units."""

    faults: int
    io: int
    state_word: int
    feedback: np.ndarray
    spare: int = 0

    @property
    def state(self) -> int:
        """The machine state (low 4 bits of the state word)."""
        return self.state_word & STATE_MASK

    @property
    def state_name(self) -> str:
        return STATE_NAMES.get(self.state, f"state {self.state}")

    def fault_names(self) -> list[str]:
        return describe_faults(self.faults)


def describe_faults(faults: int) -> list[str]:
    """Names of the set fault bits (unknown bits as hex)."""
    names = [name for bit, name in FAULT_NAMES.items() if faults & bit]
    rest = faults & ~sum(FAULT_NAMES)
    if rest:
        names.append(f"0x{rest:04X}")
    return names


def float32_values(values: np.ndarray, what: str, names: tuple[str, ...] = MOOG_DOF_NAMES) -> list[float]:
    """The six values as floats for a float32 field; ValueError naming the first that is not one.
    (Shared with NVMP's own frames, nvmp/formats/net_frames.py, which pass their DOF names.)"""
    values = [float(v) for v in np.asarray(values, dtype=np.float64).reshape(-1)]
    if len(values) != 6:
        raise ValueError(f"{what}: expected 6 values, got {len(values)}")
    for name, v in zip(names, values, strict=True):
        # A non-finite value or one beyond float32 would reach the base as NaN/inf: refuse to send it.
        if not math.isfinite(v) or abs(v) > _FLOAT32_MAX:
            raise ValueError(f"{what}: {name} {v} is not a finite float32")
    return values


def encode_command(word: int, moog_dofs: np.ndarray, spare: int = 0) -> bytes:
    """The 32-byte command packet (DOFs in Moog order and units; see `to_moog`)."""
    return COMMAND.pack(word, *float32_values(moog_dofs, "command"), spare)


def check_finite(values: tuple[float, ...], prefix: str, names: tuple[str, ...] = MOOG_DOF_NAMES) -> None:
    """PacketError ('NaN in feedback yaw', kind 'nan') for the first value that is not finite."""
    for name, v in zip(names, values, strict=True):
        if v != v:
            raise PacketError(f"NaN in {prefix}{name}", "nan")
        if v in (math.inf, -math.inf):
            raise PacketError(f"infinite {prefix}{name}", "nan")


def decode_command(data: bytes) -> Command:
    """Decode a command packet; raises PacketError ('size 31, expected 32', 'NaN in pitch', ...)."""
    if len(data) != COMMAND_SIZE:
        raise PacketError(f"size {len(data)}, expected {COMMAND_SIZE}", "size")
    word, *dofs, spare = COMMAND.unpack(data)
    if word not in COMMAND_NAMES:
        raise PacketError(f"unknown command word {word}", "unknown word")
    check_finite(tuple(dofs), "")
    return Command(word, np.array(dofs), spare)


def encode_reply(faults: int, io: int, state_word: int, feedback: np.ndarray, spare: int = 0) -> bytes:
    """The 40-byte reply packet (feedback in Moog order and units)."""
    return REPLY.pack(faults, io, state_word, *float32_values(feedback, "reply"), spare)


def decode_reply(data: bytes) -> Reply:
    """Decode a reply packet; raises PacketError ('size 12, expected 40', 'NaN in feedback roll')."""
    if len(data) != REPLY_SIZE:
        raise PacketError(f"size {len(data)}, expected {REPLY_SIZE}", "size")
    faults, io, state_word, *feedback, spare = REPLY.unpack(data)
    try:
        check_finite(tuple(feedback), "feedback ")
    except PacketError as exc:
        exc.reply = Reply(faults, io, state_word, np.array(feedback), spare)
        raise
    return Reply(faults, io, state_word, np.array(feedback), spare)
