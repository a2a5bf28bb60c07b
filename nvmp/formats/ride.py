"""Ride files: the Moog-style 16-bit binary format and NVMP's ride CSV, both ways.

A ride is a sequence of frames, one every 1/`rate_hz` s (60 Hz for Moog rides), each the six DOFs.
In memory (`Ride.dofs`) frames are always NVMP order roll, pitch, yaw (rad), heave, surge, sway (m),
SI units, heave measured up from the settled position (see nvmp.core.dofs and docs/conventions.md).
The codecs are pure functions on bytes and str; `read_ride`, `write_ride` and `decode_upload` are
thin wrappers for files and browser uploads. Every problem with the input raises `RideError`, whose
message is one line "<source>: <problem>" naming the file and what is wrong with it.

Binary format
-------------
Moog's ride ("joystick") file layout is not public (domain.md sections 1-2). What is known: each
DOF is a 16-bit unsigned value 0..65535 per 1/60 s frame. Everything else below is an assumption
[A] of NVMP, and every choice is a field of `RideLayout`. Wherever a function takes `layout=None`,
that means the platform's own [ride] table (`platform.ride_layout`, validated by
`RideLayout.from_dict`) if it has one, else NVMP's defaults (`platform_layout`):

    file    = [NVMP header, only if layout.header == "nvmp"] frame*      (nothing else, no padding)
    frame   = 6 x uint16, 12 bytes, in layout.channel_order, byte order layout.byte_order
    channel_order "moog"  (default): roll, pitch, heave, surge, yaw, sway   (Moog's channel order)
    channel_order "paper":           roll, pitch, yaw, heave, surge, sway   (NVMP order)
    byte_order "big" (default) or "little"

Mapping of a count c (0..65535) to a DOF, one linear map per DOF with mid-scale = neutral [A]:

    dof = neutral + (c - 32767.5) / 32767.5 * span
    c   = clip(round_half_even((dof - neutral) * (32767.5 / span) + 32767.5), 0, 65535)

so count 0 is neutral - span, 65535 is neutral + span, and the quantisation step is 2 * span / 65535.
`span` is a per-DOF half-range (NVMP order); by default (layout.span None) it is, from the platform,

    span = max(dof_max - neutral, neutral - dof_min)

i.e. the larger side of the software excursion range about neutral. That keeps mid-scale at neutral
even for asymmetric ranges (the 6DOF2000E's surge is -0.241..+0.259 m: span 0.259 m) and makes the
whole software range representable; on the narrow side the counts reach a little past the limit
(those values decode outside the software range, which the scaling then handles). For the default
6DOF2000E the spans are roll 0.3665 rad, pitch and yaw 0.3840 rad, heave 0.178 m, surge and sway
0.259 m: steps of 11.2 (roll), 11.7 (pitch, yaw) microradians, 5.4 (heave) and 7.9 (surge, sway)
micrometres. Values outside neutral +- span are
clipped to 0 or 65535 when encoding; NaN and infinity cannot be encoded and raise RideError.
Note that neutral itself lies half-way between counts 32767 and 32768: it encodes to 32768
(round half to even) and reads back as neutral + half a step.

Counts increase with NVMP's positive direction for every DOF. Moog's own interface is z-down with
Y right (its pitch, yaw, sway and heave have the opposite sign, docs/conventions.md); whether its
ride files follow that is not known, so no sign flip is applied [A].

Optional NVMP header (layout.header == "nvmp"; NVMP's own, not Moog's), always big-endian whatever
the frames' byte order, 26 bytes + the title, then the frames:

    offset  size  field
         0     8  magic, the ASCII bytes "NVMPRIDE"
         8     2  version, uint16 = 1
        10     1  byte order of the frames: 0 = big, 1 = little
        11     1  channel order of the frames: 0 = moog, 1 = paper
        12     8  frame rate in Hz, IEEE-754 float64 (finite, > 0)
        20     4  frame count, uint32 (must equal the frames that follow)
        24     2  title length L in bytes, uint16
        26     L  title, UTF-8
      26+L  12*n  the frames

Reading is never automatic: the caller says whether a header is there. The decoder still checks:
the magic in a file read with header="none" (or its absence with header="nvmp") is an error, and
so are a header whose byte order or channel order differs from the layout, or whose frame count
differs from the data. A headerless file carries no rate: it is layout.rate_hz (60 by default),
and encoding a ride of another rate without a header is an error rather than a silent speed-up.

CSV format
----------
    # title: Daytona            optional comment lines first ('#'); other comments are ignored
    # rate_hz: 60.0
    time,roll,pitch,yaw,heave,surge,sway
    0.0,0.01,...

A header row naming the columns is required; columns are found by name (case-insensitive, any
order, extra columns ignored; delimiter ',' or else tab or ';' as the header row uses). SI units,
NVMP conventions. "time" (s) is optional: if present the rate is inferred from it and every step
must be within 1 % of the mean step (a "# rate_hz" comment, if consistent with the time column,
gives the exact value); without it the rate is the "# rate_hz" comment, else the `rate_hz`
argument, else 60 Hz. The writer emits repr floats, so CSV round trips are bit-exact. A title that
is not plain one-line text is written as a JSON string literal.

Sane rides only: every decoder returns, and every encoder accepts, only a ride whose rate is from
MIN_RATE_HZ to MAX_RATE_HZ (0.001 Hz to 1 MHz: period, duration and times stay finite; a rate of
1e-320 Hz or a time column up to 1e308 s is refused) and whose DOFs are finite and within
+-MAX_DOF_ABS (1e6 rad or m: the analysis' differences cannot overflow). Anything else raises
RideError, so every file NVMP writes, NVMP reads back.

Files and uploads are refused before reading when larger than `max_bytes` (MAX_RIDE_BYTES, 100 MB,
by default; a 45-minute ride is about 2 MB binary, 15 MB CSV). The format comes from the name's
suffix (any case): CSV_SUFFIXES (.csv, .txt) are CSV, BINARY_SUFFIXES (.ride, .bin, .moog, .dat)
binary; `fmt` overrides it. Reading a file of any other suffix (or none) looks at the content:
an NVMP header, or anything that is not UTF-8 text without control characters, is binary, text
is CSV (so a few bytes of junk text are refused as CSV, not read as frames). Writing to an
unknown suffix without `fmt` is refused.
"""

