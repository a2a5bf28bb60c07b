"""Ride files: the 16-bit mapping, the binary layout byte by byte, CSV, files, bad input, fuzzing."""

import math
import struct
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nvmp import default_platform
from nvmp.core.dofs import HEAVE, PITCH, ROLL, SURGE, SWAY, YAW
from nvmp.formats import ride as ride_module
from nvmp.formats.ride import (
    MAX_DOF_ABS,
    MAX_RATE_HZ,
    MAX_RIDE_BYTES,
    MIN_RATE_HZ,
    Ride,
    RideError,
    RideLayout,
    counts_to_dofs,
    decode_binary,
    decode_csv,
    decode_upload,
    detect_format,
    dofs_to_counts,
    encode_binary,
    encode_csv,
    platform_layout,
    read_ride,
    ride_span,
    write_ride,
)

P = default_platform()
SPAN = ride_span(P, RideLayout())
STEP = 2 * SPAN / 65535
LAYOUTS = [
    RideLayout(byte_order=b, channel_order=c, header=h)
    for b in ("big", "little")
    for c in ("moog", "paper")
    for h in ("none", "nvmp")
]
FINITE = st.floats(allow_nan=False, allow_infinity=False)


def one_line(exc: Exception) -> str:
    text = str(exc)
    assert "\n" not in text and text
    return text


# ---- the 16-bit mapping ----------------------------------------------------------------------------
def test_default_span_is_the_larger_side_of_each_software_range():
    # roll 21 deg, pitch/yaw 22 deg, heave neutral +-0.178, surge -0.241..+0.259 -> 0.259, sway 0.259.
    np.testing.assert_allclose(SPAN, [math.radians(21), math.radians(22), math.radians(22), 0.178, 0.259, 0.259])
    assert SPAN[SURGE] == 0.259 and SPAN[SWAY] == 0.259
    assert np.all(P.neutral + SPAN >= P.dof_max) and np.all(P.neutral - SPAN <= P.dof_min)
    custom = RideLayout(span=(1, 2, 3, 4, 5, 6))
    assert ride_span(P, custom).tolist() == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]


def test_counts_to_dofs_at_the_ends_and_mid_scale():
    got = counts_to_dofs(np.array([[0] * 6, [65535] * 6, [32768] * 6, [32767] * 6]), P, RideLayout())
    assert np.array_equal(got[0], P.neutral - SPAN)  # exactly
    assert np.array_equal(got[1], P.neutral + SPAN)
    np.testing.assert_allclose(got[2] - P.neutral, STEP / 2, rtol=1e-12)  # half a step above neutral
    np.testing.assert_allclose(got[3] - P.neutral, -STEP / 2, rtol=1e-12)
    # Heave by hand: 0.2286 + 0.5 / 32767.5 * 0.178 = 0.2286027160...
    assert got[2, HEAVE] == pytest.approx(0.2286 + 0.178 / 65535, abs=1e-15)
    assert STEP[HEAVE] == pytest.approx(5.4322e-6, rel=1e-4) and STEP[ROLL] == pytest.approx(1.11854e-5, rel=1e-5)


def test_dofs_to_counts_rounds_clips_and_refuses_nan():
    lay = RideLayout()
    poses = np.array([P.neutral, P.neutral + SPAN, P.neutral - SPAN, P.neutral + 2 * SPAN, P.neutral - 9 * SPAN])
    counts = dofs_to_counts(poses, P, lay)
    assert counts.dtype == np.uint16
    assert counts.tolist() == [[32768] * 6, [65535] * 6, [0] * 6, [65535] * 6, [0] * 6]
    # Just under / over half a step from neutral.
    near = np.array([P.neutral + 0.49 * STEP, P.neutral - 0.51 * STEP, P.neutral + 1.49 * STEP])
    assert dofs_to_counts(near, P, lay).tolist() == [[32768] * 6, [32767] * 6, [32769] * 6]
    bad = np.array([P.neutral, P.neutral])
    bad[1, YAW] = np.nan
    with pytest.raises(RideError, match=r"frame 1 yaw is nan"):
        dofs_to_counts(bad, P, lay)


# ---- binary: the layout byte by byte ---------------------------------------------------------------
# One frame: roll at neutral + span, pitch at neutral - span, yaw at +span/2, heave at neutral,
# surge 0.1 m, sway -span/4. Counts (NVMP order), by hand:
#   roll  65535 = 0xFFFF;  pitch 0 = 0x0000;  yaw 0.5 * 32767.5 + 32767.5 = 49151.25 -> 49151 = 0xBFFF
#   heave 32767.5 -> 32768 (half to even) = 0x8000;  surge 0.1 / 0.259 * 32767.5 + 32767.5 = 45419.04
#   -> 45419 = 0xB16B;  sway -0.25 * 32767.5 + 32767.5 = 24575.625 -> 24576 = 0x6000
FRAME = np.array([[SPAN[ROLL], -SPAN[PITCH], SPAN[YAW] / 2, 0.2286, 0.1, -SPAN[SWAY] / 4]])
MOOG_BIG = bytes.fromhex("FFFF 0000 8000 B16B BFFF 6000")  # roll, pitch, heave, surge, yaw, sway
PAPER_BIG = bytes.fromhex("FFFF 0000 BFFF 8000 B16B 6000")  # roll, pitch, yaw, heave, surge, sway


