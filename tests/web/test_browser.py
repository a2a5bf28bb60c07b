"""Browser tests, as a trainee would: the real server, headless Chromium, keys, sliders, clicks.

The server runs in this process (so the tests can read each session's state); Chromium is
Debian's (/usr/bin/chromium), driven by Playwright (the `browser` and `page` fixtures of
tests/conftest.py). A missing Chromium FAILS these tests: the README's test command installs it.
"""

import io
import os
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import new_page, new_view, record_calls, running_app, session_ids, start_app, wait_for
from PIL import Image

from nvmp.core.dofs import HEAVE, PITCH, ROLL, SURGE
from nvmp.formats.joystick_device import ScriptedBackend
from nvmp.io.network import THROTTLE_FIRST_S
from nvmp.sim.session import DEFAULT_STEP_RAD, Phase
from nvmp.web.scene import BACKGROUND_BLUE, BACKGROUND_DANGER
from nvmp.web.server import ServeError

# Screenshots the tests take are kept here for a human to look at (not in the repository).
SHOTS = Path(os.environ.get("NVMP_SCREENSHOTS", "/tmp/nvmp-screenshots"))
# The server's joystick backend: scripted, so tests plug, move and unplug devices
# (tests/io/test_joystick_pygame.py covers the real pygame/SDL backend).
JOYSTICKS = ScriptedBackend()


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    recordings = tmp_path_factory.mktemp("recordings")
    with running_app(recordings=recordings, joystick=lambda: JOYSTICKS) as server:
        yield server


class Trainee:
    """One browser tab (`page`, closed by `close`) and the server-side session it got."""

    def __init__(self, app, page):
        self.app = app
        before = session_ids(app)
        self.page = page
        self.page.goto(app.url)
        self.session = new_view(app, before).session
        # The GUI is built and the platform has risen from park to neutral.
        self.page.wait_for_selector("text=Proceed to neutral", timeout=20_000)
        wait_for(lambda: self.session.phase is Phase.NORMAL, what="the platform to rise to neutral")

    def settle(self, timeout=10.0):
        s = self.session
        wait_for(
            lambda: (
                s.last is not None
                and np.array_equal(s.pose, s.current_target())
                and not s.velocity.any()
                and not s.last.moved
            ),
            timeout,
            "the pose to settle at its target",
        )

    def click_button(self, text, timeout=10.0):
        # A DOM click reaches the server in ~0.1 s; Playwright's .click() waits ~1 s on a slow page.
        # The button must exist and be enabled (a server-side enable takes a moment to arrive).
        clicked = wait_for(
            lambda: self.page.evaluate(
                """(text) => { const b = [...document.querySelectorAll('button')]
                                   .find(b => b.textContent.trim() === text && !b.disabled);
                               if (b) { b.click(); return true; } return false; }""",
                text,
            ),
            timeout,
            f"an enabled button {text!r}",
        )
        assert clicked

    def choose(self, label, option, timeout=10.0):
        """Pick `option` in the dropdown labelled `label` (a Mantine select)."""
        target = self.page.locator(f'label:text-is("{label}")').get_attribute("for")
        self.page.locator(f'[id="{target}"]').click()
        self.page.locator('[role="option"]', has_text=option).first.click(timeout=timeout * 1000)

    def slider_input(self, label):
        """The number box of the slider labelled `label` (nvmp/web/gui.py NumberBox: a text box in the
        slider's form; the slider's own box is hidden)."""
        target = self.page.locator(f'label:text-is("{label}")').get_attribute("for")
        return self.page.locator(f'form:has([id="{target}"])').locator("input:not([type=hidden]):visible")

    def type_number(self, label, text, finish="Enter"):
        """Type `text` into a number box at a person's pace; returns what the box showed after
        each key. `finish`: "Enter", "blur" (click the 3D view) or None."""
        box = self.slider_input(label)
        box.click()
        self.page.keyboard.press("Control+A")
        shown = []
        for ch in text:
            self.page.keyboard.type(ch, delay=120)
            shown.append(box.input_value().rstrip(" "))  # the focus mark: a trailing space (nvmp/web/gui.py)
        time.sleep(0.3)
        if finish == "Enter":
            self.page.keyboard.press("Enter")
        elif finish == "blur":
            self.focus_scene()
        return shown

    def focus_scene(self):
        self.page.mouse.click(300, 700)  # on the 3D view, away from the panel

    def screenshot(self, name=None):
        data = self.page.screenshot()
        if name:
            SHOTS.mkdir(parents=True, exist_ok=True)
            (SHOTS / name).write_bytes(data)
        return np.asarray(Image.open(io.BytesIO(data)).convert("RGB")).astype(int)

    def wait_for_background(self, rgb, name=None, timeout=30.0):
        """Screenshots until most of the view has the background colour (viser fades the scene in).

        The first page of a run can take well over 10 s to draw its scene in software WebGL when
        the two cores are busy (seen on a fresh clone with other jobs running)."""
        end = time.monotonic() + timeout
        while True:
            image = self.screenshot()
            if fraction_near(image, rgb) > 0.3 or time.monotonic() > end:
                break
            time.sleep(0.3)
        if name:
            self.screenshot(name)
        return image

    def close(self):
        self.page.close()