from __future__ import annotations

import csv
import io
import json
import math
import numbers
import struct
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Literal

import numpy as np

from nvmp.core.dofs import DOF_NAMES, HEAVE, PITCH, ROLL, SURGE, SWAY, YAW, as_dofs

MAX_RIDE_BYTES: int = 100 * 1024 * 1024  # a 45-min ride is ~2 MB binary, ~15 MB CSV
# A sane ride (what every decoder returns and every encoder accepts): its rate within these
# bounds, so period, duration and time column stay finite and normal (1e-320 Hz overflows 1/rate),
# and every DOF within +-MAX_DOF_ABS (rad or m), so the analysis' differences of it cannot overflow.
MIN_RATE_HZ: float = 1e-3
MAX_RATE_HZ: float = 1e6
MAX_DOF_ABS: float = 1e6
#: File-name suffixes (lower case) and the format they mean; any other suffix is unknown.
CSV_SUFFIXES: tuple[str, ...] = (".csv", ".txt")
BINARY_SUFFIXES: tuple[str, ...] = (".ride", ".bin", ".moog", ".dat")

#: For each channel of a Moog-order frame, the NVMP DOF index it carries.
MOOG_CHANNELS: tuple[int, ...] = (ROLL, PITCH, HEAVE, SURGE, YAW, SWAY)
#: The same for "paper" order (identity).
PAPER_CHANNELS: tuple[int, ...] = (ROLL, PITCH, YAW, HEAVE, SURGE, SWAY)
CHANNEL_NAMES: dict[str, tuple[str, ...]] = {
    "moog": tuple(DOF_NAMES[i] for i in MOOG_CHANNELS),
    "paper": tuple(DOF_NAMES[i] for i in PAPER_CHANNELS),
}

MAGIC = b"NVMPRIDE"
HEADER_VERSION = 1
HEADER_STRUCT = struct.Struct(">8sHBBdIH")  # magic, version, byte order, channel order, rate, frames, title len
HEADER_SIZE = HEADER_STRUCT.size  # 26
FRAME_BYTES = 12
CSV_COLUMNS: tuple[str, ...] = ("time", *DOF_NAMES)

_MID = 32767.5
_MB = 1024 * 1024
_BYTE_ORDERS = ("big", "little")
_CHANNEL_ORDERS = ("moog", "paper")
_HEADERS = ("none", "nvmp")
_CHANNELS = {"moog": np.array(MOOG_CHANNELS), "paper": np.array(PAPER_CHANNELS)}  # NVMP index per channel
_INVERSE = {k: np.argsort(v) for k, v in _CHANNELS.items()}  # channel per NVMP index
_LAYOUT_KEYS = ("byte_order", "channel_order", "header", "rate_hz", "span")
_MIN_SPAN = 1e-9
_CSV_BLOCK_ROWS = 65536
_RATE_TOLERANCE = 0.01  # time-column steps and rate comments must agree within 1 %
_HEADERLESS_RATE_TOLERANCE = 1e-6


class RideError(ValueError):
    """A ride that cannot be read or written. str(e) = "<source>: <problem>", one line.

    Raise as RideError(source, problem) (then `.source` and `.problem` are set), or with a single
    ready message RideError("file.ride: problem").
    """

    def __init__(self, source: str, problem: str | None = None) -> None:
        if problem is None:
            self.source, self.problem = "", str(source)
            super().__init__(str(source))
        else:
            self.source, self.problem = str(source), problem
            super().__init__(f"{source}: {problem}")


# ---- layout ------------------------------------------------------------------------------------
def _is_number(value: object) -> bool:
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, numbers.Real) and math.isfinite(value)


def _sane_rate(value: object) -> bool:
    return _is_number(value) and MIN_RATE_HZ <= value <= MAX_RATE_HZ


