"""The 3D model of the platform, built with trimesh from its geometry (no viser here).

After the paper's ProEngineer model ("The model"): a base plate with six lower braces, the outer
cylinders, the inner pistons and the flying frame with six upper braces, plus the optional
passenger cabin and model computer, and the coloured reference spheres at the base of each
cylinder and the top of each piston. Everything is derived from a `Platform`, so a user-defined
platform gets its own model; sizes of details scale with the platform (`_size`).

Parts and their frames (see docs/conventions.md: X forward, Y left, Z up):

- "base", "base_joints", "computer": base frame R (base joints in z = 0, the plate below it).
- "frame", "top_joints", "cabin": platform frame R' (platform joints in z = 0, frame above).
- the legs are ONE unit cylinder (`unit_cylinder`) drawn 12 times, scaled per instance by
  `leg_dimensions`: outer cylinders from a_i up the leg, pistons from B_i down the leg.

Shading: vertices are shared only where a surface is smooth (around a cylinder, along a rounded
outline) and split at sharp edges, so normals computed from the faces (ours, three.js's) give
crisp boxes and round cylinders. Parts carry vertex colours and a PBR material (metalness,
roughness) that `glb_bytes` writes into the GLB; without one three.js would use glTF's default,
fully metallic and rough, which renders almost black.

The default platform's GLB files are shipped in meshes/<slug>/ with a manifest whose fingerprint
(platform geometry + MESH_VERSION) tells `load_or_build` whether they still fit; regenerate with
`python -m nvmp.io.meshes`.
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import trimesh

if TYPE_CHECKING:
    from nvmp.core.platform import Platform
    from nvmp.formats.platform_file import default_platform, load_platform

# Bump when the geometry code changes: stored files with an older version are rebuilt.
MESH_VERSION = 2
PARTS = ("base", "base_joints", "frame", "top_joints", "cabin", "computer")
# Parts that move together, as single multi-mesh GLBs: the flying frame with and without cabin.
GROUPS = {"platform": ("frame", "top_joints"), "platform_cabin": ("frame", "top_joints", "cabin")}
UNIT_CYLINDER = "unit_cylinder"
MANIFEST = "manifest.json"
MESH_ROOT = Path(__file__).resolve().parents[2] / "meshes"  # the repository's meshes/

# The Moog 6DOF2000E's leg_min + leg_max + mean base joint radius + mean platform joint radius:
# details are drawn at Moog size times _size(platform) = (the same sum for the platform) / this.
_REFERENCE_SIZE = 0.739 + 1.019 + 0.8740 + 0.3002

# Materials (glTF pbrMetallicRoughness), stored in mesh.metadata["material"].
STEEL = {"metallicFactor": 0.55, "roughnessFactor": 0.45}
PAINT = {"metallicFactor": 0.1, "roughnessFactor": 0.55}
PLASTIC = {"metallicFactor": 0.0, "roughnessFactor": 0.6}
GLOSS = {"metallicFactor": 0.1, "roughnessFactor": 0.3}

# Colours (sRGB hex).
PLATE_GREY = "#8d949c"
BRACE_GREY = "#6c737b"
DARK_STEEL = "#454b53"
PIN_STEEL = "#c9ced6"
FRAME_GREY = "#9aa2ab"
CABIN_TEAL = "#2a9d8f"
CABIN_CREAM = "#f3eee0"
CABIN_DECK = "#3d434b"
SEAT_CHARCOAL = "#2d3138"
GLASS = "#2c5274"
PANEL_BLACK = "#16191d"
SCREEN_BLUE = "#5ec8f2"
KNOB_RED = "#d62828"
PC_BEIGE = "#d9d3c1"
PC_BEZEL = "#c6bea7"
PC_DARK = "#3a3a38"
LED_GREEN = "#39d353"


# ---- leg dimensions ---------------------------------------------------------------------------
@dataclass(frozen=True)
class LegDimensions:
    """Sizes (m) of the two leg parts; the scene scales the unit cylinder by them."""

    cylinder_length: float  # outer cylinder, from the base joint a_i up the leg
    cylinder_radius: float
    piston_length: float  # inner piston, from the platform joint B_i down the leg
    piston_radius: float


def _size(platform: Platform) -> float:
    """How big this platform is relative to the Moog 6DOF2000E (1.0 for the default)."""
    base_r = float(np.mean(np.linalg.norm(platform.base_joints[:, :2], axis=1)))
    top_r = float(np.mean(np.linalg.norm(platform.platform_joints[:, :2], axis=1)))
    size = (platform.leg_min + platform.leg_max + base_r + top_r) / _REFERENCE_SIZE
    return size if size > 0 else 1.0


def _min_separation(points: np.ndarray) -> float:
    d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    return float(d[~np.eye(len(points), dtype=bool)].min())


def leg_dimensions(platform: Platform) -> LegDimensions:
    """Cylinder and piston sizes: the piston shows at the shortest leg, overlaps at the longest.

    The cylinder is 86 % of the shortest leg (so 14 % of piston shows when fully retracted); the
    piston covers the rest of the longest leg plus an overlap of 6 % of the shortest leg (4.4 cm
    on the Moog), so a fully extended leg never shows a gap. Radii are the Moog's 45 mm / 25 mm
    scaled with the platform, narrowed if neighbouring joints are close enough to make legs touch.
    """
    s = _size(platform)
    cylinder_length = 0.86 * platform.leg_min
    overlap = 0.06 * platform.leg_min
    piston_length = platform.leg_max - cylinder_length + overlap
    radius = 0.045 * s
    closest = min(_min_separation(platform.base_joints), _min_separation(platform.platform_joints))
    radius = max(min(radius, 0.4 * closest), 0.5 * radius)
    return LegDimensions(cylinder_length, radius, piston_length, radius * 25 / 45)


# ---- small geometry helpers -------------------------------------------------------------------
def _rgba(color: str) -> np.ndarray:
    c = color.lstrip("#")
    return np.array([int(c[i : i + 2], 16) for i in (0, 2, 4)] + [255], dtype=np.uint8)


def _rot_z_to(direction: np.ndarray) -> np.ndarray:
    """A rotation matrix taking +z to `direction` (unit)."""
    z = np.asarray(direction, dtype=float)
    z = z / np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _basis(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Rotation with columns x, y, x cross y (x, y orthonormal)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    return np.column_stack([x, y, np.cross(x, y)])


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Angle-weighted vertex normals (shared vertices come out smooth, split ones flat)."""
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    vn = np.zeros_like(vertices)
    for k in range(3):
        e1 = tri[:, (k + 1) % 3] - tri[:, k]
        e2 = tri[:, (k + 2) % 3] - tri[:, k]
        cos = np.einsum("ij,ij->i", e1, e2) / np.maximum(
            np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-300
        )
        np.add.at(vn, faces[:, k], fn * np.arccos(np.clip(cos, -1.0, 1.0))[:, None])
    length = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.where(length > 0, length, 1.0)