@pytest.fixture
def trainee(app, page):
    return Trainee(app, page)  # the page fixture closes the tab


def fraction_near(image, rgb, tolerance=40):
    return float((np.abs(image - np.array(rgb)).sum(axis=2) < tolerance).mean())


def test_page_shows_the_platform_on_the_default_blue(trainee, platform):
    trainee.settle()
    image = trainee.wait_for_background(BACKGROUND_BLUE, "neutral.png")
    assert fraction_near(image, BACKGROUND_BLUE) > 0.3
    np.testing.assert_allclose(trainee.session.last.dofs, platform.neutral, atol=1e-9)
    # The share button (a public tunnel on any tab's request) is hidden.
    assert trainee.page.locator("text=Share").count() == 0


def test_hotkeys_step_pitch_and_shift_steps_back(trainee):
    trainee.settle()
    trainee.focus_scene()
    trainee.page.keyboard.press("p")
    wait_for(lambda: trainee.session.target[PITCH] == pytest.approx(DEFAULT_STEP_RAD), 5, "p to step pitch")
    trainee.settle()
    assert trainee.session.last.dofs[PITCH] == pytest.approx(DEFAULT_STEP_RAD)
    trainee.page.keyboard.press("Shift+P")
    wait_for(lambda: trainee.session.target[PITCH] == pytest.approx(0.0, abs=1e-12), 5, "Shift+P to step back")
    # The slider shows the new input value.
    wait_for(lambda: trainee.slider_input("pitch (rad)").input_value() in ("0", "0.000"), 5, "the pitch slider")


def test_slider_value_moves_the_platform_and_a_violation_turns_the_background_red(trainee, platform):
    trainee.settle()
    box = trainee.slider_input("surge (m)")
    box.fill("0.25")
    box.press("Enter")
    wait_for(lambda: trainee.session.target[SURGE] == pytest.approx(0.25), 5, "the surge input")
    trainee.settle()
    report = trainee.session.last
    assert report.violated and report.danger and platform.is_legal(report.dofs)
    assert 0.18 < report.dofs[SURGE] < 0.2  # scaled down from 0.25 by the heuristic
    image = trainee.wait_for_background(BACKGROUND_DANGER, "violation.png")
    assert fraction_near(image, BACKGROUND_DANGER) > 0.3 and fraction_near(image, BACKGROUND_BLUE) < 0.05
    # Back inside the legs: blue again.
    box.fill("0")
    box.press("Enter")
    trainee.settle()
    assert fraction_near(trainee.wait_for_background(BACKGROUND_BLUE), BACKGROUND_BLUE) > 0.3


def test_park_button_settles_the_platform_smoothly(trainee):
    trainee.settle()
    trainee.click_button("Park")
    heaves = []
    end = time.monotonic() + 15
    while trainee.session.phase is not Phase.PARKED and time.monotonic() < end:
        heaves.append(float(trainee.session.last.dofs[HEAVE]))
        time.sleep(0.05)
    assert trainee.session.phase is Phase.PARKED
    assert trainee.session.last.dofs[HEAVE] == pytest.approx(0.0, abs=1e-9)
    assert len(heaves) > 10 and np.all(np.diff(heaves) <= 1e-12)  # down, never a jump back up
    trainee.click_button("Proceed to neutral")
    wait_for(lambda: trainee.session.phase is Phase.NORMAL, 15, "the rise to neutral")


