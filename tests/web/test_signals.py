"""Every signal that ends `nvmp serve` takes the Ctrl+C path: recordings complete, base parked."""

from __future__ import annotations

import csv
import re
import signal
import subprocess
import time

import pytest
from conftest import RawTab, wait_for
from moog_test_peer import IDLE, NEW_POSITION, PARK, FakeBase


@pytest.fixture
def serve(nvmp_serve, tmp_path):
    """`serve(*extra)`: `nvmp serve --demo` recording into tmp_path; (process, port)."""
    # The default joystick support is on: SDL used to swallow SIGTERM.
    return lambda *extra: nvmp_serve("--demo", "--recordings", str(tmp_path), *extra)


def stop(proc: subprocess.Popen, signum: int) -> tuple[float, str]:
    start = time.monotonic()
    proc.send_signal(signum)
    try:
        _, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        raise AssertionError(f"still running 30 s after {signal.Signals(signum).name}: {err[-2000:]}") from None
    return time.monotonic() - start, err


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT], ids=lambda s: s.name)
def test_a_signal_completes_every_recording_and_exits_quickly(serve, tmp_path, signum):
    proc, port = serve()
    tab = RawTab(port, decode=True)
    try:
        tab.set("Start recording", True)
        wait_for(lambda: list(tmp_path.glob("nvmp-*.csv")), what="the recording file")
        time.sleep(2.0)  # 120 frames, some of them not yet written out (flushed every 0.5 s)
        seconds, err = stop(proc, signum)
    finally:
        tab.close()
    assert proc.returncode == 0, err[-2000:]
    assert seconds < 10
    (path,) = tmp_path.glob("nvmp-*.csv")
    frames = int(re.search(r"recording completed: .*\((\d+) frames\)", err).group(1))
    lines = path.read_text().splitlines()
    rows = list(csv.reader(line for line in lines if not line.startswith("#")))[1:]
    assert frames >= 100 and len(rows) == frames  # every frame recorded is in the file
    assert all(len(r) == 7 for r in rows)


TOKEN = "t0ken-for-tests"


def serve_to_a_base(serve) -> tuple[subprocess.Popen, RawTab, FakeBase]:
    """A server whose output goes to a fake base, and one tab (not yet armed)."""
    fake = FakeBase(engage_packets=5, park_packets=3)
    host, udp = fake.address
    proc, port = serve("--moog-output", f"{host}:{udp}", "--operator-token", TOKEN)
    return proc, RawTab(port, decode=True), fake


def arm_and_stream(tab: RawTab, fake: FakeBase) -> None:
    tab.set("Operator token", TOKEN)
    time.sleep(0.3)
    tab.set("Arm: send this platform to the motion base", True)
    wait_for(lambda: sum(w == NEW_POSITION for w, _ in fake.received()) >= 30, what="the base to stream")


def test_sigterm_parks_a_streaming_real_base_before_exiting(serve):
    proc, tab, fake = serve_to_a_base(serve)
    try:
        arm_and_stream(tab, fake)
        sent = time.perf_counter()
        seconds, err = stop(proc, signal.SIGTERM)
        words = [w for w, _ in fake.received()]
        parks = [t for t, (w, _) in zip(fake.times, fake.received(), strict=False) if w == PARK and t >= sent]
    finally:
        tab.close()
        fake.close()
    assert proc.returncode == 0, err[-2000:]
    assert parks and parks[0] - sent < 1.0  # the first PARK left at once
    assert fake.state == IDLE and words[-1] == PARK  # parked, and nothing after the PARKs
    assert seconds < 10


def test_a_second_signal_while_shutting_down_still_parks_first_and_completes_the_recording(serve, tmp_path):
    proc, tab, fake = serve_to_a_base(serve)
    try:
        tab.set("Start recording", True)
        arm_and_stream(tab, fake)
        sent = time.perf_counter()
        proc.send_signal(signal.SIGTERM)
        time.sleep(0.02)
        seconds, err = stop(proc, signal.SIGHUP)  # impatient: a second one 20 ms later
        parks = [t for t, (w, _) in zip(fake.times, fake.received(), strict=False) if w == PARK and t >= sent]
    finally:
        tab.close()
        fake.close()
    assert proc.returncode == 0, err[-2000:]
    assert parks and parks[0] - sent < 0.5  # the first PARK before anything else
    (path,) = tmp_path.glob("nvmp-*.csv")
    frames = int(re.search(r"recording completed: .*\((\d+) frames\)", err).group(1))
    rows = [line for line in path.read_text().splitlines() if not line.startswith("#")][1:]
    assert frames > 30 and len(rows) == frames
    assert seconds < 10
