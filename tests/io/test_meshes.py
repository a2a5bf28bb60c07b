"""The 3D model: leg dimensions, parts in the right frames, GLB files and the mesh cache."""

import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import ROOT, with_fields
from hypothesis import given, settings
from hypothesis import strategies as st

from nvmp import default_platform
from nvmp.io import meshes as nm

P = default_platform()
FACE_BUDGET = 20_000


def scaled(platform, k, name=None):
    """The platform k times bigger (joints, heights, legs, translational limits and poses)."""
    per_dof = np.array([1, 1, 1, k, k, k], dtype=float)
    return with_fields(
        platform,
        name=name or f"{platform.name} x{k}",
        base_joints=platform.base_joints * k,
        platform_joints=platform.platform_joints * k,
        home_height=platform.home_height * k,
        leg_min=platform.leg_min * k,
        leg_max=platform.leg_max * k,
        dof_min=platform.dof_min * per_dof,
        dof_max=platform.dof_max * per_dof,
        neutral=platform.neutral * per_dof,
        park=platform.park * per_dof,
    )


BIG = scaled(P, 2.0)


@pytest.fixture(scope="module")
def parts():
    return nm.build_parts(P)


@pytest.fixture(scope="module")
def big_parts():
    return nm.build_parts(BIG)


def merged(mesh):
    """The mesh with coincident vertices merged (parts split vertices at sharp edges on purpose)."""
    return trimesh.Trimesh(vertices=mesh.vertices, faces=mesh.faces, process=True)


def rgba(color):
    return [int(color[i : i + 2], 16) for i in (1, 3, 5)] + [255]


# ---- leg dimensions ---------------------------------------------------------------------------
@pytest.mark.parametrize("platform", [P, BIG], ids=["moog", "moog_x2"])
def test_leg_dimensions_cover_the_whole_stroke(platform):
    d = nm.leg_dimensions(platform)
    # The piston shows at the shortest leg ...
    assert d.cylinder_length < platform.leg_min
    assert platform.leg_min - d.cylinder_length >= 0.05 * platform.leg_min
    # ... and still overlaps the cylinder by a few centimetres (Moog size) at the longest.
    overlap = d.piston_length - (platform.leg_max - d.cylinder_length)
    assert 0.02 * platform.leg_min <= overlap <= 0.1 * platform.leg_min
    # Fully retracted, the piston stays inside the cylinder (does not poke out below a_i).
    assert d.piston_length <= platform.leg_min
    assert 0 < d.piston_radius < d.cylinder_radius


def test_moog_leg_radii_are_the_defaults_and_scale_with_the_platform():
    d, big = nm.leg_dimensions(P), nm.leg_dimensions(BIG)
    assert d.cylinder_radius == pytest.approx(0.045, abs=0.002)
    assert d.piston_radius == pytest.approx(0.025, abs=0.002)
    assert 0.01 < d.piston_length - (P.leg_max - d.cylinder_length) < 0.06  # "a few cm"
    for name in ("cylinder_length", "cylinder_radius", "piston_length", "piston_radius"):
        assert getattr(big, name) == pytest.approx(2 * getattr(d, name), rel=1e-9), name


def test_close_joints_get_thinner_legs():
    squeezed = P.base_joints.copy()
    squeezed[1] = squeezed[0] + [0.0, 0.06, 0.0]  # legs A and B almost touching at the base
    tight = with_fields(P, base_joints=squeezed)
    d = nm.leg_dimensions(tight)
    assert d.cylinder_radius < nm.leg_dimensions(P).cylinder_radius
    assert 2 * d.cylinder_radius <= 0.06 + 1e-12
    assert d.piston_radius < d.cylinder_radius


# ---- unit cylinder ----------------------------------------------------------------------------
def test_unit_cylinder_is_closed_with_exact_bounds():
    c = nm.unit_cylinder()
    np.testing.assert_allclose(c.bounds, [[-1, -1, 0], [1, 1, 1]], atol=1e-12)
    solid = merged(c)
    assert solid.is_watertight and solid.is_winding_consistent
    # A 24-gon prism: volume 24/2 sin(2 pi/24), positive (faces point outward).
    assert solid.volume == pytest.approx(12 * np.sin(2 * np.pi / 24), rel=1e-9)
    # Side vertices shade round: their normals are radial.
    side = (np.abs(c.vertex_normals[:, 2]) < 1e-9) & (np.abs(c.vertices[:, 2] - 0.5) > 0.4)
    np.testing.assert_allclose(c.vertex_normals[side][:, :2], c.vertices[side][:, :2], atol=1e-9)
    assert len(nm.unit_cylinder(8).faces) == 32