def test_help_lists_the_hotkeys(trainee):
    trainee.click_button("Help")
    modal = trainee.page.locator(".mantine-Modal-content")
    modal.wait_for(timeout=10_000)
    text = modal.inner_text()
    assert "NVMP help" in text and "Hotkeys" in text
    for key in ("r", "p", "y", "h", "s", "l"):
        assert f"Shift+{key}" in text
    assert "Camera home" in text


def test_two_tabs_are_independent(app, browser):
    a, b = Trainee(app, new_page(browser)), Trainee(app, new_page(browser))
    try:
        a.settle()
        b.settle()
        a.focus_scene()
        a.page.keyboard.press("h")
        wait_for(lambda: a.session.target[HEAVE] > 0.27, 5, "h in the first tab")
        a.settle()
        assert a.session.last.dofs[HEAVE] == pytest.approx(0.2786), (a.session.target, a.session.phase, a.session.pose)
        assert b.session.last.dofs[HEAVE] == pytest.approx(0.2286)
    finally:
        a.close()
        b.close()
    wait_for(lambda: a.session.id not in session_ids(app), 10, "closed tabs to free their sessions")


def test_busy_port_is_an_error(app):
    with pytest.raises(ServeError, match="cannot listen"):
        start_app(port=app.port)


def test_share_requests_are_refused_server_side(app):
    assert app.server.request_share_url() is None


def ride_csv(platform, tmp_path, name="wiggle", seconds=3.0):
    from nvmp.formats.ride import Ride, encode_csv

    t = np.arange(0, seconds, 1 / 60)
    dofs = np.tile(platform.neutral, (len(t), 1))
    dofs[:, 0] = 0.15 * np.sin(2 * np.pi * t / seconds)
    path = tmp_path / f"{name}.csv"
    path.write_text(encode_csv(Ride(dofs, 60.0, name)))
    return path


def test_upload_play_record_and_download_a_ride(trainee, platform, tmp_path):
    trainee.settle()
    trainee.page.set_input_files("input[type=file]", str(ride_csv(platform, tmp_path)))
    s = trainee.session
    wait_for(lambda: s.playback is not None and s.playback.title == "wiggle", 15, "the upload")
    assert s.machine_state == "ride file" and not s.playback.playing
    trainee.page.wait_for_selector("text=wiggle: 0.0 / 3.0 s", timeout=10_000)  # the ride clock
    trainee.click_button("Start recording")
    wait_for(lambda: s.recorder is not None, 5, "the recording to start")
    trainee.click_button("Play")
    wait_for(lambda: s.playback.playing, 5, "Play")
    wait_for(lambda: abs(s.last.dofs[0]) > 0.05, 10, "the ride to move the platform")
    wait_for(lambda: s.playback.finished, 15, "the ride to end")
    trainee.click_button("Stop recording")
    wait_for(lambda: s.recorder is None, 5, "the recording to stop")
    recorded = sorted(Path(trainee.app.recordings).glob(f"nvmp-*-tab{s.id}*.csv"))
    assert recorded, "no recording file"
    rows = np.loadtxt(recorded[-1], delimiter=",", comments="#", skiprows=3)
    assert len(rows) > 150 and np.abs(rows[:, 1]).max() > 0.1  # roll recorded as it moved
    with trainee.page.expect_download(timeout=15_000) as download:
        trainee.click_button("Download recording (Moog 16-bit)")
    data = Path(download.value.path()).read_bytes()
    assert len(data) % 12 == 0 and len(data) // 12 == len(rows)


