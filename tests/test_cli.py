"""The `nvmp` command line, run in-process (main) and once as a real console script."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nvmp import Platform
from nvmp.cli import main
from nvmp.csv_rows import RowsError, parse_rows

P = Platform.default()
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
    P.save(path)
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
    np.testing.assert_allclose(values, P.leg_lengths([-0.175, 0.035, 0.148, 0.251, 0.035, -0.013]), atol=1e-6)
    assert lines[1].endswith(",") and "C long by 0.044318 m; D long by 0.044318 m" in lines[3]
    assert run(capsys, "ik", "--strict", str(path))[0] == 1


def test_ik_json_from_stdin(capsys, monkeypatch):
    code, out, _ = run(capsys, "ik", "-", "--json", stdin="0 0 0 0.2286 0 0\n", monkeypatch=monkeypatch)
    rows = json.loads(out)
    assert code == 0 and rows[0]["legal"] and rows[0]["lengths"] == pytest.approx([0.860223] * 6, abs=1e-6)


def test_fk_round_trip_and_errors(capsys, monkeypatch):
    poses = np.array([[-0.175, 0.035, 0.148, 0.251, 0.035, -0.013], [0.131, -0.105, -0.218, 0.260, -0.092, 0.006]])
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
    assert code == 2 and "<stdin>:1: expected 6 numbers, got 3" in err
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
    exe = Path(sys.executable).with_name("nvmp")
    assert exe.exists(), f"{exe} missing: install the package (pip install -e .)"
    done = subprocess.run([exe, "ik", "-"], input="0,0,0,0,0,0\n", capture_output=True, text=True, timeout=60)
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
        ("1,2,3,4,5,6\nx,2,3,4,5,6\n", "src:2: not a number"),
        ("1,2,3,4,5,6,7\n", "src:1: expected 6 numbers, got 7"),
        ("1,2,3,4,5,inf\n", "src:1: NaN or infinity"),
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
    ride = str(Path(__file__).resolve().parent.parent / "rides" / "smooth_vehicle.ride")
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
        [sys.executable, "-m", "nvmp.cli", "serve", *args], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2 and message in result.stderr
