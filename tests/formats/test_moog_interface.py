"""The Moog interface: layouts byte by byte, decoder errors, DOF conventions, fuzzing."""

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nvmp import default_platform
from nvmp.core.dofs import HEAVE, PITCH, ROLL, SURGE, SWAY, YAW
from nvmp.core.kinematics import positions, rotation_matrices
from nvmp.formats import moog_interface as mi

P = default_platform()
FLOAT32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


# ---- layouts ---------------------------------------------------------------------------------------
def test_command_layout_byte_by_byte():
    data = mi.encode_command(mi.NEW_POSITION, [0.5, -0.25, -0.2286, 0.125, 1.0, -2.0])
    assert len(data) == 32 == mi.COMMAND_SIZE
    assert data[:4] == bytes([0, 0, 0, 130])
    assert data[4:8] == bytes.fromhex("3f000000")  # 0.5
    assert data[8:12] == bytes.fromhex("be800000")  # -0.25
    assert struct.unpack(">f", data[12:16])[0] == pytest.approx(-0.2286)
    assert data[16:20] == bytes.fromhex("3e000000")  # 0.125
    assert data[20:24] == bytes.fromhex("3f800000")  # 1.0
    assert data[24:28] == bytes.fromhex("c0000000")  # -2.0
    assert data[28:] == b"\0\0\0\0"


def test_reply_layout_byte_by_byte():
    data = mi.encode_reply(mi.WATCHDOG | mi.ENVELOPE, 1, mi.FAULT2 | mi.MODE_DOF, [1, 2, 3, 4, 5, 6])
    assert len(data) == 40 == mi.REPLY_SIZE
    assert data[:12] == bytes.fromhex("00000082 00000001 00000029")
    assert struct.unpack(">6f", data[12:36]) == (1, 2, 3, 4, 5, 6)
    r = mi.decode_reply(data)
    assert (r.faults, r.io, r.state, r.state_name) == (0x82, 1, mi.FAULT2, "FAULT2")
    assert r.fault_names() == ["WATCHDOG", "ENVELOPE"]
    np.testing.assert_array_equal(r.feedback, [1, 2, 3, 4, 5, 6])


def test_constants_are_the_documented_ones():
    assert (mi.DISABLE, mi.PARK, mi.ENGAGE, mi.START, mi.LENGTH_MODE, mi.DOF_MODE) == (220, 210, 180, 175, 172, 170)
    assert (mi.RESET, mi.INHIBIT, mi.MDA_MODE, mi.NEW_POSITION) == (160, 150, 140, 130)
    assert (mi.POWER_UP, mi.IDLE, mi.STANDBY, mi.ENGAGED, mi.PARKING) == (0, 1, 2, 3, 7)
    assert (mi.FAULT1, mi.FAULT2, mi.FAULT3, mi.DISABLED, mi.INHIBITED) == (8, 9, 10, 11, 12)
    assert (mi.ESTOP, mi.CMD_RANGE_ERR, mi.INVALID_FRAME, mi.WATCHDOG, mi.ENVELOPE) == (
        0x8000, 0x0200, 0x0100, 0x0080, 0x0002,
    )  # fmt: skip
    assert mi.describe_faults(0x8001) == ["ESTOP", "0x0001"]


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"\0" * 31, "size 31, expected 32"),
        (b"\0" * 33, "size 33, expected 32"),
        (b"", "size 0, expected 32"),
        (struct.pack(">I6fI", 999, 0, 0, 0, 0, 0, 0, 0), "unknown command word 999"),
        (struct.pack(">I6fI", 130, 0, math.nan, 0, 0, 0, 0, 0), "NaN in pitch"),
        (struct.pack(">I6fI", 130, 0, 0, 0, 0, 0, math.nan, 0), "NaN in lateral"),
        (struct.pack(">I6fI", 130, 0, 0, -math.inf, 0, 0, 0, 0), "infinite heave"),
    ],
)
def test_decode_command_errors(data, message):
    with pytest.raises(mi.PacketError) as info:
        mi.decode_command(data)
    assert str(info.value) == message
    assert isinstance(info.value, ValueError)
    assert info.value.kind in ("size", "unknown word", "nan")


def test_decode_reply_errors():
    with pytest.raises(mi.PacketError, match="size 12, expected 40"):
        mi.decode_reply(b"\0" * 12)
    with pytest.raises(mi.PacketError, match="NaN in feedback yaw"):
        mi.decode_reply(struct.pack(">III6fI", 0, 0, 1, 0, 0, 0, 0, math.nan, 0, 0))


def test_decode_command_fields():
    cmd = mi.decode_command(struct.pack(">I6fI", 170, 0.5, 0, -0.25, 0, 0, 0, 7))
    assert (cmd.word, cmd.name, cmd.spare) == (170, "DOF_MODE", 7)
    np.testing.assert_array_equal(cmd.dofs, [0.5, 0, -0.25, 0, 0, 0])


@pytest.mark.parametrize("bad", [math.nan, math.inf, 1e39])
def test_encoders_refuse_what_the_base_could_not_use(bad):
    with pytest.raises(ValueError):
        mi.encode_command(mi.NEW_POSITION, [0, 0, bad, 0, 0, 0])
    with pytest.raises(ValueError):
        mi.encode_reply(0, 0, 1, [bad, 0, 0, 0, 0, 0])
    with pytest.raises(ValueError):
        mi.encode_command(mi.NEW_POSITION, [0, 0, 0])


