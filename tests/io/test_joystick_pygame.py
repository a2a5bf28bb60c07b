"""The real pygame backend, headless, against SDL2 virtual joysticks (tests/sdl_virtual.py): no hardware.

One backend per module (pygame's joystick subsystem is process-global); every test unplugs its
virtual devices and drains the events, so nothing leaks into the next test.
"""

import os
import subprocess
import sys

import pytest
from sdl_virtual import VirtualJoystick, detach_all

from nvmp.formats.joystick_device import DeviceEvent
from nvmp.io.joystick_pygame import JoystickUnavailable, PygameBackend

STEP = 1 / 32767  # one Sint16 step


class Rig:
    def __init__(self):
        self.backend = PygameBackend()


@pytest.fixture(scope="module")
def rig():
    r = Rig()
    yield r
    detach_all()
    r.backend.close()


@pytest.fixture
def backend(rig):
    yield rig.backend
    detach_all()
    rig.backend.poll()  # drain the REMOVED events of whatever the test left plugged in


def plug(name="Test stick", axes=6, buttons=12, hats=0):
    vj = VirtualJoystick()
    vj.attach(name, axes, buttons, hats)
    return vj


def only(events: list[DeviceEvent], kind: str) -> DeviceEvent:
    assert [e.kind for e in events] == [kind], events
    return events[0]


def test_headless_backend_starts_with_no_devices(backend):
    # First in the file, and every other test unplugs its devices: nothing may be left over.
    assert backend.poll() == []
    assert backend.devices() == []
    assert backend.state(0) is None
    assert backend.poll() == []


def test_attached_device_is_added_with_its_name_and_counts(backend):
    vj = plug("NVMP Flight Stick", axes=3, buttons=5, hats=1)
    added = only(backend.poll(), "added").device  # attach posts the event at once: one poll suffices
    assert added.instance_id == vj.instance_id
    assert (added.name, added.axes, added.buttons, added.hats) == ("NVMP Flight Stick", 3, 5, 1)
    assert added.guid and added.guid != "0" * 32
    assert backend.devices() == [added]
    state = backend.state(added.instance_id)
    assert state.axes == (0.0, 0.0, 0.0) and state.buttons == (False,) * 5
    assert backend.poll() == []


def test_axes_and_buttons_reach_state_after_poll(backend):
    vj = plug(axes=4, buttons=3)
    iid = only(backend.poll(), "added").device.instance_id
    vj.set_axis(0, 0.5)
    vj.set_button(1, True)
    # SDL only applies virtual inputs on an update, which poll()'s event pump runs.
    assert backend.state(iid).axes[0] == 0.0
    assert backend.poll() == []
    state = backend.state(iid)
    assert state.axes[0] == pytest.approx(0.5, abs=STEP)
    assert state.buttons == (False, True, False)

    for axis, value in enumerate((-1.0, 1.0, -0.3, 0.123456)):
        vj.set_axis(axis, value)
    backend.poll()
    axes = backend.state(iid).axes
    assert axes == pytest.approx((-1.0, 1.0, -0.3, 0.123456), abs=STEP)
    assert all(-1.0 <= a <= 1.0 for a in axes)
    vj.set_button(1, False)
    backend.poll()
    assert backend.state(iid).buttons == (False, False, False)


def test_detach_is_removed_and_state_becomes_none(backend):
    vj = plug()
    info = only(backend.poll(), "added").device
    vj.set_axis(2, 0.75)
    vj.set_button(0, True)
    backend.poll()
    vj.detach()
    # Unplugged but not yet polled: still answers (recentred by SDL), never raises.
    stale = backend.state(info.instance_id)
    assert stale is None or (not any(stale.buttons) and not any(stale.axes))
    assert only(backend.poll(), "removed").device == info
    assert backend.state(info.instance_id) is None
    assert backend.devices() == []
    assert backend.poll() == []


def test_replug_is_a_new_device_with_a_new_instance_id(backend):
    first = plug("Replug stick")
    old = only(backend.poll(), "added").device
    first.detach()
    only(backend.poll(), "removed")
    second = plug("Replug stick")
    new = only(backend.poll(), "added").device
    assert new.instance_id == second.instance_id != old.instance_id
    assert new.guid == old.guid  # same model, so mappings keyed by GUID still apply
    assert backend.state(old.instance_id) is None
    assert backend.state(new.instance_id) is not None


def test_removing_the_first_of_two_leaves_the_second_readable(backend):
    a, b = plug("Stick A", axes=2, buttons=2), plug("Stick B", axes=3, buttons=4)
    added = backend.poll()
    assert [(e.kind, e.device.name) for e in added] == [("added", "Stick A"), ("added", "Stick B")]
    ida, idb = (e.device.instance_id for e in added)
    a.detach()
    assert only(backend.poll(), "removed").device.instance_id == ida
    # B's device index moved from 1 to 0; its instance id did not.
    assert b.device_index() == 0
    b.set_axis(2, -0.25)
    b.set_button(3, True)
    backend.poll()
    state = backend.state(idb)
    assert state.axes == pytest.approx((0.0, 0.0, -0.25), abs=STEP)
    assert state.buttons == (False, False, False, True)
    assert backend.state(ida) is None
    assert [d.instance_id for d in backend.devices()] == [idb]


