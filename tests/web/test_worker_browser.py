"""A trainee in Chromium on a web worker, his platform in the real-time core (both in this
process, linked over ipc, so the test reads the session where it lives): hotkeys, the Park button,
the Status window and what the page shows."""

from __future__ import annotations

import io
import os
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import free_port, new_page, wait_for
from PIL import Image

from nvmp.core.dofs import PITCH
from nvmp.io.rt_core import RealtimeCore
from nvmp.sim.park import Phase
from nvmp.sim.session import DEFAULT_STEP_RAD
from nvmp.web.worker import WebWorker

SHOTS = Path(os.environ.get("NVMP_SCREENSHOTS", "/tmp/nvmp-screenshots"))  # as test_browser.py


@pytest.fixture(scope="module")
def served(platform, tmp_path_factory):
    link = f"ipc://{tmp_path_factory.mktemp('link')}/link"
    core = RealtimeCore(platform, link, verbose=False)
    worker = WebWorker(link, 2, port=free_port(), recordings=tmp_path_factory.mktemp("rec"), verbose=False)
    yield core, worker
    worker.stop()
    core.stop()


def test_a_trainee_on_a_worker_drives_his_platform_in_the_core(served, browser):
    core, worker = served
    page = new_page(browser)
    try:
        page.goto(worker.url)
        page.wait_for_selector("text=Proceed to neutral", timeout=30_000)
        view = wait_for(lambda: next(iter(worker.views), None), what="the tab's view")
        s = wait_for(lambda: next((x for x in core.simulation.sessions if x.id == view.session.id), None), what="s")
        wait_for(lambda: s.phase is Phase.NORMAL, timeout=30, what="the rise to neutral")
        page.mouse.click(300, 700)  # on the 3D view, away from the panel: the hotkeys go there
        page.keyboard.press("p")
        wait_for(lambda: s.target[PITCH] == pytest.approx(DEFAULT_STEP_RAD), what="the pitch step in the core")
        wait_for(lambda: abs(s.pose[PITCH] - DEFAULT_STEP_RAD) < 1e-9, timeout=10, what="the platform to pitch")
        # The Status window, rebuilt by the worker from the core's views and frames.
        wait_for(lambda: re.search(r"machine state\s+keyboard", page.inner_text("body")), what="the Status window")
        SHOTS.mkdir(parents=True, exist_ok=True)
        shot = page.screenshot(path=str(SHOTS / "worker-pitched.png"))
        image = np.asarray(Image.open(io.BytesIO(shot)).convert("RGB"))
        assert image.std() > 10  # a scene, not a blank page
        page.evaluate("() => [...document.querySelectorAll('button')].find(b => b.textContent.trim() === 'Park')"
                      ".click()")  # fmt: skip
        wait_for(lambda: s.phase is not Phase.NORMAL, what="the park to begin in the core")
        wait_for(lambda: np.allclose(s.pose, core.platform.park, atol=1e-9), timeout=30, what="parked")
        wait_for(lambda: view.session.phase is Phase.PARKED, what="the worker's view to say parked")
    finally:
        page.close()
    wait_for(lambda: not core.simulation.sessions, what="the closed tab's session to go")