# ---- parts ------------------------------------------------------------------------------------
def test_parts_are_closed_solids(parts):
    assert set(parts) == set(nm.PARTS)
    for name, mesh in parts.items():
        assert len(mesh.faces) > 0 and np.isfinite(mesh.vertices).all(), name
        solid = merged(mesh)
        assert solid.is_watertight, name
        assert solid.is_winding_consistent, name
        assert solid.volume > 0, name  # outward normals
        assert mesh.visual.kind == "vertex" and len(mesh.visual.vertex_colors) == len(mesh.vertices), name


def test_face_budget(parts, big_parts):
    for p in (parts, big_parts):
        total = sum(len(part.faces) for part in p.values()) + len(nm.unit_cylinder().faces)
        assert total < FACE_BUDGET, total


def test_base_plate_lies_below_the_joints_and_covers_them(parts):
    base = parts["base"]
    # The plate is below the joint plane; only the clevises rise to (just above) the joints.
    plate = base.vertices[base.vertices[:, 2] < nm.floor_height(P) + 0.001]
    assert len(plate) > 0
    assert base.bounds[0, 2] == pytest.approx(nm.floor_height(P))
    assert nm.floor_height(P) < -0.05
    assert base.bounds[1, 2] < 0.06
    # Every base joint is inside the plate's footprint, with a margin.
    outline = nm._convex_hull_2d(plate[:, :2])
    for a in P.base_joints:
        edges = np.roll(outline, -1, axis=0) - outline
        inward = np.column_stack([-edges[:, 1], edges[:, 0]]) / np.linalg.norm(edges, axis=1)[:, None]
        margin = np.min(np.einsum("ij,ij->i", inward, a[:2] - outline))
        assert margin > 0.1, margin
    # The plate top (the flat area around the joints) is below z = 0.01.
    top = base.vertices[(base.vertex_normals[:, 2] > 0.99)]
    near = np.min(np.linalg.norm(top[:, None, :2] - P.base_joints[None, :, :2], axis=2), axis=1) > 0.12
    assert top[near][:, 2].max() <= 0.01


@pytest.mark.parametrize("which", ["base_joints", "top_joints"])
def test_reference_spheres_sit_on_the_joints_in_the_leg_colours(parts, which):
    mesh = parts[which]
    joints = P.base_joints if which == "base_joints" else P.platform_joints
    pieces = np.array_split(np.arange(len(mesh.vertices)), 6)  # six equal spheres, in leg order
    for i, idx in enumerate(pieces):
        v = mesh.vertices[idx]
        centre = (v.max(axis=0) + v.min(axis=0)) / 2
        np.testing.assert_allclose(centre, joints[i], atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(v - joints[i], axis=1), 0.035, rtol=0.02)
        np.testing.assert_array_equal(mesh.visual.vertex_colors[idx], np.tile(rgba(P.colors[i]), (len(idx), 1)))


def test_flying_frame_is_above_the_joint_plane_and_holds_every_joint(parts):
    frame = parts["frame"]
    assert frame.bounds[1, 2] > 0.1  # beams above the joint plane ...
    assert frame.bounds[0, 2] > -0.06  # ... braces reach down only to the joints
    for b in P.platform_joints:  # a brace right at every joint
        near = np.linalg.norm(frame.vertices - b, axis=1) < 0.08
        assert near.sum() > 20
    beams = frame.vertices[frame.vertices[:, 2] > 0.1]
    reach = np.linalg.norm(beams[:, :2], axis=1).max()
    assert reach > np.linalg.norm(P.platform_joints[:, :2], axis=1).max()


def test_cabin_sits_on_the_frame_facing_forward(parts):
    cabin, frame = parts["cabin"], parts["frame"]
    assert cabin.bounds[0, 2] == pytest.approx(frame.bounds[1, 2], abs=1e-9)
    assert cabin.bounds[1, 2] > 0.8
    glass = np.all(cabin.visual.vertex_colors == rgba(nm.GLASS), axis=1)
    seat = np.all(cabin.visual.vertex_colors == rgba(nm.SEAT_CHARCOAL), axis=1)
    assert glass.any() and seat.any()
    assert cabin.vertices[glass][:, 0].mean() > cabin.vertices[seat][:, 0].mean() + 0.2  # windscreen ahead


def test_computer_stands_on_the_floor_beside_the_base(parts):
    pc, base = parts["computer"], parts["base"]
    assert pc.bounds[0, 2] == pytest.approx(nm.floor_height(P))
    assert 0.3 < pc.bounds[1, 2] - pc.bounds[0, 2] < 0.6
    tower = pc.vertices[pc.vertices[:, 2] > nm.floor_height(P) + 0.05]
    assert tower[:, 1].max() < base.bounds[0, 1]  # beside the plate, clear of the cabin


