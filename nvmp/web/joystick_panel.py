"""One tab's Joystick folder: pick a device, see its axes and buttons live, edit and save its mapping.

Every control changes the session's mapping (a new immutable `Mapping` each time) through the
session; the joystick service feeds the device's inputs, the 60 Hz loop turns them into motion.
"""

from __future__ import annotations

import html
from collections.abc import Callable
from dataclasses import replace

import viser

from nvmp.core.dofs import DOF_NAMES
from nvmp.formats.joystick_device import DeviceInfo, DeviceState
from nvmp.formats.joystick_mapping import (
    BUTTON_ACTIONS,
    MAX_DEAD_ZONE,
    MAX_GAIN,
    MODES,
    PRESETS,
    Mapping,
    validate_mapping,
)
from nvmp.io.joystick import JoystickService
from nvmp.sim.session import Session
from nvmp.web.gui_events import user_only

NO_DEVICE = "none"
NO_DOF = "none"
NO_BUTTON = "none"
MAX_EDIT_AXES = 16  # the editor's axis list; a device with more keeps them unmapped


def device_label(device: DeviceInfo) -> str:
    return f"{device.name} (#{device.instance_id})"


class JoystickPanel:
    def __init__(
        self,
        gui: viser.GuiApi,
        session: Session,
        service: JoystickService | None,
        notify: Callable[[str, str, bool], None],
    ) -> None:
        self.session, self.service, self._notify = session, service, notify
        self._syncing = False
        self._devices: list[DeviceInfo] = []
        self._shown_mapping: Mapping | None = None
        self._live_text = ""
        with gui.add_folder("Joystick", expand_by_default=False):
            self.live = gui.add_html(self._availability())
            self.device = gui.add_dropdown("Device", (NO_DEVICE,), initial_value=NO_DEVICE)
            self.device.on_update(self._user(self._select_device))
            self.mode = gui.add_dropdown("Mode", MODES, initial_value="position")
            self.mode.on_update(self._user(lambda: self._edit(mode=self.mode.value)))
            self.preset = gui.add_dropdown("Preset", tuple(PRESETS), initial_value=next(iter(PRESETS)))
            gui.add_button("Apply preset").on_click(self._user(self._apply_preset))
            self.axis = gui.add_dropdown("Edit axis", tuple(f"axis {i}" for i in range(MAX_EDIT_AXES)))
            self.axis.on_update(self._user(self._show_axis))
            self.drives = gui.add_dropdown("drives", (NO_DOF, *DOF_NAMES), initial_value=NO_DOF)
            self.invert = gui.add_checkbox("invert", False)
            self.pedal = gui.add_checkbox("pedal (one-sided)", False)
            self.gain = gui.add_slider("gain", 0.0, MAX_GAIN, 0.05, 1.0)
            self.dead_zone = gui.add_slider("dead zone", 0.0, MAX_DEAD_ZONE, 0.01, 0.05)
            self.expo = gui.add_slider("expo", 0.0, 1.0, 0.05, 0.0)
            for handle in (self.drives, self.invert, self.pedal, self.gain, self.dead_zone, self.expo):
                handle.on_update(self._user(self._edit_axis))
            self.buttons = {}
            for action in BUTTON_ACTIONS:
                handle = gui.add_dropdown(f"{action} button", (NO_BUTTON,), initial_value=NO_BUTTON)
                handle.on_update(self._user(lambda action=action: self._edit_button(action)))
                self.buttons[action] = handle
            gui.add_button("Recenter").on_click(self._user(lambda: session.joystick_button("recenter")))
            gui.add_button("Save mapping").on_click(self._user(self._save))
        if service is not None:
            self.devices_changed(service.devices())

    # ---- plumbing -----------------------------------------------------------------------------
    def _user(self, action: Callable[[], None]) -> Callable[[viser.GuiEvent], None]:
        return user_only(action, lambda: self._syncing)

    def _availability(self) -> str:
        if self.service is None:
            return _note("Joystick input is off on this server.")
        if self.service.unavailable:
            return _note(f"Joystick input unavailable: {html.escape(self.service.unavailable)}")
        if not self._devices:
            return _note("No joystick found. Plug one into the server machine; it appears here.")
        return _note("Select a device to drive this platform with it.")

    def _mapping(self) -> Mapping | None:
        command = self.session.stick.command
        return command.mapping if command is not None and self.session.stick.device is not None else None

    # ---- devices ------------------------------------------------------------------------------
    def devices_changed(self, devices: list[DeviceInfo]) -> None:
        """The service's device list changed (any thread)."""
        self._devices = list(devices)
        options = (NO_DEVICE, *(device_label(d) for d in devices))
        self._syncing = True
        try:
            current = self.session.stick.device
            self.device.options = options
            self.device.value = device_label(current) if current is not None and current in devices else NO_DEVICE
        finally:
            self._syncing = False
        self._live_text = ""

    def _select_device(self) -> None:
        if self.service is None:
            return
        label = self.device.value
        if label == NO_DEVICE:
            self.service.release(self.session)
            return
        device = next((d for d in self._devices if device_label(d) == label), None)
        try:
            if device is None:
                raise LookupError("that joystick is no longer connected")
            self.service.claim(self.session, device.instance_id)
        except LookupError as exc:
            self._notify("Joystick", str(exc), True)
            self._syncing = True
            current = self.session.stick.device
            self.device.value = device_label(current) if current is not None else NO_DEVICE
            self._syncing = False
            return
        self._show_mapping(force=True)

    # ---- mapping edits -------------------------------------------------------------------------
    # viser does not range-check what a client sends (a slider can send NaN, a dropdown any
    # string), so every edit goes through validate_mapping: an invalid one is refused with one
    # message and the controls show the mapping in use again.
    def _change(self, build: Callable[[Mapping], Mapping], missing_device_message: bool = False) -> bool:
        """Apply `build(mapping in use)` if the result is valid; False if refused."""
        mapping = self._mapping()
        if mapping is None:
            if missing_device_message:
                self._notify("Joystick", "select a device first", True)
            return False
        try:
            edited = validate_mapping(build(mapping), source="this edit")
        except (ValueError, TypeError, KeyError, IndexError) as exc:  # MappingError is a ValueError
            reason = " ".join(str(exc).split()) or type(exc).__name__
            self._notify("Mapping edit refused", f"{reason}; the previous value is kept", True)
            self._show_mapping(force=True)
            return False
        self.session.set_joystick_mapping(edited)
        return True

    def _edit(self, **changes: object) -> None:
        self._change(lambda mapping: replace(mapping, **changes), missing_device_message=True)

    def _apply_preset(self) -> None:
        def build(mapping: Mapping) -> Mapping:
            if self.preset.value not in PRESETS:
                raise ValueError(f"no preset {self.preset.value!r}")
            return PRESETS[self.preset.value]

        if self._change(build, missing_device_message=True):
            self._show_mapping(force=True)

    def _axis_index(self) -> int:
        """The axis being edited; ValueError for a value the dropdown never offered."""
        if self.axis.value not in self.axis.options:
            raise ValueError(f"no {self.axis.value!r} to edit")
        return int(self.axis.value.split()[1])

    def _edit_axis(self) -> None:
        def build(mapping: Mapping) -> Mapping:
            if self.drives.value != NO_DOF and self.drives.value not in DOF_NAMES:
                raise ValueError(f"no DOF {self.drives.value!r}")
            dof = None if self.drives.value == NO_DOF else DOF_NAMES.index(self.drives.value)
            return mapping.with_axis(
                self._axis_index(),
                dof=dof,
                invert=bool(self.invert.value),
                pedal=bool(self.pedal.value),
                gain=float(self.gain.value),
                dead_zone=float(self.dead_zone.value),
                expo=float(self.expo.value),
            )

        self._change(build)

    def _edit_button(self, action: str) -> None:
        def build(mapping: Mapping) -> Mapping:
            value = self.buttons[action].value
            if value != NO_BUTTON and not (isinstance(value, str) and value.isdecimal()):
                raise ValueError(f"{action} button: no button {value!r}")
            return mapping.with_button(action, None if value == NO_BUTTON else int(value))

        self._change(build)

    def _save(self) -> None:
        mapping, device = self._mapping(), self.session.stick.device
        if mapping is None or device is None or self.service is None:
            self._notify("Joystick", "select a device first", True)
            return
        try:
            path = self.service.save_mapping(device, mapping)
        except (OSError, ValueError) as exc:  # ValueError: MappingError, a mapping that is not valid
            self._notify("Mapping not saved", " ".join(str(exc).split()) or type(exc).__name__, True)
            return
        self._notify("Mapping saved", f"{mapping.name} for {device.name} in {path}", False)

    def _show_axis(self) -> None:
        mapping = self._mapping()
        if mapping is None:
            return
        self._syncing = True
        try:
            if self.axis.value not in self.axis.options:
                self.axis.value = "axis 0"  # a value the dropdown never offered
            axis = mapping.axis(self._axis_index())
            self.drives.value = NO_DOF if axis.dof is None else DOF_NAMES[axis.dof]
            self.invert.value, self.pedal.value = axis.invert, axis.pedal
            self.gain.value, self.dead_zone.value, self.expo.value = axis.gain, axis.dead_zone, axis.expo
        finally:
            self._syncing = False

    def _show_mapping(self, force: bool = False) -> None:
        """Controls follow the session's mapping (after a select, a preset, a recenter)."""
        mapping = self._mapping()
        if mapping is None or (mapping is self._shown_mapping and not force):
            return
        self._shown_mapping = mapping
        device = self.session.stick.device
        self._syncing = True
        try:
            self.mode.value = mapping.mode
            if mapping.name in PRESETS:
                self.preset.value = mapping.name
            elif self.preset.value not in PRESETS:
                self.preset.value = next(iter(PRESETS))
            n_axes = min(MAX_EDIT_AXES, max(1, device.axes if device else len(mapping.axes)))
            self.axis.options = tuple(f"axis {i}" for i in range(n_axes))
            if self.axis.value not in self.axis.options:
                self.axis.value = "axis 0"
            n_buttons = device.buttons if device else 0
            for action, handle in self.buttons.items():
                handle.options = (NO_BUTTON, *(str(b) for b in range(n_buttons)))
                button = mapping.buttons.get(action)
                handle.value = str(button) if button is not None and button < n_buttons else NO_BUTTON
        finally:
            self._syncing = False
        self._show_axis()

    # ---- live view (called at the panel refresh rate) ------------------------------------------
    def refresh(self) -> None:
        self._show_mapping()
        session, service = self.session, self.service
        device = session.stick.device
        if service is None or device is None:
            text = self._availability()
            if session.stick.lost is not None:
                text += _note("The selected joystick was unplugged; select it again when it is back.")
        else:
            state = service.state(device.instance_id)
            text = live_view_html(device, state, session.stick.command.mapping if session.stick.command else None)
        if text != self._live_text:
            self._live_text = text
            self.live.content = text


