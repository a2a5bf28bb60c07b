"""A real-time core and a web worker in this process, linked over ipc: tabs see their platforms
move, GUI actions reach the sessions in the core, the worker keeps its tabs' history and
recordings, and a hostile or dead peer costs itself alone."""

from __future__ import annotations

import pickle
import time

import numpy as np
import pytest
import zmq
from conftest import RawTab, free_port, wait_for

from nvmp.core.dofs import ROLL
from nvmp.formats.ride import read_ride
from nvmp.io import rt_core
from nvmp.io.core_link import LinkError, WorkerLink, endpoints
from nvmp.io.rt_core import RealtimeCore
from nvmp.sim.recorder import Recorder
from nvmp.sim.sources import MachineState
from nvmp.web.server import DEMO_RIDE
from nvmp.web.viser_adapter import handle_uuid
from nvmp.web.worker import ID_SPAN, WebWorker


@pytest.fixture(scope="module")
def link(tmp_path_factory):
    return f"ipc://{tmp_path_factory.mktemp('link')}/link"


@pytest.fixture(scope="module")
def core(platform, link):
    c = RealtimeCore(platform, link, ride=read_ride(DEMO_RIDE, platform), verbose=False)
    yield c
    c.stop()


@pytest.fixture(scope="module")
def worker(core, link, tmp_path_factory):
    w = WebWorker(link, 3, port=free_port(), recordings=tmp_path_factory.mktemp("rec"), verbose=False)
    yield w
    w.stop()


def core_session(core, session_id):
    return next((s for s in core.simulation.sessions if s.id == session_id), None)


def open_tab(worker, decode=False):
    before = {v.session.id for v in worker.views}
    tab = RawTab(worker.port, decode=decode)
    wait_for(lambda: {v.session.id for v in worker.views} - before, what="the tab's session")
    (sid,) = {v.session.id for v in worker.views} - before
    return tab, next(v for v in worker.views if v.session.id == sid)


def test_a_tab_on_a_worker_moves_with_its_session_in_the_core(core, worker):
    tab, view = open_tab(worker)
    try:
        sid = view.session.id
        assert sid // ID_SPAN == 3  # the worker's index names its sessions
        s = wait_for(lambda: core_session(core, sid), what="the session in the core")
        wait_for(lambda: view.session.last is not None and tab.frames > 30, what="frames")
        # The platform rises from park to neutral: the core's pose and the worker's report agree.
        wait_for(lambda: abs(s.pose[3] - core.platform.neutral[3]) < 1e-6, timeout=30, what="the rise")
        wait_for(lambda: np.allclose(view.session.last.dofs, s.pose, atol=1e-9), what="the worker to catch up")
        assert view.session.history.count > 60  # the worker keeps the chart history itself
        view.session.set_machine_state("demo")  # moving: a frame every tick
        time.sleep(0.5)
        frames = tab.frames
        time.sleep(1.0)
        assert tab.frames - frames >= 50  # ~60 websocket frames a second
    finally:
        tab.close()
    wait_for(lambda: core_session(core, sid) is None, what="the session closed in the core")


def test_gui_actions_reach_the_core_and_their_answer_updates_the_panel(core, worker):
    tab, view = open_tab(worker)
    try:
        sid = view.session.id
        s = wait_for(lambda: core_session(core, sid), what="the session")
        tab.send({"type": "GuiUpdateMessage", "uuid": handle_uuid(view.panel.sliders[ROLL]), "updates": {"value": 0.1}})
        wait_for(lambda: s.target[ROLL] == pytest.approx(0.1), what="the roll target in the core")
        assert view.session.target[ROLL] == pytest.approx(0.1)  # the call's answer brought the view
        tab.send({"type": "GuiUpdateMessage", "uuid": handle_uuid(view.panel.coding), "updates": {"value": False}})
        wait_for(lambda: not s.settings.color_coding, what="colour coding off in the core")
        view.session.set_machine_state("ride file")
        assert s.machine_state is MachineState.RIDE and view.session.machine_state is MachineState.RIDE
        view.session.ride("play")
        wait_for(lambda: view.session.playback.time_s > 0.5, what="the ride to play (seen through the views)")
        with pytest.raises(ValueError, match="unknown machine state"):
            view.session.set_machine_state("warp")  # the core's ValueError arrives as itself
    finally:
        tab.close()


def test_notices_from_the_core_are_shown_once(core, worker):
    tab, view = open_tab(worker, decode=True)
    try:
        s = wait_for(lambda: core_session(core, view.session.id), what="the session")
        with s.lock:
            s.notices.append("a notice from the core")
        wait_for(lambda: any("a notice from the core" in n for n in tab.notifications), what="the notice")
        time.sleep(0.5)
        assert sum("a notice from the core" in n for n in tab.notifications) == 1
    finally:
        tab.close()