_RATE_RANGE = f"a number from {MIN_RATE_HZ:g} to {MAX_RATE_HZ:g} Hz"


def _is_span(value: object) -> bool:
    return _is_number(value) and _MIN_SPAN <= value <= MAX_DOF_ABS / 2


def _check_layout(values: dict, source: str) -> dict:
    """Validated, normalised RideLayout fields; errors name the key."""
    out = {}
    for key, allowed in (("byte_order", _BYTE_ORDERS), ("channel_order", _CHANNEL_ORDERS), ("header", _HEADERS)):
        value = values[key]
        if not isinstance(value, str) or value not in allowed:
            choices = " or ".join(repr(a) for a in allowed)
            raise RideError(source, f"{key}: expected {choices}, got {value!r}")
        out[key] = value
    rate = values["rate_hz"]
    if not _sane_rate(rate):
        raise RideError(source, f"rate_hz: expected {_RATE_RANGE}, got {rate!r}")
    out["rate_hz"] = float(rate)
    span = values["span"]
    if span is not None:
        if isinstance(span, np.ndarray):
            span = span.tolist()
        # Bounded both ways: a subnormal span makes 32767.5 / span infinite, a huge one decodes past MAX_DOF_ABS.
        if not isinstance(span, (list, tuple)) or len(span) != 6 or not all(_is_span(v) for v in span):
            raise RideError(
                source,
                f"span: expected 6 numbers from {_MIN_SPAN:g} to {MAX_DOF_ABS / 2:g} ({', '.join(DOF_NAMES)}) "
                f"or none, got {span!r}",
            )
        span = tuple(float(v) for v in span)
    out["span"] = span
    return out


@dataclass(frozen=True)
class RideLayout:
    """How a binary ride file is laid out (module docstring); every field is validated."""

    byte_order: Literal["big", "little"] = "big"
    channel_order: Literal["moog", "paper"] = "moog"  # moog: roll, pitch, heave, surge, yaw, sway
    header: Literal["none", "nvmp"] = "none"
    rate_hz: float = 60.0  # the rate of headerless files (an NVMP header carries its own)
    span: tuple[float, ...] | None = None  # per-DOF half-range (NVMP order); None = from the platform

    def __post_init__(self) -> None:
        values = _check_layout({k: getattr(self, k) for k in _LAYOUT_KEYS}, "layout")
        for key, value in values.items():
            object.__setattr__(self, key, value)

    @classmethod
    def from_dict(cls, d: dict, source: str = "layout") -> RideLayout:
        """A layout from a plain dict (JSON, a TOML table); missing keys take the defaults.

        `span` may be missing or None (from the platform). Errors name `source` and the key.
        """
        if not isinstance(d, dict):
            raise RideError(source, f"expected a table of layout options, got {d!r}")
        for key in d:
            if key not in _LAYOUT_KEYS:
                raise RideError(source, f"{key}: unknown key (expected one of: {', '.join(_LAYOUT_KEYS)})")
        defaults = cls()
        values = {k: d.get(k, getattr(defaults, k)) for k in _LAYOUT_KEYS}
        return cls(**_check_layout(values, source))

    def to_dict(self) -> dict:
        """Plain-Python fields; `span` is left out when None (TOML has no null)."""
        out: dict = {"byte_order": self.byte_order, "channel_order": self.channel_order, "header": self.header}
        out["rate_hz"] = self.rate_hz
        if self.span is not None:
            out["span"] = list(self.span)
        return out


_DEFAULT_LAYOUT = RideLayout()


# ---- the ride ----------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Ride:
    """Frames of six DOFs (NVMP order, SI units, heave from settled) at a constant rate."""

    dofs: np.ndarray  # (frames, 6) float64, a read-only private copy
    rate_hz: float = 60.0
    title: str = ""

    def __post_init__(self) -> None:
        dofs = np.array(as_dofs(self.dofs), dtype=np.float64, order="C")  # a private copy
        if dofs.ndim != 2:
            raise RideError("<ride>", f"expected dofs of shape (frames, 6), got {dofs.shape}")
        self._settle(dofs)

    def _settle(self, dofs: np.ndarray) -> None:
        dofs.setflags(write=False)
        object.__setattr__(self, "dofs", dofs)
        if not _sane_rate(self.rate_hz):
            raise RideError("<ride>", f"rate_hz must be {_RATE_RANGE}, got {self.rate_hz!r}")
        object.__setattr__(self, "rate_hz", float(self.rate_hz))
        if not isinstance(self.title, str):
            raise RideError("<ride>", f"title must be a string, got {self.title!r}")

    @classmethod
    def _adopt(cls, dofs: np.ndarray, rate_hz: float, title: str) -> Ride:
        """A Ride around a fresh (frames, 6) float64 array nobody else holds (no copy)."""
        ride = cls.__new__(cls)
        object.__setattr__(ride, "rate_hz", rate_hz)
        object.__setattr__(ride, "title", title)
        ride._settle(dofs)
        return ride

    @property
    def frames(self) -> int:
        return int(self.dofs.shape[0])

    @property
    def duration_s(self) -> float:
        """frames / rate_hz (each frame lasts one period)."""
        return self.frames / self.rate_hz


