"""Joystick axes -> DOF targets: the mapping, its presets, its file format (pure: no devices, no I/O).

A mapping says, per device axis, which DOF it drives and how (invert, gain, dead zone, expo,
pedal), which buttons do what (neutral, park, record, recenter), and whether axes command DOF
*positions* or DOF *rates*. `JoystickCommand` turns one frame of axis values into the target
pose; the session then moves toward it through the same limiter, clamp and DOF scaling as every
other input, so a joystick can never command more than the keyboard can.

Shaping of one axis, raw value x in [-1, 1]:
    1. calibrate: x relative to the axis' centre c, rescaled so both ends still reach +-1
       (a pedal's "centre" is its released end, normally -1, and it reads 0..1);
    2. dead zone d: |y| < d -> 0, the rest rescaled to reach 1 (no step at the edge);
    3. expo e: y -> (1 - e) y + e y^3 (fine control near centre, full travel at the ends);
    4. gain g and sign; several axes on one DOF add up, the sum is clipped to [-1, 1].
Position mode: s = +1 is the DOF's software maximum, -1 its minimum, 0 neutral.
Rate mode: s = +1 is the DOF's velocity limit; the target integrates s * limit * dt and stays
inside the software range. Releasing the stick then holds the pose rather than returning.

File format (TOML, one file per device model):

    name = "Generic 2-axis stick"   # the mapping's name (a preset's, or the user's own)
    mode = "position"               # or "rate"
    [[axes]]                        # one table per device axis, in axis order
    dof = "roll"                    # a DOF name, or "none"
    invert = false
    gain = 1.0                      # 0 .. 2
    dead_zone = 0.05                # 0 .. 0.9 of the travel
    expo = 0.3                      # 0 .. 1
    pedal = false                   # true: one-sided axis, released end = centre
    centre = 0.0                    # calibration (written by Recenter), -1 .. 1
    [buttons]                       # button index per action; omit an action for none
    neutral = 0
    park = 1
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from nvmp.core.dofs import DOF_NAMES, HEAVE, PITCH, ROLL, SURGE, SWAY, YAW
from nvmp.core.limits import clamp_dofs
from nvmp.core.platform import Platform

MODES: tuple[str, ...] = ("position", "rate")
BUTTON_ACTIONS: tuple[str, ...] = ("neutral", "park", "record", "recenter")
MAX_GAIN = 2.0
MAX_DEAD_ZONE = 0.9
MAX_AXES = 64  # SDL devices report at most a few dozen; more in a file is a mistake
MAX_FILE_BYTES = 64 * 1024


class MappingError(ValueError):
    """A mapping that cannot be used; the message names the source and the field."""


@dataclass(frozen=True, slots=True)
class AxisMap:
    """How one device axis drives one DOF (or nothing)."""

    dof: int | None = None
    invert: bool = False
    gain: float = 1.0
    dead_zone: float = 0.05
    expo: float = 0.0
    pedal: bool = False
    centre: float | None = None  # None: 0 for a stick axis, -1 (released) for a pedal

    @property
    def rest(self) -> float:
        """The raw value at which this axis commands nothing."""
        if self.centre is not None:
            return self.centre
        return -1.0 if self.pedal else 0.0


@dataclass(frozen=True, slots=True)
class Mapping:
    name: str = "Unmapped"
    mode: str = "position"
    axes: tuple[AxisMap, ...] = ()
    buttons: dict[str, int] = field(default_factory=dict)  # action -> button index

    def axis(self, index: int) -> AxisMap:
        return self.axes[index] if index < len(self.axes) else AxisMap()

    def with_axis(self, index: int, **changes: object) -> Mapping:
        """A copy with axis `index` changed (the list grows with unmapped axes if needed)."""
        axes = list(self.axes) + [AxisMap()] * max(0, index + 1 - len(self.axes))
        axes[index] = replace(axes[index], **changes)
        return replace(self, axes=tuple(axes))

    def with_button(self, action: str, button: int | None) -> Mapping:
        if action not in BUTTON_ACTIONS:
            raise ValueError(f"unknown button action {action!r}")
        buttons = {a: b for a, b in self.buttons.items() if a != action}
        if button is not None:
            buttons[action] = int(button)
        return replace(self, buttons=buttons)

    def recentred(self, raw_axes: tuple[float, ...]) -> Mapping:
        """Take the axes' present raw values as their rest positions (the Recenter button)."""
        axes = list(self.axes)
        for i, value in enumerate(raw_axes[: len(axes)]):
            if math.isfinite(value):
                axes[i] = replace(axes[i], centre=float(np.clip(value, -1.0, 1.0)))
        return replace(self, axes=tuple(axes))