def _loft(rings: list[np.ndarray], caps: bool = True, closed: bool = False, smooth: bool = False) -> tuple:
    """Surface through closed rings of equal length, each ring counter-clockwise about the
    direction of travel (so faces point outward). `caps` fans the first and last ring shut;
    `closed` joins the last ring back to the first (a ring wall: profile around a loop);
    `smooth` shares vertices between bands (smooth along the loft), else bands are split (crisp).
    Returns (vertices, faces)."""
    rings = [np.asarray(r, dtype=float) for r in rings]
    n = len(rings[0])
    verts: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    count = 0
    j = np.arange(n)
    j1 = (j + 1) % n
    pairs = list(zip(rings[:-1], rings[1:], strict=True))
    if closed:
        pairs.append((rings[-1], rings[0]))
    if smooth:
        verts.append(np.concatenate(rings))
        m = len(rings)
        for k in range(len(pairs)):
            lo, hi = k * n, ((k + 1) % m) * n
            faces.append(np.column_stack([lo + j, lo + j1, hi + j1]))
            faces.append(np.column_stack([lo + j, hi + j1, hi + j]))
        count = m * n
    else:
        for lower, upper in pairs:
            verts.append(np.concatenate([lower, upper]))
            faces.append(np.column_stack([count + j, count + j1, count + n + j1]))
            faces.append(np.column_stack([count + j, count + n + j1, count + n + j]))
            count += 2 * n
    if caps and not closed:
        for ring, flip in ((rings[0], True), (rings[-1], False)):
            centre = ring.mean(axis=0)
            verts.append(np.vstack([centre, ring]))
            fan = np.column_stack([np.full(n, count), count + 1 + j, count + 1 + j1])
            faces.append(fan[:, [0, 2, 1]] if flip else fan)
            count += n + 1
    return np.concatenate(verts), np.concatenate(faces).astype(np.int64)


def _circle(n: int, radius: float = 1.0, z: float = 0.0) -> np.ndarray:
    t = np.arange(n) * (2 * math.pi / n)
    return np.column_stack([radius * np.cos(t), radius * np.sin(t), np.full(n, z)])


def _superellipse(n: int, a: float, b: float, power: float = 5.0, z: float | np.ndarray = 0.0) -> np.ndarray:
    """Rounded rectangle |x/a|^p + |y/b|^p = 1 (n points, counter-clockwise)."""
    t = np.arange(n) * (2 * math.pi / n)
    c, s = np.cos(t), np.sin(t)
    x = a * np.sign(c) * np.abs(c) ** (2 / power)
    y = b * np.sign(s) * np.abs(s) ** (2 / power)
    return np.column_stack([x, y, np.broadcast_to(z, (n,))])


def _convex_hull_2d(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (Andrew's monotone chain), (k, 2)."""
    pts = sorted({(round(float(x), 12), round(float(y), 12)) for x, y in points})
    if len(pts) < 3:
        return np.array(pts, dtype=float)

    def cross(o: tuple, a: tuple, b: tuple) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1], dtype=float)


def _erode(polygon: np.ndarray, distance: float) -> np.ndarray:
    """Convex polygon (ccw) shrunk by `distance` (half-plane clipping; may come out empty)."""
    out = polygon
    for k in range(len(polygon)):
        p, q = polygon[k], polygon[(k + 1) % len(polygon)]
        edge = q - p
        length = np.linalg.norm(edge)
        if length < 1e-12 or len(out) == 0:
            continue
        inward = np.array([-edge[1], edge[0]]) / length
        offset = float(inward @ p) + distance  # keep points with inward . x >= offset
        kept = []
        for i in range(len(out)):
            a, b = out[i], out[(i + 1) % len(out)]
            da, db = inward @ a - offset, inward @ b - offset
            if da >= 0:
                kept.append(a)
            if (da >= 0) != (db >= 0):
                kept.append(a + (b - a) * (da / (da - db)))
        out = np.array(kept)
    return out


