"""The `nvmp` command line, run in-process (main) and once as a real console script."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import NVMP, RIDES, TABLE2
from hypothesis import given, settings
from hypothesis import strategies as st

from nvmp import default_platform, save_platform
from nvmp.cli.cli import main
from nvmp.formats.csv_rows import RowsError, parse_rows

P = default_platform()
TABLE2_CSV = "roll,pitch,yaw,heave,surge,sway\n-.175,.035,.148,.251,.035,-.013\n.131,-.105,-.218,.260,-.092,.006\n"


def run(capsys, *argv, stdin=None, monkeypatch=None):
    if stdin is not None:
        import io

        monkeypatch.setattr("sys.stdin", io.StringIO(stdin))
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_platform_json(capsys):
    code, out, _ = run(capsys, "platform", "--json")
    info = json.loads(out)
    assert code == 0 and info["name"] == "Moog 6DOF2000E"
    assert info["legs"]["min"] == 0.739 and len(info["joints"]["base"]) == 6
    assert info["poses"]["neutral"][3] == 0.2286
    assert info["limits"]["range"]["roll"] == pytest.approx([-0.36652, 0.36652], abs=1e-5)


def test_platform_text_and_user_file(capsys, tmp_path):
    path = tmp_path / "mine.toml"
    save_platform(P, path)
    code, out, _ = run(capsys, "platform", "--platform", str(path))
    assert code == 0 and "legs 0.7390 .. 1.0190 m" in out and "neutral leg lengths" in out


def test_bad_platform_file_exits_2_with_one_line(capsys, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("name = 3\n")
    code, out, err = run(capsys, "platform", "--platform", str(path))
    assert code == 2 and out == "" and err.count("\n") == 1 and "bad.toml: name: expected a string" in err


def test_ik_table_flags_out_of_range_legs(capsys, tmp_path):
    path = tmp_path / "poses.csv"
    path.write_text(TABLE2_CSV + "0,0,0,0.2286,0.25,0\n")
    code, out, _ = run(capsys, "ik", str(path))
    lines = out.strip().splitlines()
    assert code == 0 and lines[0] == "row,A,B,C,D,E,F,out of range"
    values = [float(v) for v in lines[1].split(",")[1:7]]
    np.testing.assert_allclose(values, P.leg_lengths(TABLE2[0]), atol=1e-6)
    assert lines[1].endswith(",") and "C long by 0.044318 m; D long by 0.044318 m" in lines[3]
    assert run(capsys, "ik", "--strict", str(path))[0] == 1


def test_ik_json_from_stdin(capsys, monkeypatch):
    code, out, _ = run(capsys, "ik", "-", "--json", stdin="0 0 0 0.2286 0 0\n", monkeypatch=monkeypatch)
    rows = json.loads(out)
    assert code == 0 and rows[0]["legal"] and rows[0]["lengths"] == pytest.approx([0.860223] * 6, abs=1e-6)


def test_fk_round_trip_and_errors(capsys, monkeypatch):
    poses = TABLE2[:2]
    lengths = P.leg_lengths(poses)
    text = "\n".join(",".join(repr(float(v)) for v in row) for row in lengths) + "\n0.3,2,0.3,2,0.3,2\n"
    code, out, err = run(capsys, "fk", "--json", stdin=text, monkeypatch=monkeypatch)
    rows = json.loads(out)
    assert code == 1
    np.testing.assert_allclose([rows[0]["dofs"], rows[1]["dofs"]], poses, atol=1e-9)
    assert rows[1]["iterations"] <= 6 and "error" in rows[2]
    assert "row 3: forward kinematics failed" in err


def test_bad_input_exits_2(capsys, monkeypatch, tmp_path):
    code, _, err = run(capsys, "ik", str(tmp_path / "nope.csv"))
    assert code == 2 and "cannot read" in err
    code, _, err = run(capsys, "ik", stdin="1,2,3\n", monkeypatch=monkeypatch)
    assert code == 2 and "<stdin>: line 1: expected 6 numbers, got 3" in err
    code, _, err = run(capsys, "fk", stdin="1,2,3,4,5,nan\n", monkeypatch=monkeypatch)
    assert code == 2 and "NaN or infinity" in err


def test_help_explains_units_and_conventions(capsys):
    for argv in (["--help"], ["ik", "--help"], ["fk", "--help"], ["platform", "--help"]):
        with pytest.raises(SystemExit) as done:
            main(argv)
        assert done.value.code == 0
        out = capsys.readouterr().out
        assert "roll, pitch, yaw (rad), heave, surge, sway (m)" in out and "+pitch lowers the" in out


def test_console_script_installed():
    # The console script sits next to the interpreter running the tests (the venv's bin/).
    assert NVMP.exists(), f"{NVMP} missing: install the package (pip install -e .)"
    done = subprocess.run([NVMP, "ik", "-"], input="0,0,0,0,0,0\n", capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "0.739000" in done.stdout


# ---- the row parser (outside input) ---------------------------------------------------------
def test_parse_rows_accepts_separators_comments_and_header():
    text = "# poses\nroll;pitch;yaw;heave;surge;sway\n\n1;2;3;4;5;6\n1\t2 3,4 ,5 6\n"
    np.testing.assert_array_equal(parse_rows(text, 6), [[1, 2, 3, 4, 5, 6]] * 2)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "no rows"),
        ("a,b,c,d,e,f\n", "no rows"),
        ("1,2,3,4,5,6\nx,2,3,4,5,6\n", "^src: line 2, column 1: not a number: 'x'$"),
        ("1,2,3,4,5,6,7\n", "^src: line 1: expected 6 numbers, got 7$"),
        ("1,2,3,4,5,inf\n", "^src: line 1, column 6: 'inf' is NaN or infinity$"),
        # Before: a first row with a typo was taken for a header and skipped ("no rows"), naming no line.
        ("0,0,abc,0.2286,0,0\n", "^src: line 1, column 3: not a number: 'abc'$"),
        ("# c\n\n1 2 3 4 5 6\n1 2 3 4 5 6x\n", "^src: line 4, column 6: not a number: '6x'$"),
    ],
)
def test_parse_rows_errors_name_the_line(text, message):
    with pytest.raises(RowsError, match=message):
        parse_rows(text, 6, "src")


@settings(max_examples=300)
@given(st.text(max_size=300))
def test_parse_rows_fuzz(text):
    try:
        rows = parse_rows(text, 6, "fuzz")
    except RowsError as exc:
        assert str(exc).startswith("fuzz")
    else:
        assert rows.ndim == 2 and rows.shape[1] == 6 and np.isfinite(rows).all()


@given(st.lists(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=6, max_size=6), min_size=1))
def test_parse_rows_round_trip(rows):
    text = "\n".join(",".join(repr(v) for v in row) for row in rows)
    np.testing.assert_array_equal(parse_rows(text, 6), np.array(rows))


def test_platform_json_has_the_dynamics(capsys):
    code, out, _ = run(capsys, "platform", "--json")
    info = json.loads(out)
    assert code == 0 and info["dynamics"]["combined"]["mass"] == 550.0
    assert info["dynamics"]["leg_force"] == [-10000.0, 10000.0] and info["dynamics"]["rider_head"] == [0.0, 0.0, 1.1]
    assert info["neutral_leg_forces"] == pytest.approx([1436.489] * 6, abs=1e-3)


def test_analyze_a_sample_ride_with_its_dynamics(capsys):
    ride = str(RIDES / "smooth_vehicle.ride")
    code, out, _ = run(capsys, "analyze", ride, "--json", "--dynamics-on", "input", "--method", "exact")
    (d,) = json.loads(out)
    assert code == 0 and d["dynamics_pose"] == "input" and d["methods"] == ["exact"]
    assert all(isinstance(d["leg_force_max"][k], float) for k in "ABCDEF")
    # A slow, smooth vehicle as commanded: the rider feels within a few percent of 1 g.
    assert 0.9 < d["head_specific_force_min_g"] < 1 < d["head_specific_force_max_g"] < 1.1
    assert d["force_limit_frames"] == 0 and d["force_limit_first_frame"] is None


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--moog-output", "991"], "expected HOST:PORT"),
        (["--moog-output", "base:99999"], "not a port number"),
        (["--moog-port", "x"], "not a port number"),
    ],
)
def test_serve_network_options_are_checked(args, message):
    result = subprocess.run(
        [sys.executable, "-m", "nvmp.cli.cli", "serve", *args], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2 and message in result.stderr


# ---- issue 11: pipes, ports, closed stdout, unknown suffixes ---------------------------------


def legal_poses(seed: int, n: int = 25) -> np.ndarray:
    rng = np.random.default_rng(seed)
    poses = P.neutral + rng.uniform(-1, 1, (n, 6)) * np.array([0.08, 0.08, 0.1, 0.04, 0.06, 0.06])
    assert all(P.is_legal(p) for p in poses)
    return poses


def test_ik_output_pipes_into_fk_and_back():
    """`nvmp ik poses.csv | nvmp fk -` gives the poses back (before: 'expected 6 numbers, got 7')."""
    poses = legal_poses(11)
    text = "roll,pitch,yaw,heave,surge,sway\n" + "".join(",".join(repr(float(v)) for v in p) + "\n" for p in poses)
    ik = subprocess.Popen([NVMP, "ik", "-"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    fk = subprocess.Popen([NVMP, "fk", "-"], stdin=ik.stdout, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ik.stdout.close()  # fk holds the read end
    ik.stdin.write(text)
    ik.stdin.close()
    out, err = fk.communicate(timeout=120)
    assert ik.wait(timeout=60) == 0 and fk.returncode == 0, err
    lines = out.splitlines()
    assert lines[0] == "row,roll,pitch,yaw,heave,surge,sway,iterations,note"
    back = np.array([[float(v) for v in line.split(",")[1:7]] for line in lines[1:]])
    assert back.shape == poses.shape
    np.testing.assert_allclose(back, poses, rtol=0, atol=1e-6)
    assert np.max(np.abs(back - poses)) < 5e-9  # nine decimals of leg length: a few nanometres / nanoradians
    # ... and fk's output feeds ik: the same leg lengths again.
    ik2 = subprocess.run([NVMP, "ik", "-"], input=out, capture_output=True, text=True, timeout=120)
    assert ik2.returncode == 0, ik2.stderr
    lengths = np.array([[float(v) for v in line.split(",")[1:7]] for line in ik2.stdout.splitlines()[1:]])
    np.testing.assert_allclose(lengths, P.leg_lengths(poses), rtol=0, atol=1e-8)


def test_ik_csv_quotes_leg_letters_that_need_it(capsys, monkeypatch, tmp_path):
    import csv
    import io

    from nvmp.platforms import __file__ as platforms_init

    toml = (Path(platforms_init).parent / "moog_6dof2000e.toml").read_text()
    assert 'letters = ["A", "B",' in toml
    path = tmp_path / "odd.toml"
    path.write_text(toml.replace('letters = ["A", "B",', 'letters = ["A,1", "B \\"2\\"",'))
    code, out, err = run(capsys, "ik", "--platform", str(path), stdin="0 0 0 0.2286 0 0\n", monkeypatch=monkeypatch)
    assert code == 0, err
    header, row = list(csv.reader(io.StringIO(out)))  # before: 'row,A,1,B "2",C,...': 10 fields over 8
    assert header[:3] == ["row", "A,1", 'B "2"'] and len(header) == len(row) == 8
    # ... and fk still finds its columns by those names.
    code, out2, err = run(capsys, "fk", "--platform", str(path), stdin=out, monkeypatch=monkeypatch)
    assert code == 0, err
    assert [float(v) for v in out2.splitlines()[1].split(",")[1:7]] == pytest.approx(P.neutral, abs=1e-8)


@pytest.mark.parametrize(
    "args",
    [["--port", "99999"], ["--port", "0"], ["--port", "x"], ["--moog-port", "0"], ["--moog-port", "65536"],
     ["--net-port", "70000"], ["--net-port", "-1"], ["--moog-output", "base:0"], ["--moog-output", "base:99999"]],
)  # fmt: skip
def test_every_port_option_is_1_to_65535(capsys, args):
    # Before: --port 99999 reached the server and ended in an OverflowError traceback.
    with pytest.raises(SystemExit) as done:
        main(["serve", *args])
    err = capsys.readouterr().err
    assert done.value.code == 2 and err.strip().splitlines()[-1].endswith(
        f"not a port number (1..65535): {args[1].rpartition(':')[2]!r}"
    )


def test_a_closed_stdout_ends_quietly_with_141():
    # Before: "BrokenPipeError: [Errno 32] Broken pipe" traceback, status 1.
    for argv in (["analyze", str(RIDES / "daytona.ride"), "--json"], ["platform", "--json"], ["ik", "-"]):
        proc = subprocess.Popen(
            [NVMP, *argv], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )  # fmt: skip
        proc.stdout.close()  # the reader is gone before the command writes anything
        _, err = proc.communicate(b"0 0 0 0.2286 0 0\n" * 20000, timeout=120)
        assert proc.returncode == 141 and err == b"", (argv, err)


def test_convert_refuses_unknown_suffixes_and_insane_input(capsys, tmp_path):
    out = tmp_path / "out.xyz"
    code, _, err = run(capsys, "convert", str(RIDES / "daytona.ride"), str(out))
    assert code == 2 and not out.exists()  # before: 216,000 bytes of binary
    assert err == (
        f"nvmp: {out}: unknown output suffix '.xyz': use one of .csv, .txt (CSV); .ride, .bin, .moog, .dat (binary), "
        "or --to csv|binary\n"
    )
    code, _, _ = run(capsys, "convert", str(RIDES / "daytona.ride"), str(out), "--to", "csv")
    assert code == 0 and out.read_text().startswith("# title: daytona\n# rate_hz: 60.0\ntime,roll,")
    # Before: a '# rate_hz: 1e-320' ride converted into a CSV of 'inf' times that nvmp could not read.
    tiny = tmp_path / "tiny.csv"
    tiny.write_text("# rate_hz: 1e-320\nroll,pitch,yaw,heave,surge,sway\n0,0,0,0.2286,0,0\n0,0,0,0.2286,0,0\n")
    code, _, err = run(capsys, "convert", str(tiny), str(tmp_path / "back.csv"))
    assert code == 2 and not (tmp_path / "back.csv").exists()
    assert err == f"nvmp: {tiny}: line 1: rate_hz '1e-320' is not a number from 0.001 to 1e+06 Hz\n"


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("t.csv", "time,roll,pitch,yaw,heave,surge,sway\n0,0,0,0,0.2286,0,0\n1e308,0,0,0,0.2286,0,0\n",
         "lines 2-3, column 1 (time): 2 frames from 0.0 to 1e+308 s are 1e-308 Hz"),
        ("r.csv", "# rate_hz: 1e-320\nroll,pitch,yaw,heave,surge,sway\n0,0,0,0.2286,0,0\n",
         "line 1: rate_hz '1e-320' is not a number"),
        ("junk.txt", "hello world\n", "line 1: the header row has no 'roll' column"),
    ],
)  # fmt: skip
def test_analyze_refuses_insane_rides_in_one_line(capsys, tmp_path, name, text, message):
    # Before: OverflowError traceback (t.csv, r.csv); junk.txt was analyzed as one binary frame.
    path = tmp_path / name
    path.write_text(text)
    code, out, err = run(capsys, "analyze", str(path))
    assert code == 2 and out == "" and err.startswith(f"nvmp: {path}: {message}") and err.count("\n") == 1


def rows_like():
    token = st.sampled_from(
        ["row", "A", "B", "C", "D", "E", "F", "a", "out of range", "0.86", "1", "-2e-3", "nan", "inf", "", " ", '"',
         '"A,1"', "x", "1e308", "#", ";", "\t"]
    )  # fmt: skip
    return st.lists(st.lists(token, max_size=10).map(",".join), max_size=6).map("\n".join)


@settings(max_examples=300, deadline=None)
@given(text=st.text(max_size=200) | rows_like())
def test_parse_rows_by_header_names_fuzz(text):
    try:
        rows = parse_rows(text, 6, "fuzz", names=("A", "B", "C", "D", "E", "F"))
    except RowsError as exc:
        assert str(exc).startswith("fuzz: ") and "\n" not in str(exc)
    else:
        assert rows.ndim == 2 and rows.shape[1] == 6 and np.isfinite(rows).all()
