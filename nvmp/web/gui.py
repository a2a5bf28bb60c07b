"""One trainee's control panel in viser: DOF inputs, hotkeys, commands, info panels, help.

Every control only changes the trainee's `Session` (nvmp/sim/session.py); the 60 Hz loop does the
rest. Info panels are refreshed at the rate a person reads them, and only when their text changes:
twice a second for two seconds after the trainee's own input, once a second while the platform
moves by itself (demo, ride, joystick, network), and at once when the warning state flips. The
Status window's three blocks (status, legs, timing) are one HTML control, so a refresh is one
message. Each message costs the server its setter and a share of a websocket message; at 30 tabs
in motion, 5 updates/s each cost ~10 % of a core (measured with bench/bench_serve.py), so passive
motion refreshes slowly.
"""

from __future__ import annotations

import functools
import html
import math
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import viser

from nvmp.core.dofs import DOF_NAMES, DOF_UNITS
from nvmp.formats.ride import RideError, decode_upload, encode_binary, read_ride
from nvmp.io.jobs import BusyError, JobPool
from nvmp.io.joystick import JoystickService
from nvmp.sim.playback import Playback
from nvmp.sim.recorder import Recorder
from nvmp.sim.session import MACHINE_STATES, SCALING_METHODS, FrameReport, Phase, Session
from nvmp.sim.telemetry import GROUPS
from nvmp.web.gui_events import user_only
from nvmp.web.joystick_panel import JoystickPanel
from nvmp.web.network_panel import NetworkPanel
from nvmp.web.plot_panel import ChartBudget, PlotPanel
from nvmp.web.scene import OPTIONAL_PARTS, PlatformScene
from nvmp.web.viser_adapter import forget_upload, guard_uploads, run_javascript, show_value

UPLOAD_LIMIT = 32 * 2**20  # bytes
PANEL_HZ_INTERACTIVE = 2.0  # after the trainee's own input
PANEL_HZ_PASSIVE = 1.0  # while the platform moves by itself
INTERACTIVE_S = 2.0
# Hotkeys exactly as the paper: lower case one step positive, upper case (Shift) one step negative.
HOTKEYS = (("R", 0), ("P", 1), ("Y", 2), ("H", 3), ("S", 4), ("L", 5))
# The paper's default view: from above, the platform's front (+X) pointing to the right.
CAMERA_HOME = {"position": (0.0, -2.9, 2.3), "look_at": (0.0, 0.0, 0.35), "up_direction": (0.0, 0.0, 1.0)}
CAMERA_HOTKEY = "C"


def help_markdown(step_m: float, step_rad: float) -> str:
    keys = "\n".join(f"| `{k.lower()}` / `Shift+{k.lower()}` | {DOF_NAMES[i]} one step + / − |" for k, i in HOTKEYS)
    return f"""
**Hotkeys** (click the 3D view first; they do not fire while a number box has focus)

| key | action |
|---|---|
{keys}
| `c` | camera home (from above, front to the right) |

Steps: {step_m:g} m for heave, surge, sway; {step_rad:g} rad ({math.degrees(step_rad):.1f}°) for roll, pitch,
yaw (settable under *Inputs*). Key repeat repeats the step. `I`/`i` are reserved for stereo.

**Inputs**: a slider with its number box per DOF, within the 6DOF2000E software limits (rad, m;
heave from the settled position). The thumb acts at once; a typed value applies on Enter or when
you click elsewhere, never while you type. While a ride, the demo or a joystick drives, the inputs
show the commanded pose, and typing or dragging takes over from there. Every input moves the
platform within the velocity and
acceleration limits; nothing jumps.

**Commands**: *Proceed to neutral*, *Park* (settled), *Camera home*, *Help*.

**DOF scaling**: on by default (the paper's heuristic; *exact* keeps more motion). Off shows an
illegal pose as it is.

**Colour coding**: a leg out of range turns red, and the background turns from blue to danger red
while any leg is (or, with scaling, had to be scaled) out of range.

**Machine state**: keyboard (sliders, hotkeys), demo (built-in motion), joystick (a device
plugged into the server, chosen under *Joystick*) or ride file. One drives at a time; switching
never makes the platform jump.

**Joystick**: pick the device, then edit per axis which DOF it drives (invert, gain, dead zone,
expo, pedal), the buttons for neutral/park/record/recenter, and position mode (stick = pose) or
rate mode (stick = velocity). *Save mapping* keeps it for that device model. Unplugged mid-ride,
the platform holds for a second and then glides to neutral.

**Charts** (the window at the bottom; controls in the *Charts* folder): one chart in the corner,
or *Large view* for all of them: DOFs commanded and after scaling, leg lengths, velocities and
accelerations against their limits, platform velocity and acceleration, leg forces (rigid-body
dynamics) and the specific force at the rider's head. Window 5-60 s, Pause, Export the window as
CSV (60 Hz) or the chart as PNG.

**Network** (when the server runs a network role): follow the virtual Moog base or a stream of
NVMP frames (machine state network); the operator arms the motion-base output with his token;
STOP parks the motion base.

**Display**: cabin, model computer, axis triad, leg labels and floor grid each toggle on/off.
Mouse: drag to orbit, right-drag to pan, wheel to zoom.
"""


