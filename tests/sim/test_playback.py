"""Ride playback clock, real-time recording, and a ride driving a session."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from nvmp import default_platform
from nvmp.core.dofs import ROLL, SURGE
from nvmp.sim.playback import Playback
from nvmp.sim.recorder import FLUSH_S, Recorder
from nvmp.sim.simulation import Simulation

P = default_platform()
DT = 1 / 60


def ramp(frames=601, rate=60.0):
    dofs = np.tile(P.neutral, (frames, 1))
    dofs[:, SURGE] = np.linspace(0.0, 0.1, frames)
    return Playback(dofs, rate_hz=rate, title="ramp")


def test_play_pause_stop_seek_and_end():
    p = ramp()
    assert p.duration_s == pytest.approx(10.0) and not p.playing
    p.advance(1.0)
    assert p.position == 0  # paused: the clock does not move
    p.play()
    p.advance(2.5)
    assert p.time_s == pytest.approx(2.5) and p.pose()[SURGE] == pytest.approx(0.025)
    p.pause()
    p.advance(1.0)
    assert p.time_s == pytest.approx(2.5)
    p.seek(7.25)
    assert p.pose()[SURGE] == pytest.approx(0.0725)  # between frames: interpolated
    p.play()
    p.advance(100)
    assert p.finished and p.pose()[SURGE] == pytest.approx(0.1)
    p.play()  # play after the end starts over
    assert p.position == 0 and p.playing
    p.stop()
    assert p.position == 0 and not p.playing


def test_speed_is_bounded_and_scales_the_clock():
    p = ramp()
    p.set_speed(10)
    assert p.speed == 4.0
    p.set_speed(0.1)
    assert p.speed == 0.25
    p.play()
    p.advance(4.0)
    assert p.time_s == pytest.approx(1.0)


@given(st.floats(0.01, 50.0))
def test_loop_wraps_and_stays_in_range(t):
    p = ramp(frames=61)
    p.loop = True
    p.play()
    for _ in range(10):
        p.advance(t)
        assert 0 <= p.position < p.frames - 1 + 1e-9 and p.playing


def test_bad_rides_are_refused():
    with pytest.raises(ValueError):
        Playback(np.zeros((0, 6)))
    with pytest.raises(ValueError):
        Playback(np.zeros((5, 5)))
    with pytest.raises(ValueError):
        Playback(np.zeros((5, 6)), rate_hz=0)


def test_ride_drives_the_session_through_the_limits():
    sim = Simulation(P)
    s = sim.add()
    for _ in range(200):
        sim.step()
    dofs = np.tile(P.neutral, (301, 1))
    dofs[150:, ROLL] = 0.3  # a step: the platform must follow within its velocity limit
    s.load_ride(Playback(dofs, title="step"), play=True)
    assert s.machine_state == "ride file"
    rolls = np.array([sim.step().reports[0].dofs[ROLL] for _ in range(400)])
    assert np.abs(np.diff(rolls)).max() <= P.velocity_max[ROLL] * DT + 1e-12
    assert rolls[-1] == pytest.approx(0.3)
    assert s.playback.finished


def test_recording_is_written_in_real_time_and_tabs_never_collide(tmp_path):
    sim = Simulation(P)
    a, b = sim.add(), sim.add()
    ra, rb = Recorder(tmp_path, a.id), Recorder(tmp_path, b.id)
    assert ra.path != rb.path
    again = Recorder(tmp_path, a.id)  # same tab, same second: still a new file
    assert again.path != ra.path
    again.stop()
    a.start_recording(ra)
    b.start_recording(rb)
    a.set_dof(SURGE, 0.1)
    for _ in range(90):
        sim.step()
    # Without stopping: rows older than FLUSH_S are already on disk (a crash loses < 1 s).
    ra.flush()  # what the loop does every FLUSH_S
    lines = ra.path.read_text().splitlines()
    assert lines[0].startswith("# title:") and lines[2] == "time,roll,pitch,yaw,heave,surge,sway"
    assert len(lines) - 3 == 90 and FLUSH_S <= 1.0
    done = a.stop_recording()
    assert done is ra and a.recorder is None
    rows = np.loadtxt(ra.path, delimiter=",", comments="#", skiprows=3)
    np.testing.assert_allclose(rows[-1, 1:], a.last.dofs, atol=0)
    np.testing.assert_allclose(rows[1, 0] - rows[0, 0], DT, atol=1e-6)
    b.stop_recording()


def test_a_failing_disk_stops_the_recording_not_the_loop(tmp_path):
    sim = Simulation(P)
    s = sim.add()
    recorder = Recorder(tmp_path, s.id)
    s.start_recording(recorder)
    recorder._file.close()  # the file goes away under us
    recorder._last_flush = -1e9  # and the next frame is due to be flushed
    sim.step()
    sim.step()
    assert s.recorder is None and "recording stopped" in s.notices[0]