def _note(text: str) -> str:
    return f'<div style="font-size:0.85em">{text}</div>'


def live_view_html(device: DeviceInfo, state: DeviceState | None, mapping: Mapping | None) -> str:
    """Bars for the axes (with the DOF each drives), dots for the buttons."""
    if state is None:
        return _note(f"{html.escape(device.name)}: waiting for its first input")
    rows = []
    for i, value in enumerate(state.axes):
        axis = mapping.axis(i) if mapping is not None else None
        drives = DOF_NAMES[axis.dof] if axis is not None and axis.dof is not None else "-"
        left = 50 + min(0.0, value) * 50
        width = abs(value) * 50
        rows.append(
            f"<tr><td>{i}</td><td style='width:60%'><div style='position:relative;height:0.7em;background:#e4e8ee'>"
            f"<div style='position:absolute;left:{left:.0f}%;width:{width:.0f}%;height:100%;background:#264a80'>"
            f"</div></div></td><td>{value:+.2f}</td><td>{drives}</td></tr>"
        )
    dots = "".join(
        f"<span title='button {i}' style='display:inline-block;width:0.8em;height:0.8em;margin:1px;"
        f"border-radius:50%;background:{'#d11' if pressed else '#ccd'}'></span>"
        for i, pressed in enumerate(state.buttons)
    )
    mode = f", {mapping.mode} mode, mapping {html.escape(mapping.name)}" if mapping is not None else ""
    return (
        f'<div style="font-size:0.85em"><b>{html.escape(device.name)}</b>{mode}'
        '<table style="width:100%;font-family:monospace">' + "".join(rows) + f"</table>buttons {dots}</div>"
    )