# ---- conventions ------------------------------------------------------------------------------------
def test_heave_conventions_e11_and_e16():
    # E11: z down, 0 at the settled bottom; neutral 0.2286 m up is -0.2286, the top -0.4572.
    np.testing.assert_allclose(mi.to_moog(P.park), [0, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(mi.to_moog(P.neutral), [0, 0, -0.2286, 0, 0, 0])
    top = P.neutral + [0, 0, 0, 0.2286, 0, 0]
    np.testing.assert_allclose(mi.to_moog(top), [0, 0, -0.4572, 0, 0, 0])
    # E16: 0 at neutral, still z down: the settled bottom is +0.2286, the top -0.2286.
    e16 = {"revision": "E16", "neutral_heave": P.neutral[HEAVE]}
    np.testing.assert_allclose(mi.to_moog(P.neutral, **e16), [0, 0, 0, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(mi.to_moog(P.park, **e16), [0, 0, 0.2286, 0, 0, 0])
    np.testing.assert_allclose(mi.to_moog(top, **e16), [0, 0, -0.2286, 0, 0, 0])
    lo, hi = mi.command_range("E16", 0.2286)
    assert (lo[2], hi[2]) == pytest.approx((-0.2286, 0.2286))
    assert mi.command_range()[0][2] == -0.4572 and mi.command_range()[1][2] == 0.0


def test_dof_order_and_signs():
    nvmp = np.zeros(6)
    nvmp[[ROLL, PITCH, YAW, HEAVE, SURGE, SWAY]] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
    # Moog order roll, pitch, heave, surge, yaw, lateral; pitch, yaw, lateral, heave negated.
    np.testing.assert_allclose(mi.to_moog(nvmp), [0.1, -0.2, -0.4, 0.5, -0.3, -0.6])


def test_sign_mapping_is_a_half_turn_about_x():
    """Moog's z-down frame is NVMP's rotated 180 deg about x: the same physical pose both ways."""
    rng = np.random.default_rng(7)
    nvmp = rng.uniform(-0.4, 0.4, size=(50, 6))
    moog = mi.to_moog(nvmp)
    C = np.diag([1.0, -1.0, -1.0])
    q_nvmp = rotation_matrices(nvmp[:, ROLL], nvmp[:, PITCH], nvmp[:, YAW])
    # Moog's angles in the same 3-2-1 form, with its order roll, pitch, heave, surge, yaw, lateral.
    q_moog = rotation_matrices(moog[:, 0], moog[:, 1], moog[:, 4])
    np.testing.assert_allclose(q_moog, C @ q_nvmp @ C.T, atol=1e-12)
    # Positions relative to the settled pose: surge, lateral, heave in Moog = C (surge, sway, heave).
    r = positions(P, nvmp) - positions(P, P.park)
    np.testing.assert_allclose(np.stack([moog[:, 3], moog[:, 5], moog[:, 2]], axis=-1), r @ C.T, atol=1e-12)


def test_conversions_are_vectorised_and_invert():
    rng = np.random.default_rng(3)
    poses = rng.normal(size=(4, 5, 6))
    for kw in ({}, {"revision": "E16", "neutral_heave": 0.22}):
        assert mi.to_moog(poses, **kw).shape == (4, 5, 6)
        np.testing.assert_allclose(mi.from_moog(mi.to_moog(poses, **kw), **kw), poses, atol=1e-15)
    with pytest.raises(ValueError, match="E13"):
        mi.to_moog(poses, revision="E13")


# ---- fuzzing -----------------------------------------------------------------------------------------
@settings(max_examples=400)
@given(st.one_of(st.binary(max_size=80), st.binary(min_size=32, max_size=32), st.binary(min_size=40, max_size=40)))
def test_decoders_raise_only_packet_error(data):
    for decode in (mi.decode_command, mi.decode_reply):
        try:
            decode(data)
        except mi.PacketError as exc:
            assert str(exc) and "\n" not in str(exc)


@settings(max_examples=200)
@given(st.sampled_from(sorted(mi.COMMAND_NAMES)), st.lists(FLOAT32, min_size=6, max_size=6))
def test_command_round_trip(word, dofs):
    cmd = mi.decode_command(mi.encode_command(word, dofs))
    assert cmd.word == word
    np.testing.assert_array_equal(cmd.dofs, np.float32(dofs))


@settings(max_examples=200)
@given(
    st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1),
    arrays(np.float64, 6, elements=st.floats(-1e3, 1e3)),
)  # fmt: skip
def test_reply_round_trip_within_float32(faults, io, state, feedback):
    r = mi.decode_reply(mi.encode_reply(faults, io, state, feedback))
    assert (r.faults, r.io, r.state_word, r.state) == (faults, io, state, state & 0xF)
    np.testing.assert_allclose(r.feedback, feedback, rtol=2**-24, atol=1e-40)
    np.testing.assert_array_equal(r.feedback, mi.to_float32(feedback))