def test_one_frame_big_endian_moog_order_by_hand():
    assert dofs_to_counts(FRAME, P, RideLayout()).tolist() == [[65535, 0, 49151, 32768, 45419, 24576]]
    assert encode_binary(Ride(FRAME), P) == MOOG_BIG
    assert encode_binary(Ride(FRAME), P, RideLayout(channel_order="paper")) == PAPER_BIG
    little = bytes.fromhex("FFFF 0000 0080 6BB1 FFBF 0060")
    assert encode_binary(Ride(FRAME), P, RideLayout(byte_order="little")) == little
    back = decode_binary(MOOG_BIG, P)
    assert back.frames == 1 and back.rate_hz == 60.0 and back.title == ""
    assert np.all(np.abs(back.dofs - FRAME) <= STEP / 2)
    assert back.dofs[0, ROLL] == SPAN[ROLL] and back.dofs[0, PITCH] == -SPAN[PITCH]
    assert np.array_equal(decode_binary(little, P, RideLayout(byte_order="little")).dofs, back.dofs)


def test_channel_orders_put_each_dof_in_its_place():
    # Frame with a distinct count per DOF: roll 1, pitch 2, yaw 3, heave 4, surge 5, sway 6.
    counts = np.arange(1, 7)[None, :]
    ride = Ride(counts_to_dofs(counts, P, RideLayout()))
    moog = np.frombuffer(encode_binary(ride, P), dtype=">u2").tolist()
    assert moog == [1, 2, 4, 5, 3, 6]  # roll, pitch, heave, surge, yaw, sway
    paper = np.frombuffer(encode_binary(ride, P, RideLayout(channel_order="paper")), dtype=">u2").tolist()
    assert paper == [1, 2, 3, 4, 5, 6]
    assert ride_module.CHANNEL_NAMES["moog"] == ("roll", "pitch", "heave", "surge", "yaw", "sway")
    # Read back in each order it was written: the same DOFs; in the wrong order: yaw/heave/surge rotate.
    data = struct.pack(">6H", 1, 2, 4, 5, 3, 6)
    right = dofs_to_counts(decode_binary(data, P).dofs, P, RideLayout())
    wrong = dofs_to_counts(decode_binary(data, P, RideLayout(channel_order="paper")).dofs, P, RideLayout())
    assert right.tolist() == [[1, 2, 3, 4, 5, 6]] and wrong.tolist() == [[1, 2, 4, 5, 3, 6]]


def test_nvmp_header_byte_by_byte_and_title_kept():
    ride = Ride(np.vstack([FRAME, FRAME]), rate_hz=60.0, title="Daytona é")
    data = encode_binary(ride, P, RideLayout(header="nvmp"))
    title = "Daytona é".encode()
    assert len(title) == 10
    expected = (
        b"NVMPRIDE"  # magic
        + b"\x00\x01"  # version 1
        + b"\x00"  # big-endian frames
        + b"\x00"  # Moog channel order
        + bytes.fromhex("404E000000000000")  # 60.0 as a big-endian float64
        + b"\x00\x00\x00\x02"  # 2 frames
        + b"\x00\x0a"  # title length 10
        + title
        + MOOG_BIG * 2
    )
    assert data == expected and len(data) == 26 + 10 + 24
    back = decode_binary(data, P, RideLayout(header="nvmp"), title="ignored")
    assert back.title == "Daytona é" and back.rate_hz == 60.0 and back.frames == 2
    lay = RideLayout(header="nvmp", byte_order="little", channel_order="paper")
    little = encode_binary(Ride(FRAME, rate_hz=50.0), P, lay)
    assert little[8:12] == b"\x00\x01\x01\x01" and struct.unpack(">d", little[12:20]) == (50.0,)
    assert little[24:26] == b"\x00\x00" and little[26:] == bytes.fromhex("FFFF 0000 FFBF 0080 6BB1 0060")
    # Without a title in the header the caller's title (the file stem) is used.
    assert decode_binary(little, P, lay, title="stem").title == "stem"


@pytest.mark.parametrize(
    ("data", "layout", "message"),
    [
        (b"", RideLayout(), "empty (0 bytes)"),
        (MOOG_BIG * 3 + b"\x01\x02\x03\x04\x05", RideLayout(), "41 bytes is not a whole number of 12-byte frames: "
         "3 whole frame(s) and 5 byte(s) left over"),
        (b"\x00" * 7, RideLayout(), "7 bytes is not a whole number of 12-byte frames: 0 whole frame(s) and 7"),
        (MOOG_BIG, RideLayout(header="nvmp"), "no NVMP ride header (expected 'NVMPRIDE' at byte 0"),
        (b"NVMPRIDE\x00\x01", RideLayout(header="nvmp"), "header is cut short: 10 bytes, the header needs 26"),
        (b"NVMPRIDE" + bytes(18), RideLayout(header="nvmp"), "header version 0 is not supported"),
    ],
)  # fmt: skip
def test_bad_binaries_give_one_clear_line(data, layout, message):
    with pytest.raises(RideError) as info:
        decode_binary(data, P, layout, source="rides/x.ride")
    assert one_line(info.value).startswith("rides/x.ride: ") and message in str(info.value)
    assert info.value.source == "rides/x.ride"


def test_header_checks():
    lay = RideLayout(header="nvmp")
    good = encode_binary(Ride(np.vstack([FRAME] * 3), title="t"), P, lay)
    with pytest.raises(RideError, match="starts with an NVMP ride header but the layout says header 'none'"):
        decode_binary(good, P)
    with pytest.raises(RideError, match="header says big-endian frames but the layout says little"):
        decode_binary(good, P, RideLayout(header="nvmp", byte_order="little"))
    with pytest.raises(RideError, match="channel order 'moog' but the layout says 'paper'"):
        decode_binary(good, P, RideLayout(header="nvmp", channel_order="paper"))
    with pytest.raises(RideError, match="header says 3 frames but the file holds 2"):
        decode_binary(good[:-12], P, lay)
    with pytest.raises(RideError, match="30 bytes after the header is not a whole number .* 2 whole frame.* 6 byte"):
        decode_binary(good[:-6], P, lay)
    with pytest.raises(RideError, match="no frames after the header"):
        decode_binary(good[: 26 + 1], P, lay)
    with pytest.raises(RideError, match="title needs 27 bytes, the file has 26"):
        decode_binary(good[:26], P, lay)
    bad_title = good[:26] + b"\xff" + good[27:]
    with pytest.raises(RideError, match=r"title is not UTF-8 \(byte 26\)"):
        decode_binary(bad_title, P, lay)
    for offset, value, message in ((10, 2, "byte order code 2"), (11, 7, "channel order code 7")):
        with pytest.raises(RideError, match=message):
            decode_binary(good[:offset] + bytes([value]) + good[offset + 1 :], P, lay)
    nan_rate = good[:12] + struct.pack(">d", math.nan) + good[20:]
    with pytest.raises(RideError, match="frame rate nan Hz"):
        decode_binary(nan_rate, P, lay)