# ---- the 16-bit mapping ------------------------------------------------------------------------
_BLOCK_ROWS = 512  # per-DOF arithmetic on (n, 6) in blocks of rows: numpy is slow on a length-6 inner axis


def _per_dof(ufunc: np.ufunc, x: np.ndarray, vec: np.ndarray, out: np.ndarray | None = None) -> None:
    """out[..., j] = ufunc(x[..., j], vec[j]) for C-contiguous float64 x and out (..., 6); out=None: in place."""
    out = x if out is None else out
    flat, dest = x.reshape(-1), out.reshape(-1)
    block = 6 * _BLOCK_ROWS
    whole = flat.size // block * block
    if whole:
        ufunc(flat[:whole].reshape(-1, block), np.tile(vec, _BLOCK_ROWS), out=dest[:whole].reshape(-1, block))
    ufunc(flat[whole:].reshape(-1, 6), vec, out=dest[whole:].reshape(-1, 6))


def platform_layout(platform: object, layout: RideLayout | None = None) -> RideLayout:
    """`layout` if given, else the platform's [ride] table (`platform.ride_layout`), else NVMP's defaults."""
    if layout is not None:
        return layout
    table = getattr(platform, "ride_layout", None)
    if not table:
        return _DEFAULT_LAYOUT
    return RideLayout.from_dict(dict(table), source=f"platform {getattr(platform, 'name', '')!r} [ride]")


def ride_span(platform: object, layout: RideLayout | None = None) -> np.ndarray:
    """(6,) half-range of the 16-bit mapping, NVMP order: layout.span, or from the platform's limits."""
    layout = platform_layout(platform, layout)
    if layout.span is not None:
        return np.array(layout.span, dtype=np.float64)
    neutral = np.asarray(platform.neutral, dtype=np.float64)
    return np.maximum(np.asarray(platform.dof_max) - neutral, neutral - np.asarray(platform.dof_min))


def _first_non_finite(dofs: np.ndarray, source: str) -> None:
    finite = np.isfinite(dofs)
    if not finite.all():
        frame, dof = (int(i) for i in np.argwhere(~finite)[0])
        bad = int((~finite).sum())
        raise RideError(
            source,
            f"frame {frame} {DOF_NAMES[dof]} is {float(dofs[frame, dof])!r}: NaN and infinity cannot be encoded "
            f"({bad} such value(s))",
        )


def _check_writable(ride: Ride, source: str) -> None:
    """Refuse a ride NVMP could not read back: no frames, NaN or infinity, a DOF beyond MAX_DOF_ABS."""
    if ride.frames == 0:
        raise RideError(source, "the ride has no frames to write")
    _first_non_finite(ride.dofs, source)
    sane = np.abs(ride.dofs) <= MAX_DOF_ABS
    if not sane.all():
        frame, dof = (int(i) for i in np.argwhere(~sane)[0])
        raise RideError(
            source,
            f"frame {frame} {DOF_NAMES[dof]} is {float(ride.dofs[frame, dof])!r}: beyond +-{MAX_DOF_ABS:g}, "
            "which no ride file NVMP reads may hold",
        )


def dofs_to_counts(dofs: np.ndarray, platform: object, layout: RideLayout | None = None) -> np.ndarray:
    """DOFs (..., 6), NVMP order -> uint16 counts, same shape and order (rounded half to even, clipped).

    c = clip(rint((dof - neutral) * (32767.5 / span) + 32767.5), 0, 65535). The channel order is
    applied only by the binary codec: these counts are per NVMP DOF. NaN or infinity raises RideError.
    """
    layout = platform_layout(platform, layout)
    dofs = np.ascontiguousarray(as_dofs(dofs), dtype=np.float64)
    _first_non_finite(dofs.reshape(-1, 6), "<dofs>")
    x = np.empty_like(dofs)
    _per_dof(np.subtract, dofs, np.asarray(platform.neutral, dtype=np.float64), out=x)
    _per_dof(np.multiply, x, _MID / ride_span(platform, layout))
    x += _MID
    np.rint(x, out=x)
    np.clip(x, 0, 65535, out=x)
    return x.astype(np.uint16)


def counts_to_dofs(counts: np.ndarray, platform: object, layout: RideLayout | None = None) -> np.ndarray:
    """Counts (..., 6), NVMP order (any numeric dtype) -> DOFs float64: neutral + (c - 32767.5) / 32767.5 * span."""
    layout = platform_layout(platform, layout)
    counts = np.asarray(counts)
    if counts.ndim == 0 or counts.shape[-1] != 6:
        raise ValueError(f"expected counts with a last axis of 6, got shape {counts.shape}")
    x = np.empty(counts.shape, dtype=np.float64)
    np.subtract(counts, _MID, out=x)
    x /= _MID
    _per_dof(np.multiply, x, ride_span(platform, layout))
    _per_dof(np.add, x, np.asarray(platform.neutral, dtype=np.float64))
    return x


