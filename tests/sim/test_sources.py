"""Input sources (nvmp/sim/sources.py): one interface, each kind's contract."""

import numpy as np
import pytest

from nvmp import default_platform
from nvmp.core.demo_motion import demo_pose
from nvmp.core.dofs import HEAVE, ROLL, SURGE
from nvmp.formats.joystick_device import DeviceInfo, DeviceState
from nvmp.formats.joystick_mapping import PRESETS, JoystickCommand
from nvmp.sim.park import RETURN_SPEED
from nvmp.sim.playback import Playback
from nvmp.sim.sources import (
    JOYSTICK_HOLD_S,
    MACHINE_STATES,
    DemoSource,
    JoystickSource,
    KeyboardSource,
    MachineState,
    NetworkSource,
    RideSource,
    Source,
)

P = default_platform()
DT = 1 / 60
KINDS = (KeyboardSource, DemoSource, RideSource, JoystickSource, NetworkSource)


def test_every_machine_state_has_one_source_kind_and_the_panel_lists_them_in_the_papers_order():
    assert sorted(k.state for k in KINDS) == sorted(MachineState)
    assert MACHINE_STATES == ("keyboard", "demo", "joystick", "ride file", "network")
    assert all(issubclass(k, Source) for k in KINDS)


def test_the_keyboard_holds_its_target_at_its_speed():
    k = KeyboardSource(P.neutral, RETURN_SPEED)
    k.advance(1.0, DT, P.park, True)
    assert np.array_equal(k.target(), P.neutral) and k.speed == RETURN_SPEED and not k.done and k.broken is None


def test_demo_targets_together_equal_each_alone_and_follow_the_session_clock():
    sources = [DemoSource(P, P.neutral, phase) for phase in (0.0, 37.0, 74.0)]
    for s in sources:
        s.advance(12.5, DT, P.neutral, True)
    together = DemoSource.targets(P, sources)
    assert np.allclose(together, [s.target() for s in sources], rtol=0, atol=1e-15)
    assert np.allclose(together[1], demo_pose(P, 12.5 + 37.0))


def test_a_ride_plays_only_while_the_platform_is_driven_and_is_done_at_its_end():
    frames = np.tile(P.neutral, (61, 1))
    frames[:, SURGE] = np.linspace(0, 0.1, 61)
    playback = Playback(frames, rate_hz=60.0)
    playback.play()
    ride = RideSource(playback, P.neutral)
    ride.advance(0.0, 0.5, P.neutral, driving=False)  # parking or rising: the clock waits
    assert playback.position == 0.0
    ride.advance(0.0, 0.5, P.neutral, driving=True)
    assert ride.target()[SURGE] == pytest.approx(0.05) and not ride.done
    ride.advance(0.0, 0.6, P.neutral, driving=True)
    assert ride.target()[SURGE] == pytest.approx(0.1) and ride.done
    empty = RideSource(None, P.neutral)
    empty.advance(0.0, DT, P.park, True)
    assert np.array_equal(empty.target(), P.neutral) and not empty.done  # no ride: it holds


def test_a_joystick_drives_then_unplugged_holds_and_glides_to_neutral():
    device = DeviceInfo(1, "stick", "guid", axes=2, buttons=4)
    stick = JoystickSource(P, P.neutral)
    start = P.neutral.copy()
    start[ROLL] = 0.05
    stick.attach(JoystickCommand(P, PRESETS["Generic 2-axis stick"]), device, start)
    stick.advance(0.0, DT, start, True)
    assert stick.connected is False and np.allclose(stick.target(), start)  # no inputs yet: holds
    stick.feed(DeviceState((1.0, 0.0), (False,) * 4), driving=True)
    stick.advance(DT, DT, start, True)
    assert stick.connected and not np.allclose(stick.target(), start)
    held = stick.target().copy()
    assert stick.unplug(1.0, held) == device and stick.broken is not None
    stick.advance(1.0 + JOYSTICK_HOLD_S / 2, DT, held, True)
    assert np.allclose(stick.target(), held) and stick.speed == 1.0
    stick.advance(1.0 + JOYSTICK_HOLD_S + DT, DT, held, True)
    assert np.array_equal(stick.target(), P.neutral) and stick.speed == RETURN_SPEED


class Stream:
    label = "test stream"

    def __init__(self, replies):
        self.replies = list(replies)

    def follow(self, pose):
        return self.replies.pop(0)


def test_the_network_follows_fresh_frames_holds_where_it_is_when_quiet_and_passes_the_bases_phase():
    aim = P.neutral.copy()
    aim[HEAVE] += 0.05
    here = P.neutral.copy()
    here[HEAVE] += 0.01
    net = NetworkSource(P, Stream([(aim, None), (None, None), (None, "parked"), (aim, "engaged")]), P.neutral)
    assert np.array_equal(net.target(), P.neutral)
    net.advance(0.0, DT, P.neutral, True)
    assert np.array_equal(net.target(), aim) and net.parking is None
    net.advance(0.0, DT, here, True)
    assert np.array_equal(net.target(), here)  # the stream went quiet: hold where the platform is
    net.advance(0.0, DT, P.neutral, True)
    assert net.parking is True and np.array_equal(net.target(), here)
    net.advance(0.0, DT, P.neutral, True)
    assert net.parking is False and np.array_equal(net.target(), aim)
