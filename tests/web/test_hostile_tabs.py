"""A hostile tab, in a real server: floods, lies about uploads, NaN. It costs that tab alone."""

from __future__ import annotations

import contextlib
import math
import os
import time
import uuid

import numpy as np
import pytest
from conftest import RawTab, new_view, record_calls, running_app, session_ids, wait_for
from websockets.exceptions import ConnectionClosed

from nvmp.core.dofs import ROLL
from nvmp.formats.ride import read_ride
from nvmp.web.server import DEMO_RIDE
from nvmp.web.viser_adapter import DELIVER_BURST, DELIVER_RATE, check_internals, handle_uuid


@pytest.fixture(scope="module")
def app(platform):
    with running_app(platform, ride=read_ride(DEMO_RIDE, platform)) as server:
        yield server


def connect(app, decode=True):
    before = session_ids(app)
    tab = RawTab(app.port, decode=decode)
    return tab, new_view(app, before, "the tab's session")


def rss_mb() -> float:
    with open(f"/proc/{os.getpid()}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_viser_internals_nvmp_relies_on_are_there():
    assert check_internals() == []


def test_a_slider_flood_is_coalesced_and_the_latest_value_wins(app, monkeypatch):
    tab, view = connect(app)
    try:
        calls = record_calls(monkeypatch, view.session, "set_dof")  # (dof, value) each
        slider = handle_uuid(view.panel.sliders[ROLL])
        values = np.linspace(-0.2, 0.2, 5000)
        start = time.monotonic()
        for v in values:
            tab.send({"type": "GuiUpdateMessage", "uuid": slider, "updates": {"value": float(v)}})
        last = float(values[-1])
        wait_for(lambda: calls and calls[-1][1] == pytest.approx(last), what="the last value to arrive")
        elapsed = time.monotonic() - start
        time.sleep(0.3)
        # Without the limits every one of the 5,000 reached the callback pool.
        assert len(calls) <= DELIVER_BURST + DELIVER_RATE * elapsed + 10
        assert view.session.target[ROLL] == pytest.approx(last)
    finally:
        tab.close()


def test_nan_and_junk_in_number_boxes_are_refused_with_a_notice(app):
    tab, view = connect(app)
    try:
        panel = view.panel
        for handle in (panel.sliders[ROLL], panel.ride_speed, panel.seek, panel.step_m):
            for bad in (math.nan, math.inf):
                tab.send({"type": "GuiUpdateMessage", "uuid": handle_uuid(handle), "updates": {"value": bad}})
        tab.send({"type": "GuiUpdateMessage", "uuid": handle_uuid(panel.transport), "updates": {"value": "Play"}})
        wait_for(lambda: sum("Value refused" in n for n in tab.notifications) >= 6, what="the notices")
        assert np.isfinite(view.session.target).all() and math.isfinite(view.session.settings.step_m)
        assert view.session.playback is not None and math.isfinite(view.session.playback.position)
        ticks = app.stats.ticks
        wait_for(lambda: app.stats.ticks > ticks + 30, what="the loop to go on")
        assert app.simulation.faults == 0
    finally:
        tab.close()


def test_colour_coding_and_step_boxes_change_the_session_s_settings(app):
    # Both once set an attribute on the Session that nothing read (the settings live in
    # session.settings): the checkbox and the step boxes did nothing.
    tab, view = connect(app)
    try:
        panel, settings = view.panel, view.session.settings
        assert settings.color_coding and settings.step_m == pytest.approx(0.05)
        tab.send({"type": "GuiUpdateMessage", "uuid": handle_uuid(panel.coding), "updates": {"value": False}})
        tab.send({"type": "GuiUpdateMessage", "uuid": handle_uuid(panel.step_m), "updates": {"value": 0.02}})
        tab.send({"type": "GuiUpdateMessage", "uuid": handle_uuid(panel.step_rad), "updates": {"value": 0.1}})
        wait_for(lambda: not settings.color_coding and settings.step_rad == pytest.approx(0.1), what="the settings")
        assert settings.step_m == pytest.approx(0.02)
        assert not view.session.__dict__.keys() & {"color_coding", "step_m", "step_rad"}
    finally:
        tab.close()


def start_upload(tab, view, size, parts, name="lie.csv"):
    transfer = str(uuid.uuid4())
    tab.send(
        {
            "type": "FileTransferStartUpload",
            "source_component_uuid": handle_uuid(view.panel.upload),
            "transfer_uuid": transfer,
            "filename": name,
            "mime_type": "text/csv",
            "part_count": parts,
            "size_bytes": size,
        }
    )
    return transfer


def send_part(tab, view, transfer, index, content):
    tab.send(
        {
            "type": "FileTransferPart",
            "source_component_uuid": handle_uuid(view.panel.upload),
            "transfer_uuid": transfer,
            "part_index": index,
            "content": content,
        }
    )


def test_an_upload_that_lies_about_its_size_is_dropped_as_its_bytes_arrive(app):
    tab, view = connect(app)
    states = view.client.gui._current_file_upload_states
    try:
        before = rss_mb()
        # The attack of issue 11.5: 1,200 bytes declared in 100,000 parts, then 400 parts of 1 MB.
        transfer = start_upload(tab, view, 1200, 100_000)
        wait_for(lambda: any("do not agree" in n for n in tab.notifications), what="the refusal")
        part = os.urandom(2**20)
        for i in range(400):
            send_part(tab, view, transfer, i, part)
        # A plausible start (2 MB in 4 parts) and then more bytes than declared.
        transfer = start_upload(tab, view, 2 * 2**20, 4)
        for i in range(40):
            send_part(tab, view, transfer, i % 4, part)
        wait_for(lambda: any("more data arrived" in n for n in tab.notifications), what="the second refusal")
        time.sleep(0.5)
        assert transfer not in states and not states
        assert rss_mb() - before < 60  # was +400 MB
    finally:
        tab.close()


def test_a_closed_tab_lets_go_of_its_ride_and_history_at_once(app, tmp_path):
    tab, view = connect(app)
    session = view.session
    rows = 200_000
    t = np.arange(rows) / 60
    text = "time,roll,pitch,yaw,heave,surge,sway\n" + "".join(
        f"{x:.5f},{0.1 * np.sin(x):.6f},0,0,0.2286,0,0\n" for x in t
    )
    data = text.encode()
    parts = [data[i : i + 512 * 1024] for i in range(0, len(data), 512 * 1024)]
    transfer = start_upload(tab, view, len(data), len(parts), name="big.csv")
    for i, p in enumerate(parts):
        send_part(tab, view, transfer, i, p)
    wait_for(lambda: session.playback is not None and session.playback.frames == rows, what="the ride to load")
    assert view.panel.upload.value is None  # viser's copy of the upload is not kept
    tab.close()
    wait_for(lambda: session.playback is None, what="the session to be freed")
    with session.lock:  # Session.close sets playback before history, both under its lock
        assert session.history.capacity <= 60


@pytest.mark.parametrize("size", ["1200", None, "abc", 1.5e6, [1]], ids=repr)
def test_an_upload_whose_size_is_not_a_number_holds_nothing(app, size):
    """viser coerces a message's fields or drops the connection; either way no part is kept."""
    tab, view = connect(app)
    states = view.client.gui._current_file_upload_states
    try:
        with contextlib.suppress(ConnectionClosed):  # viser closes a tab whose message it cannot read
            transfer = start_upload(tab, view, size, 100_000)
            for i in range(20):
                send_part(tab, view, transfer, i, os.urandom(2**19))
        time.sleep(0.5)
        assert not states
    finally:
        tab.close()
    other, _ = connect(app)  # the server goes on
    other.close()


def test_a_tab_has_one_upload_in_flight_however_many_it_starts(app):
    tab, view = connect(app)
    states = view.client.gui._current_file_upload_states
    try:
        before = rss_mb()
        part = os.urandom(2**19)
        transfers = [start_upload(tab, view, 32 * 2**20 - 1, 64, name=f"t{i}.csv") for i in range(30)]
        for transfer in transfers:  # 30 plausible 32 MB uploads, each all but complete
            for i in range(63):
                send_part(tab, view, transfer, i, part)
        wait_for(lambda: sum("another upload started" in n for n in tab.notifications) >= 29, what="the drops")
        time.sleep(0.5)
        assert list(states) == [transfers[-1]]  # the last one only, still arriving
        assert rss_mb() - before < 100  # 30 x 31.5 MB held before
    finally:
        tab.close()