def test_unknown_instance_id_is_none(backend):
    assert backend.state(-1) is None
    assert backend.state(10**6) is None


def test_close_is_idempotent_and_a_new_backend_finds_devices_already_present(rig):
    old = plug("Dies with the subsystem")
    rig.backend.poll()
    rig.backend.close()
    rig.backend.close()
    assert rig.backend.poll() == [] and rig.backend.devices() == [] and rig.backend.state(0) is None
    # SDL_JoystickQuit destroyed the virtual device; the fixture notices instead of using a freed pointer.
    with pytest.raises(RuntimeError):
        old.set_axis(0, 0.5)
    old.detach()

    import pygame

    assert not pygame.joystick.get_init()
    pygame.joystick.init()  # re-init works; plug a device in before the backend exists
    early = plug("Plugged before start", axes=2, buttons=2)
    rig.backend = PygameBackend()
    # Reported once, although both the start-up scan and the queued JOYDEVICEADDED see it.
    added = only(rig.backend.poll(), "added").device
    assert (added.instance_id, added.name) == (early.instance_id, "Plugged before start")
    assert rig.backend.poll() == []
    early.set_axis(1, 0.5)
    rig.backend.poll()
    assert rig.backend.state(added.instance_id).axes == pytest.approx((0.0, 0.5), abs=STEP)
    early.detach()
    only(rig.backend.poll(), "removed")


def _run(code: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], env={**os.environ, **env}, capture_output=True, text=True, timeout=30
    )


def test_importing_nvmp_does_not_load_pygame():
    done = _run("import sys, nvmp, nvmp.io.joystick_pygame; print('pygame' in sys.modules)")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"


def test_sdl_init_failure_is_joystick_unavailable():
    code = (
        "from nvmp.io.joystick_pygame import JoystickUnavailable, PygameBackend\n"
        "try:\n    PygameBackend()\nexcept JoystickUnavailable as exc:\n    print('unavailable:', exc)\n"
    )
    done = _run(code, SDL_VIDEODRIVER="no-such-driver")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("unavailable: SDL joystick init failed:")
    assert len(done.stdout.strip().splitlines()) == 1
    assert issubclass(JoystickUnavailable, RuntimeError)


def test_end_to_end_virtual_device_drives_a_platform_through_plug_unplug_replug(backend, platform):
    """SDL virtual joystick -> pygame backend -> joystick service -> session -> 60 Hz simulation."""
    import numpy as np

    from nvmp.core.dofs import PITCH, ROLL
    from nvmp.io.joystick import JoystickService
    from nvmp.sim.session import JOYSTICK_HOLD_S, Phase, Session
    from nvmp.sim.simulation import Simulation

    p = platform
    service = JoystickService(lambda: backend)  # polled by hand: every SDL call on this thread
    service.open()
    sim = Simulation(p)
    session = sim.add(Session(p))

    def run(seconds):
        for _ in range(round(seconds * 60)):
            service.poll_once()
            sim.step()

    run(3.0)  # risen to neutral
    vj = plug("NVMP Virtual Stick", axes=2, buttons=4)
    service.poll_once()
    (device,) = service.devices()
    assert device.name == "NVMP Virtual Stick"
    assert service.claim(session, device.instance_id).name == "Generic 2-axis stick"
    vj.set_axis(0, 1.0)  # hard right
    vj.set_axis(1, -0.5)  # half forward
    run(3.0)
    assert session.pose[ROLL] == pytest.approx(p.dof_max[ROLL], rel=1e-3)
    assert session.pose[PITCH] > 0.1
    moved = session.pose.copy()
    # Button 1 parks (the generic preset): one press, the platform settles.
    vj.set_button(1, True)
    run(0.2)
    vj.set_button(1, False)
    run(12.0)
    assert session.phase is Phase.PARKED
    # Back into the joystick state; unplug mid-motion: hold, then neutral, with a notice.
    session.set_machine_state("joystick")
    run(5.0)
    np.testing.assert_allclose(session.pose, moved, atol=1e-3)
    vj.detach()
    run(JOYSTICK_HOLD_S * 0.5)
    assert session.stick.device is None and "unplugged" in session.notices[-1]
    run(8.0)
    np.testing.assert_allclose(session.pose, p.neutral, atol=1e-12)
    # Replugged: a new instance id, nothing moves until it is selected again.
    vj2 = plug("NVMP Virtual Stick", axes=2, buttons=4)
    vj2.set_axis(0, -1.0)
    run(0.5)
    (again,) = service.devices()
    assert again.instance_id != device.instance_id
    np.testing.assert_allclose(session.pose, p.neutral, atol=1e-12)
    service.claim(session, again.instance_id)
    run(3.0)
    assert session.pose[ROLL] == pytest.approx(p.dof_min[ROLL], rel=1e-3)