# ---- binary ------------------------------------------------------------------------------------
def _dtype(layout: RideLayout) -> str:
    return ">u2" if layout.byte_order == "big" else "<u2"


def _encode_binary(ride: Ride, platform: object, layout: RideLayout, source: str) -> bytes:
    if ride.frames == 0:
        raise RideError(source, "the ride has no frames to write")
    _first_non_finite(ride.dofs, source)  # out-of-range values clip to the 16-bit range: still readable
    head = b""
    if layout.header == "nvmp":
        title = ride.title.encode("utf-8", "replace")
        if len(title) > 0xFFFF:
            raise RideError(source, f"title is {len(title)} bytes of UTF-8; the NVMP header holds at most 65535")
        if ride.frames > 0xFFFFFFFF:
            raise RideError(source, f"{ride.frames} frames; the NVMP header counts at most {0xFFFFFFFF}")
        flags = (_BYTE_ORDERS.index(layout.byte_order), _CHANNEL_ORDERS.index(layout.channel_order))
        head = HEADER_STRUCT.pack(MAGIC, HEADER_VERSION, *flags, ride.rate_hz, ride.frames, len(title)) + title
    elif abs(ride.rate_hz - layout.rate_hz) > _HEADERLESS_RATE_TOLERANCE * layout.rate_hz:
        raise RideError(
            source,
            f"the ride is at {ride.rate_hz:g} Hz but a headerless file has no rate field and would play at the "
            f"layout's {layout.rate_hz:g} Hz: set the layout's rate_hz to {ride.rate_hz:g} or use header 'nvmp'",
        )
    counts = dofs_to_counts(ride.dofs, platform, layout)
    if layout.channel_order != "paper":
        counts = np.take(counts, _CHANNELS[layout.channel_order], axis=1)  # C order (fancy indexing gives F)
    return head + counts.astype(_dtype(layout), copy=False).tobytes()


def encode_binary(ride: Ride, platform: object, layout: RideLayout | None = None) -> bytes:
    """The ride as a binary ride file (module docstring); NaN/inf, no frames or a lost rate raise RideError."""
    return _encode_binary(ride, platform, platform_layout(platform, layout), _ride_source(ride))


def _ride_source(ride: Ride) -> str:
    return f"ride {ride.title!r}" if ride.title else "<ride>"


def _parse_header(data: memoryview, layout: RideLayout, source: str) -> tuple[float, int, str, int]:
    """(rate, frame count, title, header length) of an NVMP header, checked against the layout."""
    if bytes(data[:8]) != MAGIC:
        found = bytes(data[:8])
        raise RideError(
            source,
            f"no NVMP ride header (expected {MAGIC.decode()!r} at byte 0, found {found!r}); "
            "for a headerless file use header 'none'",
        )
    if len(data) < HEADER_SIZE:
        raise RideError(source, f"NVMP ride header is cut short: {len(data)} bytes, the header needs {HEADER_SIZE}")
    _, version, order, channels, rate, frames, title_len = HEADER_STRUCT.unpack_from(data)
    if version != HEADER_VERSION:
        raise RideError(
            source, f"NVMP ride header version {version} is not supported (this NVMP reads {HEADER_VERSION})"
        )
    if order >= len(_BYTE_ORDERS):
        raise RideError(source, f"NVMP ride header: byte order code {order} is not 0 (big) or 1 (little)")
    if channels >= len(_CHANNEL_ORDERS):
        raise RideError(source, f"NVMP ride header: channel order code {channels} is not 0 (moog) or 1 (paper)")
    if _BYTE_ORDERS[order] != layout.byte_order:
        raise RideError(
            source, f"the header says {_BYTE_ORDERS[order]}-endian frames but the layout says {layout.byte_order}"
        )
    if _CHANNEL_ORDERS[channels] != layout.channel_order:
        raise RideError(
            source,
            f"the header says channel order {_CHANNEL_ORDERS[channels]!r} but the layout says {layout.channel_order!r}",
        )
    if not _sane_rate(rate):
        raise RideError(source, f"NVMP ride header: frame rate {rate!r} Hz is not {_RATE_RANGE}")
    end = HEADER_SIZE + title_len
    if len(data) < end:
        raise RideError(source, f"NVMP ride header is cut short: the title needs {end} bytes, the file has {len(data)}")
    try:
        title = bytes(data[HEADER_SIZE:end]).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RideError(source, f"NVMP ride header: title is not UTF-8 (byte {HEADER_SIZE + exc.start})") from None
    return rate, frames, title, end