# ---- number boxes: applied on Enter or blur, never rewritten while being edited -----------------
# viser's slider carries a number box that sends every keystroke (typing -0.25 sent 0 for "-0"
# and the browser re-rendered it as "0"; typing 0.4066 in heave sent 0 first, clamped to 0.0506).
# Here each value is a form holding a slider (its thumb acts live; its own box is hidden by
# NUMBER_BOX_CSS) and a text box whose keystrokes are only stored. NUMBER_BOX_JS makes blur submit
# the form and Enter blur the box, and marks focus: it appends a space to the box's text, so the
# server sees the box as being edited before anything is typed in it (FOCUS_MARK).
# viser's client sends a panel's messages through one 50 ms throttle that keeps only the latest:
# the script waits 100 ms before blurring (Enter) and 60 ms before submitting (blur), so the last
# keystroke goes first; the mark also makes the form "dirty" at focus, so viser's dirty message
# (sent with a form's first change) cannot replace the first keystroke. A submit lost anyway (the
# next box's first keystroke within 50 ms) is made up for: acting on any other control applies it.
FOCUS_MARK = " "
NUMBER_BOX_CSS = "<style>form .mantine-Slider-root + .mantine-NumberInput-root{display:none}</style>"
NUMBER_BOX_JS = """
if (!window.__nvmpNumberBoxes) {
  window.__nvmpNumberBoxes = true;
  const ours = (el) => el instanceof HTMLInputElement && el.type === "text" && el.form &&
    el.form.querySelector(".mantine-Slider-root") !== null;
  document.addEventListener("keydown", (e) => {
    if (e.key === "Enter" && ours(e.target)) {
      e.preventDefault();
      const el = e.target;
      setTimeout(() => el.blur(), 100);
    }
  }, true);
  // The mark goes in after what the focus itself does (a click's caret, a select-all) and keeps it.
  document.addEventListener("focusin", (e) => {
    if (!ours(e.target)) return;
    const el = e.target;
    setTimeout(() => {
      if (document.activeElement !== el || el.value.endsWith(" ")) return;
      const a = el.selectionStart, b = el.selectionEnd;
      Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set.call(el, el.value + " ");
      el.dispatchEvent(new Event("input", { bubbles: true }));
      try { el.setSelectionRange(a, b); } catch (err) {}
    }, 0);
  }, true);
  document.addEventListener("focusout", (e) => {
    if (!ours(e.target)) return;
    const form = e.target.form;
    setTimeout(() => { if (form.isConnected) form.requestSubmit(); }, 60);
  }, true);
}
"""


def outward(value: float, up: bool, digits: int = 4) -> float:
    """`value` rounded to `digits` significant digits, away from the inside of the range (a slider
    end: -0.366519 -> -0.3666 as a minimum). The session still clamps to the exact limit."""
    if value == 0 or not math.isfinite(value):
        return value
    places = digits - 1 - math.floor(math.log10(abs(value)))
    scale = 10.0**places
    scaled = value * scale
    rounded = math.ceil(scaled - 1e-9) if up else math.floor(scaled + 1e-9)
    return round(rounded / scale, max(places, 0))


class NumberBoxes:
    """The number boxes of one tab; knows which box is being edited."""

    def __init__(self, client: viser.ClientHandle) -> None:
        self.gui = client.gui
        self.boxes: list[NumberBox] = []
        self.lock = threading.RLock()  # the 60 Hz loop shows values while viser's loop handles input
        self.gui.add_html(NUMBER_BOX_CSS)
        run_javascript(client, NUMBER_BOX_JS)

    def add(self, label: str, lo: float, hi: float, step: float, value: float, apply: Callable[[float], None],
            refuse: Callable[[str, object, float, float], None], decimals: int) -> NumberBox:  # fmt: skip
        box = NumberBox(self, label, lo, hi, step, value, apply, refuse, decimals)
        self.boxes.append(box)
        return box

    def left_others(self, source: NumberBox | None = None) -> None:
        """The trainee acted on `source` (None: another control): any other box he was editing has
        lost focus (NUMBER_BOX_JS reports blur; this makes up for a report that was lost)."""
        for box in self.boxes:
            if box is not source:
                box.left()