def test_encode_refuses_what_it_cannot_write():
    bad = np.vstack([FRAME, FRAME, FRAME])
    bad[2, SURGE] = np.inf
    with pytest.raises(RideError, match=r"ride 'x': frame 2 surge is inf: NaN and infinity cannot be encoded"):
        encode_binary(Ride(bad, title="x"), P)
    bad[0, ROLL] = np.nan
    with pytest.raises(RideError, match=r"frame 0 roll is nan.*\(2 such value"):
        encode_binary(Ride(bad), P)
    with pytest.raises(RideError, match="no frames"):
        encode_binary(Ride(np.empty((0, 6))), P)
    with pytest.raises(RideError, match="no frames"):
        encode_csv(Ride(np.empty((0, 6))))
    with pytest.raises(RideError, match="ride is at 120 Hz but a headerless file has no rate field"):
        encode_binary(Ride(FRAME, rate_hz=120.0), P)
    assert len(encode_binary(Ride(FRAME, rate_hz=120.0), P, RideLayout(rate_hz=120))) == 12
    with pytest.raises(RideError, match="title is 65536 bytes"):
        encode_binary(Ride(FRAME, title="x" * 65536), P, RideLayout(header="nvmp"))
    # Out of range is clipped, not refused.
    far = encode_binary(Ride([P.neutral + 5 * SPAN]), P)
    assert far == b"\xff\xff" * 6


def test_headerless_rate_comes_from_the_layout():
    ride = decode_binary(MOOG_BIG * 120, P, RideLayout(rate_hz=120.0))
    assert ride.rate_hz == 120.0 and ride.frames == 120 and ride.duration_s == 1.0


rides = st.builds(
    lambda u, rate, title: Ride(P.dof_min + u * (P.dof_max - P.dof_min), rate_hz=rate, title=title),
    arrays(np.float64, st.tuples(st.integers(1, 40), st.just(6)), elements=st.floats(0, 1)),
    st.sampled_from([60.0, 50.0, 120.0, 59.94]),
    st.text(st.characters(blacklist_categories=("Cs",)), max_size=30),
)


@settings(max_examples=200, deadline=None)
@given(ride=rides, layout=st.sampled_from(LAYOUTS))
def test_binary_round_trip_within_one_step(ride, layout):
    layout = RideLayout(**{**layout.to_dict(), "rate_hz": ride.rate_hz}) if layout.header == "none" else layout
    data = encode_binary(ride, P, layout)
    assert len(data) == 12 * ride.frames + (26 + len(ride.title.encode()) if layout.header == "nvmp" else 0)
    back = decode_binary(data, P, layout, title="stem")
    assert back.frames == ride.frames and back.rate_hz == ride.rate_hz
    assert back.title == (ride.title or "stem" if layout.header == "nvmp" else "stem")
    error = np.abs(back.dofs - ride.dofs)
    assert np.all(error <= STEP) and np.all(error <= STEP / 2 * (1 + 1e-9))
    again = Ride(back.dofs, rate_hz=back.rate_hz, title=ride.title)
    assert encode_binary(again, P, layout) == data  # decoded frames encode to the same counts


