"""Platform TOML files: the format, its validation, and a writer.

Format (units SI, DOFs in NVMP order roll, pitch, yaw, heave, surge, sway):

    name = "My hexapod"
    description = "free text"
    home_height = 0.31              # m, platform frame above base frame at heave 0 (settled)

    [legs]
    min = 0.739                     # m, shortest and longest leg (joint centre to joint centre)
    max = 1.019
    letters = ["A", "B", "C", "D", "E", "F"]
    colors = ["#e6194b", ...]       # "#rrggbb", one per leg

    [joints]
    base = [[x, y, z], ...]         # six base joints a_i, base frame (m)
    platform = [[x, y, z], ...]     # six platform joints b_i, platform frame (m)

    [poses]
    neutral = [0, 0, 0, 0.2286, 0, 0]
    park = [0, 0, 0, 0, 0, 0]

    [limits.roll]                   # one table per DOF
    range = [-0.3665, 0.3665]       # absolute excursion (heave from settled)
    velocity = [-0.5236, 0.5236]    # rad/s or m/s
    acceleration = [-8.73, 8.73]    # rad/s^2 or m/s^2

    [dynamics]                      # optional, and so is each field; defaults in nvmp/core/dynamics.py
    flying_frame_mass = 150.0       # kg, the moving frame carrying the top joints
    flying_frame_com = [0.0, 0.0, 0.05]            # m, its centre of mass, platform frame
    flying_frame_inertia = [[18.1, 0, 0], ...]     # kg m^2 about that COM, platform axes: a
                                                   # symmetric positive definite 3x3 matrix, or
                                                   # [Ixx, Iyy, Izz] for principal axes along x, y, z
    payload_mass = 400.0            # kg, cabin + rider; payload_com, payload_inertia likewise
    rider_head = [0.0, 0.0, 1.1]    # m, the rider's head (inner ear), platform frame
    leg_force = [-1e4, 1e4]         # N, actuator limits [min, max] of the axial leg force,
                                    # + pushes the platform away from the base, - pulls
    gravity = 9.80665               # m/s^2

Every problem raises PlatformFileError with the file and the field, e.g.
"my.toml: joints.base[3]: expected 3 finite numbers, got [0.1, 'x', 0.2]".
"""

from __future__ import annotations

import math
import re
import tomllib
from functools import cache
from importlib import resources
from pathlib import Path

import numpy as np

from nvmp.core.bodies import Dynamics, RigidBody
from nvmp.core.dofs import DOF_NAMES
from nvmp.core.kinematics import condition_number
from nvmp.core.platform import Platform

_TOP_KEYS = {"name", "description", "home_height", "legs", "joints", "poses", "limits", "ride", "dynamics"}
_BODIES = ("flying_frame", "payload")
_DYNAMICS_KEYS = {f"{b}_{k}" for b in _BODIES for k in ("mass", "com", "inertia")} | {
    "rider_head",
    "leg_force",
    "gravity",
}
# Relative tolerance of the inertia checks (symmetry, triangle inequality): TOML round-trips
# floats exactly, so this only absorbs the rounding of a matrix computed elsewhere.
_INERTIA_TOLERANCE = 1e-9
_RIDE_KEYS = {"byte_order", "channel_order", "header", "rate_hz", "span"}
_COLOR = re.compile(r"^#[0-9a-fA-F]{6}$")


DEFAULT_PLATFORM_FILE = "moog_6dof2000e.toml"  # in the nvmp.platforms package data


class PlatformFileError(ValueError):
    """A platform file that cannot be used; the message names the file and the field."""


def load_platform(path: str | Path) -> Platform:
    """Read and validate the platform file at `path`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise PlatformFileError(f"{path}: cannot read: {exc}") from exc
    return loads_platform(text, source=str(path))


@cache
def default_platform() -> Platform:
    """The Moog 6DOF2000E (geometry fitted to published limits; see its TOML file in nvmp/platforms/)."""
    text = resources.files("nvmp.platforms").joinpath(DEFAULT_PLATFORM_FILE).read_text(encoding="utf-8")
    return loads_platform(text, source=DEFAULT_PLATFORM_FILE)


def save_platform(platform: Platform, path: str | Path, header: str = "") -> None:
    """Write a platform as TOML (readable back with `load_platform`)."""
    Path(path).write_text(dumps_platform(platform, header=header), encoding="utf-8")


def loads_platform(text: str, source: str = "<platform>") -> Platform:
    """Parse and validate platform TOML text; `source` names it in error messages."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PlatformFileError(f"{source}: not valid TOML: {exc}") from exc
    return _Reader(source).platform(doc)