def test_bad_uploads_get_one_clear_message(trainee, tmp_path):
    trainee.settle()
    broken = tmp_path / "broken.ride"
    broken.write_bytes(b"\x80\x00" * 7)  # 14 bytes: not a whole number of 12-byte frames
    trainee.page.set_input_files("input[type=file]", str(broken))
    trainee.page.wait_for_selector("text=Ride rejected", timeout=15_000)
    assert "broken.ride" in trainee.page.locator(".mantine-Notification-root").last.inner_text()
    assert trainee.session.playback is None or trainee.session.playback.title != "broken"
    huge = tmp_path / "huge.csv"
    with open(huge, "wb") as f:
        f.truncate(40 * 2**20)  # 40 MB, over the 32 MB upload limit
    trainee.page.set_input_files("input[type=file]", str(huge))
    wait_for(lambda: trainee.page.locator("text=over the 32 MB").count() > 0, 30, "the size refusal")
    # The platform kept running throughout.
    before = trainee.session.sim_time
    time.sleep(0.3)
    assert trainee.session.sim_time > before


def test_joystick_plugged_in_drives_the_platform_and_unplugged_it_returns_to_neutral(trainee, platform):
    p = platform
    trainee.settle()
    trainee.page.get_by_text("Joystick", exact=True).click()  # open the folder
    trainee.page.wait_for_selector("text=No joystick found", timeout=10_000)
    stick = JOYSTICKS.plug("Browser test stick", axes=2, buttons=4)
    try:
        trainee.choose("Device", f"Browser test stick (#{stick})")
        s = trainee.session
        wait_for(lambda: s.machine_state == "joystick" and s.stick.device is not None, 10, "the device to attach")
        JOYSTICKS.set_axis(stick, 0, 1.0)  # full right: roll to the software maximum
        JOYSTICKS.set_button(stick, 2, True)
        wait_for(lambda: s.pose[ROLL] == pytest.approx(p.dof_max[ROLL]), 10, "the roll")
        trainee.page.wait_for_selector("text=joystick: Browser test stick (position)", timeout=10_000)
        trainee.page.wait_for_selector("text=+1.00", timeout=10_000)  # the live view of axis 0
        trainee.screenshot("joystick.png")
        # A button mapped to record starts and stops a recording (the panel owns the files).
        JOYSTICKS.set_button(stick, 2, False)
        s.set_joystick_mapping(s.stick.command.mapping.with_button("record", 2))
        time.sleep(0.1)
        JOYSTICKS.set_button(stick, 2, True)
        wait_for(lambda: s.recorder is not None, 10, "the record button to start recording")
        JOYSTICKS.set_button(stick, 2, False)
        time.sleep(0.5)
        JOYSTICKS.set_button(stick, 2, True)
        wait_for(lambda: s.recorder is None, 10, "the record button to stop recording")
        JOYSTICKS.unplug(stick)
        stick = None
        trainee.page.wait_for_selector("text=was unplugged", timeout=10_000)
        trainee.page.wait_for_selector("text=joystick: unplugged", timeout=10_000)
        wait_for(lambda: np.allclose(s.pose, p.neutral, atol=1e-12), 15, "the return to neutral")
        assert s.machine_state == "joystick"
    finally:
        if stick is not None:
            JOYSTICKS.unplug(stick)