def test_a_recording_in_the_worker_has_every_frame_the_core_computed(core, worker, tmp_path):
    tab, view = open_tab(worker)
    try:
        session = view.session
        recorder = Recorder(tmp_path, session.id, rate_hz=60.0)
        ticks = core.stats.ticks
        session.start_recording(recorder)
        time.sleep(1.5)
        stopped = session.stop_recording()
        ticks = core.stats.ticks - ticks
        assert stopped is recorder and abs(recorder.frames - ticks) <= 3  # every tick's frame, bar the edges
        ride = read_ride(recorder.path, core.platform)
        assert len(ride.dofs) == recorder.frames and np.isfinite(ride.dofs).all()
    finally:
        tab.close()


def test_a_peer_cannot_send_code_or_reach_another_worker_s_sessions(core, worker, link):
    tab, view = open_tab(worker)
    try:
        sid = view.session.id
        wait_for(lambda: core_session(core, sid), what="the session")
        # A pickle that would run a command when loaded: refused by the allow-list, answered as an error.
        ctx = zmq.Context()
        raw = ctx.socket(zmq.DEALER)
        raw.connect(endpoints(link)[0])

        class Evil:
            def __reduce__(self):
                return (print, ("the core ran a peer's code",))

        raw.send_multipart([b"1", pickle.dumps((9, "core", "hello", (Evil(),)))])
        assert raw.poll(2000)
        _, answer = raw.recv_multipart()
        assert b"does not carry builtins.print" in answer
        raw.send_multipart([b"x"])  # a malformed message: no answer, no harm
        raw.close()
        ctx.term()
        # Another worker may not act on this worker's session.
        other = WorkerLink(link, 4)
        try:
            other.call("core", "hello")
            with pytest.raises(KeyError):
                other.call(sid, "park")
        finally:
            other.call("core", "bye")
            other.close()
        ticks = core.stats.ticks
        wait_for(lambda: core.stats.ticks > ticks + 30, what="the core to go on ticking")
        assert core_session(core, sid) is not None
    finally:
        tab.close()


def test_a_worker_that_goes_silent_loses_its_sessions_not_the_core(core, link, monkeypatch):
    monkeypatch.setattr(rt_core, "WORKER_TIMEOUT_S", 1.0)
    ghost = WorkerLink(link, 7)
    ghost.call("core", "hello")
    for n in range(1, 4):
        ghost.call("core", "open", 7 * ID_SPAN + n)
    assert sum(s.id // ID_SPAN == 7 for s in core.simulation.sessions) == 3
    ghost.close()  # dies without a word: no bye, no heartbeat
    wait_for(lambda: not any(s.id // ID_SPAN == 7 for s in core.simulation.sessions), what="the ghost's sessions")
    ticks = core.stats.ticks
    wait_for(lambda: core.stats.ticks > ticks + 30, what="the core to go on")


def test_a_call_to_a_core_that_is_not_there_fails_within_its_timeout(tmp_path):
    lonely = WorkerLink(f"ipc://{tmp_path}/nobody", 1)
    try:
        start = time.monotonic()
        with pytest.raises(LinkError, match="did not answer"):
            lonely.call("core", "hello", timeout=0.3)
        assert 0.25 < time.monotonic() - start < 1.5
    finally:
        lonely.close()


def test_a_slider_flood_reaches_the_core_as_one_batch_a_frame_and_the_latest_wins(core, worker, monkeypatch):
    flooder, fview = open_tab(worker)
    watcher, _ = open_tab(worker)
    try:
        s = wait_for(lambda: core_session(core, fview.session.id), what="the session")
        batches = []
        real = core._inputs
        monkeypatch.setattr(core, "_inputs", lambda w, b: (batches.append(len(b)), real(w, b))[1])
        slider = handle_uuid(fview.panel.sliders[ROLL])
        ticks, frames, start = core.stats.ticks, watcher.frames, time.monotonic()
        values = np.linspace(-0.3, 0.3, 3000)
        for v in values:
            flooder.send({"type": "GuiUpdateMessage", "uuid": slider, "updates": {"value": float(v)}})
        wait_for(lambda: s.target[ROLL] == pytest.approx(float(values[-1])), what="the last value in the core")
        elapsed = time.monotonic() - start
        ticks = core.stats.ticks - ticks
        assert len(batches) <= ticks + 2  # at most one post per frame, whatever the flood
        assert watcher.frames - frames >= 0.6 * 60 * elapsed  # the other tab kept its frames coming
    finally:
        flooder.close()
        watcher.close()


def test_an_action_after_a_slider_move_is_applied_after_it(core, worker):
    tab, view = open_tab(worker)
    try:
        s = wait_for(lambda: core_session(core, view.session.id), what="the session")
        wait_for(lambda: s.phase.name == "NORMAL", timeout=30, what="the rise")
        view.session.set_dof(ROLL, 0.2)  # waits for the next frame's post...
        view.session.park()  # ...but the park takes it along, first
        assert s.phase.name != "NORMAL" and view.session.target[ROLL] == pytest.approx(0.0)
        time.sleep(0.3)  # a post overtaken by the park would be dropped, not applied after it
        assert s.phase.name != "NORMAL" and s.target[ROLL] == pytest.approx(0.0)
    finally:
        tab.close()