def decode_binary(
    data: bytes,
    platform: object,
    layout: RideLayout | None = None,
    source: str = "<ride>",
    title: str | None = None,
) -> Ride:
    """A binary ride file -> Ride. `title` is used when the file has none (headerless, or an empty title)."""
    layout = platform_layout(platform, layout)
    view = memoryview(data).cast("B")
    if len(view) == 0:
        raise RideError(source, "empty (0 bytes)")
    rate, expected, file_title, start = layout.rate_hz, None, "", 0
    if layout.header == "nvmp":
        rate, expected, file_title, start = _parse_header(view, layout, source)
    elif bytes(view[:8]) == MAGIC:
        raise RideError(source, "starts with an NVMP ride header but the layout says header 'none': use header 'nvmp'")
    size = len(view) - start
    whole, left = divmod(size, FRAME_BYTES)
    where = " after the header" if start else ""
    if left:
        raise RideError(
            source,
            f"{size} bytes{where} is not a whole number of {FRAME_BYTES}-byte frames: "
            f"{whole} whole frame(s) and {left} byte(s) left over",
        )
    if whole == 0:
        raise RideError(source, f"no frames{where} (empty)")
    if expected is not None and expected != whole:
        raise RideError(source, f"the header says {expected} frames but the file holds {whole}")
    words = np.frombuffer(view, dtype=_dtype(layout), offset=start).reshape(whole, 6)
    if layout.channel_order != "paper":
        words = np.take(words, _INVERSE[layout.channel_order], axis=1)  # to NVMP order, C order (not [:, idx]: F)
    return Ride._adopt(counts_to_dofs(words, platform, layout), rate, file_title or (title or ""))


# ---- CSV ---------------------------------------------------------------------------------------
def _plain_title(title: str) -> bool:
    return title == title.strip() and title.isprintable() and not title.startswith('"')


def title_comment(title: str) -> str:
    """'# title: <title>\\n', the title as a JSON string literal unless it is plain one-line text.

    Never more than one line, whatever the title holds (a newline in it cannot inject a line).
    """
    title = title.encode("utf-8", "replace").decode("utf-8")
    return f"# title: {title if _plain_title(title) else json.dumps(title, ensure_ascii=False)}\n"


def encode_csv(ride: Ride) -> str:
    """The ride as NVMP ride CSV (module docstring): comments, header row, time + six DOFs, repr floats.

    A ride NVMP could not read back (no frames, NaN or infinity, a DOF beyond MAX_DOF_ABS) raises
    RideError instead; the rate is sane by construction, so every time is finite.
    """
    _check_writable(ride, _ride_source(ride))
    out = io.StringIO()
    if ride.title:
        out.write(title_comment(ride.title))
    out.write(f"# rate_hz: {ride.rate_hz!r}\n")
    writer = csv.writer(out, lineterminator="\n")  # floats never need quoting; the csv module says so
    writer.writerow(CSV_COLUMNS)
    columns = [(np.arange(ride.frames) / ride.rate_hz).tolist(), *ride.dofs.T.tolist()]
    writer.writerows(zip(*columns, strict=True))  # the csv module writes floats as repr: bit-exact
    return out.getvalue()


def _comment(text: str, key: str) -> str | None:
    """The value of a '# key: value' comment line, else None."""
    body = text[1:].strip()
    name, sep, value = body.partition(":")
    if sep and name.strip().lower() == key:
        return value.strip()
    return None


def _title_value(value: str) -> str:
    if value.startswith('"'):
        try:
            decoded = json.loads(value)
        except ValueError:
            return value
        if isinstance(decoded, str):
            return decoded
    return value


def _split_header(line: str) -> tuple[str, list[str]]:
    delimiter = next((d for d in (",", "\t", ";") if d in line), ",")
    return delimiter, [f.strip().strip('"').strip().lower() for f in line.split(delimiter)]


def _rate_comment(value: str, source: str, lineno: int) -> float:
    try:
        rate = float(value)
    except ValueError:
        rate = math.nan
    if not _sane_rate(rate):
        raise RideError(source, f"line {lineno}: rate_hz {value!r} is not {_RATE_RANGE}")
    return rate


def _column(values: list[str], lines: list[int], name: str, number: int, source: str) -> np.ndarray:
    try:
        column = np.fromiter(map(float, values), dtype=np.float64, count=len(values))
    except ValueError:
        for value, lineno in zip(values, lines, strict=True):
            try:
                float(value)
            except ValueError:
                raise RideError(
                    source, f"line {lineno}, column {number} ({name}): not a number: {value.strip()[:40]!r}"
                ) from None
        raise  # pragma: no cover - float() failed on the whole column but on no single value
    finite = np.isfinite(column)
    if not finite.all():
        i = int(np.argmin(finite))
        raise RideError(
            source, f"line {lines[i]}, column {number} ({name}): {values[i].strip()[:40]!r} (NaN or infinity)"
        )
    if name != "time":
        sane = np.abs(column) <= MAX_DOF_ABS
        if not sane.all():
            i = int(np.argmin(sane))
            raise RideError(
                source, f"line {lines[i]}, column {number} ({name}): {values[i].strip()[:40]!r} is beyond "
                f"+-{MAX_DOF_ABS:g} (not a DOF in rad or m)",
            )  # fmt: skip
    return column