def _rounded_hull(points: np.ndarray, radius: float, n: int, centre: np.ndarray, inset: float = 0.0) -> np.ndarray:
    """Outline of the convex hull of discs of `radius` about `points` (XY), shrunk by `inset`,
    sampled at n equal angles about `centre` (so outlines with the same centre and n pair up
    vertex for vertex). Insets deeper than the radius keep 40 % of the radius as corner rounding.
    Returns (n, 2), counter-clockwise."""
    hull = _convex_hull_2d(points[:, :2])
    if inset <= radius:
        core, r = hull, radius - inset
    else:
        r = 0.4 * radius
        core = _erode(hull, inset - radius + r)
        if len(core) < 3:
            core = centre[None, :2].copy()
    ring = _circle(48, max(r, 1e-6))[:, :2]
    dense = _convex_hull_2d((core[:, None, :] + ring[None, :, :]).reshape(-1, 2))
    # Ray-cast from the centre to the dense (convex) outline at n angles.
    t = np.arange(n) * (2 * math.pi / n)
    d = np.column_stack([np.cos(t), np.sin(t)])
    p = dense - centre[:2]
    q = np.roll(p, -1, axis=0) - p  # edges p -> p + q
    # Solve centre + s d = p + u q for every ray/edge pair; keep 0 <= u <= 1, s > 0.
    denom = d[:, None, 0] * q[None, :, 1] - d[:, None, 1] * q[None, :, 0]
    safe = np.where(np.abs(denom) > 1e-15, denom, np.nan)
    s = (p[None, :, 0] * q[None, :, 1] - p[None, :, 1] * q[None, :, 0]) / safe
    u = (p[None, :, 0] * d[:, None, 1] - p[None, :, 1] * d[:, None, 0]) / safe
    s = np.where((u >= -1e-9) & (u <= 1 + 1e-9) & (s > 0), s, np.inf)
    dist = s.min(axis=1)
    return centre[:2] + d * dist[:, None]


# ---- a part under construction ----------------------------------------------------------------
class _Part:
    """Accumulates closed pieces (vertices, faces, one colour each) into one coloured mesh."""

    def __init__(self) -> None:
        self._pieces: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def add(self, vf: tuple, color: str, rotation: np.ndarray | None = None, at: np.ndarray | None = None) -> None:
        v, f = vf
        v = np.asarray(v, dtype=float)
        if rotation is not None:
            v = v @ np.asarray(rotation).T
        if at is not None:
            v = v + np.asarray(at, dtype=float)
        self._pieces.append((v, np.asarray(f, dtype=np.int64), _rgba(color)))

    def box(self, extents: tuple, color: str, rotation: np.ndarray | None = None, at: np.ndarray | None = None) -> None:
        self.add(_box(extents), color, rotation, at)

    def cylinder(
        self, p0: np.ndarray, p1: np.ndarray, radius: float, color: str, sections: int = 16, caps: bool = True
    ) -> None:
        p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
        axis = p1 - p0
        length = float(np.linalg.norm(axis))
        self.add(_cylinder(sections, radius, length, caps), color, _rot_z_to(axis), p0)

    def sphere(self, centre: np.ndarray, radius: float, color: str, subdivisions: int = 2) -> None:
        self.add(_sphere(radius, subdivisions), color, None, centre)

    def mesh(self, material: dict) -> trimesh.Trimesh:
        verts, faces, colors = [], [], []
        count = 0
        for v, f, c in self._pieces:
            verts.append(v)
            faces.append(f + count)
            colors.append(np.tile(c, (len(v), 1)))
            count += len(v)
        v = np.concatenate(verts)
        f = np.concatenate(faces)
        mesh = trimesh.Trimesh(
            vertices=v,
            faces=f,
            vertex_normals=_vertex_normals(v, f),
            vertex_colors=np.concatenate(colors),
            process=False,
        )
        mesh.metadata["material"] = dict(material)
        return mesh


def _box(extents: tuple) -> tuple:
    """Box centred at the origin, flat-shaded (24 vertices)."""
    m = trimesh.creation.box(extents=extents)
    return m.vertices[m.faces].reshape(-1, 3), np.arange(len(m.faces) * 3).reshape(-1, 3)


def _cylinder(sections: int, radius: float, length: float, caps: bool = True) -> tuple:
    """Cylinder along +z from 0 to length: smooth side, flat caps (split rim vertices)."""
    bottom, top = _circle(sections, radius, 0.0), _circle(sections, radius, length)
    return _loft([bottom, top], caps=caps)


def _sphere(radius: float, subdivisions: int) -> tuple:
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _plate(outlines: list[tuple[np.ndarray, float]]) -> tuple:
    """Extrusion through (outline (n, 2), z) levels, bottom to top: a plate with bevels."""
    return _loft([np.column_stack([o, np.full(len(o), z)]) for o, z in outlines])


def _ring_wall(outer: np.ndarray, inner: np.ndarray, z0: float, z1: np.ndarray | float) -> tuple:
    """Wall between two matching outlines (n, 2) from z0 up to z1 (scalar or per vertex)."""
    n = len(outer)
    z1 = np.broadcast_to(np.asarray(z1, dtype=float), (n,))
    rings = [
        np.column_stack([outer, np.full(n, z0)]),
        np.column_stack([outer, z1]),
        np.column_stack([inner, z1]),
        np.column_stack([inner, np.full(n, z0)]),
    ]
    return _loft(rings, caps=False, closed=True)


