"""Every CSV NVMP writes goes through the csv module (issue 11, item 11): recordings, the chart window."""

import csv
import io

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nvmp import default_platform
from nvmp.formats.ride import read_ride
from nvmp.sim.recorder import Recorder
from nvmp.sim.telemetry import WIDTH, column_names
from nvmp.web.charts import window_csv

P = default_platform()


def test_window_csv_header_has_as_many_fields_as_every_row():
    t = np.array([0.0, 1 / 60, 2 / 60])
    rows = np.arange(3 * WIDTH, dtype=np.float32).reshape(3, WIDTH) / 7
    table = list(csv.reader(io.StringIO(window_csv(P, t, rows).decode())))
    header, body = table[0], table[1:]
    assert header == ["time (s)", *column_names(P)] and len(header) == 1 + WIDTH == 52
    # The hand-joined header of plot_panel.py splits at the commas inside the names: 67 fields.
    assert len(",".join(header).split(",")) == 67
    assert [len(r) for r in body] == [52, 52, 52]
    assert body[1][0] == "0.0166666667" and body[2][1] == f"{float(rows[2, 0]):.9g}" == "14.5714283"


def test_recording_title_cannot_inject_lines_and_reads_back(tmp_path):
    title = 'Lap 1, "fast"\n# rate_hz: 1\ntime,roll'
    recorder = Recorder(tmp_path, 3, title=title, rate_hz=60.0)
    for k in range(120):
        recorder.add(P.neutral + [0.001 * k, 0, 0, 0, 0, 0])
    path = recorder.stop()
    lines = path.read_text().splitlines()
    # Before: the title's newline wrote a second '# rate_hz: 1' comment and a 'time,roll' line.
    assert lines[0] == '# title: "Lap 1, \\"fast\\"\\n# rate_hz: 1\\ntime,roll"'
    assert lines[1] == "# rate_hz: 60.0" and lines[2] == "time,roll,pitch,yaw,heave,surge,sway"
    assert len(lines) == 3 + 120 and all(len(r) == 7 for r in csv.reader(lines[2:]))
    ride = read_ride(path, P)
    assert ride.title == title and ride.rate_hz == 60.0 and ride.frames == 120
    assert ride.dofs[119, 0] == 0.001 * 119 and ride.dofs[5, 3] == P.neutral[3]  # repr floats: exact


@settings(max_examples=60, deadline=None)
@given(title=st.text(st.characters(blacklist_categories=("Cs",)), max_size=40), rate=st.sampled_from([30.0, 60.0]))
def test_any_recording_reads_back(tmp_path_factory, title, rate):
    recorder = Recorder(tmp_path_factory.mktemp("rec"), 1, title=title, rate_hz=rate)
    for _ in range(3):
        recorder.add(P.neutral)
    ride = read_ride(recorder.stop(), P)
    assert ride.frames == 3 and ride.rate_hz == rate
    assert ride.title == (title or recorder.path.stem)