def decode_csv(text: str, source: str = "<ride>", rate_hz: float | None = None) -> Ride:
    """NVMP ride CSV text -> Ride (module docstring). Every problem raises RideError naming line and column."""
    if rate_hz is not None and not _sane_rate(rate_hz):
        raise RideError(source, f"rate_hz must be {_RATE_RANGE}, got {rate_hz!r}")
    if not text.strip():
        raise RideError(source, "empty (no header row, no frames)")
    lines = text.split("\n")
    title, rate_comment, header_line = "", None, 0
    names: list[str] = []
    delimiter = ","
    i = 0
    for i, raw in enumerate(lines):  # noqa: B007 - i is where the frames start
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            if (value := _comment(line, "title")) is not None:
                title = _title_value(value)
            elif (value := _comment(line, "rate_hz")) is not None:
                rate_comment = (_rate_comment(value, source, i + 1), i + 1)
            continue
        header_line = i + 1
        delimiter, names = _split_header(line)
        break
    if not header_line:
        raise RideError(source, "no header row (expected a row naming the columns " + ",".join(CSV_COLUMNS) + ")")
    wanted = {}
    for name in CSV_COLUMNS:
        found = [j for j, n in enumerate(names) if n == name]
        if len(found) > 1:
            raise RideError(source, f"line {header_line}: column {name!r} appears {len(found)} times")
        if found:
            wanted[name] = found[0]
        elif name != "time":
            shown = ",".join(names)[:80]
            raise RideError(
                source, f"line {header_line}: the header row has no {name!r} column (found: {shown!r}; "
                f"expected {','.join(CSV_COLUMNS)}, time optional)",
            )  # fmt: skip

    width = len(names)
    # Parsed in blocks of rows: the fields of a whole 100 MB file as Python strings took ~15x its size.
    parts: dict[str, list[np.ndarray]] = {name: [] for name in wanted}
    line_parts: list[np.ndarray] = []
    rows: list[list[str]] = []
    linenos: list[int] = []

    def parse_block() -> None:
        for name, j in wanted.items():
            parts[name].append(_column([r[j] for r in rows], linenos, name, j + 1, source))
        line_parts.append(np.array(linenos, dtype=np.int64))
        rows.clear()
        linenos.clear()

    for lineno, raw in enumerate(lines[i + 1 :], start=i + 2):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split(delimiter)
        if len(fields) != width:
            raise RideError(
                source, f"line {lineno}: expected {width} fields as in the header row (line {header_line}), "
                f"got {len(fields)}",
            )  # fmt: skip
        rows.append(fields)
        linenos.append(lineno)
        if len(rows) >= _CSV_BLOCK_ROWS:
            parse_block()
    if rows:
        parse_block()
    if not line_parts:
        raise RideError(source, f"no frames after the header row (line {header_line})")
    del lines
    columns = {name: np.concatenate(arrays) for name, arrays in parts.items()}
    all_lines = np.concatenate(line_parts)
    dofs = np.stack([columns[name] for name in DOF_NAMES], axis=1)
    rate = rate_comment[0] if rate_comment else (rate_hz if rate_hz is not None else 60.0)
    if "time" in columns and len(all_lines) > 1:
        rate = _rate_from_time(columns["time"], all_lines, wanted["time"] + 1, rate_comment, source)
    return Ride._adopt(dofs, float(rate), title)


def _rate_from_time(
    time: np.ndarray, linenos: np.ndarray, number: int, rate_comment: tuple[float, int] | None, source: str
) -> float:
    first, last = float(time[0]), float(time[-1])
    span = last - first
    if not span > 0:
        raise RideError(source, f"column {number} (time): time does not increase (line {linenos[0]} to {linenos[-1]})")
    mean = span / (len(time) - 1)
    rate = 1.0 / mean if mean > 0 else math.inf
    if not math.isfinite(span) or not math.isfinite(rate):
        raise RideError(source, f"column {number} (time): cannot infer a frame rate from {first!r} .. {last!r} s")
    if not _sane_rate(rate):
        raise RideError(
            source,
            f"lines {linenos[0]}-{linenos[-1]}, column {number} (time): {len(time)} frames from {first!r} to "
            f"{last!r} s are {rate:.6g} Hz, not {_RATE_RANGE}",
        )
    with np.errstate(over="ignore", invalid="ignore"):
        off = ~(np.abs(np.diff(time) - mean) <= _RATE_TOLERANCE * mean)
    if off.any():
        k = int(np.argmax(off))
        raise RideError(
            source,
            f"line {linenos[k + 1]}, column {number} (time): step {float(time[k + 1] - time[k])!r} s differs from "
            f"the mean step {mean:.6g} s by more than 1 % (frames must be evenly spaced)",
        )
    if rate_comment is not None:
        stated, line = rate_comment
        if abs(stated - rate) > _RATE_TOLERANCE * rate:
            raise RideError(source, f"line {line}: rate_hz {stated:g} disagrees with the time column ({rate:.6g} Hz)")
        return stated
    return rate


# ---- files and uploads -------------------------------------------------------------------------
def detect_format(path_or_name: str | Path) -> str | None:
    """The format a file name's suffix (any case) says: 'csv' (CSV_SUFFIXES), 'binary' (BINARY_SUFFIXES), else None."""
    suffix = PurePosixPath(str(path_or_name).replace("\\", "/")).suffix.lower()
    if suffix in CSV_SUFFIXES:
        return "csv"
    return "binary" if suffix in BINARY_SUFFIXES else None