def shape_axis(raw: float, axis: AxisMap) -> float:
    """One axis' contribution in [-gain, gain] (see the module notes for the steps)."""
    if not math.isfinite(raw):
        return 0.0
    x = min(1.0, max(-1.0, raw))
    c = min(1.0, max(-1.0, axis.rest))
    if axis.pedal:
        y = (x - c) / (1.0 - c) if c < 1.0 else 0.0
        y = min(1.0, max(0.0, y))
    elif x >= c:
        y = (x - c) / (1.0 - c) if c < 1.0 else 0.0
    else:
        y = (x - c) / (1.0 + c) if c > -1.0 else 0.0
    magnitude = abs(y)
    if magnitude <= axis.dead_zone:
        return 0.0
    magnitude = (magnitude - axis.dead_zone) / (1.0 - axis.dead_zone)
    magnitude = (1.0 - axis.expo) * magnitude + axis.expo * magnitude**3
    sign = -1.0 if (y < 0) != axis.invert else 1.0
    return sign * axis.gain * magnitude


def dof_commands(mapping: Mapping, raw_axes: tuple[float, ...]) -> np.ndarray:
    """(6,) commands in [-1, 1] per DOF (0 for DOFs no axis drives)."""
    command = np.zeros(6)
    for raw, axis in zip(raw_axes, mapping.axes, strict=False):
        if axis.dof is not None:
            command[axis.dof] += shape_axis(raw, axis)
    # validate_mapping keeps gains finite; should one slip through, a NaN commands nothing
    # rather than poisoning the pose.
    command[~np.isfinite(command)] = 0.0
    return np.clip(command, -1.0, 1.0)


class JoystickCommand:
    """The joystick machine state's target pose, frame by frame (one per session).

    Position mode maps the commands onto the software range around neutral; rate mode
    integrates them as velocities. `start(pose)` seeds the rate integrator with the pose the
    platform has now, so selecting the joystick never makes the platform jump.
    """

    def __init__(self, platform: Platform, mapping: Mapping) -> None:
        self.platform = platform
        self.mapping = mapping
        self.target = platform.neutral.copy()

    def start(self, pose: np.ndarray) -> None:
        self.target = clamp_dofs(self.platform, pose)

    def reset_to_neutral(self) -> None:
        self.target = self.platform.neutral.copy()

    def update(self, raw_axes: tuple[float, ...], dt: float) -> np.ndarray:
        p = self.platform
        command = dof_commands(self.mapping, raw_axes)
        if self.mapping.mode == "rate":
            rate = np.where(command >= 0, command * p.velocity_max, -command * p.velocity_min)
            self.target = clamp_dofs(p, self.target + rate * dt)
        else:
            span = np.where(command >= 0, p.dof_max - p.neutral, p.neutral - p.dof_min)
            # DOFs no axis drives (command 0) sit at neutral: in position mode the stick is the pose.
            self.target = p.neutral + command * span
        return self.target.copy()


# ---- presets -----------------------------------------------------------------------------
# Axis numbers follow SDL's usual order for each kind of device; the user remaps in the GUI.
# Gains stay below 1 where a full deflection of several DOFs at once would leave the legs'
# reach anyway (the scaling would catch it, but a preset should not lean on it).
def _axes(*axes: AxisMap) -> tuple[AxisMap, ...]:
    return axes