class NumberBox:
    """A slider whose thumb acts live and a text box applied on Enter or blur.

    `lo`..`hi` is what is accepted (exact); the slider's ends are rounded outward for display.
    The server rewrites the text box only while it is not being edited: not focused (as the focus
    mark reports) and holding no unsubmitted text."""

    def __init__(self, owner: NumberBoxes, label: str, lo: float, hi: float, step: float, value: float,
                 apply: Callable[[float], None], refuse: Callable[[str, object, float, float], None],
                 decimals: int) -> None:  # fmt: skip
        self.owner, self.label, self.lo, self.hi = owner, label, lo, hi
        self.apply, self.refuse, self.decimals = apply, refuse, decimals
        gui = owner.gui
        self.form = gui.add_form(None)
        with self.form:
            self.slider = gui.add_slider(label, outward(lo, False), outward(hi, True), step, value)
            self.text = gui.add_text("", self.fmt(value))
        self.value = value  # what the panel last asked to show
        self.shown = self.text.value  # what the server last wrote in the text box
        self.focused = False
        self.edited = False  # typed in since the server last wrote the box
        self.slider.on_update(self._thumb)
        self.text.on_update(self._typed)
        self.form.on_submit(self._submit)

    def fmt(self, v: float) -> str:
        text = f"{v:.{self.decimals}f}".rstrip("0").rstrip(".")
        return "0" if text in ("-0", "") else text

    @property
    def editing(self) -> bool:
        return self.focused or self.edited or self.text.value != self.shown

    def set_range(self, lo: float, hi: float) -> None:
        self.lo, self.hi = lo, hi
        self.slider.max = outward(hi, True)

    # viser awaits coroutine callbacks on its event loop in message order: keystrokes, focus and
    # submit are seen in the order the tab sent them. None of these waits for anything.
    async def _thumb(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return  # the server's own write
        self.owner.left_others(self)
        try:
            v = float(self.slider.value)
        except (TypeError, ValueError):
            v = math.nan
        if not (math.isfinite(v) and self.slider.min <= v <= self.slider.max):
            self.refuse(self.label, self.slider.value, self.slider.min, self.slider.max)
            self.slider.value = self.value
            return
        v = min(max(v, self.lo), self.hi)
        with self.owner.lock:
            self.focused = False  # the thumb was grabbed: the box has no focus
            self._write(v)
        self.apply(v)

    async def _typed(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return
        with self.owner.lock:
            if not self.edited and self.text.value == self.shown + FOCUS_MARK:
                self.focused = True  # NUMBER_BOX_JS's focus mark, not an edit
            else:
                self.edited = True
        self.owner.left_others(self)

    async def _submit(self, event: viser.GuiEvent) -> None:
        self.left()

    def left(self) -> None:
        """This box lost focus (submitted on blur or Enter, or inferred): apply an edit it holds,
        then show the value that passive updates skipped while it had focus."""
        if not (self.focused or self.edited or self.text.value != self.shown):
            return
        self.commit()
        with self.owner.lock:
            self.focused = False
            if not self.edited:
                self._write(self.value)

    def commit(self) -> None:
        """Apply the typed text, if there is any (Enter or blur without an edit applies nothing,
        so a ride is not taken over by clicking into a box)."""
        with self.owner.lock:
            if not self.edited:
                return
            raw = str(self.text.value).strip().replace(",", ".").replace("\u2212", "-")
            try:
                v = float(raw)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                self._write(self.value, force=True)
                self.refuse(self.label, self.text.value, self.lo, self.hi)
                return
            v = min(max(v, self.lo), self.hi)
            self.value = v
            self._write(v, force=True)
            self._slide(v)
        self.apply(v)

    def show(self, v: float, digits: int = 6) -> None:
        """The server's value (a hotkey, a clamp, a ride): the thumb always moves; the text box
        only while it is not being edited. Only changes are sent."""
        v = round(float(v), digits)
        with self.owner.lock:
            self.value = v
            self._slide(v)
            if not self.editing:
                self._write(v)

    # The server's writes skip the controls' callbacks (show_value): those ignore the server's own
    # writes, and running them cost a task on viser's event loop per write.
    def _slide(self, v: float) -> None:
        show_value(self.slider, v)

    def _write(self, v: float, force: bool = False) -> None:
        text = self.fmt(v)
        self.shown, self.edited = text, False
        show_value(self.text, text, force)


class TraineePanel:
    """The GUI of one client, bound to its session and scene."""

    def __init__(
        self,
        client: viser.ClientHandle,
        session: Session,
        scene: PlatformScene,
        stats: Callable[[], dict],
        recordings: Path | None = None,
        joystick: JoystickService | None = None,
        network: tuple[list, object] = ([], None),
        chart_budget: ChartBudget | None = None,
        jobs: JobPool | None = None,
    ) -> None:
        self.client, self.session, self.scene, self._stats = client, session, scene, stats
        self.recordings = recordings
        self.jobs = jobs or JobPool(inline=True)
        self.closed = False  # set when the tab closes: a job finishing later delivers nothing
        p = session.platform
        gui = client.gui
        self._last_panel = self._last_timing = 0.0
        self._last_danger = self._last_violated = None
        self._texts: dict[str, str] = {}
        self._info_parts = {"status": "", "pistons": "", "timing": ""}  # the Status window, top to bottom
        # The Record button (a viser thread) and a joystick's record button (the joystick thread)
        # may toggle at the same moment: one toggle at a time, or two recorders would start.
        self._record_lock = threading.Lock()
        self._syncing = False
        self._shown_target = session.target.copy()

        with gui.add_folder("Commands"):
            gui.add_button("Proceed to neutral").on_click(lambda e: self._command(e, session.proceed_to_neutral))
            gui.add_button("Park").on_click(lambda e: self._command(e, session.park))
            gui.add_button("Camera home").on_click(lambda e: self.camera_home())
            gui.add_button("Help").on_click(lambda e: self.show_help())
            self.machine = gui.add_dropdown("Machine state", MACHINE_STATES, initial_value=session.machine_state)
            self.machine.on_update(lambda e: self._from_user(e, lambda: session.set_machine_state(self.machine.value)))

        with gui.add_folder("Inputs"):
            # Per DOF a slider (the thumb acts at once) and a number box (applied on Enter or blur).
            self.numbers = NumberBoxes(client)
            self.dof_boxes: list[NumberBox] = []
            for i, name in enumerate(DOF_NAMES):
                lo, hi = float(p.dof_min[i]), float(p.dof_max[i])
                box = self.numbers.add(f"{name} ({DOF_UNITS[i]})", lo, hi, 0.001, float(session.target[i]),
                                       functools.partial(self._set_dof, i), self._refused, 4)  # fmt: skip
                self.dof_boxes.append(box)
            self.sliders: list[viser.GuiSliderHandle] = [box.slider for box in self.dof_boxes]
            self.step_m = gui.add_number("step (m)", session.settings.step_m, min=0.001, max=0.2, step=0.001)
            self.step_rad = gui.add_number("step (rad)", session.settings.step_rad, min=0.001, max=0.3, step=0.001)
            self.step_m.on_update(lambda e: self._set_step("step_m", self.step_m, 0.001, 0.2))
            self.step_rad.on_update(lambda e: self._set_step("step_rad", self.step_rad, 0.001, 0.3))

        self.joystick = JoystickPanel(gui, session, joystick, self._notify)
        self.network = NetworkPanel(gui, session, network[0], network[1], self._notify)

        with gui.add_folder("Ride file"):
            self.upload = gui.add_upload_button(f"Upload ride (.ride, .csv; up to {UPLOAD_LIMIT >> 20} MB)")
            self.upload.on_upload(self._upload)
            self.transport = gui.add_button_group("Playback", ("Play", "Pause", "Stop"))
            transport = lambda: self._ride_value(self.transport.value.lower())  # noqa: E731
            self.transport.on_click(lambda e: self._from_user(e, transport))
            self.loop = gui.add_checkbox("Loop", False)
            self.loop.on_update(lambda e: self._from_user(e, lambda: session.ride("loop", self.loop.value)))
            ride_value = functools.partial(functools.partial, self._ride_value)
            self.speed_box = self.numbers.add("Speed (x)", 0.25, 4.0, 0.25, 1.0, ride_value("speed"), self._refused, 2)
            self.seek_box = self.numbers.add("Time (s)", 0.0, 1.0, 0.1, 0.0, ride_value("seek"), self._refused, 1)
            self.ride_speed, self.seek = self.speed_box.slider, self.seek_box.slider
            self.ride_clock = gui.add_html("")
        with gui.add_folder("Recording"):
            self.record = gui.add_button("Start recording")
            self.record.on_click(lambda e: self._from_user(e, self.toggle_recording))
            self.download_csv = gui.add_button("Download recording (CSV)", disabled=True)
            self.download_bin = gui.add_button("Download recording (Moog 16-bit)", disabled=True)
            self.download_csv.on_click(lambda e: self._from_user(e, lambda: self._download("csv")))
            self.download_bin.on_click(lambda e: self._from_user(e, lambda: self._download("binary")))
            self._recorded = None
        self._ride_shown = None
        self._ride_note = ""  # why a fresh tab's ride plays from mid-way (until the trainee acts on it)
        self._unguard = guard_uploads(client, UPLOAD_LIMIT, self._upload_refused)

        with gui.add_folder("Scaling and warnings"):
            self.scaling = gui.add_checkbox("DOF scaling", session.settings.scaling)
            self.method = gui.add_dropdown("Scaling method", SCALING_METHODS, initial_value=session.settings.method)
            self.coding = gui.add_checkbox("Colour coding", session.settings.color_coding)
            self.scaling.on_update(lambda e: session.set_scaling(self.scaling.value))
            self.method.on_update(lambda e: session.set_scaling(session.settings.scaling, self.method.value))
            self.coding.on_update(lambda e: session.set_setting("color_coding", bool(self.coding.value)))

        with gui.add_folder("Display"):
            self.toggles = {}
            for part in OPTIONAL_PARTS:
                box = gui.add_checkbox(f"Show {part}", True)
                box.on_update(lambda e, part=part, box=box: scene.set_visible(part, box.value))
                self.toggles[part] = box

        # The info blocks of the paper's Figure 4 corners, in a window floating at the top left.
        self.info = gui.add_panel()
        with self.info.add_tab("Status"):
            # One control for the three blocks (the page shows each in its own div, as three
            # controls did): a refresh that changes them is one message, not three.
            self.status = gui.add_html("")
        self.info.float(x=12, y=12, width=330)
        self.plots = PlotPanel(client, session, self._notify, chart_budget, self.jobs)

        for key, dof in HOTKEYS:
            gui.add_command(f"{DOF_NAMES[dof]} +", hotkey=key).on_trigger(lambda e, dof=dof: self._press(dof, +1))
            gui.add_command(f"{DOF_NAMES[dof]} -", hotkey=key, modifier="shift").on_trigger(
                lambda e, dof=dof: self._press(dof, -1)
            )
        gui.add_command("Camera home", hotkey=CAMERA_HOTKEY).on_trigger(lambda e: self.camera_home())
        self.camera_home()
        self._tell_mid_way_start()

    def _tell_mid_way_start(self) -> None:
        """The server may start a tab's ride playing from mid-way (`nvmp serve --play` starts each
        tab at a different moment): say so once, and in the ride clock until the trainee acts."""
        p = self.session.playback
        if p is None or not p.playing or p.time_s < 0.05:
            return
        self._ride_note = f"started at {p.time_s:.0f} s so that every tab shows a different moment"
        self.client.add_notification(
            f"{p.title}: playing from {p.time_s:.0f} s",
            f"The ride plays on a loop from {p.time_s:.0f} s so that every tab shows a different moment. "
            "Stop goes back to its start; Time (s) seeks; the machine state switches to your inputs.",
            color="blue",
            auto_close_seconds=20.0,
        )

    # ---- callbacks -----------------------------------------------------------------------
    def _from_user(self, event: viser.GuiEvent, action: Callable[[], None]) -> None:
        if event.client is not None:
            self.numbers.left_others()  # a number box being edited has been left
        user_only(action, lambda: self._syncing)(event)  # not our own echo of the session's state

    def _command(self, event: viser.GuiEvent, action: Callable[[], None]) -> None:
        self._from_user(event, action)
        self._sync_inputs()

    def _number(self, handle: viser.GuiInputHandle, lo: float, hi: float) -> float | None:
        """A number box's value, or None with a notice in this tab: every value a tab sends is
        checked where it enters (a raw websocket can send NaN, inf or a string to any control)."""
        try:
            value = float(handle.value)
        except (TypeError, ValueError):
            value = math.nan
        if math.isfinite(value) and lo <= value <= hi:
            return value
        self._notify("Value refused", f"{handle.label}: {handle.value!r} is not a number from {lo:g} to {hi:g}")
        return None

    def _set_step(self, name: str, handle: viser.GuiNumberHandle, lo: float, hi: float) -> None:
        value = self._number(handle, lo, hi)
        if value is not None:
            self.session.set_setting(name, value)

    def _refused(self, label: str, value: object, lo: float, hi: float) -> None:
        self._notify("Value refused", f"{label}: {value!r} is not a number from {lo:g} to {hi:g}")

    def _ride_value(self, action: str, value: float | None = None) -> None:
        """Play/Pause/Stop, or a Speed or Time value from its box or thumb (checked and clamped by
        NumberBox)."""
        self._ride_note = ""  # the trainee has taken the ride in hand
        self.session.ride(action, value)

    def _set_dof(self, dof: int, value: float) -> None:
        """A DOF value from its box or thumb: the session takes over from another machine state
        where the platform is, and clamps to the software limits."""
        self.session.set_dof(dof, value)
        self._sync_inputs()

    def _press(self, dof: int, direction: int) -> None:
        self.session.press(dof, direction)
        self._sync_inputs()

    def _sync_inputs(self) -> None:
        """Show the session's target in the DOF inputs (after a hotkey, a clamp, a park); a box
        being edited keeps what the trainee types."""
        target = self.session.target.copy()
        self._shown_target = target
        for i, box in enumerate(self.dof_boxes):
            box.show(float(target[i]))

    def _show_pose(self, commanded: np.ndarray) -> None:
        """While another machine state drives: the DOF inputs follow the commanded pose (at the
        panel's rate; only changed values are sent), so taking over starts from what they show."""
        self._shown_target = np.full(6, np.nan)  # back in keyboard: show the target again
        for i, box in enumerate(self.dof_boxes):
            box.show(float(commanded[i]), 4)

    def set_chart_view(self, view: str) -> None:
        """corner (one chart), large (all charts) or off."""
        if view not in ("corner", "large", "off"):
            raise ValueError(f"unknown chart view {view!r}")
        if view == "off":
            self.plots.set_shown(False)
        elif view == "large":
            self.plots.large.value = True
            self.plots.set_shown(True)

    def camera_home(self) -> None:
        camera = self.client.camera
        camera.position = CAMERA_HOME["position"]
        camera.look_at = CAMERA_HOME["look_at"]
        camera.up_direction = CAMERA_HOME["up_direction"]

    # ---- ride files and recordings -------------------------------------------------------------
    def _upload_refused(self, filename: str, reason: str) -> None:
        self._notify("Ride rejected", f"{filename}: {reason} (a 45-minute ride is about 2 MB binary, 15 MB CSV).")

    def _notify(self, title: str, body: str, error: bool = True) -> None:
        self.client.add_notification(
            title, body, color="red" if error else "green", auto_close_seconds=None if error else 6.0
        )

    def _upload(self, event: viser.GuiEvent) -> None:
        """Decode an uploaded ride in a worker process (nvmp/io/jobs.py), then load it."""
        upload = self.upload.value
        forget_upload(self.upload)  # viser would keep the bytes until the next upload
        if upload is None:
            return
        name, platform = upload.name, self.session.platform

        def done(ride: object, error: Exception | None) -> None:
            if self.closed:
                return  # the tab closed while its ride was decoded: nothing to load it into
            if error is not None:
                reason = str(error) if isinstance(error, RideError | ValueError) else f"{type(error).__name__}: {error}"
                self._notify("Ride rejected", reason)
                return
            try:
                playback = Playback(ride.dofs, rate_hz=ride.rate_hz, title=ride.title or Path(name).stem)
            except ValueError as exc:
                self._notify("Ride rejected", f"{name}: {exc}")
                return
            self.session.load_ride(playback)
            loaded = f"{playback.title}: {playback.frames} frames, {playback.duration_s:.1f} s"
            self._notify("Ride loaded", loaded, False)

        try:
            decode = functools.partial(decode_upload, max_bytes=UPLOAD_LIMIT)  # picklable: runs in a worker
            self.jobs.submit(self.session.id, decode, name, upload.content, platform, done=done)
        except BusyError as exc:
            self._notify("Ride not loaded", f"{name}: {exc}")

    def toggle_recording(self) -> None:
        with self._record_lock:
            self._toggle_recording()

    def _toggle_recording(self) -> None:
        if self.session.recorder is None:
            if self.recordings is None:
                self._notify("Recording unavailable", "this server was started without a recordings folder")
                return
            try:
                recorder = Recorder(self.recordings, self.session.id, rate_hz=60.0)
            except OSError as exc:
                self._notify("Recording failed", str(exc))
                return
            self.session.start_recording(recorder)
            self.record.label = "Stop recording"
        else:
            recorder = self.session.stop_recording()
            self.record.label = "Start recording"
            self._recorded = recorder.path if recorder else None
            self.download_csv.disabled = self.download_bin.disabled = self._recorded is None
            if recorder:
                self._notify("Recording saved", f"{recorder.frames} frames ({recorder.duration_s:.1f} s) in "
                             f"{recorder.path}", False)  # fmt: skip

    def _download(self, fmt: str) -> None:
        if self._recorded is None:
            return
        path = self._recorded
        try:
            if fmt == "csv":
                self.client.send_file_download(path.name, path.read_bytes(), save_immediately=True)
            else:
                ride = read_ride(path, self.session.platform)
                data = encode_binary(ride, self.session.platform)
                self.client.send_file_download(path.with_suffix(".ride").name, data, save_immediately=True)
        except (OSError, RideError) as exc:
            self._notify("Download failed", str(exc))

    def show_help(self) -> None:
        with self.client.gui.add_modal("NVMP help") as modal:
            self.client.gui.add_markdown(help_markdown(self.session.settings.step_m, self.session.settings.step_rad))
            self.client.gui.add_button("Close").on_click(lambda e: modal.close())

    def close(self) -> None:
        """The tab closed: drop the upload guard and whatever upload viser still keeps."""
        self.closed = True
        self._unguard()
        forget_upload(self.upload)
        self._ride_shown = None  # the ride (up to ~130 MB decoded) must not wait for the GC
        self.plots.close()

    # ---- info panels ---------------------------------------------------------------------
    def refresh(self, report: FrameReport, now: float, force: bool = False) -> None:
        """Update the info panels (rates in the module docstring; only changed text is sent)."""
        self.plots.refresh(now)
        interactive = now - self.session.last_input < INTERACTIVE_S
        rate = PANEL_HZ_INTERACTIVE if interactive else PANEL_HZ_PASSIVE
        flipped = report.danger != self._last_danger or report.violated != self._last_violated
        if not (force or flipped) and now - self._last_panel < 1.0 / rate:
            return
        self._last_panel = now
        self._last_danger, self._last_violated = report.danger, report.violated
        if self.session.machine_state != self.machine.value:
            self._syncing = True
            self.machine.value = self.session.machine_state
            self._syncing = False
        if self.session.machine_state != "keyboard":
            self._show_pose(report.commanded)
        elif not np.array_equal(self.session.target, self._shown_target):
            self._sync_inputs()  # the target changed without the inputs (a command, a clamp)
        while self.session.notices:
            self._notify("Notice", self.session.notices.pop(0))
        self._refresh_ride()
        self.joystick.refresh()
        self.network.refresh()
        parts = self._info_parts
        parts["status"] = status_html(self.session, report)
        parts["pistons"] = pistons_html(self.session, report)
        if force or now - self._last_timing >= 1.0:
            self._last_timing = now
            parts["timing"] = timing_html(self.session, self._stats())
        self._set("status", self.status, "".join(f"<div>{text}</div>" for text in parts.values()))

    def _refresh_ride(self) -> None:
        p = self.session.playback
        if p is None:
            return
        if self._ride_shown is not p:  # a new ride: the Time slider spans it
            self._ride_shown = p
            self.seek_box.set_range(0.0, max(p.duration_s, 0.1))
        self.seek_box.show(p.time_s, 1)
        self.speed_box.show(p.speed, 2)
        self._syncing = True
        try:
            self.loop.value = p.loop  # e.g. --play loops the offered ride
        finally:
            self._syncing = False
        state = html.escape(ride_state_text(self.session))
        text = f"{html.escape(p.title)}: {p.time_s:.1f} / {p.duration_s:.1f} s, {state}"
        if self._ride_note and self.session.machine_state == "ride file":
            text += f"<br>{html.escape(self._ride_note)}"
        self._set("ride", self.ride_clock, f'<div style="font-size:0.85em">{text}</div>')

    def _set(self, key: str, handle: viser.GuiHtmlHandle, text: str) -> None:
        if self._texts.get(key) != text:
            self._texts[key] = text
            handle.content = text


def _swatch(color: str) -> str:
    return f'<span style="display:inline-block;width:0.9em;height:0.9em;background:{color};border-radius:2px"></span>'


def pistons_html(session: Session, report: FrameReport) -> str:
    p = session.platform
    rows = []
    for i, letter in enumerate(p.letters):
        length = float(report.lengths[i])
        margin = min(length - p.leg_min, p.leg_max - length)
        warn = ' style="color:#d11"' if report.out_of_range[i] else ""
        rows.append(
            f"<tr{warn}><td>{_swatch(p.colors[i])} {html.escape(letter)}</td><td>{length:.4f}</td>"
            f"<td>{margin * 1000:+.1f}</td><td>{float(report.input_lengths[i]):.4f}</td></tr>"
        )
    return (
        '<table style="width:100%;font-size:0.85em;font-family:monospace">'
        "<tr><th>leg</th><th>length m</th><th>margin mm</th><th>input m</th></tr>"
        + "".join(rows)
        + f'</table><div style="font-size:0.8em">limits {p.leg_min:.3f} .. {p.leg_max:.3f} m</div>'
    )


def status_html(session: Session, report: FrameReport) -> str:
    scaling = f"on ({session.settings.method})" if session.settings.scaling else "off"
    frame = (
        f"scaled: {report.cycles} cycles, dml {report.dml:.2f}, kept {report.factor * 100:.0f} %"
        if report.violated and session.settings.scaling and session.settings.method == "heuristic"
        else f"scaled: kept {report.factor * 100:.1f} %"
        if report.violated and session.settings.scaling
        else "out of range (not scaled)"
        if report.violated
        else "legal"
    )
    warning = ("DANGER" if report.danger else "clear") if session.settings.color_coding else "off"
    dofs = " ".join(f"{v:+.3f}" for v in report.dofs)
    rows = [
        ("ride file", session.playback.title if session.playback is not None else "none"),
        ("DOF scaling", scaling),
        ("this frame", frame + (" (excess)" if report.excess else "")),
        ("machine state", machine_state_text(session)),
        ("recording", f"{session.recorder.duration_s:.0f} s" if session.recorder is not None else "off"),
        ("colour warning", warning),
        ("leg forces", forces_text(session, report)),
        ("rider's head", head_text(report)),
        ("display mode", "mono"),
        ("pose", dofs),
    ]
    return (
        '<table style="font-size:0.85em">'
        + "".join(f"<tr><td><b>{html.escape(k)}</b></td><td>{html.escape(v)}</td></tr>" for k, v in rows)
        + "</table>"
    )


_FORCES = GROUPS["leg_force"][0]
_HEAD = GROUPS["head_specific_force"][0]


def forces_text(session: Session, report: FrameReport) -> str:
    forces = report.telemetry[_FORCES]
    text = f"{forces.min() / 1000:+.2f} .. {forces.max() / 1000:+.2f} kN"
    return text + (" OVER LIMIT" if report.force_over else "")


def head_text(report: FrameReport) -> str:
    f = report.telemetry[_HEAD]
    return f"{float(np.linalg.norm(f)):.2f} g (x {f[0]:+.2f}, y {f[1]:+.2f}, z {f[2]:+.2f})"


def ride_state_text(session: Session) -> str:
    """What the loaded ride does, truthfully: only the ride file machine state plays it."""
    p = session.playback
    speed = f"{p.speed:g}x"
    if session.machine_state != "ride file":
        return f"loaded, not driving (machine state {session.machine_state}); Play drives it"
    state = "playing" if p.playing else ("finished" if p.finished else "paused")
    if p.playing and session.phase is Phase.RISING:
        return f"{state} from neutral: the platform is rising to it, {speed}"
    if p.playing and session.phase is not Phase.NORMAL:
        return f"{state}, held: the platform parks; Proceed to neutral or Play goes on"
    return f"{state}, {speed}"


def machine_state_text(session: Session) -> str:
    if session.machine_state == "network":
        source = session.network
        return f"network: {source.label}" if source is not None else "network: no source selected"
    if session.machine_state != "joystick":
        return session.machine_state
    if session.stick.device is not None:
        mode = session.stick.command.mapping.mode if session.stick.command is not None else ""
        return f"joystick: {session.stick.device.name} ({mode})"
    if session.stick.lost is not None:
        return "joystick: unplugged, holding then to neutral"
    return "joystick: no device selected"


def timing_html(session: Session, stats: dict) -> str:
    return (
        '<table style="font-size:0.85em">'
        f"<tr><td><b>simulation time</b></td><td>{session.sim_time:.1f} s</td></tr>"
        f"<tr><td><b>frame rate</b></td><td>{stats.get('rate_hz', 0.0):.1f} Hz</td></tr>"
        f"<tr><td><b>frame work</b></td><td>{stats.get('work_ms_p50', 0.0):.2f} ms "
        f"(p99 {stats.get('work_ms_p99', 0.0):.2f})</td></tr>"
        f"<tr><td><b>tick lateness p99</b></td><td>{stats.get('lateness_ms_p99', 0.0):.2f} ms</td></tr>"
        f"<tr><td><b>trainees</b></td><td>{stats.get('sessions', 0)}</td></tr>"
        "</table>"
    )