@settings(max_examples=200, deadline=None)
@given(words=st.lists(st.integers(0, 65535), min_size=6, max_size=60).map(lambda w: w[: len(w) // 6 * 6]),
       layout=st.sampled_from([lay for lay in LAYOUTS if lay.header == "none"]))  # fmt: skip
def test_any_counts_decode_and_encode_back_to_the_same_bytes(words, layout):
    data = np.array(words, dtype=">u2" if layout.byte_order == "big" else "<u2").tobytes()
    ride = decode_binary(data, P, layout)
    assert np.all(np.isfinite(ride.dofs)) and encode_binary(ride, P, layout) == data


# ---- CSV ---------------------------------------------------------------------------------------------
def test_csv_layout_and_bit_exact_round_trip():
    dofs = np.array([[0.1, -0.2, 1e-300, 0.2286, -0.241, 1 / 3], [-0.0, 5e-324, -1.5, 0.4066, 0.259, -0.259]])
    text = encode_csv(Ride(dofs, rate_hz=60.0, title="Smooth"))
    assert text.splitlines() == [
        "# title: Smooth",
        "# rate_hz: 60.0",
        "time,roll,pitch,yaw,heave,surge,sway",
        "0.0,0.1,-0.2,1e-300,0.2286,-0.241,0.3333333333333333",
        "0.016666666666666666,-0.0,5e-324,-1.5,0.4066,0.259,-0.259",
    ]
    back = decode_csv(text)
    assert back.dofs.tobytes() == dofs.tobytes() and back.rate_hz == 60.0 and back.title == "Smooth"


@settings(max_examples=150, deadline=None)
@given(
    dofs=arrays(np.float64, st.tuples(st.integers(1, 20), st.just(6)), elements=st.floats(-1e6, 1e6)),
    rate=st.floats(1, 1000),
    title=st.text(st.characters(blacklist_categories=("Cs",)), max_size=30),
)  # fmt: skip
def test_csv_round_trip_is_bit_exact(dofs, rate, title):
    back = decode_csv(encode_csv(Ride(dofs, rate_hz=rate, title=title)))
    assert back.dofs.tobytes() == dofs.tobytes() and back.rate_hz == rate and back.title == title


def test_csv_rate_from_time_columns_any_order_extra_columns():
    rows = "".join(f"{k * 0.008:.3f}\t1\t0.1\t0.2\t0.3\t0.25\t0.01\t-0.02\tnote{k}\n" for k in range(11))
    text = "Time\tflag\troll\tpitch\tyaw\theave\tsurge\tsway\tcomment\n" + rows
    ride = decode_csv(text, rate_hz=60)
    assert ride.rate_hz == pytest.approx(125.0, rel=1e-12) and ride.frames == 11  # the time column wins
    assert ride.dofs[0].tolist() == [0.1, 0.2, 0.3, 0.25, 0.01, -0.02]
    shuffled = "sway;heave;roll;yaw;pitch;surge\n6;4;1;3;2;5\n"
    assert decode_csv(shuffled).dofs.tolist() == [[1, 2, 3, 4, 5, 6]]
    assert decode_csv(shuffled).rate_hz == 60.0 and decode_csv(shuffled, rate_hz=30).rate_hz == 30.0
    assert decode_csv("# rate_hz: 25\n" + shuffled, rate_hz=30).rate_hz == 25.0  # the file's comment wins


def test_csv_as_the_recorder_writes_it():
    rows = "".join(f"{k / 60:.6f},0.0,0.0,0.0,0.2286,0.0,0.0\n" for k in range(300))
    ride = decode_csv("# title: nvmp-20250101-tab3\n# rate_hz: 60\ntime,roll,pitch,yaw,heave,surge,sway\n" + rows)
    assert ride.rate_hz == 60.0 and ride.title == "nvmp-20250101-tab3" and ride.duration_s == 5.0
    assert decode_csv("time,roll,pitch,yaw,heave,surge,sway\n" + rows).rate_hz == pytest.approx(60, rel=1e-6)


def test_csv_title_that_needs_quoting():
    for title in ("line one\nline two", " padded ", '"quoted"', "tab\there"):
        text = encode_csv(Ride(FRAME, title=title))
        assert text.count("\n") == 4 and decode_csv(text).title == title


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty"),
        ("# only a comment\n\n", "no header row (expected a row naming the columns time,roll,"),
        ("# title: x\n1,2,3,4,5,6\n", "line 2: the header row has no 'roll' column"),
        ("roll,pitch,yaw,heave,sway\n1,2,3,4,5\n", "line 1: the header row has no 'surge' column"),
        ("roll,pitch,yaw,heave,surge,sway,roll\n1,2,3,4,5,6,7\n", "line 1: column 'roll' appears 2 times"),
        ("roll,pitch,yaw,heave,surge,sway\n", "no frames after the header row (line 1)"),
        ("roll,pitch,yaw,heave,surge,sway\n1,2,3,4,5,6\n\n1,2,3,4,5\n", "line 4: expected 6 fields as in the header"
         " row (line 1), got 5"),
        ("roll,pitch,yaw,heave,surge,sway\n1,2,3,4,5,6\n1,2,x3,4,5,6\n", "line 3, column 3 (yaw): not a number: 'x3'"),
        ("roll,pitch,yaw,heave,surge,sway\n1,2,3,4,5,6\n1,2,3,4,5,\n", "line 3, column 6 (sway): not a number: ''"),
        ("a,roll,pitch,yaw,heave,surge,sway\n\n0,1,2,3,4,5,6\n0,1,2,3,nan,5,6\n", "line 4, column 5 (heave): 'nan' "
         "(NaN or infinity)"),
        ("roll,pitch,yaw,heave,surge,sway\n1,2,3,4,5,-inf\n", "line 2, column 6 (sway): '-inf' (NaN or infinity)"),
        ("roll,pitch,yaw,heave,surge,sway\n1e999,2,3,4,5,6\n", "line 2, column 1 (roll): '1e999' (NaN or infinity)"),
        ("# rate_hz: fast\nroll,pitch,yaw,heave,surge,sway\n1,2,3,4,5,6\n", "line 1: rate_hz 'fast' is not a number"),
        ("time,roll,pitch,yaw,heave,surge,sway\n0,0,0,0,0,0,0\n0.1,0,0,0,0,0,0\n0.3,0,0,0,0,0,0\n",
         "line 3, column 1 (time): step 0.1 s differs from the mean step 0.15 s by more than 1 %"),
        ("time,roll,pitch,yaw,heave,surge,sway\n1,0,0,0,0,0,0\n1,0,0,0,0,0,0\n", "time does not increase"),
        ("time,roll,pitch,yaw,heave,surge,sway\n0,0,0,0,0,0,0\n1e-320,0,0,0,0,0,0\n", "cannot infer a frame rate"),
        ("# rate_hz: 50\ntime,roll,pitch,yaw,heave,surge,sway\n0,0,0,0,0,0,0\n0.01,0,0,0,0,0,0\n",
         "line 1: rate_hz 50 disagrees with the time column (100 Hz)"),
    ],
)  # fmt: skip
def test_bad_csv_names_line_and_column(text, message):
    with pytest.raises(RideError) as info:
        decode_csv(text, source="my.csv")
    assert one_line(info.value).startswith("my.csv: ") and message in str(info.value), str(info.value)


def test_csv_not_utf8_names_line_and_column(tmp_path):
    data = b"roll,pitch,yaw,heave,surge,sway\n1,2,3,4,5,6\n1,2,\xff3,4,5,6\n"
    with pytest.raises(RideError, match=r"^up\.csv: line 3, column 5: not UTF-8 text \(byte 0xff at offset 48\)$"):
        decode_upload("up.csv", data, P)
    path = tmp_path / "bad.csv"
    path.write_bytes(data)
    with pytest.raises(RideError, match=r"bad\.csv: line 3, column 5: not UTF-8"):
        read_ride(path, P)
    # A UTF-8 byte-order mark (spreadsheets write one) is fine.
    assert decode_upload("bom.csv", b"\xef\xbb\xbf" + data[:44], P).frames == 1


