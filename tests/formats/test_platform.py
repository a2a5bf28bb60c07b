"""The platform model and its TOML file: defaults, round trip, validation messages."""

import math
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nvmp import Platform, PlatformFileError, default_platform, load_platform, save_platform
from nvmp.core.limits import check_leg_lengths, dof_violations
from nvmp.core.scaling import scale
from nvmp.formats.platform_file import dumps_platform, loads_platform

P = default_platform()
DEG = math.pi / 180


def test_default_is_the_moog_6dof2000e():
    assert P.name == "Moog 6DOF2000E"
    assert (P.leg_min, P.leg_max) == (0.739, 1.019)
    assert P.base_joints.shape == P.platform_joints.shape == (6, 3)
    assert P.letters == ("A", "B", "C", "D", "E", "F") and len(set(P.colors)) == 6
    np.testing.assert_allclose(P.neutral, [0, 0, 0, 0.2286, 0, 0])
    np.testing.assert_allclose(P.park, 0)
    # Envelope of domain.md section 1, in NVMP order.
    np.testing.assert_allclose(P.dof_max[:3], [21 * DEG, 22 * DEG, 22 * DEG])
    np.testing.assert_allclose([P.dof_min[3], P.dof_max[3]], [0.2286 - 0.178, 0.2286 + 0.178])
    np.testing.assert_allclose([P.dof_min[4], P.dof_max[4], P.dof_max[5]], [-0.241, 0.259, 0.259])
    np.testing.assert_allclose(P.velocity_max, [30 * DEG, 30 * DEG, 40 * DEG, 0.3, 0.5, 0.5])
    np.testing.assert_allclose(P.acceleration_min[3:], [-0.5 * 9.80665, -0.6 * 9.80665, -0.6 * 9.80665])
    assert P.acceleration_max[3] == pytest.approx(0.7 * 9.80665)


def test_default_geometry_meets_the_published_constraints():
    # Pure heave spans the stroke: 0.739 m settled, 1.019 m at the 0.4572 m command range.
    np.testing.assert_allclose(P.leg_lengths([0, 0, 0, 0, 0, 0]), 0.739, atol=1e-12)
    np.testing.assert_allclose(P.leg_lengths([0, 0, 0, 0.4572, 0, 0]), 1.019, atol=1e-12)
    # Every rotational and heave excursion of the envelope is reachable alone at neutral heave.
    for i in (0, 1, 2, 3):
        for bound in (P.dof_min[i], P.dof_max[i]):
            q = P.neutral.copy()
            q[i] = bound
            path = P.neutral + np.linspace(0, 1, 201)[:, None] * (q - P.neutral)
            assert P.is_legal(path).all(), (i, bound)
    # Semi-regular hexagon: joints on two circles, left-right mirror symmetric.
    np.testing.assert_allclose(np.ptp(np.linalg.norm(P.base_joints, axis=1)), 0, atol=1e-12)
    np.testing.assert_allclose(np.ptp(np.linalg.norm(P.platform_joints, axis=1)), 0, atol=1e-12)
    mirrored = P.base_joints * [1, -1, 1]
    assert all(np.min(np.linalg.norm(mirrored[i] - P.base_joints, axis=1)) < 1e-12 for i in range(6))


def test_pure_surge_and_sway_fall_short_of_the_envelope_as_documented():
    # A pure-DOF model with this stroke cannot reach +-0.26 m (docs/platforms.md, fit script output).
    surge = scale(P, [0, 0, 0, 0.2286, 0.259, 0], method="exact").dofs[4]
    sway = scale(P, [0, 0, 0, 0.2286, 0, 0.259], method="exact").dofs[5]
    assert 0.18 < surge < 0.259 and 0.16 < sway < 0.259


def test_shipped_toml_is_what_the_fit_script_produces():
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "fit_moog_6dof2000e.py"), "--check"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr


def test_save_and_load_round_trip(tmp_path):
    path = tmp_path / "copy.toml"
    save_platform(P, path, header="a copy\nof the default")
    again = load_platform(path)
    assert path.read_text().startswith("# a copy\n# of the default\n")
    for name in ("base_joints", "platform_joints", "dof_min", "dof_max", "velocity_max", "acceleration_min", "neutral"):
        np.testing.assert_array_equal(getattr(again, name), getattr(P, name))
    assert (again.home_height, again.leg_min, again.letters, again.colors) == (
        P.home_height,
        P.leg_min,
        P.letters,
        P.colors,
    )