def test_charts_show_export_pause_and_grow_to_the_large_view(trainee):
    s = trainee.session
    trainee.settle()
    plots = next(v.panel.plots for v in trainee.app.views if v.session is s)
    # The corner chart (DOFs) is drawn by uPlot in the page and is fed by the server.
    title = "DOFs: commanded (dashed) and after scaling"
    heading = trainee.page.locator("b", has_text=title)  # the corner chart's title and legend line
    wait_for(lambda: heading.count() == 1, 15, "the corner chart's title and legend")
    legend = heading.locator("xpath=..").inner_text()
    assert all(name in legend for name in ("roll", "pitch", "yaw", "heave", "surge", "sway")), legend
    wait_for(lambda: trainee.page.locator(".uplot canvas").count() >= 1, 15, "a uPlot canvas")
    box = trainee.slider_input("roll (rad)")
    box.fill("0.2")
    box.press("Enter")
    wait_for(lambda: float(plots.charts["dofs"].data[7].max()) > 0.19, 15, "the roll to reach the chart")
    trainee.screenshot("charts-corner.png")
    # Pause: the chart stops moving while the platform goes on.
    trainee.page.locator('label:text-is("Pause")').click()
    wait_for(lambda: plots._frozen is not None, 5, "pause")
    frozen = plots.charts["dofs"].data[0].copy()
    box.fill("-0.2")
    box.press("Enter")
    time.sleep(1.0)
    np.testing.assert_array_equal(plots.charts["dofs"].data[0], frozen)
    # CSV of the window: 60 Hz rows with every telemetry column, as shown (paused).
    with trainee.page.expect_download(timeout=15_000) as download:
        trainee.click_button("CSV")
    lines = Path(download.value.path()).read_text().splitlines()
    assert lines[0].startswith("time (s),commanded_roll (rad)") and "leg_force_A (N)" in lines[0]
    rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    assert len(rows) > 100 and np.all(np.diff(rows[:, 0]) > 0)
    np.testing.assert_allclose(np.diff(rows[:, 0]), 1 / 60, atol=1e-6)
    with trainee.page.expect_download(timeout=30_000) as download:
        trainee.click_button("PNG")
    assert Path(download.value.path()).read_bytes().startswith(b"\x89PNG")
    trainee.page.locator('label:text-is("Pause")').click()
    wait_for(lambda: plots._frozen is None, 5, "resume")
    # Large view: every chart visible and fed.
    trainee.page.get_by_text("Large view (all charts)").click()
    wait_for(lambda: all(h.visible for h in plots.charts.values()), 5, "the large view")
    wait_for(lambda: trainee.page.locator(".uplot").count() == len(plots.charts), 15, "eight charts in the page")
    wait_for(lambda: trainee.page.locator(".u-title", has_text=title).count() == 1, 15, "the titles in the large view")
    wait_for(lambda: len(plots.charts["leg_forces"].data[0]) > 10, 10, "the leg-force chart's data")
    trainee.screenshot("charts-large.png")
    trainee.page.get_by_text("Large view (all charts)").click()
    wait_for(lambda: sum(h.visible for h in plots.charts.values()) == 1, 5, "back to the corner")


@pytest.fixture(scope="module")
def networked(tmp_path_factory):
    """A second server in this process with every network role: a virtual base, NVMP frames, and
    the host output pointed at an independent fake base (tests/moog_test_peer.py)."""
    from moog_test_peer import FakeBase

    fake = FakeBase(engage_packets=5, park_packets=3)
    try:
        with running_app(
            charts="off", moog_port=0, net_port=0, engage_delay=0.3, moog_output=fake.address,
            operator_token="op-secret",
        ) as server:  # fmt: skip
            # The test's host polls every 50 ms between page actions; with the browser sharing two
            # cores, a gap beyond the hardware's 0.1 s watchdog would fault the base before it engages.
            server.moog_base.base.watchdog_s = 1.0
            yield server, fake
    finally:
        fake.close()


