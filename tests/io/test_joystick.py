"""Joystick mapping (pure) and the joystick service + sessions, driven by a scripted backend."""

from __future__ import annotations

import math
import os
import re
import socket
import threading
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nvmp.core.dofs import HEAVE, PITCH, ROLL, SURGE, SWAY, YAW
from nvmp.formats.joystick_device import DeviceInfo, ScriptedBackend
from nvmp.formats.joystick_mapping import (
    PRESETS,
    AxisMap,
    JoystickCommand,
    Mapping,
    MappingError,
    dof_commands,
    dumps_mapping,
    file_stem,
    loads_mapping,
    preset_for,
    shape_axis,
    validate_axis,
    validate_mapping,
)
from nvmp.formats.platform_file import default_platform
from nvmp.io.joystick import JoystickService
from nvmp.sim.session import JOYSTICK_HOLD_S, RETURN_SPEED, Phase, Session
from nvmp.sim.simulation import Simulation

P = default_platform()
DT = 1 / 60


# ---- shaping -------------------------------------------------------------------------------
def test_shape_axis_dead_zone_expo_gain_invert():
    axis = AxisMap(ROLL, dead_zone=0.1, expo=0.0)
    assert shape_axis(0.05, axis) == 0.0
    assert shape_axis(0.1, axis) == 0.0
    assert shape_axis(1.0, axis) == 1.0 and shape_axis(-1.0, axis) == -1.0
    assert shape_axis(0.55, axis) == pytest.approx(0.5)  # (0.55 - 0.1) / 0.9: no step at the edge
    expo = AxisMap(ROLL, dead_zone=0.0, expo=1.0)
    assert shape_axis(0.5, expo) == pytest.approx(0.125)  # pure cubic
    assert shape_axis(1.0, expo) == pytest.approx(1.0)  # full travel kept
    assert shape_axis(0.5, AxisMap(ROLL, dead_zone=0.0, gain=0.5, invert=True)) == pytest.approx(-0.25)
    assert shape_axis(math.nan, axis) == 0.0 and shape_axis(7.0, axis) == 1.0


def test_pedal_reads_zero_released_and_one_pressed():
    pedal = AxisMap(SURGE, pedal=True, dead_zone=0.0)
    assert shape_axis(-1.0, pedal) == 0.0
    assert shape_axis(0.0, pedal) == pytest.approx(0.5)
    assert shape_axis(1.0, pedal) == 1.0
    # Recentred on a pedal that rests at -0.9 (worn spring): that is now zero.
    worn = AxisMap(SURGE, pedal=True, dead_zone=0.0, centre=-0.9)
    assert shape_axis(-0.9, worn) == 0.0 and shape_axis(1.0, worn) == 1.0


def test_off_centre_stick_recentred_reaches_both_ends():
    axis = AxisMap(ROLL, dead_zone=0.0, centre=0.2)
    assert shape_axis(0.2, axis) == 0.0
    assert shape_axis(1.0, axis) == pytest.approx(1.0)
    assert shape_axis(-1.0, axis) == pytest.approx(-1.0)
    assert shape_axis(-0.4, axis) == pytest.approx(-0.5)


@settings(max_examples=300, deadline=None)
@given(
    raw=st.floats(allow_nan=True, allow_infinity=True),
    dead_zone=st.floats(0, 0.9),
    expo=st.floats(0, 1),
    gain=st.floats(0, 2),
    centre=st.one_of(st.none(), st.floats(-1, 1)),
    pedal=st.booleans(),
    invert=st.booleans(),
)
def test_shape_axis_is_bounded_and_monotonic(raw, dead_zone, expo, gain, centre, pedal, invert):
    axis = AxisMap(ROLL, invert, gain, dead_zone, expo, pedal, centre)
    y = shape_axis(raw, axis)
    assert math.isfinite(y) and abs(y) <= gain + 1e-12
    if math.isfinite(raw):
        # Monotonic in the raw value (non-decreasing, or non-increasing when inverted).
        y2 = shape_axis(min(1.0, raw + 0.01), axis)
        assert (y2 - y) * (-1 if invert else 1) >= -1e-12