# ---- files and uploads -------------------------------------------------------------------------------
def test_detect_format():
    assert detect_format("a/b.csv") == "csv" and detect_format("B.CSV") == "csv" and detect_format("n.TXT") == "csv"
    for name in ("x.ride", "x.bin", "x.moog", "x.DAT", "x.csv.bin"):
        assert detect_format(name) == "binary"
    for name in ("x", "csv", "x.ride.json", "x.png"):
        assert detect_format(name) is None


def test_files_both_formats(tmp_path):
    ride = Ride(np.vstack([FRAME, P.neutral[None, :]]), title="")
    for name, layout in (("a.ride", None), ("b.bin", RideLayout(header="nvmp")), ("c.csv", None)):
        path = tmp_path / name
        write_ride(path, ride, P, layout)
        back = read_ride(path, P, layout)
        assert back.title == path.stem and back.frames == 2
        tol = 0 if name.endswith(".csv") else STEP / 2 * (1 + 1e-9)
        assert np.all(np.abs(back.dofs - ride.dofs) <= tol)
    assert (tmp_path / "a.ride").read_bytes()[:12] == MOOG_BIG
    titled = Ride(FRAME, title="Flight")
    write_ride(tmp_path / "d.dat", titled, P, RideLayout(header="nvmp"))
    assert read_ride(tmp_path / "d.dat", P, RideLayout(header="nvmp")).title == "Flight"
    write_ride(tmp_path / "e.txt", titled, P, fmt="csv")
    assert read_ride(tmp_path / "e.txt", P, fmt="csv").title == "Flight"
    with pytest.raises(RideError, match="unknown ride format 'xml'"):
        read_ride(tmp_path / "e.txt", P, fmt="xml")


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(RideError, match=r"missing\.ride: cannot read: No such file"):
        read_ride(tmp_path / "missing.ride", P)
    with pytest.raises(RideError, match="cannot read: Is a directory"):
        read_ride(tmp_path, P)
    (tmp_path / "empty.ride").write_bytes(b"")
    with pytest.raises(RideError, match=r"empty\.ride: empty \(0 bytes\)$"):
        read_ride(tmp_path / "empty.ride", P)
    (tmp_path / "empty.csv").write_bytes(b"")
    with pytest.raises(RideError, match=r"empty\.csv: empty"):
        read_ride(tmp_path / "empty.csv", P)
    bad = np.array([P.neutral, P.neutral * np.nan])
    with pytest.raises(RideError, match=r"out\.ride: frame 1 roll is nan"):
        write_ride(tmp_path / "out.ride", Ride(bad), P)
    assert not (tmp_path / "out.ride").exists()  # nothing written
    with pytest.raises(RideError, match="cannot write"):
        write_ride(tmp_path / "no" / "such" / "dir.ride", Ride(FRAME), P)


def test_huge_file_is_refused_before_reading(tmp_path, monkeypatch):
    path = tmp_path / "huge.ride"
    with open(path, "wb") as f:
        f.truncate(500 * 1024 * 1024)  # sparse: no disk use

    def no_open(*args, **kwargs):
        raise AssertionError("read_ride opened a file it should have refused")

    monkeypatch.setattr(ride_module, "open", no_open, raising=False)
    with pytest.raises(RideError) as info:
        read_ride(path, P)  # refused by its size alone: no_open proves nothing was read
    assert one_line(info.value) == f"{path}: 500.0 MB is over the 100.0 MB limit for ride files"
    with pytest.raises(RideError, match=r"huge\.csv: 500\.0 MB is over the 1\.0 MB limit"):
        read_ride(path.rename(tmp_path / "huge.csv"), P, max_bytes=2**20)
    assert MAX_RIDE_BYTES == 100 * 1024 * 1024


def test_uploads():
    ride = decode_upload("C:\\rides\\Daytona.ride", MOOG_BIG * 2, P)
    assert ride.title == "Daytona" and ride.frames == 2
    with pytest.raises(RideError, match=r"^big\.ride: 0\.0 MB is over the 0\.0 MB limit for ride files$"):
        decode_upload("big.ride", MOOG_BIG * 2, P, max_bytes=12)
    with pytest.raises(RideError, match=r"^x\.ride: 13 bytes is not a whole number"):
        decode_upload("x.ride", MOOG_BIG + b"\x00", P)
    csv = encode_csv(Ride(FRAME)).encode()
    assert decode_upload("rec.CSV", csv, P).title == "rec"
    assert decode_upload("rec.csv", csv, P, RideLayout(header="nvmp")).frames == 1  # binary layout unused


# ---- layout and ride objects -------------------------------------------------------------------------
def test_layout_from_and_to_dict():
    assert RideLayout().to_dict() == {"byte_order": "big", "channel_order": "moog", "header": "none", "rate_hz": 60.0}
    lay = RideLayout.from_dict({"byte_order": "little", "header": "nvmp", "rate_hz": 120, "span": [1, 2, 3, 4, 5, 6]})
    assert lay == RideLayout("little", "moog", "nvmp", 120.0, (1.0, 2.0, 3.0, 4.0, 5.0, 6.0))
    assert RideLayout.from_dict(lay.to_dict()) == lay and RideLayout.from_dict({}) == RideLayout()
    assert RideLayout.from_dict({"span": None}).span is None
    assert RideLayout(rate_hz=np.int64(50), span=np.full(6, 0.5)) == RideLayout(rate_hz=50.0, span=(0.5,) * 6)


