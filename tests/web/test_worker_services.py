"""The joystick and network folders of a tab on a web worker, their services in the real-time
core (both in this process, linked over ipc): a scripted joystick plugged into the core drives
the tab's platform; the tab follows the core's virtual Moog base, arms the output with the
operator's token, and STOP parks the (fake) motion base."""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import RawTab, free_port, wait_for
from moog_test_peer import ENGAGE, ENGAGED, NEW_POSITION, PARK, FakeBase, PeerHost

from nvmp.core.dofs import ROLL
from nvmp.formats.joystick_device import ScriptedBackend
from nvmp.io.network import THROTTLE_FIRST_S
from nvmp.io.rt_core import RealtimeCore
from nvmp.web.viser_adapter import handle_uuid
from nvmp.web.worker import WebWorker

JOYSTICKS = ScriptedBackend()


@pytest.fixture(scope="module")
def served(platform, tmp_path_factory):
    fake = FakeBase(engage_packets=5, park_packets=3)
    link = f"ipc://{tmp_path_factory.mktemp('link')}/link"
    core = RealtimeCore(
        platform, link, verbose=False, joystick=lambda: JOYSTICKS, joystick_mappings=tmp_path_factory.mktemp("maps"),
        moog_port=0, engage_delay=0.3, moog_output=fake.address, operator_token="op-secret",
    )  # fmt: skip
    core.network.moog_base.base.watchdog_s = 1.0  # the test's host polls between steps
    worker = WebWorker(link, 5, port=free_port(), verbose=False)
    yield core, worker, fake
    worker.stop()
    core.stop()
    fake.close()


def open_tab(core, worker):
    before = {v.session.id for v in worker.views}
    tab = RawTab(worker.port)
    view = wait_for(lambda: next((v for v in worker.views if v.session.id not in before), None), what="the view")
    session = wait_for(lambda: core.simulation.get(view.session.id), what="the session in the core")
    return tab, view, session


def choose(tab, handle, value):
    tab.send({"type": "GuiUpdateMessage", "uuid": handle_uuid(handle), "updates": {"value": value}})


def test_a_joystick_in_the_core_drives_a_tab_on_a_worker(served, platform):
    core, worker, _ = served
    tab, view, s = open_tab(core, worker)
    stick = JOYSTICKS.plug("Worker test stick", axes=2, buttons=4)
    try:
        label = f"Worker test stick (#{stick})"
        panel = view.panel.joystick
        wait_for(lambda: label in panel.device.options, what="the device in the worker's list")
        choose(tab, panel.device, label)
        wait_for(lambda: s.machine_state == "joystick" and s.stick.device is not None, what="the claim")
        wait_for(lambda: view.session.stick.device is not None, what="the worker's view of it")
        JOYSTICKS.set_axis(stick, 0, 1.0)  # full right: roll to the software maximum
        wait_for(lambda: s.pose[ROLL] == pytest.approx(platform.dof_max[ROLL]), 10, "the roll")
        wait_for(lambda: "+1.00" in panel.live.content, what="the live view of axis 0 (state through the link)")
        JOYSTICKS.unplug(stick)
        stick = None
        wait_for(lambda: any("was unplugged" in n for n in view.session.notices) or view.session.stick.lost, 10,
                 "the unplug to reach the worker")  # fmt: skip
        wait_for(lambda: np.allclose(s.pose, platform.neutral, atol=1e-12), 15, "the return to neutral")
    finally:
        if stick is not None:
            JOYSTICKS.unplug(stick)
        tab.close()


def test_network_folder_on_a_worker_follows_the_base_arms_and_stops_the_output(served):
    core, worker, fake = served
    tab, view, s = open_tab(core, worker)
    base = core.network.moog_base
    peer = PeerHost(base.endpoint.address)
    try:
        panel = view.panel.network
        choose(tab, panel.follow, f"Moog base (udp 127.0.0.1:{base.endpoint.address[1]})")
        wait_for(lambda: s.machine_state == "network" and s.network is base, 10, "following the base")
        wait_for(lambda: peer.exchange(ENGAGE)["state"] == ENGAGED, 15, "the base to engage")
        for _ in range(30):
            peer.exchange(NEW_POSITION, (0.1, 0.0, -0.2286, 0.0, 0.0, 0.0))
            time.sleep(1 / 60)
        wait_for(lambda: s.pose[0] == pytest.approx(0.1, abs=1e-3), 10, "the streamed roll")
        wait_for(lambda: "ENGAGED" in panel.info.content, 10, "the base's status in the worker's folder")
        peer.exchange(PARK)
        # Arming: a wrong token is refused by the core, the right one arms this tab's platform.
        choose(tab, panel.token, "guess")
        wait_for(lambda: panel.token.value == "guess", what="the token")
        assert worker.output.arm(view.session, "guess")  # the core's refusal comes back as text
        time.sleep(THROTTLE_FIRST_S + 0.1)
        assert worker.output.arm(view.session, "op-secret") is None
        wait_for(lambda: core.network.output.status()["phase"] == "streaming", 15, "the output to stream")
        wait_for(lambda: worker.output.status()["phase"] == "streaming", 5, "the worker to see it")
        start = time.perf_counter()
        worker.output.stop()  # STOP, on the link's own socket
        took = time.perf_counter() - start
        wait_for(lambda: fake.received() and fake.received()[-1][0] == PARK, 5, "the PARK at the base")
        assert took < 0.5
        wait_for(lambda: core.network.output.status()["phase"] == "disarmed", 15, "the base to park")
        words = [w for w, _ in fake.received()]
        assert NEW_POSITION in words and words[-1] == PARK
    finally:
        peer.close()
        tab.close()