# ---- position and rate mode ----------------------------------------------------------------
def test_position_mode_maps_full_deflection_to_the_software_limits():
    mapping = Mapping("t", "position", (AxisMap(ROLL, dead_zone=0.0), AxisMap(HEAVE, dead_zone=0.0)))
    command = JoystickCommand(P, mapping)
    target = command.update((1.0, -1.0), DT)
    assert target[ROLL] == pytest.approx(P.dof_max[ROLL])
    assert target[HEAVE] == pytest.approx(P.dof_min[HEAVE])
    np.testing.assert_allclose(target[[PITCH, YAW, SURGE, SWAY]], P.neutral[[PITCH, YAW, SURGE, SWAY]])
    centred = command.update((0.0, 0.0), DT)
    np.testing.assert_array_equal(centred, P.neutral)


def test_rate_mode_integrates_velocity_and_holds_when_released():
    mapping = Mapping("t", "rate", (AxisMap(SURGE, dead_zone=0.0, gain=0.5),))
    command = JoystickCommand(P, mapping)
    command.start(P.neutral)
    for _ in range(30):
        command.update((1.0,), DT)
    expected = P.neutral[SURGE] + 30 * DT * 0.5 * P.velocity_max[SURGE]
    assert command.target[SURGE] == pytest.approx(expected)
    held = command.update((0.0,), DT)
    assert held[SURGE] == pytest.approx(expected)  # released: holds, does not return
    for _ in range(600):  # a long push saturates at the software limit, never beyond
        command.update((1.0,), DT)
    assert command.target[SURGE] == pytest.approx(P.dof_max[SURGE])


def test_axes_on_one_dof_add_up_and_clip():
    mapping = PRESETS["Wheel and pedals"]
    # Throttle fully pressed, brake released: surge forward at 0.8 of the range.
    commands = dof_commands(mapping, (0.0, 1.0, -1.0))
    assert commands[SURGE] == pytest.approx(0.8)
    both = dof_commands(mapping, (0.0, 1.0, 1.0))
    assert both[SURGE] == pytest.approx(0.0)
    right = dof_commands(mapping, (1.0, -1.0, -1.0))
    assert right[SWAY] == pytest.approx(-0.7)  # steering right: the platform moves right (-Y)


def test_presets_follow_the_conventions():
    stick = PRESETS["Generic 2-axis stick"]
    # SDL: stick right = +axis 0, stick forward = -axis 1. NVMP: roll + lowers the right side,
    # pitch + lowers the front. Right -> roll +, forward -> pitch +.
    c = dof_commands(stick, (1.0, -1.0))
    assert c[ROLL] > 0.9 and c[PITCH] > 0.9
    yoke = PRESETS["Flight yoke"]
    assert dof_commands(yoke, (0, 0, 0, 1.0))[YAW] < 0  # right rudder: nose right (yaw -)
    assert preset_for("Logitech G29 Driving Force Racing Wheel", 6, 25).name == "Wheel and pedals"
    assert preset_for("Saitek Pro Flight Yoke", 5, 20).name == "Flight yoke"
    assert preset_for("Xbox Wireless Controller", 6, 11).name == "Gamepad"
    assert preset_for("Thrustmaster USB Joystick", 2, 4).name == "Generic 2-axis stick"


# ---- mapping files ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(PRESETS))
def test_presets_round_trip_through_the_file_format(name):
    mapping = PRESETS[name].recentred((0.01, -0.02)).with_button("recenter", 7)
    assert loads_mapping(dumps_mapping(mapping)) == mapping


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('mode = "warp"', "mode: expected one of position, rate"),
        ('[[axes]]\ndof = "spin"', "axes[0].dof: expected none or one of roll"),
        ("[[axes]]\ngain = 3.0", "axes[0].gain: expected a number in [0, 2]"),
        ("[[axes]]\ndead_zone = nan", "axes[0].dead_zone: expected a number"),
        ("[[axes]]\ninvert = 1", "axes[0].invert: expected true or false"),
        ("[[axes]]\ncolour = 1", "axes[0].colour: unknown key"),
        ("[buttons]\nfire = 1", "buttons.fire: unknown action"),
        ("[buttons]\npark = -1", "buttons.park: expected a button number"),
        ("name = 5", "name: expected a non-empty string"),
        ("speed = 1", "speed: unknown key"),
        ("[[axes", "not valid TOML"),
        ("name = " + "[" * 5000 + "]" * 5000, "not valid TOML: nested too deeply"),
        ("name = " + "{a=" * 15000 + "1" + "}" * 15000, "not valid TOML: nested too deeply"),
        ("[buttons]\npark = " + "9" * 5000, "not valid TOML: a number with too many digits"),
        ("[[axes]]\ngain = " + "9" * 4000, "axes[0].gain: expected a number in [0, 2], got 999"),
    ],
)
def test_bad_mapping_files_name_the_field(text, message):
    with pytest.raises(MappingError) as err:
        loads_mapping(text, source="mine.toml")
    assert str(err.value).startswith("mine.toml: ")
    assert message in str(err.value)
    assert "\n" not in str(err.value) and len(str(err.value)) < 200  # one line, a 4000-digit value cut short