@settings(max_examples=40, deadline=None)
@given(
    st.floats(1.0, 3.0),
    arrays(np.float64, (6, 3), elements=st.floats(-0.01, 0.01)),
    st.text(max_size=30),
)
def test_round_trip_of_user_platforms(scale_factor, jitter, name):
    """A bigger (scaled, perturbed) hexapod with any name survives save -> load bit for bit."""
    text = dumps_platform(P)
    big = loads_platform(text)
    fields = {f: getattr(big, f) for f, spec in Platform.__dataclass_fields__.items() if spec.init}
    fields.update(
        name=name,
        base_joints=P.base_joints * scale_factor + jitter * [1, 1, 0],
        platform_joints=P.platform_joints * scale_factor,
        home_height=P.home_height * scale_factor,
        leg_min=P.leg_min * scale_factor,
        leg_max=P.leg_max * scale_factor,
        neutral=P.neutral * [1, 1, 1, scale_factor, 1, 1],
        dof_min=P.dof_min * [1, 1, 1, scale_factor, 1, 1],
        dof_max=P.dof_max * [1, 1, 1, scale_factor, 1, 1],
    )
    try:
        user = Platform(**fields)
    except Exception:  # a jitter that makes the neutral illegal is fine to skip here
        return
    if not user.is_legal(user.neutral) or not user.is_legal(user.park):
        return
    back = loads_platform(dumps_platform(user))
    assert back.name == name
    np.testing.assert_array_equal(back.base_joints, user.base_joints)
    np.testing.assert_array_equal(back.leg_lengths(back.neutral), user.leg_lengths(user.neutral))


def variant_text(**changes):
    """TOML text of the default platform with some fields changed."""
    fields = {f: getattr(P, f) for f, spec in Platform.__dataclass_fields__.items() if spec.init}
    return dumps_platform(Platform(**{**fields, **changes}))


def test_a_3_3_layout_loads_and_works():
    # Platform joints of neighbouring legs coincide in pairs: a 3-3 hexapod.
    top = P.platform_joints.copy()
    for k in range(3):
        mid = (top[2 * k + 1] + top[(2 * k + 2) % 6]) / 2
        top[2 * k + 1] = top[(2 * k + 2) % 6] = mid
    three = loads_platform(variant_text(platform_joints=top), source="three.toml")
    q = np.array([0.05, -0.03, 0.1, 0.25, 0.02, -0.01])
    np.testing.assert_allclose(three.forward(three.leg_lengths(q)), q, atol=1e-9)


BAD_CASES = [
    ("home_height = 0.3097202099737532", "home_height = 'tall'", "home_height: expected a finite number"),
    ("home_height = 0.3097202099737532", "home_height = nan", "home_height: expected a finite number"),
    ("min = 0.739", "min = 1.5", "legs: need 0 < min < max"),
    ("max = 1.019", "maxx = 1.019", "legs.maxx: unknown field"),
    ('colors = ["#e6194b"', 'colors = ["red"', "legs.colors[0]: expected a colour"),
    ("    [0.4959986882930379, 0.7208399969560418, 0.0],\n", "", "joints.base: expected six joints"),
    ("[0.4959986882930379, 0.7208399969560418, 0.0]", "[0.4959986882930379, 0.72]", "joints.base[0]: expected 3"),
    ("neutral = [0.0, 0.0, 0.0, 0.2286, 0.0, 0.0]", "neutral = [0.0, 0.0, 0.0, 0.9, 0.0, 0.0]", "limits.heave.range"),
    ("[limits.sway]", "[limits.swayy]", "limits.swayy: unknown field"),
    ("range = [-0.241, 0.259]", "range = [0.259, -0.241]", "limits.surge.range: need min < max"),
    ("velocity = [-0.3, 0.3]", "velocity = [0.1, 0.3]", "limits.heave.velocity: need min < 0 < max"),
    ('name = "Moog 6DOF2000E"', 'name = "Moog 6DOF2000E"\nweight = 3', "weight: unknown field"),
    ("[poses]", "[poses]\nneutral = 3", "not valid TOML"),
]