def test_network_folder_follows_the_virtual_base_and_only_the_operator_arms_the_output(networked, browser):
    from moog_test_peer import ENGAGE, ENGAGED, NEW_POSITION, PARK, PeerHost

    app, fake = networked
    trainee = Trainee(app, new_page(browser))
    peer = PeerHost(app.moog_base.endpoint.address)
    try:
        s = trainee.session
        trainee.page.get_by_text("Network", exact=True).click()
        port = app.moog_base.endpoint.address[1]
        trainee.choose("Follow", f"Moog base (udp 127.0.0.1:{port})")
        wait_for(lambda: s.machine_state == "network" and s.network is app.moog_base, 10, "following the base")
        wait_for(lambda: peer.exchange(ENGAGE)["state"] == ENGAGED, 15, "the base to engage")
        import threading

        streaming = threading.Event()

        def stream():  # a host streaming a roll at ~60 Hz
            while not streaming.is_set():
                peer.exchange(NEW_POSITION, (0.1, 0.0, -0.2286, 0.0, 0.0, 0.0))
                time.sleep(1 / 60)

        host = threading.Thread(target=stream, daemon=True)
        host.start()
        try:
            wait_for(lambda: s.pose[0] == pytest.approx(0.1, abs=1e-5), 10, "the streamed roll")
            trainee.page.wait_for_selector("text=ENGAGED, faults none", timeout=10_000)
            trainee.page.wait_for_selector("text=network: Moog base", timeout=10_000)
            trainee.screenshot("network.png")
        finally:
            streaming.set()
            host.join()
        peer.exchange(PARK)
        # The output: nothing leaves NVMP until the operator's token arms it.
        # viser's text box is not the target of its label: find it in the label's row.
        box = trainee.page.locator('label:text-is("Operator token")').locator("xpath=../../..").locator("input")
        box.fill("guess")
        box.press("Enter")
        trainee.click_button("Arm: send this platform to the motion base")
        trainee.page.wait_for_selector("text=wrong operator token", timeout=10_000)
        assert not fake.received() and not app.output.host.armed
        # A wrong token makes this tab wait THROTTLE_FIRST_S before any token is compared again
        # (the right one neither): an operator who retypes faster than that is told to wait.
        time.sleep(THROTTLE_FIRST_S + 0.1)
        box.fill("op-secret")
        box.press("Enter")
        panel = next(v.panel.network for v in app.views if v.session is s)
        wait_for(lambda: panel.token.value == "op-secret", 10, "the token to reach the server")
        trainee.click_button("Arm: send this platform to the motion base")
        wait_for(lambda: app.output.status()["phase"] == "streaming", 15, "the output to stream")
        assert box.input_value() == "" and panel.token.value == ""  # the token is not left on screen
        trainee.click_button("STOP: park the motion base")
        wait_for(lambda: app.output.status()["phase"] == "disarmed", 15, "the base to park")
        words = [w for w, _ in fake.received()]
        assert words[0] == 170 and NEW_POSITION in words and words[-1] == PARK
    finally:
        peer.close()
        trainee.close()


# ---- number boxes (issue 11): applied on Enter or blur, never rewritten while being edited --------
def test_typing_a_number_applies_it_on_enter_and_nothing_before(trainee, platform, monkeypatch):
    s = trainee.session
    trainee.settle()
    calls = record_calls(monkeypatch, s, "set_dof")
    # Before: "-" "-0" sent 0 and the browser showed "0": -0.25 became +0.25.
    shown = trainee.type_number("roll (rad)", "-0.25")
    assert shown == ["-", "-0", "-0.", "-0.2", "-0.25"]
    wait_for(lambda: s.target[ROLL] == pytest.approx(-0.25), 5, "Enter to apply the roll")
    assert calls == [(ROLL, -0.25)]
    assert trainee.slider_input("roll (rad)").input_value() == "-0.25"
    # Before: "0" was sent first and clamped to heave's minimum 0.0506: the platform went down.
    calls.clear()
    shown = trainee.type_number("heave (m)", "0.4066", finish=None)
    assert shown == ["0", "0.", "0.4", "0.40", "0.406", "0.4066"]
    assert calls == [] and s.target[HEAVE] == pytest.approx(0.2286)  # nothing while typing
    trainee.page.keyboard.press("Enter")
    wait_for(lambda: s.target[HEAVE] == pytest.approx(0.4066), 5, "Enter to apply the heave")
    assert calls == [(HEAVE, 0.4066)]
    # Blur applies too; out of range is clamped to the exact software limit; junk is refused.
    calls.clear()
    trainee.type_number("pitch (rad)", "0.9", finish="blur")
    limit = float(platform.dof_max[PITCH])
    wait_for(lambda: s.target[PITCH] == pytest.approx(limit), 5, "blur to apply the pitch")
    assert calls == [(PITCH, limit)]
    wait_for(
        lambda: trainee.slider_input("pitch (rad)").input_value() == f"{limit:.4f}".rstrip("0"), 5, "the clamped value"
    )
    trainee.type_number("surge (m)", "abc")
    trainee.page.wait_for_selector("text=Value refused", timeout=10_000)
    wait_for(lambda: trainee.slider_input("surge (m)").input_value() == "0", 5, "the box to show the value again")
    assert s.target[SURGE] == 0.0
    # The slider ends are rounded (outward) for display; what is accepted stays exact.
    target = trainee.page.locator('label:text-is("roll (rad)")').get_attribute("for")
    text = trainee.page.locator(f'form:has([id="{target}"])').inner_text()
    assert "0.3666" in text and "0.366519" not in text, text