PRESETS: dict[str, Mapping] = {
    "Generic 2-axis stick": Mapping(
        "Generic 2-axis stick",
        "position",
        _axes(AxisMap(ROLL, expo=0.3), AxisMap(PITCH, invert=True, expo=0.3)),
        {"neutral": 0, "park": 1},
    ),
    # Left stick roll/pitch, right stick yaw/heave, the analog triggers surge forward/back.
    "Gamepad": Mapping(
        "Gamepad",
        "position",
        _axes(
            AxisMap(ROLL, dead_zone=0.12, expo=0.3),
            AxisMap(PITCH, invert=True, dead_zone=0.12, expo=0.3),
            AxisMap(SURGE, invert=True, pedal=True, gain=0.8),
            AxisMap(YAW, invert=True, dead_zone=0.12, expo=0.3),  # + yaw turns the nose left
            AxisMap(HEAVE, invert=True, dead_zone=0.12),
            AxisMap(SURGE, pedal=True, gain=0.8),
        ),
        {"neutral": 0, "park": 1, "record": 2, "recenter": 3},
    ),
    # Yoke: wheel roll, column pitch, throttle lever heave; rudder pedals (if on the same
    # device) yaw.
    "Flight yoke": Mapping(
        "Flight yoke",
        "position",
        _axes(
            AxisMap(ROLL, dead_zone=0.03, expo=0.2),
            AxisMap(PITCH, invert=True, dead_zone=0.03, expo=0.2),
            AxisMap(HEAVE, invert=True, dead_zone=0.0, gain=0.6),
            AxisMap(YAW, invert=True, dead_zone=0.05, gain=0.8),
        ),
        {"neutral": 0, "park": 1, "record": 2, "recenter": 3},
    ),
    # Wheel and pedals, cued the way a driving simulator does: steering -> sway and roll (the
    # lateral force), throttle -> surge forward, brake -> surge back (pitch comes from surge's
    # tilt in a washout, which is not this issue).
    "Wheel and pedals": Mapping(
        "Wheel and pedals",
        "position",
        _axes(
            AxisMap(SWAY, invert=True, dead_zone=0.02, gain=0.7),
            AxisMap(SURGE, pedal=True, dead_zone=0.03, gain=0.8),
            AxisMap(SURGE, pedal=True, invert=True, dead_zone=0.03, gain=0.8),
        ),
        {"neutral": 0, "park": 1, "record": 2, "recenter": 3},
    ),
}


def preset_for(name: str, axes: int, buttons: int) -> Mapping:
    """The preset a new device most likely wants, guessed from its name and shape."""
    lower = name.lower()
    if "wheel" in lower or "racing" in lower:
        return PRESETS["Wheel and pedals"]
    if "yoke" in lower:
        return PRESETS["Flight yoke"]
    if axes >= 4 and buttons >= 8 or any(w in lower for w in ("gamepad", "controller", "xbox", "pad")):
        return PRESETS["Gamepad"]
    return PRESETS["Generic 2-axis stick"]


# ---- file format ---------------------------------------------------------------------------
_AXIS_KEYS = {"dof", "invert", "gain", "dead_zone", "expo", "pedal", "centre"}
_SAFE_NAME = re.compile(r"[^A-Za-z0-9._-]+")


def file_stem(device_name: str) -> str:
    """A file name for a device model's mapping: letters, digits, '.', '_' and '-' only."""
    stem = _SAFE_NAME.sub("-", device_name).strip("-.")[:80]
    return stem or "joystick"