@pytest.mark.parametrize(("old", "new", "message"), BAD_CASES)
def test_bad_files_name_the_field(old, new, message):
    text = dumps_platform(P)
    assert old in text
    with pytest.raises(PlatformFileError, match=message.replace("[", r"\[").replace("]", r"\]")) as info:
        loads_platform(text.replace(old, new, 1), source="mine.toml")
    assert str(info.value).startswith("mine.toml: ")


def test_unreachable_neutral_is_rejected_with_the_leg_named():
    text = dumps_platform(P).replace("max = 1.019", "max = 0.85", 1)
    with pytest.raises(PlatformFileError, match=r"poses.neutral: not reachable.*leg A long by"):
        loads_platform(text, source="short.toml")


def test_singular_layout_is_rejected():
    # All six legs vertical: the platform cannot resist sideways motion or yaw.
    text = variant_text(platform_joints=P.base_joints, home_height=0.65, park=P.neutral)
    with pytest.raises(PlatformFileError, match="joints: the neutral pose is singular"):
        loads_platform(text, source="vertical.toml")


def test_unreadable_file(tmp_path):
    with pytest.raises(PlatformFileError, match="cannot read"):
        load_platform(tmp_path / "missing.toml")
    (tmp_path / "binary.toml").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(PlatformFileError, match="binary.toml"):
        load_platform(tmp_path / "binary.toml")


@settings(max_examples=200)
@given(st.text(max_size=400))
def test_random_text_never_crashes_the_loader(text):
    try:
        loads_platform(text, source="fuzz.toml")
    except PlatformFileError as exc:
        assert str(exc).startswith("fuzz.toml: ")


def test_limit_checks_name_the_leg_and_amount():
    q = np.array([0, 0, 0, 0.2286, 0.25, 0])
    report = P.check(q)
    assert list(report.long) == [False, False, True, True, False, False]
    assert report.describe() == ["leg C long by 0.0443 m (1.0633 m)", "leg D long by 0.0443 m (1.0633 m)"]
    np.testing.assert_allclose(report.overshoot[2:4], P.leg_lengths(q)[2:4] - 1.019)
    assert report.margin < 0 and not report.legal
    low = check_leg_lengths(P, [0.7, 0.8, 0.8, 0.8, 0.8, np.nan])
    assert low.short[0] and low.shortfall[0] == pytest.approx(0.039)
    assert low.short[5] and low.long[5] and not low.legal  # NaN is never legal
    assert dof_violations(P, [0.5, 0, 0, 0.2286, 0, 0]) == ["roll 0.5000 outside [-0.3665, 0.3665]"]


# ---- [dynamics] ---------------------------------------------------------------------------------
def without_dynamics(text):
    return text[: text.index("\n[dynamics]")] + "\n"


def test_dynamics_defaults_when_the_table_or_a_field_is_absent():
    from nvmp.core.bodies import Dynamics

    bare = loads_platform(without_dynamics(dumps_platform(P)), source="bare.toml")
    default = Dynamics()
    for name in ("flying_frame", "payload"):
        for field in ("com", "inertia"):
            np.testing.assert_array_equal(
                getattr(getattr(bare.dynamics, name), field), getattr(getattr(default, name), field)
            )
    assert (bare.dynamics.force_min, bare.dynamics.force_max, bare.dynamics.gravity) == (-1e4, 1e4, 9.80665)
    # The shipped file holds exactly the defaults.
    assert P.dynamics.body.mass == default.body.mass == 550.0
    np.testing.assert_array_equal(P.dynamics.body.inertia, default.body.inertia)
    partial = loads_platform(without_dynamics(dumps_platform(P)) + "\n[dynamics]\npayload_mass = 900\n")
    assert partial.dynamics.payload.mass == 900.0 and partial.dynamics.flying_frame.mass == 150.0
    np.testing.assert_array_equal(partial.dynamics.payload.inertia, default.payload.inertia)
    principal = loads_platform(
        without_dynamics(dumps_platform(P)) + "\n[dynamics]\npayload_inertia = [100, 120, 130.5]\n"
    )
    np.testing.assert_array_equal(principal.dynamics.payload.inertia, np.diag([100.0, 120.0, 130.5]))