# tomllib recurses once per nesting level (RecursionError a few KiB deep) and int() refuses
# more than 4300 digits (ValueError): plain text of 400 characters never reaches either.
_deep_nesting = st.builds(
    lambda key, opener, n, closed: f"{key} = " + opener * n + ("1" + "}" * n if opener == "{a=" else "]" * n) * closed,
    st.sampled_from(["a", "name"]),
    st.sampled_from(["[", "{a="]),
    st.integers(1, 20_000),
    st.booleans(),
)
_huge_integers = st.builds(
    lambda where, digits: where + digits,
    st.sampled_from(["[buttons]\npark = ", "[[axes]]\ngain = ", "name = ", "[[axes]]\ncentre = -"]),
    st.text("0123456789", min_size=1, max_size=6000),
)


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.text(max_size=400), _deep_nesting, _huge_integers))
def test_mapping_parser_never_fails_other_than_mapping_error(text):
    try:
        mapping = loads_mapping(text)
    except MappingError:
        return
    assert loads_mapping(dumps_mapping(mapping)) == mapping


_axis_maps = st.builds(
    AxisMap,
    dof=st.one_of(st.none(), st.integers(0, 5)),
    invert=st.booleans(),
    gain=st.floats(0, 2),
    dead_zone=st.floats(0, 0.9),
    expo=st.floats(0, 1),
    pedal=st.booleans(),
    centre=st.one_of(st.none(), st.floats(-1, 1)),
)


@settings(max_examples=200, deadline=None)
@given(
    name=st.text(min_size=1, max_size=40).filter(lambda s: s.strip() == s and s.strip()),
    mode=st.sampled_from(["position", "rate"]),
    axes=st.lists(_axis_maps, max_size=8),
    buttons=st.dictionaries(st.sampled_from(["neutral", "park", "record", "recenter"]), st.integers(0, 255)),
)
def test_any_mapping_round_trips(name, mode, axes, buttons):
    mapping = Mapping(name, mode, tuple(axes), buttons)
    assert loads_mapping(dumps_mapping(mapping)) == mapping


# ---- validation shared by the file parser and the GUI's edits ------------------------------
@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"gain": math.nan}, "axes[1].gain: expected a number in [0, 2], got nan"),
        ({"gain": math.inf}, "axes[1].gain: expected a number in [0, 2], got inf"),
        ({"gain": -0.1}, "axes[1].gain: expected a number in [0, 2], got -0.1"),
        ({"dead_zone": 5.0}, "axes[1].dead_zone: expected a number in [0, 0.9], got 5.0"),
        ({"expo": -3.0}, "axes[1].expo: expected a number in [0, 1], got -3.0"),
        ({"centre": 1.5}, "axes[1].centre: expected a number in [-1, 1], got 1.5"),
        ({"dof": 6}, "axes[1].dof: expected none or one of roll"),
        ({"invert": "yes"}, "axes[1].invert: expected true or false"),
    ],
)
def test_validate_mapping_refuses_out_of_range_axes(changes, message):
    mapping = PRESETS["Generic 2-axis stick"].with_axis(1, **changes)
    with pytest.raises(MappingError, match=re.escape(f"this edit: {message}")):
        validate_mapping(mapping, source="this edit")
    if not {"dof", "invert"} & set(changes):  # numbers: the file parser applies the very same checks
        with pytest.raises(MappingError, match=re.escape(f"mine.toml: {message}")):
            loads_mapping(dumps_mapping(mapping), source="mine.toml")