class _Reader:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, field: str, problem: str) -> PlatformFileError:
        return PlatformFileError(f"{self.source}: {field}: {problem}")

    def table(self, doc: dict, key: str, prefix: str, allowed: set[str]) -> dict:
        field = f"{prefix}{key}"
        if key not in doc:
            raise self.fail(field, "missing table")
        value = doc[key]
        if not isinstance(value, dict):
            raise self.fail(field, f"expected a table, got {value!r}")
        for extra in sorted(set(value) - allowed):
            raise self.fail(f"{field}.{extra}", f"unknown field (expected one of: {', '.join(sorted(allowed))})")
        return value

    def number(self, doc: dict, key: str, field: str) -> float:
        if key not in doc:
            raise self.fail(field, "missing")
        value = doc[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.fail(field, f"expected a finite number, got {value!r}")
        return float(value)

    def vector(self, value: object, n: int, field: str) -> np.ndarray:
        ok = isinstance(value, list) and len(value) == n
        ok = ok and all(not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) for v in value)
        if not ok:
            raise self.fail(field, f"expected {n} finite numbers, got {value!r}")
        return np.array(value, dtype=np.float64)

    def joints(self, doc: dict, key: str, field: str) -> np.ndarray:
        if key not in doc:
            raise self.fail(field, "missing")
        value = doc[key]
        if not isinstance(value, list) or len(value) != 6:
            count = len(value) if isinstance(value, list) else type(value).__name__
            raise self.fail(field, f"expected six joints [x, y, z], got {count}")
        return np.stack([self.vector(v, 3, f"{field}[{i}]") for i, v in enumerate(value)])

    def strings(self, doc: dict, key: str, field: str, default: tuple[str, ...], pattern: re.Pattern | None) -> tuple:
        if key not in doc:
            return default
        value = doc[key]
        if not isinstance(value, list) or len(value) != 6 or not all(isinstance(v, str) and v for v in value):
            raise self.fail(field, f"expected six non-empty strings, got {value!r}")
        if pattern is not None:
            for i, v in enumerate(value):
                if not pattern.match(v):
                    raise self.fail(f"{field}[{i}]", f"expected a colour '#rrggbb', got {v!r}")
        if len(set(value)) != 6:
            raise self.fail(field, f"expected six different values, got {value!r}")
        return tuple(value)

    def positive(self, doc: dict, key: str, field: str, default: float, strict: bool = True) -> float:
        if key not in doc:
            return default
        value = self.number(doc, key, field)
        if not (value > 0 if strict else value >= 0):
            raise self.fail(field, f"must be {'>' if strict else '>='} 0, got {value!r}")
        return value

    def inertia(self, value: object, field: str) -> np.ndarray:
        if isinstance(value, list) and len(value) == 3 and not any(isinstance(v, list) for v in value):
            matrix = np.diag(self.vector(value, 3, field))
        elif isinstance(value, list) and len(value) == 3:
            matrix = np.stack([self.vector(row, 3, f"{field}[{i}]") for i, row in enumerate(value)])
        else:
            raise self.fail(field, f"expected a 3x3 matrix or 3 principal moments (kg m^2), got {value!r}")
        scale = float(np.abs(matrix).max())
        if np.abs(matrix - matrix.T).max() > _INERTIA_TOLERANCE * scale:
            raise self.fail(field, f"must be symmetric, got {matrix.tolist()}")
        moments = np.linalg.eigvalsh((matrix + matrix.T) / 2)
        if not moments[0] > 0:
            raise self.fail(field, f"must be positive definite, got principal moments {moments.tolist()}")
        if moments[2] > (moments[0] + moments[1]) * (1 + _INERTIA_TOLERANCE):
            raise self.fail(
                field,
                f"not a rigid body's inertia: the largest principal moment {moments[2]!r} exceeds the sum "
                f"of the other two {moments[:2].tolist()}",
            )
        return matrix

    def dynamics(self, table: dict) -> Dynamics:
        default = Dynamics()
        bodies = []
        for name in _BODIES:
            base: RigidBody = getattr(default, name)
            mass = self.positive(table, f"{name}_mass", f"dynamics.{name}_mass", base.mass)
            key = f"{name}_com"
            com = self.vector(table[key], 3, f"dynamics.{key}") if key in table else base.com
            key = f"{name}_inertia"
            inertia = self.inertia(table[key], f"dynamics.{key}") if key in table else base.inertia
            bodies.append(RigidBody(mass, com, inertia))
        head = self.vector(table["rider_head"], 3, "dynamics.rider_head") if "rider_head" in table else default.head
        lo, hi = default.force_min, default.force_max
        if "leg_force" in table:
            lo, hi = self.vector(table["leg_force"], 2, "dynamics.leg_force")
            if not lo < 0 < hi:
                raise self.fail("dynamics.leg_force", f"need min < 0 < max (N, + pushes), got {[lo, hi]}")
        gravity = self.positive(table, "gravity", "dynamics.gravity", default.gravity, strict=False)
        return Dynamics(bodies[0], bodies[1], head, lo, hi, gravity)

    def platform(self, doc: dict) -> Platform:
        for extra in sorted(set(doc) - _TOP_KEYS):
            raise self.fail(extra, f"unknown field (expected one of: {', '.join(sorted(_TOP_KEYS))})")
        name = doc.get("name", "unnamed platform")
        if not isinstance(name, str):
            raise self.fail("name", f"expected a string, got {name!r}")
        description = doc.get("description", "")
        if not isinstance(description, str):
            raise self.fail("description", f"expected a string, got {description!r}")
        home_height = self.number(doc, "home_height", "home_height")

        legs = self.table(doc, "legs", "", {"min", "max", "letters", "colors"})
        leg_min = self.number(legs, "min", "legs.min")
        leg_max = self.number(legs, "max", "legs.max")
        if not 0 < leg_min < leg_max:
            raise self.fail("legs", f"need 0 < min < max, got min {leg_min} and max {leg_max}")
        defaults = Platform.__dataclass_fields__
        letters = self.strings(legs, "letters", "legs.letters", defaults["letters"].default, None)
        colors = self.strings(legs, "colors", "legs.colors", defaults["colors"].default, _COLOR)

        joints = self.table(doc, "joints", "", {"base", "platform"})
        base = self.joints(joints, "base", "joints.base")
        top = self.joints(joints, "platform", "joints.platform")

        poses = self.table(doc, "poses", "", {"neutral", "park"})
        neutral = self.vector(poses.get("neutral"), 6, "poses.neutral")
        park = self.vector(poses.get("park"), 6, "poses.park")

        lims = self.table(doc, "limits", "", set(DOF_NAMES))
        bounds = {key: (np.empty(6), np.empty(6)) for key in ("range", "velocity", "acceleration")}
        for i, dof in enumerate(DOF_NAMES):
            table = self.table(lims, dof, "limits.", {"range", "velocity", "acceleration"})
            for key, (lo, hi) in bounds.items():
                field = f"limits.{dof}.{key}"
                lo[i], hi[i] = self.vector(table.get(key), 2, field)
                if key == "range" and not lo[i] < hi[i]:
                    raise self.fail(field, f"need min < max, got {[lo[i], hi[i]]}")
                if key != "range" and not lo[i] < 0 < hi[i]:
                    raise self.fail(field, f"need min < 0 < max, got {[lo[i], hi[i]]}")
            if not bounds["range"][0][i] <= neutral[i] <= bounds["range"][1][i]:
                raise self.fail(f"limits.{dof}.range", f"does not contain the neutral {dof} {neutral[i]}")

        ride_layout = {}
        if "ride" in doc:
            ride_layout = dict(self.table(doc, "ride", "", _RIDE_KEYS))
        dynamics = self.dynamics(self.table(doc, "dynamics", "", _DYNAMICS_KEYS)) if "dynamics" in doc else Dynamics()
        try:
            platform = Platform(
                name=name, description=description, base_joints=base, platform_joints=top,
                home_height=home_height, leg_min=leg_min, leg_max=leg_max,
                dof_min=bounds["range"][0], dof_max=bounds["range"][1],
                velocity_min=bounds["velocity"][0], velocity_max=bounds["velocity"][1],
                acceleration_min=bounds["acceleration"][0], acceleration_max=bounds["acceleration"][1],
                neutral=neutral, park=park, letters=letters, colors=colors, ride_layout=ride_layout,
                dynamics=dynamics,
            )  # fmt: skip
        except np.linalg.LinAlgError as exc:
            raise self.fail("joints", f"degenerate geometry: {exc}") from exc
        for pose in ("neutral", "park"):
            report = platform.check(getattr(platform, pose))
            if not report.legal:
                problems = "; ".join(report.describe(platform.letters))
                raise self.fail(f"poses.{pose}", f"not reachable within the leg limits: {problems}")
        if platform.assembly_mode == 0 or float(condition_number(platform, platform.neutral)) > 1e8:
            raise self.fail("joints", "the neutral pose is singular (the legs cannot hold the platform)")
        return platform