def test_dynamics_round_trip(tmp_path):
    from nvmp.core.bodies import Dynamics, RigidBody

    q = np.array([[0.8, -0.6, 0.0], [0.6, 0.8, 0.0], [0.0, 0.0, 1.0]])
    custom = Dynamics(
        RigidBody(123.456, (0.01, -0.02, 0.07), q @ np.diag([20.0, 25.0, 40.0]) @ q.T),
        RigidBody(777.7, (0.1, 0.0, 0.8), np.diag([300.0, 350.0, 210.5])),
        head=(-0.2, 0.05, 1.25),
        force_min=-4321.5,
        force_max=15000.0,
        gravity=9.81,
    )
    fields = {f: getattr(P, f) for f, spec in Platform.__dataclass_fields__.items() if spec.init}
    mine = Platform(**{**fields, "dynamics": custom})
    path = tmp_path / "heavy.toml"
    save_platform(mine, path)
    back = load_platform(path).dynamics
    for name in ("flying_frame", "payload"):
        a, b = getattr(custom, name), getattr(back, name)
        assert a.mass == b.mass
        np.testing.assert_array_equal(a.com, b.com)
        np.testing.assert_array_equal(a.inertia, b.inertia)
    np.testing.assert_array_equal(back.head, custom.head)
    assert (back.force_min, back.force_max, back.gravity) == (-4321.5, 15000.0, 9.81)
    assert dumps_platform(load_platform(path)) == path.read_text()
    info = mine.to_dict()
    assert info["dynamics"]["payload"]["mass"] == 777.7 and info["dynamics"]["leg_force"] == [-4321.5, 15000.0]
    assert len(info["neutral_leg_forces"]) == 6 and min(info["neutral_leg_forces"]) > 0


DYNAMICS_BAD = [
    ("payload_mass = 400.0", "payload_mass = -1.0", "dynamics.payload_mass: must be > 0"),
    ("payload_mass = 400.0", "payload_mass = 0", "dynamics.payload_mass: must be > 0"),
    ("flying_frame_mass = 150.0", 'flying_frame_mass = "heavy"', "dynamics.flying_frame_mass: expected a finite"),
    ("payload_com = [0.0, 0.0, 0.6]", "payload_com = [0.0, 0.6]", "dynamics.payload_com: expected 3 finite"),
    ("payload_com = [0.0, 0.0, 0.6]", "payload_com = [0.0, nan, 0.6]", "dynamics.payload_com: expected 3 finite"),
    ("[0.0, 0.0, 113.3]]", "[0.0, 0.0, inf]]", r"dynamics.payload_inertia\[2\]: expected 3 finite"),
    ("[0.0, 113.3, 0.0]", "[5.0, 113.3, 0.0]", "dynamics.payload_inertia: must be symmetric"),
    ("[[96.0, 0.0, 0.0]", "[[-96.0, 0.0, 0.0]", "dynamics.payload_inertia: must be positive definite"),
    ("[[96.0, 0.0, 0.0]", "[[300.0, 0.0, 0.0]", "dynamics.payload_inertia: not a rigid body's inertia"),
    ("payload_inertia = [[96.0", "payload_inertia = 3 #", "dynamics.payload_inertia: expected a 3x3 matrix"),
    ("rider_head = [0.0, 0.0, 1.1]", "rider_head = [0.0, 1.1]", "dynamics.rider_head: expected 3 finite"),
    ("leg_force = [-10000.0, 10000.0]", "leg_force = [100.0, 10000.0]", "dynamics.leg_force: need min < 0 < max"),
    ("leg_force = [-10000.0, 10000.0]", "leg_force = [-1.0]", "dynamics.leg_force: expected 2 finite"),
    ("gravity = 9.80665", "gravity = -9.8", "dynamics.gravity: must be >= 0"),
    ("gravity = 9.80665", "gravity = 9.8\nmass = 3", "dynamics.mass: unknown field"),
]


@pytest.mark.parametrize(("old", "new", "message"), DYNAMICS_BAD)
def test_bad_dynamics_name_the_field(old, new, message):
    text = dumps_platform(P)
    assert old in text
    with pytest.raises(PlatformFileError, match=message) as info:
        loads_platform(text.replace(old, new, 1), source="mine.toml")
    assert str(info.value).startswith("mine.toml: ")


def test_dynamics_must_be_a_table():
    text = "dynamics = 3\n" + without_dynamics(dumps_platform(P))
    with pytest.raises(PlatformFileError, match="mine.toml: dynamics: expected a table"):
        loads_platform(text, source="mine.toml")