def test_validate_mapping_accepts_and_cleans_valid_mappings():
    assert validate_mapping(PRESETS["Gamepad"]) == PRESETS["Gamepad"]
    clean = validate_mapping(Mapping(" mine ", "rate", (AxisMap(ROLL, gain=2, dead_zone=0, expo=1, centre=-1),)))
    assert clean.name == "mine" and clean.axes[0] == AxisMap(ROLL, gain=2.0, dead_zone=0.0, expo=1.0, centre=-1.0)
    assert type(clean.axes[0].gain) is float
    for bad, where in [
        (Mapping("x", "warp"), "mode"),
        (Mapping("", "position"), "name"),
        (Mapping("\ud800", "position"), "name"),  # a lone surrogate no file can hold
        (Mapping("x", buttons={"park": 256}), "buttons.park"),
        (Mapping("x", buttons={"fire": 1}), "buttons.fire"),
        (Mapping("x", axes=(AxisMap(),) * 65), "axes"),
    ]:
        with pytest.raises(MappingError, match=f"<mapping>: {re.escape(where)}: "):
            validate_mapping(bad)


@settings(max_examples=300, deadline=None)
@given(value=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(10**400), 10**400)))
def test_validate_axis_accepts_a_gain_exactly_when_it_is_in_range(value):
    ok = 0.0 <= value <= 2.0
    try:
        axis = validate_axis(AxisMap(ROLL, gain=value))
    except MappingError as exc:
        assert not ok and "gain" in str(exc)
    else:
        assert ok and axis.gain == float(value)


def test_a_non_finite_command_drives_nothing_even_unvalidated():
    # Defence in depth below validation: NaN gain commands nothing instead of poisoning the pose.
    commands = dof_commands(Mapping("x", axes=(AxisMap(ROLL, gain=math.nan), AxisMap(PITCH))), (0.5, 0.5))
    assert commands[ROLL] == 0.0 and commands[PITCH] == pytest.approx((0.5 - 0.05) / 0.95)


def test_file_stem_is_a_safe_file_name():
    assert file_stem("Logitech G29 Driving Force/Racing Wheel") == "Logitech-G29-Driving-Force-Racing-Wheel"
    assert file_stem("../../etc/passwd") == "etc-passwd"
    assert file_stem("...") == "joystick"


# ---- the service and sessions --------------------------------------------------------------
def make(tmp_path=None):
    backend = ScriptedBackend()
    service = JoystickService(lambda: backend, mappings_dir=tmp_path)
    service.open()
    sim = Simulation(P)
    session = sim.add(Session(P))
    return backend, service, sim, session


def run(sim, service, seconds):
    for _ in range(round(seconds * 60)):
        service.poll_once()
        sim.step()


def settle(sim, service, session, max_s=20.0):
    for _ in range(round(max_s * 60)):
        service.poll_once()
        sim.step()
        if np.array_equal(session.pose, session.current_target()) and not session.velocity.any():
            return
    raise AssertionError("did not settle")


def velocities_within_limits(poses):
    v = np.diff(np.array(poses), axis=0) / DT
    return bool(np.all(v <= P.velocity_max + 1e-9) and np.all(v >= P.velocity_min - 1e-9))


def test_no_joystick_at_all_changes_nothing():
    backend, service, sim, session = make()
    service.poll_once()
    assert service.devices() == [] and service.unavailable is None
    settle(sim, service, session)
    np.testing.assert_allclose(session.pose, P.neutral)
    assert session.machine_state == "keyboard"


def test_a_failing_backend_is_reported_not_raised():
    def broken():
        raise RuntimeError("SDL could not initialise the joystick subsystem")

    service = JoystickService(broken)
    service.start()
    assert service.unavailable == "SDL could not initialise the joystick subsystem"
    assert service.devices() == []
    service.stop()


def test_hot_plug_listed_and_position_mode_drives_the_platform_smoothly():
    backend, service, sim, session = make()
    lists = []
    service.on_devices(lists.append)
    settle(sim, service, session)
    stick = backend.plug("Test stick", axes=2, buttons=4)
    service.poll_once()
    assert [d.name for d in lists[-1]] == ["Test stick"]
    service.claim(session, stick)
    assert session.machine_state == "joystick"
    backend.set_axis(stick, 0, 1.0)  # full right: roll to its software maximum
    poses = []
    for _ in range(240):
        service.poll_once()
        sim.step()
        poses.append(session.last.dofs.copy())
    assert session.pose[ROLL] == pytest.approx(P.dof_max[ROLL])
    assert velocities_within_limits(poses)  # it moved there within the velocity limits