def _num(x: float) -> str:
    """A float that TOML reads back bit-for-bit (repr round-trips)."""
    text = repr(float(x))
    return text if ("." in text or "e" in text or "inf" in text or "nan" in text) else text + ".0"


def _vec(values: np.ndarray) -> str:
    return "[" + ", ".join(_num(v) for v in values) + "]"


def _str(text: str) -> str:
    """A TOML basic string; control characters (which TOML forbids raw) become \\uXXXX."""
    out = []
    for ch in text:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def dumps_platform(platform: Platform, header: str = "") -> str:
    """TOML text for `platform`; `header` becomes leading '#' comment lines."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    if lines:
        lines.append("")
    lines += [
        f"name = {_str(platform.name)}",
        f"description = {_str(platform.description)}",
        f"home_height = {_num(platform.home_height)}",
        "",
        "[legs]",
        f"min = {_num(platform.leg_min)}",
        f"max = {_num(platform.leg_max)}",
        "letters = [" + ", ".join(_str(s) for s in platform.letters) + "]",
        "colors = [" + ", ".join(_str(s) for s in platform.colors) + "]",
        "",
        "[joints]",
        "base = [\n" + "".join(f"    {_vec(j)},\n" for j in platform.base_joints) + "]",
        "platform = [\n" + "".join(f"    {_vec(j)},\n" for j in platform.platform_joints) + "]",
        "",
        "[poses]",
        f"neutral = {_vec(platform.neutral)}",
        f"park = {_vec(platform.park)}",
    ]
    if platform.ride_layout:
        lines += ["", "[ride]"]
        for key, value in platform.ride_layout.items():
            if isinstance(value, str):
                lines.append(f"{key} = {_str(value)}")
            elif isinstance(value, (list, tuple)):
                lines.append(f"{key} = {_vec(value)}")
            else:
                lines.append(f"{key} = {_num(value)}")
    for i, dof in enumerate(DOF_NAMES):
        lines += [
            "",
            f"[limits.{dof}]",
            f"range = {_vec([platform.dof_min[i], platform.dof_max[i]])}",
            f"velocity = {_vec([platform.velocity_min[i], platform.velocity_max[i]])}",
            f"acceleration = {_vec([platform.acceleration_min[i], platform.acceleration_max[i]])}",
        ]
    dyn = platform.dynamics
    lines += ["", "[dynamics]"]
    for name, what in (("flying_frame", "flying frame"), ("payload", "payload (cabin + rider)")):
        body = getattr(dyn, name)
        lines += [
            f"{name}_mass = {_num(body.mass)}  # kg, {what}",
            f"{name}_com = {_vec(body.com)}  # m, platform frame",
            f"{name}_inertia = [{', '.join(_vec(row) for row in body.inertia)}]  # kg m^2 about the COM",
        ]
    lines += [
        f"rider_head = {_vec(dyn.head)}  # m, platform frame",
        f"leg_force = {_vec([dyn.force_min, dyn.force_max])}  # N, actuator limits; + pushes the platform away",
        f"gravity = {_num(dyn.gravity)}  # m/s^2",
    ]
    return "\n".join(lines) + "\n"