def test_a_bigger_platform_gets_a_bigger_model(parts, big_parts):
    for name in nm.PARTS:
        np.testing.assert_allclose(big_parts[name].bounds, 2 * parts[name].bounds, atol=1e-6, err_msg=name)


def test_assembled_neutral_pose_puts_the_frame_on_the_legs():
    model = nm.assembled(P, parts=("frame", "top_joints"), legs=False)
    z = P.home_height + P.neutral[3]
    assert model.bounds[0, 2] == pytest.approx(z - 0.035, abs=1e-4)  # icosphere: no vertex at the pole
    whole = nm.assembled(P)
    assert whole.bounds[0, 2] == pytest.approx(nm.floor_height(P))


# ---- GLB files and the cache ------------------------------------------------------------------
def test_glb_round_trip_keeps_geometry_colours_and_material(parts):
    for name, mesh in {**parts, "unit_cylinder": nm.unit_cylinder()}.items():
        data = nm.glb_bytes(mesh)
        assert data[:4] == b"glTF" and len(data) % 4 == 0
        scene = trimesh.load(io.BytesIO(data), file_type="glb")
        (back,) = scene.geometry.values()
        assert len(back.vertices) == len(mesh.vertices), name
        assert len(back.faces) == len(mesh.faces), name
        np.testing.assert_allclose(back.bounds, mesh.bounds, atol=1e-6)
        length = int.from_bytes(data[12:16], "little")
        tree = json.loads(data[20 : 20 + length])
        (primitive,) = tree["meshes"][0]["primitives"]
        assert "NORMAL" in primitive["attributes"], name
        assert (name == "unit_cylinder") or ("COLOR_0" in primitive["attributes"]), name
        pbr = tree["materials"][primitive["material"]]["pbrMetallicRoughness"]
        assert 0 <= pbr["metallicFactor"] < 1 and 0 < pbr["roughnessFactor"] <= 1  # not glTF's black default
    spheres = trimesh.load(io.BytesIO(nm.glb_bytes(parts["base_joints"])), file_type="glb")
    colors = next(iter(spheres.geometry.values())).visual.vertex_attributes["color"]  # TextureVisuals: has a material
    np.testing.assert_array_equal(colors, parts["base_joints"].visual.vertex_colors)


def test_glb_bytes_are_deterministic(parts):
    assert nm.glb_bytes(parts["frame"]) == nm.glb_bytes(nm.build_parts(P)["frame"])


def test_slug():
    assert nm.slug("Moog 6DOF2000E") == "moog_6dof2000e"
    assert nm.slug("  My rig (v2) ") == "my_rig__v2"
    assert nm.slug("***") == "platform"


def test_fingerprint_follows_the_geometry(platform):
    assert nm.fingerprint(P) == nm.fingerprint(platform)  # two loads of the default
    assert nm.fingerprint(with_fields(P, name="renamed")) == nm.fingerprint(P)
    for changed in (
        BIG,
        with_fields(P, home_height=P.home_height + 0.01),
        with_fields(P, leg_max=P.leg_max + 0.01),
        with_fields(P, colors=("#000000", *P.colors[1:])),
    ):
        assert nm.fingerprint(changed) != nm.fingerprint(P)


def test_write_then_load_reads_the_files(tmp_path):
    written = nm.write_meshes(P, tmp_path)
    names = {p.name for p in written}
    assert names == {f"{n}.glb" for n in (*nm.PARTS, *nm.GROUPS, "unit_cylinder")} | {"manifest.json"}
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["fingerprint"] == nm.fingerprint(P)
    # Mark the files: load_or_build must return exactly what is on disk.
    for n in (*nm.PARTS, *nm.GROUPS, "unit_cylinder"):
        (tmp_path / f"{n}.glb").write_bytes(b"glTF-from-disk-" + n.encode())
    got = nm.load_or_build(P, tmp_path)
    assert set(got) == {*nm.PARTS, *nm.GROUPS, "unit_cylinder"}
    assert all(got[n] == b"glTF-from-disk-" + n.encode() for n in got)


def test_load_rebuilds_for_another_platform_or_incomplete_files(tmp_path):
    nm.write_meshes(P, tmp_path)
    for n in (*nm.PARTS, *nm.GROUPS, "unit_cylinder"):
        (tmp_path / f"{n}.glb").write_bytes(b"stale")
    fresh = nm.load_or_build(BIG, tmp_path)  # fingerprint differs: never read the stale files
    assert all(v[:4] == b"glTF" for v in fresh.values())
    assert fresh["base"] == nm.glb_bytes(nm.build_parts(BIG)["base"])
    # A missing file or a broken manifest also means: build.
    (tmp_path / "cabin.glb").unlink()
    assert nm.load_or_build(P, tmp_path)["base"][:4] == b"glTF"
    (tmp_path / "manifest.json").write_text("{not json")
    assert nm.load_or_build(P, tmp_path)["base"][:4] == b"glTF"
    assert nm.load_or_build(P, tmp_path / "nowhere")["cabin"][:4] == b"glTF"
    assert nm.load_or_build(P, None)["cabin"][:4] == b"glTF"