def test_unplug_mid_ride_holds_then_returns_to_neutral_and_replug_resumes():
    backend, service, sim, session = make()
    settle(sim, service, session)
    stick = backend.plug("Test stick", axes=2, buttons=4)
    service.poll_once()
    service.claim(session, stick)
    backend.set_axis(stick, 1, -0.6)  # stick forward: pitch nose down
    run(sim, service, 2.0)
    pitched = session.pose.copy()
    assert pitched[PITCH] > 0.1
    backend.unplug(stick)
    service.poll_once()
    assert session.notices and "unplugged" in session.notices[-1]
    assert session.machine_state == "joystick" and session.stick.device is None
    run(sim, service, JOYSTICK_HOLD_S * 0.8)
    np.testing.assert_allclose(session.pose, pitched, atol=1e-12)  # held (it was at rest)
    poses = []
    for _ in range(6 * 60):
        service.poll_once()
        sim.step()
        poses.append(session.last.dofs.copy())
    np.testing.assert_allclose(session.pose, P.neutral, atol=1e-12)
    v = np.diff(np.array(poses), axis=0) / DT
    assert np.all(np.abs(v) <= RETURN_SPEED * np.maximum(P.velocity_max, -P.velocity_min) + 1e-9)
    # Plugged back: a new instance id; nothing happens until the user selects it.
    again = backend.plug("Test stick", axes=2, buttons=4)
    assert again != stick
    backend.set_axis(again, 1, -0.6)
    run(sim, service, 1.0)
    np.testing.assert_allclose(session.pose, P.neutral, atol=1e-12)
    service.claim(session, again)
    run(sim, service, 3.0)
    np.testing.assert_allclose(session.pose, pitched, atol=1e-9)


def test_buttons_fire_once_per_press():
    backend, service, sim, session = make()
    actions = []
    service.on_action(lambda s, a: actions.append(a))
    stick = backend.plug("Test stick", axes=2, buttons=4)
    service.poll_once()
    service.claim(session, stick)  # generic stick: neutral 0, park 1
    settle(sim, service, session)
    backend.set_button(stick, 1, True)
    run(sim, service, 0.5)  # held down for 30 polls: one press
    backend.set_button(stick, 1, False)
    service.poll_once()
    assert actions == ["park"]
    settle(sim, service, session)
    assert session.phase is Phase.PARKED


def test_rate_mode_neutral_button_glides_back_and_keeps_the_joystick():
    backend, service, sim, session = make()
    stick = backend.plug("Test stick", axes=2, buttons=4)
    service.poll_once()
    settle(sim, service, session)
    service.claim(session, stick)
    session.set_joystick_mapping(Mapping("rate", "rate", (AxisMap(SURGE, dead_zone=0.0),), {"neutral": 0}))
    backend.set_axis(stick, 0, 1.0)
    run(sim, service, 0.3)
    backend.set_axis(stick, 0, 0.0)
    settle(sim, service, session)
    assert session.pose[SURGE] > 0.05  # rate mode holds where the stick left it
    backend.set_button(stick, 0, True)
    settle(sim, service, session)
    assert session.machine_state == "joystick"
    np.testing.assert_allclose(session.pose, P.neutral, atol=1e-12)
    # The stick takes over again at the full velocity limit (the glide's half speed is over).
    backend.set_axis(stick, 0, 1.0)
    speeds = []
    for _ in range(30):
        run(sim, service, 1 / 60)
        speeds.append(session.velocity[SURGE])
    assert session.speed == 1.0
    assert max(speeds) > 0.9 * P.velocity_max[SURGE]  # the full limit again, not half of it


def test_a_device_drives_one_platform_and_is_freed_with_its_tab():
    backend, service, sim, first = make()
    second = sim.add(Session(P))
    stick = backend.plug("Test stick")
    service.poll_once()
    service.claim(first, stick)
    with pytest.raises(LookupError, match=f"trainee #{first.id}"):
        service.claim(second, stick)
    service.release(first)
    assert first.machine_state == "keyboard"
    service.claim(second, stick)
    assert service.holder(stick) is second