def _tube(path: np.ndarray, radius: float, sections: int = 10) -> tuple:
    """Round tube along a polyline (smooth along its length, capped)."""
    path = np.asarray(path, dtype=float)
    tangents = np.gradient(path, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    normal = np.cross(tangents[0], [0.0, 0.0, 1.0] if abs(tangents[0][2]) < 0.9 else [1.0, 0.0, 0.0])
    normal /= np.linalg.norm(normal)
    t = np.arange(sections) * (2 * math.pi / sections)
    rings = []
    for p, tan in zip(path, tangents, strict=True):
        normal = normal - tan * (normal @ tan)  # parallel transport, roughly
        normal /= np.linalg.norm(normal)
        binormal = np.cross(tan, normal)
        rings.append(p + radius * (np.cos(t)[:, None] * normal + np.sin(t)[:, None] * binormal))
    return _loft(rings, caps=True, smooth=True)


# ---- the parts --------------------------------------------------------------------------------
def unit_cylinder(sections: int = 24) -> trimesh.Trimesh:
    """Closed cylinder of radius 1 from z = 0 to z = 1 (all 12 leg instances share it).

    Rim vertices are split between side and caps so the side shades round and the caps flat;
    with sections a multiple of 4 the bounds are exactly [-1, -1, 0] .. [1, 1, 1].
    """
    v, f = _cylinder(sections, 1.0, 1.0)
    v = np.round(v, 15)
    v[np.abs(v) < 1e-15] = 0.0
    mesh = trimesh.Trimesh(vertices=v, faces=f, vertex_normals=_vertex_normals(v, f), process=False)
    mesh.metadata["material"] = dict(STEEL)
    return mesh


def _neutral_legs(platform: Platform) -> tuple[np.ndarray, np.ndarray]:
    """Unit leg directions at the neutral pose: up the leg in R, down the leg in R'."""
    ik = platform.inverse(platform.neutral)
    up = ik.directions
    down = -(up @ ik.rotations)  # Q^T (-u) for each leg, expressed in the platform frame
    return up, down


def _pin_axis(leg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pin axis, swing direction): horizontal, the pin across the plane the leg leans in."""
    h = np.array([leg[0], leg[1], 0.0])
    if np.linalg.norm(h) < 1e-9:
        h = np.array([1.0, 0.0, 0.0])
    h /= np.linalg.norm(h)
    return np.array([-h[1], h[0], 0.0]), h


def _clevis(part: _Part, joint: np.ndarray, leg: np.ndarray, mount_z: float, gap: float, s: float) -> None:
    """A brace holding one joint: a block on the mount, two ears and a pin through the joint.

    mount_z below the joint: a lower brace standing on the base plate; above: an upper brace
    hanging under the flying frame. `gap` is the half distance between the ears.
    """
    pin, swing = _pin_axis(leg)
    rot = _basis(swing, pin)  # local x along the swing, y along the pin, z up
    side = 1.0 if mount_z < joint[2] else -1.0  # +1: ears rise from the mount
    ear_t, ear_w, block_h = 0.016 * s, 0.07 * s, 0.02 * s
    boss_r = ear_w / 2
    block_face = mount_z + side * block_h
    block_w = 2 * (gap + ear_t) + 0.03 * s
    part.box((0.11 * s, block_w, block_h), BRACE_GREY, rot, joint + [0, 0, (mount_z + block_face) / 2 - joint[2]])
    for k in (-1.0, 1.0):
        for dx in (-0.035 * s, 0.035 * s):  # bolts on the block
            bolt = joint + rot @ [dx, k * (block_w / 2 - 0.012 * s), 0.0]
            bolt[2] = block_face
            part.cylinder(bolt, bolt + [0, 0, side * 0.006 * s], 0.008 * s, PIN_STEEL, sections=8)
        centre = joint + pin * k * (gap + ear_t / 2)
        height = abs(joint[2] - block_face)
        part.box((ear_w, ear_t, height), BRACE_GREY, rot, centre + [0, 0, -side * height / 2])
        inner = joint + pin * k * gap
        outer = joint + pin * k * (gap + ear_t + 0.004 * s)
        part.cylinder(inner, outer, boss_r, BRACE_GREY, sections=20)
        part.cylinder(outer, outer + pin * k * 0.006 * s, 0.014 * s, PIN_STEEL, sections=10)
    part.cylinder(joint - pin * gap, joint + pin * gap, 0.011 * s, PIN_STEEL, sections=10)


def floor_height(platform: Platform) -> float:
    """z of the underside of the base plate in the base frame: where the floor (grid) goes."""
    s = _size(platform)
    return -(0.065 + 0.025) * s


def _base(platform: Platform) -> trimesh.Trimesh:
    s = _size(platform)
    a = platform.base_joints
    centre = a.mean(axis=0)
    plate_top, plate_bottom = -0.065 * s, floor_height(platform)
    pad, bevel, n = 0.15 * s, 0.008 * s, 96
    part = _Part()
    outer = _rounded_hull(a, pad, n, centre)
    top = _rounded_hull(a, pad, n, centre, inset=bevel)
    part.add(_plate([(outer, plate_bottom), (outer, plate_top - bevel), (top, plate_top)]), PLATE_GREY)
    # A raised, darker centre deck and a hexagonal hub with box beams out to the braces.
    deck = _rounded_hull(a, pad, n, centre, inset=0.42 * s)
    deck_top = _rounded_hull(a, pad, n, centre, inset=0.43 * s)
    part.add(
        _plate([(deck, plate_top - 0.001 * s), (deck, plate_top + 0.008 * s), (deck_top, plate_top + 0.012 * s)]),
        DARK_STEEL,
    )
    hub_r, beam_h = 0.11 * s, 0.04 * s
    hub = _circle(6, hub_r)[:, :2] + centre[:2]
    part.add(_plate([(hub, plate_top), (hub, plate_top + beam_h + 0.01 * s)]), BRACE_GREY)
    part.cylinder(
        [centre[0], centre[1], plate_top + beam_h + 0.01 * s], [centre[0], centre[1], plate_top + beam_h + 0.02 * s],
        0.05 * s, PIN_STEEL, sections=20,
    )  # fmt: skip
    up, _ = _neutral_legs(platform)
    for joint, leg in zip(a, up, strict=True):
        radial = joint[:2] - centre[:2]
        dist = float(np.linalg.norm(radial))
        if dist > hub_r + 0.12 * s:
            direction = np.array([radial[0], radial[1], 0.0]) / dist
            length = dist - hub_r * 0.8 - 0.06 * s
            mid = np.array([centre[0], centre[1], plate_top + beam_h / 2]) + direction * (hub_r * 0.8 + length / 2)
            part.box((length, 0.05 * s, beam_h), BRACE_GREY, _basis(direction, [-direction[1], direction[0], 0]), mid)
        gap = max(0.035 * s, leg_dimensions(platform).cylinder_radius) + 0.016 * s
        _clevis(part, joint, leg, plate_top, gap, s)
    return part.mesh(STEEL)


def _spheres(points: np.ndarray, colors: tuple[str, ...], radius: float) -> trimesh.Trimesh:
    part = _Part()
    for p, c in zip(points, colors, strict=True):
        part.sphere(p, radius, c, subdivisions=2)
    return part.mesh(GLOSS)


def _frame_outline(platform: Platform, n: int = 96, inset: float = 0.0) -> np.ndarray:
    s = _size(platform)
    b = platform.platform_joints
    return _rounded_hull(b, 0.10 * s, n, b.mean(axis=0), inset=inset)


def _frame_levels(platform: Platform) -> tuple[float, float]:
    """(bottom, top) z of the flying frame beams in the platform frame."""
    s = _size(platform)
    return 0.075 * s, 0.135 * s


def _frame(platform: Platform) -> trimesh.Trimesh:
    s = _size(platform)
    b = platform.platform_joints
    centre = b.mean(axis=0)
    z0, z1 = _frame_levels(platform)
    n, width, bevel = 96, 0.16 * s, 0.008 * s
    part = _Part()
    outer = _frame_outline(platform, n)
    outer_b = _frame_outline(platform, n, inset=bevel)
    inner = _frame_outline(platform, n, inset=width)
    inner_b = _frame_outline(platform, n, inset=width + bevel)
    # Beam ring with bevelled top edges: a closed profile swept around the outline.
    rings = [
        np.column_stack([outer, np.full(n, z0)]),
        np.column_stack([outer, np.full(n, z1 - bevel)]),
        np.column_stack([outer_b, np.full(n, z1)]),
        np.column_stack([inner_b, np.full(n, z1)]),
        np.column_stack([inner, np.full(n, z1 - bevel)]),
        np.column_stack([inner, np.full(n, z0)]),
    ]
    part.add(_loft(rings, caps=False, closed=True), FRAME_GREY)
    # Three cross members from the centre to the middle of the frame's sides, a hub plate on top.
    hub_r = 0.07 * s
    hub = _circle(24, hub_r)[:, :2] + centre[:2]
    part.add(_plate([(hub, z0 + 0.01 * s), (hub, z1 - 0.01 * s)]), FRAME_GREY)
    angles = np.arctan2(b[:, 1] - centre[1], b[:, 0] - centre[0])
    order = np.sort(angles)
    gaps = np.diff(np.concatenate([order, order[:1] + 2 * math.pi]))
    for k in np.argsort(gaps)[-3:]:  # across the three widest gaps between joints
        theta = order[k] + gaps[k] / 2
        d = np.array([math.cos(theta), math.sin(theta), 0.0])
        reach = float(np.max((outer - centre[:2]) @ d[:2])) - width / 2
        length = max(reach - hub_r * 0.8, 0.01 * s)
        mid = centre + d * (hub_r * 0.8 + length / 2) + [0, 0, (z0 + z1) / 2 - 0.01 * s]
        part.box((length, 0.045 * s, z1 - z0 - 0.02 * s), BRACE_GREY, _basis(d, [-d[1], d[0], 0]), mid)
    _, down = _neutral_legs(platform)
    for joint, leg in zip(b, down, strict=True):
        gap = max(0.035 * s, leg_dimensions(platform).piston_radius) + 0.012 * s
        _clevis(part, joint, leg, z0, gap, s)
    return part.mesh(STEEL)


def _cabin(platform: Platform) -> trimesh.Trimesh:
    """A small open cockpit on the flying frame, facing +X: tub, windscreen, seat, stick, roll hoop."""
    s = _size(platform)
    centre = platform.platform_joints.mean(axis=0)
    outline = _frame_outline(platform)
    reach = float(np.max(np.linalg.norm(outline - centre[:2], axis=1)))
    half_l, half_w = 1.45 * reach, 1.1 * reach
    wall = 0.035 * s
    _, floor = _frame_levels(platform)
    deck_top = floor + 0.04 * s
    n = 72
    part = _Part()
    deck = _superellipse(n, half_l + 0.015 * s, half_w + 0.015 * s)[:, :2]
    deck_in = _superellipse(n, half_l + 0.005 * s, half_w + 0.005 * s)[:, :2]
    part.add(_plate([(deck, floor), (deck, deck_top - 0.01 * s), (deck_in, deck_top)]), CABIN_DECK)
    # The tub: high cowl at the front, low sills at the sides, a raised back behind the seat.
    t = np.arange(n) * (2 * math.pi / n)
    front, rear = np.clip(np.cos(t), 0, None) ** 2, np.clip(-np.cos(t), 0, None) ** 3
    top = deck_top + s * (0.34 + 0.20 * front + 0.16 * rear)
    outer = _superellipse(n, half_l, half_w)[:, :2]
    inner = _superellipse(n, half_l - wall, half_w - wall)[:, :2]
    part.add(_ring_wall(outer, inner, deck_top, top), CABIN_TEAL)
    rim_o = _superellipse(n, half_l + 0.006 * s, half_w + 0.006 * s)[:, :2]
    rim_i = _superellipse(n, half_l - wall - 0.006 * s, half_w - wall - 0.006 * s)[:, :2]
    part.add(_ring_wall(rim_o, rim_i, top - 0.025 * s, top + 0.012 * s), CABIN_CREAM)  # padded rim
    stripe_o = _superellipse(n, half_l + 0.004 * s, half_w + 0.004 * s)[:, :2]
    part.add(_ring_wall(stripe_o, inner, deck_top + 0.12 * s, deck_top + 0.16 * s), CABIN_CREAM)
    # Dashboard and instruments inside the cowl.
    front_x = half_l - wall
    dash_depth, dash_top = 0.2 * s, deck_top + 0.46 * s
    part.box(
        (dash_depth, 2 * (half_w - wall) * 0.9, dash_top - deck_top),
        CABIN_TEAL, None, [front_x - dash_depth / 2, 0, (deck_top + dash_top) / 2],
    )  # fmt: skip
    panel_x = front_x - dash_depth - 0.005 * s
    part.box((0.012 * s, 1.2 * half_w, 0.13 * s), PANEL_BLACK, None, [panel_x, 0, dash_top - 0.085 * s])
    for y in (-0.3 * half_w, 0.3 * half_w):
        part.box((0.008 * s, 0.4 * half_w, 0.09 * s), SCREEN_BLUE, None, [panel_x - 0.009 * s, y, dash_top - 0.085 * s])
    # Windscreen leaning back from the cowl, with a cream frame.
    lean = math.radians(40)
    screen_h, screen_w = 0.28 * s, 2 * (half_w - wall) * 0.8
    base_x, base_z = half_l - 0.07 * s, deck_top + 0.54 * s
    up = np.array([-math.sin(lean), 0.0, math.cos(lean)])
    rot = _basis([math.cos(lean), 0.0, math.sin(lean)], [0.0, 1.0, 0.0])
    mid = np.array([base_x, 0.0, base_z]) + up * screen_h / 2
    part.box((0.012 * s, screen_w, screen_h), GLASS, rot, mid)
    for y in (-screen_w / 2, screen_w / 2):
        lo = np.array([base_x, y, base_z - 0.02 * s])
        part.cylinder(lo, lo + up * (screen_h + 0.03 * s), 0.014 * s, CABIN_CREAM, sections=10)
    top_bar = np.array([base_x, 0.0, base_z]) + up * screen_h
    part.cylinder(top_bar - [0, screen_w / 2, 0], top_bar + [0, screen_w / 2, 0], 0.014 * s, CABIN_CREAM, sections=10)
    # Seat on a pedestal: cushion, reclined back, headrest.
    seat_x = -0.18 * half_l
    part.box((0.26 * s, 0.28 * s, 0.2 * s), DARK_STEEL, None, [seat_x, 0, deck_top + 0.1 * s])
    part.box((0.44 * s, 0.48 * s, 0.1 * s), SEAT_CHARCOAL, None, [seat_x + 0.02 * s, 0, deck_top + 0.25 * s])
    recline = math.radians(14)
    back_rot = _basis([math.cos(recline), 0, math.sin(recline)], [0, 1, 0])
    back_up = np.array([-math.sin(recline), 0.0, math.cos(recline)])
    back_base = np.array([seat_x - 0.19 * s, 0.0, deck_top + 0.28 * s])
    part.box((0.09 * s, 0.48 * s, 0.56 * s), SEAT_CHARCOAL, back_rot, back_base + back_up * 0.28 * s)
    part.box((0.08 * s, 0.26 * s, 0.15 * s), SEAT_CHARCOAL, back_rot, back_base + back_up * 0.66 * s)
    for y in (-0.2 * s, 0.2 * s):  # side bolsters
        part.box((0.4 * s, 0.06 * s, 0.05 * s), SEAT_CHARCOAL, None, [seat_x + 0.02 * s, y, deck_top + 0.32 * s])
    # Control stick with a red knob, and two pedals.
    stick = np.array([seat_x + 0.36 * s, 0.0, deck_top])
    tip = stick + [-0.04 * s, 0, 0.36 * s]
    part.cylinder(stick, stick + [0, 0, 0.03 * s], 0.045 * s, PANEL_BLACK, sections=16)
    part.cylinder(stick, tip, 0.012 * s, PANEL_BLACK, sections=10)
    part.sphere(tip, 0.03 * s, KNOB_RED, subdivisions=1)
    pedal_rot = _basis([math.cos(1.0), 0, math.sin(1.0)], [0, 1, 0])
    for y in (-0.12 * s, 0.12 * s):
        part.box((0.02 * s, 0.09 * s, 0.16 * s), DARK_STEEL, pedal_rot, [front_x - 0.26 * s, y, deck_top + 0.07 * s])
    # Roll hoop behind the seat, from sill to sill.
    hoop_x = seat_x - 0.32 * s
    sill = float(deck_top + s * 0.34) + 0.01 * s
    span = half_w - wall / 2
    theta = np.linspace(0, math.pi, 25)
    path = np.column_stack([np.full(25, hoop_x), span * np.cos(theta), sill + (0.85 * s) * np.sin(theta) ** 0.8])
    part.add(_tube(path, 0.024 * s, 12), CABIN_CREAM)
    return part.mesh(PAINT)


def _computer(platform: Platform) -> trimesh.Trimesh:
    """The model computer: a beige tower standing on the floor beside the base, cable to it."""
    s = _size(platform)
    a = platform.base_joints
    centre = a.mean(axis=0)
    floor = floor_height(platform)
    outline = _rounded_hull(a, 0.15 * s, 96, centre)
    w, d, h = 0.2 * s, 0.44 * s, 0.42 * s  # width (y), depth (x), height
    # Beside the base on the right (-y), clear of the cabin's swing, front facing +x.
    y = float(outline[:, 1].min()) - 0.28 * s - w / 2
    x = float(centre[0]) - 0.1 * s
    part = _Part()
    feet = 0.012 * s
    for dx in (-d / 2 + 0.04 * s, d / 2 - 0.04 * s):
        for dy in (-w / 2 + 0.03 * s, w / 2 - 0.03 * s):
            part.cylinder([x + dx, y + dy, floor], [x + dx, y + dy, floor + feet], 0.014 * s, PC_DARK, sections=10)
    z0 = floor + feet
    part.box((d, w, h), PC_BEIGE, None, [x, y, z0 + h / 2])
    fx = x + d / 2  # front face
    part.box((0.012 * s, w * 0.94, h * 0.96), PC_BEZEL, None, [fx + 0.006 * s, y, z0 + h / 2])
    for k in range(2):  # 5.25" drive bays with eject buttons
        zc = z0 + h - 0.05 * s - k * 0.048 * s
        part.box((0.006 * s, w * 0.8, 0.038 * s), PC_BEIGE, None, [fx + 0.014 * s, y, zc])
        part.box((0.004 * s, w * 0.5, 0.004 * s), PC_DARK, None, [fx + 0.018 * s, y - 0.02 * s, zc])
        part.box((0.006 * s, 0.018 * s, 0.008 * s), PC_BEZEL, None, [fx + 0.018 * s, y + w * 0.3, zc - 0.01 * s])
    zf = z0 + h - 0.16 * s  # floppy drive
    part.box((0.006 * s, w * 0.5, 0.026 * s), PC_BEIGE, None, [fx + 0.014 * s, y, zf])
    part.box((0.004 * s, w * 0.36, 0.003 * s), PC_DARK, None, [fx + 0.018 * s, y, zf + 0.003 * s])
    zp = z0 + 0.16 * s  # power button and LEDs
    part.cylinder([fx + 0.012 * s, y, zp], [fx + 0.022 * s, y, zp], 0.014 * s, PC_BEZEL, sections=16)
    part.box((0.006 * s, 0.01 * s, 0.005 * s), LED_GREEN, None, [fx + 0.015 * s, y - 0.035 * s, zp + 0.03 * s])
    part.box((0.006 * s, 0.01 * s, 0.005 * s), "#f2a33a", None, [fx + 0.015 * s, y + 0.035 * s, zp + 0.03 * s])
    for k in range(6):  # front vents
        part.box((0.004 * s, w * 0.6, 0.005 * s), PC_DARK, None, [fx + 0.013 * s, y, z0 + 0.03 * s + k * 0.013 * s])
    for k in range(7):  # side vents on the outward (-y) side
        part.box(
            (0.1 * s, 0.004 * s, 0.006 * s), PC_DARK, None, [x - 0.08 * s, y - w / 2, z0 + 0.12 * s + k * 0.022 * s]
        )
    # Cable from the back of the tower across the floor onto the nearest edge of the base plate.
    start = np.array([x - d / 2 + 0.04 * s, y + w / 2 - 0.03 * s])
    edge = outline[np.argmin(np.linalg.norm(outline - start, axis=1))]
    inward = (centre[:2] - edge) / max(float(np.linalg.norm(centre[:2] - edge)), 1e-9)
    end = edge + inward * 0.04 * s
    run = end - start
    length = float(np.linalg.norm(run))
    along = np.array([run[0], run[1], 0.0]) / length
    mid = np.array([*((start + end) / 2), floor + 0.006 * s])
    part.box((length, 0.025 * s, 0.012 * s), PC_DARK, _basis(along, [-along[1], along[0], 0.0]), mid)
    return part.mesh(PLASTIC)


def build_parts(platform: Platform) -> dict[str, trimesh.Trimesh]:
    """All parts of the model (see the module docstring for their frames)."""
    s = _size(platform)
    radius = 0.035 * s
    return {
        "base": _base(platform),
        "base_joints": _spheres(platform.base_joints, platform.colors, radius),
        "frame": _frame(platform),
        "top_joints": _spheres(platform.platform_joints, platform.colors, radius),
        "cabin": _cabin(platform),
        "computer": _computer(platform),
    }


# ---- GLB files ----------------------------------------------------------------------------------
def _pad4(data: bytes, fill: bytes) -> bytes:
    return data + fill * (-len(data) % 4)


def glb_bytes(mesh: trimesh.Trimesh) -> bytes:
    """The mesh as binary glTF, with its normals, vertex colours and material."""
    return glb_scene_bytes([mesh])


def glb_scene_bytes(meshes: list[trimesh.Trimesh]) -> bytes:
    """Several meshes as ONE binary glTF (one glTF mesh each, each with its own material).

    trimesh writes no material for vertex-coloured meshes, so one is added per mesh: base colour
    white (the vertex colours carry the colour), metalness and roughness from
    mesh.metadata["material"]. The scene uses one such file for the whole flying frame, so one
    batched-GLB update moves frame, joints and cabin together.
    """
    scene = trimesh.Scene()
    materials = []
    for i, mesh in enumerate(meshes):
        material = dict(mesh.metadata.get("material", PAINT))
        vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        cached = mesh._cache.cache.get("vertex_normals")  # ours; mesh.copy() would drop them
        normals = cached if cached is not None and len(cached) == len(vertices) else _vertex_normals(vertices, faces)
        colors = mesh.visual.vertex_colors if mesh.visual.kind in ("vertex", "face") else None
        plain = trimesh.Trimesh(vertices, faces, vertex_normals=normals, vertex_colors=colors, process=False)
        scene.add_geometry(plain, geom_name=f"part{i}", node_name=f"part{i}")
        materials.append(
            {
                "name": f"nvmp{i}",
                "pbrMetallicRoughness": {
                    "baseColorFactor": [1.0, 1.0, 1.0, 1.0],
                    "metallicFactor": float(material.get("metallicFactor", 0.0)),
                    "roughnessFactor": float(material.get("roughnessFactor", 0.6)),
                },
                "doubleSided": False,
            }
        )
    data = scene.export(file_type="glb", include_normals=True)
    length = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20 : 20 + length])
    rest = data[20 + length :]
    tree["materials"] = materials
    for m in tree["meshes"]:
        index = int(m["name"].removeprefix("part")) if m.get("name", "").startswith("part") else 0
        for primitive in m["primitives"]:
            primitive["material"] = index
    chunk = _pad4(json.dumps(tree, separators=(",", ":")).encode(), b" ")
    body = struct.pack("<II", len(chunk), 0x4E4F534A) + chunk + rest
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


SLUG_MAX_BYTES = 64  # file systems allow 255 bytes per name; a short name leaves room for the path


def slug(name: str) -> str:
    """Directory name for a platform: lowercase, anything not alphanumeric becomes '_'.

    At most SLUG_MAX_BYTES bytes of UTF-8: a longer one is cut and ends in '-' + 10 hex digits
    of the name's SHA-256, so two long names that share their start still get different folders.
    """
    text = "".join(c if c.isalnum() else "_" for c in name.lower()).strip("_") or "platform"
    if len(text.encode("utf-8")) <= SLUG_MAX_BYTES:
        return text
    digest = hashlib.sha256(name.encode("utf-8", "surrogatepass")).hexdigest()[:10]
    head = text.encode("utf-8")[: SLUG_MAX_BYTES - 11].decode("utf-8", "ignore")  # never half a character
    return f"{head.rstrip('_')}-{digest}"


def fingerprint(platform: Platform) -> str:
    """Hash of everything the model is built from (and MESH_VERSION)."""
    doc = {
        "mesh_version": MESH_VERSION,
        "base_joints": np.round(platform.base_joints, 9).tolist(),
        "platform_joints": np.round(platform.platform_joints, 9).tolist(),
        "home_height": round(float(platform.home_height), 9),
        "leg_min": round(float(platform.leg_min), 9),
        "leg_max": round(float(platform.leg_max), 9),
        "neutral": np.round(platform.neutral, 9).tolist(),  # braces face the neutral legs
        "colors": [c.lower() for c in platform.colors],
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _all_glb(platform: Platform) -> dict[str, bytes]:
    parts = build_parts(platform)
    out = {name: glb_bytes(mesh) for name, mesh in parts.items()}
    for group, members in GROUPS.items():
        out[group] = glb_scene_bytes([parts[m] for m in members])
    out[UNIT_CYLINDER] = glb_bytes(unit_cylinder())
    return out


def write_meshes(platform: Platform, out_dir: Path) -> list[Path]:
    """Write <out_dir>/<part>.glb for every part, unit_cylinder.glb and manifest.json."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    parts = {**build_parts(platform), UNIT_CYLINDER: unit_cylinder()}
    glbs = _all_glb(platform)
    written = []
    files = {}
    for name, data in glbs.items():
        path = out_dir / f"{name}.glb"
        path.write_bytes(data)
        written.append(path)
        faces = sum(len(parts[m].faces) for m in GROUPS.get(name, (name,)))
        files[name] = {"file": path.name, "faces": faces, "bytes": len(data)}
    manifest = {
        "platform": platform.name,
        "fingerprint": fingerprint(platform),
        "mesh_version": MESH_VERSION,
        "parts": files,
        "note": "written by nvmp.io.meshes.write_meshes; regenerate with python -m nvmp.io.meshes",
    }
    path = out_dir / MANIFEST
    path.write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    written.append(path)
    return written


def load_or_build(platform: Platform, mesh_dir: Path | None) -> dict[str, bytes]:
    """GLB bytes for every part and "unit_cylinder": read from mesh_dir if its manifest's
    fingerprint matches this platform and all files are there, else built in memory."""
    if mesh_dir is not None:
        mesh_dir = Path(mesh_dir)
        try:
            manifest = json.loads((mesh_dir / MANIFEST).read_text(encoding="utf-8"))
            if manifest.get("fingerprint") == fingerprint(platform):
                names = (*PARTS, *GROUPS, UNIT_CYLINDER)
                paths = {name: mesh_dir / f"{name}.glb" for name in names}
                if all(p.is_file() for p in paths.values()):
                    return {name: p.read_bytes() for name, p in paths.items()}
        except (OSError, ValueError, AttributeError):
            pass
    return _all_glb(platform)


def assembled(
    platform: Platform, dofs: np.ndarray | None = None, parts: tuple[str, ...] = PARTS, legs: bool = True
) -> trimesh.Trimesh:
    """The model in one mesh in the base frame at a pose (default neutral), legs included:
    for pictures and checks, not for the browser."""
    from nvmp.core.kinematics import positions

    dofs = platform.neutral if dofs is None else np.asarray(dofs, dtype=float)
    ik = platform.inverse(dofs)
    pose = np.eye(4)
    pose[:3, :3] = ik.rotations
    pose[:3, 3] = positions(platform, dofs)
    meshes = []
    for name, mesh in build_parts(platform).items():
        if name not in parts:
            continue
        mesh = mesh.copy()
        if name in ("frame", "top_joints", "cabin"):
            mesh.apply_transform(pose)
        meshes.append(mesh)
    dims = leg_dimensions(platform)
    cylinder = unit_cylinder()
    for k in range(6 if legs else 0):
        for start, direction, r, length, color in (
            (ik.base_joints[k], ik.directions[k], dims.cylinder_radius, dims.cylinder_length, "#464a52"),
            (ik.platform_joints[k], -ik.directions[k], dims.piston_radius, dims.piston_length, "#cdd2da"),
        ):
            leg = cylinder.copy()
            leg.apply_transform(np.diag([r, r, length, 1.0]))
            t = np.eye(4)
            t[:3, :3] = _rot_z_to(direction)
            t[:3, 3] = start
            leg.apply_transform(t)
            leg.visual = trimesh.visual.ColorVisuals(leg, vertex_colors=np.tile(_rgba(color), (len(leg.vertices), 1)))
            meshes.append(leg)
    return trimesh.util.concatenate(meshes)


def main(argv: list[str] | None = None) -> int:
    """python -m nvmp.io.meshes [PLATFORM.toml] [OUT_DIR]: write the GLB files and print sizes."""

    args = list(sys.argv[1:] if argv is None else argv)
    platform = load_platform(args.pop(0)) if args and args[0].endswith(".toml") else default_platform()
    out = Path(args[0]) if args else MESH_ROOT / slug(platform.name)
    for path in write_meshes(platform, out):
        print(f"{path}  {path.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