def _assert_same_glb(shipped: Path, fresh: Path) -> None:
    """Same parts, vertices, faces and materials; normals equal to rounding. Byte equality is too
    strict: numpy's summation order (SIMD, version) moves computed normals by ~1e-17."""
    import trimesh

    a = trimesh.load(shipped, force="scene")
    b = trimesh.load(fresh, force="scene")
    assert sorted(a.geometry) == sorted(b.geometry), shipped.name
    for key in a.geometry:
        ga, gb = a.geometry[key], b.geometry[key]
        assert np.array_equal(ga.vertices, gb.vertices), (shipped.name, key)
        assert np.array_equal(ga.faces, gb.faces), (shipped.name, key)
        assert np.allclose(ga.vertex_normals, gb.vertex_normals, rtol=0, atol=1e-9), (shipped.name, key)
        ma, mb = ga.visual.material, gb.visual.material
        assert np.array_equal(ma.baseColorFactor, mb.baseColorFactor), (shipped.name, key)
        assert (ma.metallicFactor, ma.roughnessFactor) == (mb.metallicFactor, mb.roughnessFactor), (shipped.name, key)


def test_shipped_meshes_are_current(tmp_path):
    """meshes/moog_6dof2000e/ is what write_meshes makes now (else: python -m nvmp.io.meshes)."""
    shipped = ROOT / "meshes" / nm.slug(P.name)
    assert json.loads((shipped / "manifest.json").read_text())["fingerprint"] == nm.fingerprint(P)
    fresh = tmp_path / "fresh"
    nm.write_meshes(P, fresh)
    for path in sorted(fresh.iterdir()):
        if path.suffix == ".glb":
            _assert_same_glb(shipped / path.name, path)
        else:
            assert (shipped / path.name).read_bytes() == path.read_bytes(), path.name
    loaded = nm.load_or_build(P, shipped)
    assert loaded["frame"] == (shipped / "frame.glb").read_bytes()  # the shipped files are used as they are
    shutil.rmtree(fresh)


def test_moving_groups_hold_their_members_with_their_own_materials():
    import trimesh

    parts = nm.build_parts(P)
    for group, members in nm.GROUPS.items():
        data = nm.load_or_build(P, None)[group]
        scene = trimesh.load(io.BytesIO(data), file_type="glb")
        geometries = list(scene.geometry.values())
        assert len(geometries) == len(members)
        assert sum(len(g.faces) for g in geometries) == sum(len(parts[m].faces) for m in members)
        tree = json.loads(data[20 : 20 + int.from_bytes(data[12:16], "little")])
        assert len(tree["materials"]) == len(members)
        assert sorted(p["material"] for m in tree["meshes"] for p in m["primitives"]) == list(range(len(members)))


# ---- issue 11: a platform name of any length gives a usable folder name -------------------------
def test_slug_of_a_long_name_is_short_and_unique(tmp_path):
    from nvmp.io.meshes import SLUG_MAX_BYTES, slug

    assert slug("Moog 6DOF2000E") == "moog_6dof2000e"  # short names unchanged (the shipped meshes/ folder)
    long_a, long_b = "Platform " + "x" * 300 + " A", "Platform " + "x" * 300 + " B"
    a, b = slug(long_a), slug(long_b)
    # Before: 312 bytes, over the 255-byte limit of a file name ("File name too long" in nvmp meshes).
    assert len(a.encode()) == SLUG_MAX_BYTES == 64 and a != b and a[:53] == b[:53] == "platform_" + "x" * 44
    assert a == slug(long_a) and a.rsplit("-", 1)[1].isalnum() and len(a.rsplit("-", 1)[1]) == 10
    wide = slug("é" * 200)  # two bytes a character: never cut inside one
    assert len(wide.encode()) <= SLUG_MAX_BYTES and wide.startswith("é" * 26)
    (tmp_path / a).mkdir()  # a real file system takes it
    (tmp_path / wide).mkdir()


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=400))
def test_slug_is_always_a_short_safe_name(name):
    from nvmp.io.meshes import SLUG_MAX_BYTES, slug

    s = slug(name)
    assert 0 < len(s.encode("utf-8")) <= SLUG_MAX_BYTES and "/" not in s and s not in (".", "..")