def test_switching_machine_state_never_jumps():
    backend, service, sim, session = make()
    stick = backend.plug("Test stick", axes=2)
    service.poll_once()
    settle(sim, service, session)
    service.claim(session, stick)
    backend.set_axis(stick, 0, -1.0)
    backend.set_axis(stick, 1, 1.0)
    poses = []
    for state in ["joystick", "keyboard", "joystick", "demo", "joystick"]:
        session.set_machine_state(state)
        for _ in range(45):
            service.poll_once()
            sim.step()
            # The limiter's output: what every source goes through (scaling may then shrink it).
            poses.append(session.last.commanded.copy())
    a = np.diff(np.diff(np.array(poses), axis=0), axis=0) / DT**2
    assert velocities_within_limits(poses)
    assert np.all(a <= P.acceleration_max + 1e-6) and np.all(a >= P.acceleration_min - 1e-6)


def test_saved_mapping_is_used_next_time_and_a_broken_file_falls_back(tmp_path):
    backend, service, sim, session = make(tmp_path)
    stick = backend.plug("My Stick 3000", axes=3)
    service.poll_once()
    mapping = service.claim(session, stick)
    assert mapping.name == "Generic 2-axis stick"
    mine = mapping.with_axis(2, dof=YAW, gain=0.4)
    path = service.save_mapping(backend.devices()[0], mine)
    assert path == tmp_path / "My-Stick-3000.toml"
    service.release(session)
    assert service.claim(session, stick) == mine
    path.write_text("[[axes]]\ngain = 9\n")
    service.release(session)
    assert service.claim(session, stick).name == "Generic 2-axis stick"
    assert "saved joystick mapping not used" in session.notices[-1] and "axes[0].gain" in session.notices[-1]


def test_joystick_commands_go_through_scaling():
    """Full deflection on four DOFs at once is beyond the legs: the displayed pose is scaled."""
    backend, service, sim, session = make()
    stick = backend.plug("Pad", axes=4)
    service.poll_once()
    settle(sim, service, session)
    service.claim(session, stick)
    session.set_joystick_mapping(
        Mapping("all", "position", tuple(AxisMap(d, dead_zone=0.0) for d in (ROLL, PITCH, SURGE, SWAY)))
    )
    for axis in range(4):
        backend.set_axis(stick, axis, 1.0)
    run(sim, service, 4.0)
    assert session.last.violated and session.last.cycles > 0
    assert P.is_legal(session.last.dofs)


# ---- claim races ----------------------------------------------------------------------------
def unplug_while_loading(service, backend, stick):
    """Make claim()'s file read the moment the poll thread sees the device vanish."""
    load = service.load_mapping

    def unplugged_meanwhile(device):
        backend.unplug(stick)
        service.poll_once()
        return load(device)

    service.load_mapping = unplugged_meanwhile


def test_a_device_unplugged_while_its_mapping_loads_is_not_attached():
    backend, service, sim, session = make()
    settle(sim, service, session)
    session.set_dof(ROLL, 0.3)
    settle(sim, service, session)
    stick = backend.plug("Test stick", axes=2)
    service.poll_once()
    unplug_while_loading(service, backend, stick)
    with pytest.raises(LookupError, match="no longer connected"):
        service.claim(session, stick)
    assert service.holder(stick) is None and session.stick.device is None
    run(sim, service, 10.0)
    assert session.machine_state == "keyboard"  # still the trainee's keyboard, holding its pose
    assert session.pose[ROLL] == pytest.approx(0.3, abs=1e-12)


def test_the_device_in_use_unplugged_while_reselected_holds_then_returns_to_neutral():
    backend, service, sim, session = make()
    stick = backend.plug("Test stick", axes=2)
    service.poll_once()
    settle(sim, service, session)
    service.claim(session, stick)
    backend.set_axis(stick, 1, -0.6)
    run(sim, service, 2.0)
    pitched = session.pose.copy()
    assert pitched[PITCH] > 0.1
    unplug_while_loading(service, backend, stick)
    with pytest.raises(LookupError, match="no longer connected"):
        service.claim(session, stick)  # the tab selects it again: the device goes meanwhile
    assert session.stick.device is None and "unplugged" in session.notices[-1]
    run(sim, service, JOYSTICK_HOLD_S * 0.8)
    np.testing.assert_allclose(session.pose, pitched, atol=1e-12)  # holds...
    run(sim, service, 6.0)
    np.testing.assert_allclose(session.pose, P.neutral, atol=1e-12)  # ...then returns to neutral


