"""NVMP's network frames: the layout byte by byte, decoder errors, sequence filtering, fuzzing."""

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nvmp.formats.moog_interface import PacketError
from nvmp.formats.net_frames import FRAME_SIZE, MAGIC, NetworkInput, SequenceFilter, decode_frame, encode_frame

FLOAT32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


def test_layout_byte_by_byte():
    data = encode_frame(7, [0.5, -0.25, 1.0, 0.2286, 0.125, -2.0])
    assert len(data) == 32 == FRAME_SIZE
    assert data[:4] == b"NVMP" == MAGIC
    assert data[4:8] == bytes([0, 0, 0, 7])
    assert data[8:12] == bytes.fromhex("3f000000")  # roll 0.5
    assert data[12:16] == bytes.fromhex("be800000")  # pitch -0.25
    assert data[16:20] == bytes.fromhex("3f800000")  # yaw 1.0
    assert struct.unpack(">f", data[20:24])[0] == pytest.approx(0.2286)  # heave
    assert data[24:28] == bytes.fromhex("3e000000")  # surge 0.125
    assert data[28:32] == bytes.fromhex("c0000000")  # sway -2.0
    frame = decode_frame(data)
    assert frame.sequence == 7
    np.testing.assert_allclose(frame.dofs, [0.5, -0.25, 1.0, 0.2286, 0.125, -2.0], rtol=1e-7)


def test_sequence_wraps_when_encoding():
    assert decode_frame(encode_frame(2**32 + 5, [0] * 6)).sequence == 5
    assert decode_frame(encode_frame(-1, [0] * 6)).sequence == 2**32 - 1


@pytest.mark.parametrize(
    ("data", "message", "kind"),
    [
        (b"NVMP" + b"\0" * 27, "size 31, expected 32", "size"),
        (b"", "size 0, expected 32", "size"),
        (b"XXXX" + b"\0" * 28, "bad magic b'XXXX', expected b'NVMP'", "magic"),
        (struct.pack(">4sI6f", b"NVMP", 1, 0, 0, 0, math.nan, 0, 0), "NaN in heave", "nan"),
        (struct.pack(">4sI6f", b"NVMP", 1, math.inf, 0, 0, 0, 0, 0), "infinite roll", "nan"),
        (struct.pack(">I6fI", 130, 0, 0, -0.2286, 0, 0, 0, 0), "bad magic b'\\x00\\x00\\x00\\x82', expected b'NVMP'",
         "magic"),  # a Moog command sent to the wrong port
    ],
)  # fmt: skip
def test_decode_errors(data, message, kind):
    with pytest.raises(PacketError) as info:
        decode_frame(data)
    assert (str(info.value), info.value.kind) == (message, kind)


@pytest.mark.parametrize("bad", [math.nan, math.inf, 1e39])
def test_encode_refuses_non_finite(bad):
    with pytest.raises(ValueError, match="heave"):
        encode_frame(1, [0, 0, 0, bad, 0, 0])
    with pytest.raises(ValueError):
        encode_frame(1, [0, 0, 0])


def test_sequence_filter_order_duplicates_and_loss():
    f = SequenceFilter(resync_s=0.5)
    got = [f.accept(s, 0.01 * k) for k, s in enumerate([1, 2, 2, 5, 3, 6])]
    assert got == [True, True, False, True, False, True]
    assert f.counters == {"accepted": 4, "duplicate": 1, "out of order": 1, "lost": 2, "resync": 0}


def test_sequence_filter_wraps_around():
    f = SequenceFilter()
    assert f.accept(2**32 - 2, 0.0) and f.accept(2**32 - 1, 0.0) and f.accept(0, 0.0) and f.accept(1, 0.0)
    assert not f.accept(2**32 - 1, 0.0)  # just before the wrap: old
    assert f.counters["lost"] == 0 and f.counters["out of order"] == 1
    assert f.accept(2**31, 0.0)  # 2**31 - 1 ahead: still newer
    assert not f.accept(0, 0.0)  # exactly half the circle behind: older


def test_sequence_filter_resyncs_after_a_silence():
    f = SequenceFilter(resync_s=0.5)
    assert f.accept(1000, 0.0)
    assert not f.accept(1, 0.4)  # a restart looks old at first
    assert f.accept(1, 1.0)  # after the silence the restarted sender is followed
    assert f.counters["resync"] == 1 and f.accept(2, 1.01)
    f.reset()
    assert f.accept(0, 1.02)


def test_network_input_keeps_the_newest_frame_until_stale():
    net = NetworkInput(stale_s=0.25)
    assert net.pose(0.0) is None
    net.receive(encode_frame(5, [0.1, 0, 0, 0.2286, 0, 0]), 1.0)
    net.receive(encode_frame(4, [0.2, 0, 0, 0.2286, 0, 0]), 1.01)  # late: dropped
    with pytest.raises(PacketError):
        net.receive(b"junk", 1.02)
    np.testing.assert_allclose(net.pose(1.2), [0.1, 0, 0, 0.2286, 0, 0], rtol=1e-7)
    assert net.pose(1.26) is None and net.filter.counters["out of order"] == 1


@settings(max_examples=500)
@given(st.one_of(st.binary(max_size=64), st.binary(min_size=32, max_size=32), st.binary(min_size=28, max_size=28)))
def test_decoder_raises_only_packet_error(tail):
    for data in (tail, b"NVMP" + tail):
        try:
            frame = decode_frame(data)
        except PacketError as exc:
            assert str(exc) and "\n" not in str(exc)
        else:
            assert np.all(np.isfinite(frame.dofs))


@settings(max_examples=200)
@given(st.integers(0, 2**32 - 1), st.lists(FLOAT32, min_size=6, max_size=6))
def test_round_trip(sequence, dofs):
    frame = decode_frame(encode_frame(sequence, dofs))
    assert frame.sequence == sequence
    np.testing.assert_array_equal(frame.dofs, np.float32(dofs))


@settings(max_examples=200)
@given(st.lists(st.integers(0, 2**32 - 1), max_size=50), st.integers(0, 2**32 - 1))
def test_accepted_sequence_numbers_always_advance(offsets, start):
    f = SequenceFilter()
    last = None
    for k, s in enumerate(offsets):
        seq = (start + s) & 0xFFFFFFFF
        if f.accept(seq, k * 0.001):
            if last is not None:
                assert 0 < (seq - last) % 2**32 < 2**31
            last = seq
    c = f.counters
    assert c["accepted"] + c["duplicate"] + c["out of order"] == len(offsets)