@pytest.mark.parametrize(
    ("d", "message"),
    [
        ({"byteorder": "big"}, "layout: byteorder: unknown key (expected one of: byte_order, channel_order,"),
        ({"byte_order": "middle"}, "layout: byte_order: expected 'big' or 'little', got 'middle'"),
        ({"channel_order": 1}, "layout: channel_order: expected 'moog' or 'paper', got 1"),
        ({"header": "auto"}, "layout: header: expected 'none' or 'nvmp', got 'auto'"),
        ({"rate_hz": 0}, "layout: rate_hz: expected a number from 0.001 to 1e+06 Hz, got 0"),
        ({"rate_hz": True}, "layout: rate_hz: expected a number from 0.001 to 1e+06 Hz, got True"),
        ({"rate_hz": 1e-320}, "layout: rate_hz: expected a number from 0.001 to 1e+06 Hz, got 1e-320"),
        ({"span": [1, 2, 3]}, "layout: span: expected 6 numbers from 1e-09 to 500000"),
        ({"span": [1, 2, 3, 4, 5, -6]}, "layout: span: expected 6 numbers from 1e-09 to 500000"),
        ({"span": [1, 2, 3, 4, 5, 1e-320]}, "layout: span: expected 6 numbers from 1e-09 to 500000"),
        ({"span": [1, 2, 3, 4, 5, 1e300]}, "layout: span: expected 6 numbers from 1e-09 to 500000"),
        ({"span": "wide"}, "layout: span: expected 6 numbers from 1e-09 to 500000"),
        ([1], "layout: expected a table of layout options"),
    ],
)
def test_layout_errors_name_the_key(d, message):
    with pytest.raises(RideError) as info:
        RideLayout.from_dict(d)
    assert one_line(info.value).startswith(message)
    with pytest.raises(RideError, match=r"^platform\.toml \[ride\]: "):
        RideLayout.from_dict(d, source="platform.toml [ride]")


def test_layout_none_means_the_platforms_ride_table(tmp_path):
    table = {"byte_order": "little", "channel_order": "paper", "span": [1, 1, 1, 1, 1, 1]}
    plat = SimpleNamespace(name="mine", neutral=P.neutral, dof_min=P.dof_min, dof_max=P.dof_max, ride_layout=table)
    assert platform_layout(plat) == RideLayout.from_dict(table) and platform_layout(P) == RideLayout()
    assert platform_layout(plat, RideLayout()) == RideLayout()  # an explicit layout wins
    assert ride_span(plat).tolist() == [1.0] * 6
    data = encode_binary(Ride([P.neutral + 0.5]), plat)
    assert data == struct.pack("<6H", *[49151] * 6)  # 0.5 / 1 * 32767.5 + 32767.5 = 49151.25, little, paper
    write_ride(tmp_path / "p.ride", Ride([P.neutral + 0.5]), plat)
    assert (tmp_path / "p.ride").read_bytes() == data
    assert read_ride(tmp_path / "p.ride", plat).dofs[0] == pytest.approx(P.neutral + 0.5, abs=1 / 65535)
    plat.ride_layout = {"header": "auto"}
    with pytest.raises(RideError, match=r"^platform 'mine' \[ride\]: header: expected 'none' or 'nvmp'"):
        decode_binary(data, plat)


def test_layout_constructor_validates_too():
    with pytest.raises(RideError, match="byte_order"):
        RideLayout(byte_order="native")
    with pytest.raises(RideError, match="span"):
        RideLayout(span=(1.0,) * 6 + (2.0,))


def test_ride_object():
    dofs = np.zeros((90, 6))
    ride = Ride(dofs, rate_hz=60, title="t")
    assert ride.frames == 90 and ride.duration_s == 1.5 and ride.rate_hz == 60.0
    dofs[0, 0] = 1.0
    assert ride.dofs[0, 0] == 0.0 and not ride.dofs.flags.writeable  # a private, read-only copy
    with pytest.raises(ValueError):
        Ride(np.zeros((3, 5)))
    with pytest.raises(RideError, match="shape"):
        Ride(np.zeros((2, 3, 6)))
    with pytest.raises(RideError, match="rate_hz"):
        Ride(dofs, rate_hz=0)
    assert RideError("plain message").problem == "plain message" and str(RideError("a", "b")) == "a: b"


# ---- fuzzing: a Ride or a RideError, nothing else ---------------------------------------------------
def check_ride(ride):
    """A finite, sane ride: what every decoder must return (else RideError)."""
    assert isinstance(ride, Ride) and ride.frames > 0 and ride.dofs.shape == (ride.frames, 6)
    assert np.all(np.isfinite(ride.dofs)) and np.all(np.abs(ride.dofs) <= MAX_DOF_ABS)
    assert MIN_RATE_HZ <= ride.rate_hz <= MAX_RATE_HZ
    assert math.isfinite(ride.duration_s) and math.isfinite(1 / ride.rate_hz)