def known_suffixes() -> str:
    """'.csv, .txt (CSV); .ride, .bin, .moog (binary)', for error messages and help."""
    return f"{', '.join(CSV_SUFFIXES)} (CSV); {', '.join(BINARY_SUFFIXES)} (binary)"


def _looks_like_text(data: bytes) -> bool:
    """UTF-8 (a BOM allowed) with no control character but tab, CR, LF: a text file, not 16-bit counts.

    A real binary ride almost never is: mid-scale is 0x8000, and a lone 0x80 byte is not UTF-8.
    """
    raw = bytes(data)
    if raw.translate(None, _NOT_CONTROL):  # what is left are the control bytes (never inside UTF-8 sequences)
        return False
    try:
        raw.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return True


_NOT_CONTROL = bytes(b for b in range(256) if not (b < 32 or b == 127) or b in b"\t\n\r")


def _format(fmt: str | None, name: str | Path, source: str) -> str | None:
    """`fmt` checked, else the suffix's format (None: unknown suffix, sniff the content when reading)."""
    if fmt is None:
        return detect_format(name)
    if fmt not in ("csv", "binary"):
        raise RideError(source, f"unknown ride format {fmt!r} (expected 'csv' or 'binary')")
    return fmt


def _too_big(size: int, max_bytes: int) -> str:
    return f"{size / _MB:.1f} MB is over the {max_bytes / _MB:.1f} MB limit for ride files"


def _decode(
    data: bytes, fmt: str, platform: object, layout: RideLayout | None, source: str, default_title: str
) -> Ride:
    layout = platform_layout(platform, layout)
    if fmt is None:  # unknown suffix: NVMP's header or anything not text is binary, text is CSV
        fmt = "binary" if bytes(data[: len(MAGIC)]) == MAGIC or not _looks_like_text(data) else "csv"
    if fmt == "binary":
        return decode_binary(data, platform, layout, source=source, title=default_title)
    if len(data) == 0:
        raise RideError(source, "empty (0 bytes)")
    try:
        text = bytes(data).decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raw = bytes(data)
        line = raw.count(b"\n", 0, exc.start) + 1
        column = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        raise RideError(
            source, f"line {line}, column {column}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})"
        ) from None
    ride = decode_csv(text, source=source, rate_hz=layout.rate_hz)
    if not ride.title and default_title:
        ride = Ride._adopt(ride.dofs, ride.rate_hz, default_title)  # both read-only: sharing is safe
    return ride


def read_ride(
    path: str | Path,
    platform: object,
    layout: RideLayout | None = None,
    fmt: str | None = None,
    max_bytes: int = MAX_RIDE_BYTES,
) -> Ride:
    """Read a ride file (format from the extension unless `fmt`); the title defaults to the file stem.

    The size is checked with stat before anything is read. For CSV, `layout.rate_hz` (if a layout
    is given) is the rate of a file with neither a time column nor a rate comment.
    """
    path = Path(path)
    source = str(path)
    fmt = _format(fmt, path, source)
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise RideError(source, _too_big(size, max_bytes))
        with open(path, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise RideError(source, f"cannot read: {exc.strerror or exc}") from None
    if len(data) > max_bytes:  # grew since the stat
        raise RideError(source, _too_big(len(data), max_bytes))
    return _decode(data, fmt, platform, layout, source, path.stem)


def write_ride(
    path: str | Path, ride: Ride, platform: object, layout: RideLayout | None = None, fmt: str | None = None
) -> None:
    """Write a ride file (format from the extension unless `fmt`). Encodes fully before touching the file."""
    path = Path(path)
    source = str(path)
    fmt = _format(fmt, path, source)
    if fmt is None:  # never guess what to write: a wrong guess is a file nobody can read
        raise RideError(
            source,
            f"unknown ride file suffix {path.suffix or '(none)'!r}: use one of {known_suffixes()}, or say the format",
        )
    try:
        if fmt == "binary":
            data = _encode_binary(ride, platform, platform_layout(platform, layout), source)
        else:
            data = encode_csv(ride).encode("utf-8")
    except RideError as exc:
        raise RideError(source, exc.problem) from None
    try:
        path.write_bytes(data)
    except OSError as exc:
        raise RideError(source, f"cannot write: {exc.strerror or exc}") from None


def decode_upload(
    name: str, data: bytes, platform: object, layout: RideLayout | None = None, max_bytes: int = MAX_RIDE_BYTES
) -> Ride:
    """A browser upload -> Ride: format by `name`, title defaults to its stem, errors name it."""
    source = str(name) or "<upload>"
    size = len(memoryview(data).cast("B"))
    if size > max_bytes:
        raise RideError(source, _too_big(size, max_bytes))
    stem = PurePosixPath(str(name).replace("\\", "/")).stem
    return _decode(data, detect_format(name), platform, layout, source, stem)