@pytest.fixture(scope="module")
def playing(browser, platform):
    """A server like `nvmp serve --play`: every tab is offered the demo ride, playing on a loop from
    a different moment per tab."""
    from nvmp.formats.ride import read_ride
    from nvmp.web.server import DEMO_RIDE

    with running_app(platform, charts="corner", ride=read_ride(DEMO_RIDE, platform), play=True) as server:
        yield server


def test_a_playing_ride_shows_in_the_inputs_and_a_focused_box_is_left_alone(playing, browser, monkeypatch):
    trainee = Trainee(playing, new_page(browser))
    try:
        s, page = trainee.session, trainee.page
        start = s.playback.time_s
        if start > 0.05:  # told why the ride does not start at 0
            page.wait_for_selector("text=/playing from [0-9]+ s/", timeout=10_000)
            page.wait_for_selector("text=so that every tab shows a different moment", timeout=10_000)
        page.wait_for_selector("text=, playing, 1x", timeout=10_000)

        # The DOF inputs show the commanded pose (the panel's rate: a second while passive).
        def follows():
            shown = float(trainee.slider_input("heave (m)").input_value())
            return abs(shown - float(s.last.commanded[HEAVE])) < 0.02 and abs(shown - 0.2286) > 1e-4

        wait_for(follows, 20, "the heave box to follow the ride")
        # A box with focus is not rewritten, even before anything is typed in it.
        box = trainee.slider_input("Time (s)")
        box.click()
        time.sleep(0.3)
        first, t0 = box.input_value(), s.playback.time_s
        seen = []
        for _ in range(6):
            time.sleep(0.4)
            seen.append(box.input_value())
        assert s.playback.time_s > t0 + 2.0 and seen == [first] * 6, seen
        seeks = record_calls(monkeypatch, s, "ride")
        trainee.page.keyboard.press("Control+A")
        shown = []
        for ch in "12.5":
            page.keyboard.type(ch, delay=120)
            shown.append(box.input_value().rstrip(" "))
        time.sleep(1.2)  # past a passive refresh
        assert shown == ["1", "12", "12.", "12.5"] and box.input_value().strip() == "12.5" and seeks == []
        page.keyboard.press("Enter")
        wait_for(lambda: seeks == [("seek", 12.5)], 5, "Enter to seek")
        assert 12.5 <= s.playback.time_s < 14.0
        # Left (blurred), the box follows the ride again.
        wait_for(lambda: float(box.input_value()) > 13.0, 10, "the Time box to follow the ride")
        # Another machine state drives: the ride panel says so (it said "playing").
        trainee.choose("Machine state", "demo")
        wait_for(lambda: s.machine_state == "demo", 5, "the demo")
        page.wait_for_selector("text=loaded, not driving (machine state demo)", timeout=10_000)
        # Taking over with a box continues from the commanded pose (no jump in the other DOFs).
        trainee.type_number("yaw (rad)", "0.1")
        wait_for(lambda: s.machine_state == "keyboard" and s.target[2] == pytest.approx(0.1), 5, "the take-over")
        assert np.allclose(np.delete(s.target, 2), np.delete(s.pose, 2), atol=0.05)
    finally:
        trainee.close()


def test_at_1280x720_the_corner_chart_leaves_the_platform_visible(playing, browser):
    trainee = Trainee(playing, new_page(browser))
    try:
        page = trainee.page
        heading = page.locator("b", has_text="DOFs: commanded (dashed) and after scaling")
        for width, height in ((1280, 720), (1920, 1080)):
            page.set_viewport_size({"width": width, "height": height})
            wait_for(lambda: heading.count() == 1, 15, "the corner chart")
            time.sleep(1.5)
            top = heading.bounding_box()["y"] - 50  # the window's tab bar above it
            # The platform's base ends ~30 % above the bottom edge at any window size.
            assert top > 0.67 * height, (width, height, top)
            trainee.screenshot(f"corner-chart-{width}x{height}.png")
    finally:
        trainee.close()