def header_like():
    """Bytes that start with the NVMP magic: garbage, or a header with plausible and implausible fields."""
    garbage = st.builds(lambda b: b"NVMPRIDE" + b, st.binary(max_size=80))
    header = st.builds(
        lambda version, flags, rate, title, frames, extra: (
            b"NVMPRIDE"
            + struct.pack(">HBBdIH", version, *flags, rate, len(frames) // 12 + extra, len(title))
            + title
            + frames
        ),
        st.sampled_from([1, 1, 1, 0, 2]),
        st.tuples(st.sampled_from([0, 0, 1, 1, 2]), st.sampled_from([0, 0, 1, 1, 3])),
        st.floats(0.1, 1000) | st.floats(),
        st.binary(max_size=8) | st.text(max_size=4).map(str.encode),
        st.binary(max_size=72) | st.binary(min_size=12, max_size=72).map(lambda b: b[: len(b) // 12 * 12]),
        st.sampled_from([0, 0, 0, 1]),
    )
    return garbage | header | header


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=200) | header_like(), layout=st.sampled_from(LAYOUTS))
def test_fuzz_decode_binary(data, layout):
    try:
        ride = decode_binary(data, P, layout)
    except RideError as exc:
        one_line(exc)
    else:
        check_ride(ride)


def csv_like():
    token = st.sampled_from(
        ["time", "roll", "pitch", "yaw", "heave", "surge", "sway", "x", "0", "1.5", "-2e-3", "nan", "inf", "",
         " ", "#", "# rate_hz: 60", "# title: t", "1e999", "0.016", "\x85", "\u2028", "\r", '"roll"', "1e308",
         "-1e308", "1e-320", "5e-324", "# rate_hz: 1e-320", "# rate_hz: 1e308", "1e7", "1e-7"]
    )  # fmt: skip
    row = st.lists(token, max_size=9).map(",".join)
    return st.lists(row | st.text(max_size=20), max_size=8).map("\n".join)


def csv_with_header():
    """A real header row (any column order, maybe an extra column) over rows of mostly numbers."""
    number = (
        st.floats(-1e3, 1e3).map(repr)
        | st.sampled_from(["0", "1.5", "-2e-3", "0.2286", "1e308", "1e-320", "5e-324", "1e-7"])
        | FINITE.map(repr)  # huge and subnormal too
    )
    cell = number | number | number | st.sampled_from(["nan", "x", "", "1e999", " 7 "])
    names = st.permutations(ride_module.CSV_COLUMNS) | st.permutations([*ride_module.CSV_COLUMNS[1:], "note"])

    def table(names):
        row = st.lists(cell, min_size=len(names), max_size=len(names))
        ragged = st.lists(cell, max_size=9)
        return st.lists(row | row | row | ragged, min_size=1, max_size=6).map(
            lambda rows: ",".join(names) + "\n" + "".join(",".join(r) + "\n" for r in rows)
        )

    comments = st.sampled_from(
        ["", "# rate_hz: 60\n", "# title: t\n# rate_hz: x\n", "\n# x\n", "# rate_hz: 1e-320\n", "# rate_hz: 1e300\n"]
    )
    return st.builds(str.__add__, comments, names.flatmap(table))


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=st.text(max_size=200) | csv_like() | csv_with_header(), rate=st.none() | st.sampled_from([1.0, 60.0]))
def test_fuzz_decode_csv(text, rate):
    try:
        ride = decode_csv(text, rate_hz=rate)
    except RideError as exc:
        one_line(exc)
    else:
        check_ride(ride)


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(["a.csv", "b.ride", "c", "d.CSV"]), data=st.binary(max_size=200))
def test_fuzz_decode_upload(name, data):
    try:
        ride = decode_upload(name, data, P)
    except RideError as exc:
        assert one_line(exc).startswith(name + ": ")
    else:
        check_ride(ride)


# ---- a whole 45-minute ride (codec speed: bench/bench_core.py) --------------------------------------
def test_45_minutes_round_trip_through_the_binary_format():
    frames = 45 * 60 * 60  # 162,000
    rng = np.random.default_rng(7)
    ride = Ride(P.dof_min + rng.random((frames, 6)) * (P.dof_max - P.dof_min))
    data = encode_binary(ride, P)
    assert len(data) == frames * 12
    back = decode_binary(data, P)
    assert back.frames == frames
    assert encode_binary(back, P) == data  # decode -> encode is exact on the 16-bit grid


# ---- sane rides only: overflow, subnormal rates, non-finite output (issue 11, items 1, 2, 9, 10) ----
HEAD = "time,roll,pitch,yaw,heave,surge,sway\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        # 2 frames 1e308 s apart: 1e-308 Hz, and the duration 2e308 s overflowed (OverflowError in analyze).
        (HEAD + "0,0,0,0,0.2286,0,0\n1e308,0,0,0,0.2286,0,0\n", "lines 2-3, column 1 (time): 2 frames from 0.0 "
         "to 1e+308 s are 1e-308 Hz, not a number from 0.001 to 1e+06 Hz"),
        (HEAD + "0,0,0,0,0.2286,0,0\n1e-7,0,0,0,0.2286,0,0\n", "are 1e+07 Hz, not a number from 0.001 to 1e+06 Hz"),
        ("# rate_hz: 1e-320\nroll,pitch,yaw,heave,surge,sway\n0,0,0,0.2286,0,0\n",
         "line 1: rate_hz '1e-320' is not a number from 0.001 to 1e+06 Hz"),
        ("roll,pitch,yaw,heave,surge,sway\n0,0,0,0.2286,0,0\n1e308,0,0,0.2286,0,0\n",
         "line 3, column 1 (roll): '1e308' is beyond +-1e+06 (not a DOF in rad or m)"),
    ],
)  # fmt: skip
def test_insane_csv_is_refused_naming_the_line(text, message):
    with pytest.raises(RideError) as info:
        decode_csv(text, source="r.csv")
    assert one_line(info.value).startswith("r.csv: ") and message in str(info.value), str(info.value)


def test_header_rate_and_ride_rate_must_be_sane():
    head = struct.pack(">8sHBBdIH", b"NVMPRIDE", 1, 0, 0, 1e-320, 1, 0)
    with pytest.raises(RideError, match=r"frame rate 1e-320 Hz is not a number from 0\.001 to 1e\+06 Hz"):
        decode_binary(head + MOOG_BIG, P, RideLayout(header="nvmp"))
    for rate in (1e-320, 1e-4, 2e6, math.inf):
        with pytest.raises(RideError, match="rate_hz must be a number from 0.001 to 1e"):
            Ride(FRAME, rate_hz=rate)
    assert Ride(FRAME, rate_hz=MIN_RATE_HZ).duration_s == 1000.0 and Ride(FRAME, rate_hz=MAX_RATE_HZ).frames == 1