def _shown(value: object) -> str:
    """A value for an error message: its repr, cut short (a file may hold a 4000-digit number)."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _number(value: object, lo: float, hi: float, where: str, fail: Callable[[str, str], MappingError]) -> float:
    # Compared before float(): float() of a huge integer overflows; NaN fails every comparison.
    if isinstance(value, bool) or not isinstance(value, int | float) or not lo <= value <= hi:
        raise fail(where, f"expected a number in [{lo:g}, {hi:g}], got {_shown(value)}")
    return float(value)


def _flag(value: object, where: str, fail: Callable[[str, str], MappingError]) -> bool:
    if not isinstance(value, bool):
        raise fail(where, f"expected true or false, got {_shown(value)}")
    return value


def _failer(source: str) -> Callable[[str, str], MappingError]:
    def fail(where: str, problem: str) -> MappingError:
        return MappingError(f"{source}: {where}: {problem}")

    return fail


def validate_axis(axis: object, where: str = "axis", source: str = "<mapping>") -> AxisMap:
    """`axis` if every field is in range (as a clean AxisMap: floats, bools), else MappingError.

    The one set of range checks for an axis: the file parser and the GUI's edits both use it.
    """
    fail = _failer(source)
    if not isinstance(axis, AxisMap):
        raise fail(where, "expected an axis mapping")
    dof = axis.dof
    if dof is not None and (isinstance(dof, bool) or not isinstance(dof, int) or not 0 <= dof < len(DOF_NAMES)):
        raise fail(f"{where}.dof", f"expected none or one of {', '.join(DOF_NAMES)}, got {_shown(dof)}")
    return AxisMap(
        dof=dof,
        invert=_flag(axis.invert, f"{where}.invert", fail),
        gain=_number(axis.gain, 0.0, MAX_GAIN, f"{where}.gain", fail),
        dead_zone=_number(axis.dead_zone, 0.0, MAX_DEAD_ZONE, f"{where}.dead_zone", fail),
        expo=_number(axis.expo, 0.0, 1.0, f"{where}.expo", fail),
        pedal=_flag(axis.pedal, f"{where}.pedal", fail),
        centre=None if axis.centre is None else _number(axis.centre, -1.0, 1.0, f"{where}.centre", fail),
    )


def validate_mapping(mapping: object, source: str = "<mapping>") -> Mapping:
    """`mapping` if it is usable (name stripped, numbers as floats), else MappingError naming the field.

    Every mapping that reaches a session goes through this: `loads_mapping` (a file), the
    joystick panel (an edit: viser does not range-check what a client sends) and
    `JoystickService.save_mapping`.
    """
    fail = _failer(source)
    if not isinstance(mapping, Mapping):
        raise fail("mapping", "expected a joystick mapping")
    name = mapping.name
    if not isinstance(name, str) or not name.strip() or len(name) > 200:
        raise fail("name", "expected a non-empty string of at most 200 characters")
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:  # a lone surrogate: no file could hold it
        raise fail("name", "expected text (it holds a character no file can store)") from None
    if mapping.mode not in MODES:
        raise fail("mode", f"expected one of {', '.join(MODES)}, got {_shown(mapping.mode)}")
    if not isinstance(mapping.axes, tuple | list) or len(mapping.axes) > MAX_AXES:
        raise fail("axes", f"expected a list of at most {MAX_AXES} axis tables")
    axes = tuple(validate_axis(axis, f"axes[{i}]", source) for i, axis in enumerate(mapping.axes))
    if not isinstance(mapping.buttons, dict):
        raise fail("buttons", "expected a table")
    buttons = {}
    for action, button in mapping.buttons.items():
        if action not in BUTTON_ACTIONS:
            raise fail(f"buttons.{action}", f"unknown action; expected one of {', '.join(BUTTON_ACTIONS)}")
        if isinstance(button, bool) or not isinstance(button, int) or not 0 <= button < 256:
            raise fail(f"buttons.{action}", f"expected a button number 0..255, got {_shown(button)}")
        buttons[action] = button
    return Mapping(name.strip(), mapping.mode, axes, buttons)


def loads_mapping(text: str, source: str = "<mapping>") -> Mapping:
    """Parse and validate mapping TOML; every problem names `source` and the field.

    Raises MappingError and nothing else, whatever `text` holds.
    """
    fail = _failer(source)
    if len(text.encode("utf-8", "surrogatepass")) > MAX_FILE_BYTES:
        raise MappingError(f"{source}: larger than {MAX_FILE_BYTES // 1024} KiB, not a mapping")
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MappingError(f"{source}: not valid TOML: {exc}") from exc
    except RecursionError:  # tomllib recurses per nesting level: "a = [[[[..." a few KiB deep
        raise MappingError(f"{source}: not valid TOML: nested too deeply for a mapping") from None
    except ValueError as exc:  # int() refuses more than sys.get_int_max_str_digits() digits
        if "digits" in str(exc):
            raise MappingError(f"{source}: not valid TOML: a number with too many digits") from None
        raise MappingError(f"{source}: not valid TOML: {' '.join(str(exc).split())}") from None
    unknown = set(doc) - {"name", "mode", "axes", "buttons"}
    if unknown:
        raise fail(sorted(unknown)[0], "unknown key")
    raw_axes = doc.get("axes", [])
    if not isinstance(raw_axes, list) or len(raw_axes) > MAX_AXES:
        raise fail("axes", f"expected a list of at most {MAX_AXES} axis tables")
    axes = []
    for i, entry in enumerate(raw_axes):
        where = f"axes[{i}]"
        if not isinstance(entry, dict):
            raise fail(where, "expected a table")
        unknown = set(entry) - _AXIS_KEYS
        if unknown:
            raise fail(f"{where}.{sorted(unknown)[0]}", "unknown key")
        dof_name = entry.get("dof", "none")
        if dof_name != "none" and dof_name not in DOF_NAMES:
            raise fail(f"{where}.dof", f"expected none or one of {', '.join(DOF_NAMES)}, got {_shown(dof_name)}")
        # Raw values as read; validate_mapping checks their types and ranges.
        axes.append(
            AxisMap(
                dof=None if dof_name == "none" else DOF_NAMES.index(dof_name),
                invert=entry.get("invert", False),
                gain=entry.get("gain", 1.0),
                dead_zone=entry.get("dead_zone", 0.05),
                expo=entry.get("expo", 0.0),
                pedal=entry.get("pedal", False),
                centre=entry.get("centre"),
            )
        )
    buttons = doc.get("buttons", {})
    if not isinstance(buttons, dict):
        raise fail("buttons", "expected a table")
    return validate_mapping(
        Mapping(doc.get("name", "Unnamed"), doc.get("mode", "position"), tuple(axes), buttons), source
    )


def dumps_mapping(mapping: Mapping) -> str:
    """TOML text that `loads_mapping` reads back to an equal mapping."""

    def string(s: str) -> str:
        # TOML basic-string escapes: \uXXXX, or \UXXXXXXXX beyond the basic plane.
        def escape(c: str) -> str:
            if c.isprintable() and c not in '"\\':
                return c
            return f"\\u{ord(c):04x}" if ord(c) < 0x10000 else f"\\U{ord(c):08x}"

        return '"' + "".join(escape(c) for c in s) + '"'

    lines = [f"name = {string(mapping.name)}", f"mode = {string(mapping.mode)}", ""]
    for axis in mapping.axes:
        lines += [
            "[[axes]]",
            f"dof = {string('none' if axis.dof is None else DOF_NAMES[axis.dof])}",
            f"invert = {str(axis.invert).lower()}",
            f"gain = {axis.gain!r}",
            f"dead_zone = {axis.dead_zone!r}",
            f"expo = {axis.expo!r}",
            f"pedal = {str(axis.pedal).lower()}",
        ]
        if axis.centre is not None:
            lines.append(f"centre = {axis.centre!r}")
        lines.append("")
    lines.append("[buttons]")
    lines += [f"{action} = {mapping.buttons[action]}" for action in BUTTON_ACTIONS if action in mapping.buttons]
    return "\n".join(lines) + "\n"