def test_a_release_while_the_mapping_loads_cancels_the_claim():
    backend, service, sim, closing = make()
    other = sim.add(Session(P))
    stick = backend.plug("Test stick")
    service.poll_once()
    load = service.load_mapping

    def tab_closed_meanwhile(device):
        service.release(closing)  # the server's disconnect handler, on another thread
        return load(device)

    service.load_mapping = tab_closed_meanwhile
    with pytest.raises(LookupError, match="released"):
        service.claim(closing, stick)
    assert service.holder(stick) is None and closing.stick.device is None
    service.load_mapping = load
    service.claim(other, stick)  # the device is free for another tab
    assert service.holder(stick) is other


def test_a_failing_mapping_load_leaves_no_claim():
    backend, service, sim, first = make()
    second = sim.add(Session(P))
    stick = backend.plug("Test stick")
    service.poll_once()

    def broken(device):
        raise RuntimeError("disk on fire")

    load, service.load_mapping = service.load_mapping, broken
    with pytest.raises(RuntimeError):
        service.claim(first, stick)
    assert service.holder(stick) is None and first.stick.device is None
    service.load_mapping = load
    service.claim(second, stick)
    assert service.holder(stick) is second


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("name = " + "[" * 5000 + "]" * 5000, "nested too deeply"),
        ("[buttons]\npark = " + "9" * 5000, "a number with too many digits"),
        ("name = 'x'\n" + "#" * 70_000, "larger than 64 KiB"),
        (b"name = '\xff'", "not UTF-8 text (byte 8)"),
    ],
)
def test_a_hostile_mapping_file_is_ignored_with_a_notice_and_the_preset_drives(tmp_path, text, reason):
    backend, service, sim, session = make(tmp_path)
    other = sim.add(Session(P))
    path = tmp_path / "Test-stick.toml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    stick = backend.plug("Test stick", axes=2)
    service.poll_once()
    settle(sim, service, session)
    mapping = service.claim(session, stick)
    assert mapping == PRESETS["Generic 2-axis stick"] and session.stick.command.mapping == mapping
    assert service.holder(stick) is session
    notice = session.notices[-1]
    assert notice.startswith("saved joystick mapping not used") and reason in notice and str(path) in notice
    assert "\n" not in notice and len(notice) < 300
    with pytest.raises(LookupError, match=f"trainee #{session.id}"):
        service.claim(other, stick)
    backend.set_axis(stick, 0, 1.0)  # and the preset drives: full right is the roll maximum
    run(sim, service, 4.0)
    assert session.pose[ROLL] == pytest.approx(P.dof_max[ROLL])


# ---- saving ---------------------------------------------------------------------------------
def test_concurrent_saves_never_leave_a_broken_file(tmp_path):
    service = JoystickService(ScriptedBackend, mappings_dir=tmp_path)
    device = DeviceInfo(0, "Gamepad", "g", 6, 8)
    path = service.mapping_path(device)
    one, two = PRESETS["Gamepad"], replace(PRESETS["Flight yoke"], name="y" * 150)
    failures, reads, saves_done = [], [], threading.Event()

    def saver(mapping):
        for _ in range(100):
            try:
                service.save_mapping(device, mapping)
            except Exception as exc:
                failures.append(exc)

    def reader():
        while not saves_done.is_set():
            try:
                text = path.read_text(encoding="utf-8")
            except FileNotFoundError:
                assert not reads, "the file vanished after a save"
                continue
            try:
                reads.append(loads_mapping(text))
            except MappingError as exc:
                failures.append(exc)

    savers = [threading.Thread(target=saver, args=(m,)) for m in (one, two)]
    watcher = threading.Thread(target=reader)
    watcher.start()
    for t in savers:
        t.start()
    for t in savers:
        t.join()
    saves_done.set()
    watcher.join()
    assert failures == []
    assert reads and all(m in (one, two) for m in reads)
    assert loads_mapping(path.read_text(encoding="utf-8")) in (one, two)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["Gamepad.toml"]  # no temp files left