def test_writers_refuse_what_nvmp_cannot_read_back(tmp_path):
    # Before: encode_csv wrote "inf" (and "nan") into the CSV, which decode_csv then refused.
    bad = np.vstack([FRAME, FRAME])
    bad[1, SURGE] = np.inf
    with pytest.raises(RideError, match=r"^<ride>: frame 1 surge is inf: NaN and infinity cannot be encoded"):
        encode_csv(Ride(bad))
    huge = np.vstack([FRAME, FRAME])
    huge[0, ROLL] = 1e300
    with pytest.raises(RideError, match=r"frame 0 roll is 1e\+300: beyond \+-1e\+06"):
        encode_csv(Ride(huge, title="h"))
    with pytest.raises(RideError, match=r"out\.csv: frame 1 surge is inf"):
        write_ride(tmp_path / "out.csv", Ride(bad), P)
    assert not (tmp_path / "out.csv").exists()


any_rides = st.tuples(
    arrays(np.float64, st.tuples(st.integers(1, 30), st.just(6)), elements=st.floats(-MAX_DOF_ABS, MAX_DOF_ABS))
    | arrays(np.float64, st.tuples(st.integers(1, 5), st.just(6))),  # anything, inf, NaN, 1e308 too
    st.floats(MIN_RATE_HZ, MAX_RATE_HZ) | st.floats(min_value=0, exclude_min=True),  # subnormal and huge too
    st.text(st.characters(blacklist_categories=("Cs",)), max_size=30),
)


@settings(max_examples=300, deadline=None)
@given(args=any_rides, layout=st.sampled_from([lay for lay in LAYOUTS if lay.header == "nvmp"]))
def test_every_ride_nvmp_writes_nvmp_reads_back(args, layout):
    """Whatever a writer accepts, the reader reads back (CSV bit-exact); what it cannot, RideError refuses."""
    dofs, rate, title = args
    try:
        ride = Ride(dofs, rate_hz=rate, title=title)
        text = encode_csv(ride)
    except RideError as exc:
        one_line(exc)
        sane = MIN_RATE_HZ <= rate <= MAX_RATE_HZ and np.all(np.abs(dofs) <= MAX_DOF_ABS)  # False for NaN
        assert not sane, f"a sane ride was refused: {exc}"
        return
    back = decode_csv(text)
    check_ride(back)
    assert back.dofs.tobytes() == ride.dofs.tobytes() and back.rate_hz == ride.rate_hz and back.title == ride.title
    again = decode_binary(encode_binary(ride, P, layout), P, layout)
    check_ride(again)
    assert again.frames == ride.frames and again.rate_hz == ride.rate_hz


def test_unknown_suffixes_are_refused_for_writing_and_sniffed_for_reading(tmp_path):
    ride = Ride(np.vstack([FRAME, FRAME]), title="t")
    # Before: "out.xyz" silently got the binary format.
    with pytest.raises(
        RideError, match=r"out\.xyz: unknown ride file suffix '\.xyz': use one of \.csv, \.txt \(CSV\); "
        r"\.ride, \.bin, \.moog, \.dat \(binary\), or say the format$",
    ):  # fmt: skip
        write_ride(tmp_path / "out.xyz", ride, P)
    with pytest.raises(RideError, match=r"unknown ride file suffix '\(none\)'"):
        write_ride(tmp_path / "noext", ride, P)
    assert not (tmp_path / "out.xyz").exists() and not (tmp_path / "noext").exists()
    write_ride(tmp_path / "out.xyz", ride, P, fmt="csv")
    assert read_ride(tmp_path / "out.xyz", P).dofs.tobytes() == ride.dofs.tobytes()  # text: read as CSV
    write_ride(tmp_path / "bin.xyz", ride, P, fmt="binary")
    assert read_ride(tmp_path / "bin.xyz", P).frames == 2  # not text (0xFFFF, 0x8000 ...): binary


def test_twelve_bytes_of_junk_text_are_not_a_ride(tmp_path):
    # Before: accepted as one binary frame (12 bytes = 6 counts) because anything not .csv was binary.
    junk = b"hello world\n"
    for name in ("junk.txt", "junk", "junk.TXT"):
        (tmp_path / name).write_bytes(junk)
        with pytest.raises(RideError, match=r"junk(\.txt|\.TXT)?: line 1: the header row has no 'roll' column"):
            read_ride(tmp_path / name, P)
        with pytest.raises(RideError, match=r"^junk(\.txt|\.TXT)?: line 1: the header row has no 'roll' column"):
            decode_upload(name, junk, P)
    # A binary ride's size must be whole frames, and the text sniff never misreads real counts.
    with pytest.raises(RideError, match="13 bytes is not a whole number of 12-byte frames"):
        decode_upload("x", junk + b"\xff", P)
    assert decode_upload("x", MOOG_BIG, P).frames == 1


def test_csv_parsed_in_blocks_gives_the_same_ride_and_lines(monkeypatch):
    dofs = np.random.default_rng(3).uniform(-0.1, 0.1, (10, 6))
    text = encode_csv(Ride(dofs, rate_hz=50.0, title="b"))
    monkeypatch.setattr(ride_module, "_CSV_BLOCK_ROWS", 3)
    back = decode_csv(text)
    assert back.dofs.tobytes() == dofs.tobytes() and back.rate_hz == 50.0
    lines = text.splitlines()
    lines[11] = lines[11].replace(lines[11].split(",")[4], "x", 1)  # frame 8, heave, in the third block
    with pytest.raises(RideError, match=r"^<ride>: line 12, column 5 \(heave\): not a number: 'x'$"):
        decode_csv("\n".join(lines))
    lines = text.splitlines()
    lines[8] = "0.11" + lines[8][lines[8].index(",") :]  # frame 5 at 0.11 s, not 0.1 s (second block)
    with pytest.raises(RideError, match=r"line 9, column 1 \(time\): step 0\.03"):
        decode_csv("\n".join(lines))