def test_a_failed_save_keeps_the_old_file_and_removes_its_temp_file(tmp_path, monkeypatch):
    service = JoystickService(ScriptedBackend, mappings_dir=tmp_path)
    device = DeviceInfo(0, "Gamepad", "g", 6, 8)
    path = service.save_mapping(device, PRESETS["Gamepad"])

    def full_disk(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", full_disk)
    with pytest.raises(OSError, match="No space left"):
        service.save_mapping(device, PRESETS["Flight yoke"])
    monkeypatch.undo()
    with pytest.raises(MappingError, match="axes.0..gain"):
        service.save_mapping(device, PRESETS["Gamepad"].with_axis(0, gain=math.nan))
    assert loads_mapping(path.read_text(encoding="utf-8")) == PRESETS["Gamepad"]
    assert [p.name for p in tmp_path.iterdir()] == ["Gamepad.toml"]


# ---- the panel's edit handlers, on a real viser server (no browser) ---------------------------
@pytest.fixture
def panel():
    import viser

    from nvmp.web.joystick_panel import JoystickPanel

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    backend, service, sim, session = make()
    notices = []
    panel = JoystickPanel(server.gui, session, service, lambda title, body, error: notices.append((title, body)))
    stick = backend.plug("Test stick", axes=2)
    service.poll_once()
    settle(sim, service, session)
    service.claim(session, stick)
    panel._show_mapping(force=True)
    try:
        yield panel, backend, service, sim, session, stick, notices
    finally:
        server.stop()


def client_sends(handle, value):
    """What viser does with a client's GuiUpdateMessage before the callback: store it, unchecked."""
    handle._impl.value = value


@pytest.mark.parametrize(
    ("control", "value", "field"),
    [
        ("gain", math.nan, "gain"),
        ("gain", math.inf, "gain"),
        ("dead_zone", 5.0, "dead_zone"),
        ("expo", -3.0, "expo"),
    ],
)
def test_the_panel_refuses_an_out_of_range_edit_and_keeps_the_previous_value(panel, control, value, field):
    panel, backend, service, sim, session, stick, notices = panel
    before = session.stick.command.mapping
    client_sends(getattr(panel, control), value)
    panel._edit_axis()
    assert session.stick.command.mapping is before  # unchanged
    assert len(notices) == 1 and notices[0][0] == "Mapping edit refused"
    assert f"axes[0].{field}: expected a number" in notices[0][1] and "\n" not in notices[0][1]
    assert getattr(panel, control).value == getattr(before.axes[0], field)  # the control shows it again
    backend.set_axis(stick, 0, 1.0)
    run(sim, service, 4.0)
    assert np.isfinite(session.pose).all() and session.pose[ROLL] == pytest.approx(P.dof_max[ROLL])


def test_the_panel_applies_a_valid_edit_and_refuses_unoffered_options(panel):
    panel, backend, service, sim, session, stick, notices = panel
    client_sends(panel.gain, 0.5)
    panel._edit_axis()
    assert notices == [] and session.stick.command.mapping.axes[0].gain == 0.5
    for handle, value, edit in [
        (panel.mode, "warp", lambda: panel._edit(mode=panel.mode.value)),
        (panel.drives, "spin", panel._edit_axis),
        (panel.axis, "axis 99", panel._edit_axis),
        (panel.buttons["park"], "9" * 5000, lambda: panel._edit_button("park")),
        (panel.buttons["park"], "300", lambda: panel._edit_button("park")),
        (panel.preset, "Rocket", panel._apply_preset),
    ]:
        client_sends(handle, value)
        edit()
        assert notices[-1][0] == "Mapping edit refused", value
        assert handle.value != value  # the control shows the mapping in use again
    assert len(notices) == 6
    assert session.stick.command.mapping.axes[0].gain == 0.5 and session.stick.command.mapping.mode == "position"
    backend.set_axis(stick, 0, 1.0)
    run(sim, service, 4.0)
    assert session.pose[ROLL] == pytest.approx(P.neutral[ROLL] + 0.5 * (P.dof_max[ROLL] - P.neutral[ROLL]))


def test_the_panel_reports_a_save_that_fails_in_one_message(panel, tmp_path):
    panel, backend, service, sim, session, stick, notices = panel
    panel._save()  # this server has no mappings folder
    assert notices[-1] == ("Mapping not saved", "this server was started without a joystick mappings folder")
    service.mappings_dir = tmp_path
    session.set_joystick_mapping(session.stick.command.mapping.with_axis(0, gain=math.nan))  # not through the panel
    panel._save()
    assert notices[-1][0] == "Mapping not saved" and "axes[0].gain" in notices[-1][1]
    assert list(tmp_path.iterdir()) == []
    session.set_joystick_mapping(PRESETS["Gamepad"])
    panel._save()
    assert notices[-1][0] == "Mapping saved"
    assert loads_mapping((tmp_path / "Test-stick.toml").read_text(encoding="utf-8")) == PRESETS["Gamepad"]
