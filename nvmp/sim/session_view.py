"""What a web worker sees of a session that lives in the real-time core: plain data, no behaviour.

`SessionView` is a snapshot of everything a tab's panels read (machine state, target, phase,
settings, the ride's position, the joystick's device); the core sends one with every answer to
a tab's call and a fresh one when it changed. `FrameRows` is one tick's `FrameReport`s of many
sessions stacked into arrays (one pickle of a few arrays, not N of many small ones), `reports`
gives them back. Both cross the core link (nvmp/io/core_link.py), so they hold nothing else.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, fields

import numpy as np

from nvmp.formats.joystick_device import DeviceInfo
from nvmp.formats.joystick_mapping import Mapping
from nvmp.sim.park import Phase
from nvmp.sim.session import FrameReport, Session, Settings
from nvmp.sim.sources import JoystickSource, MachineState


@dataclass(frozen=True)
class PlaybackView:
    """The loaded ride as the panels show it (the frames stay in the core)."""

    title: str
    frames: int
    duration_s: float
    time_s: float
    playing: bool
    loop: bool
    speed: float
    finished: bool
    position: float


@dataclass(frozen=True)
class _CommandView:
    mapping: Mapping


@dataclass(frozen=True)
class StickView:
    """The joystick a session holds (or lost), and its mapping."""

    device: DeviceInfo | None
    lost: DeviceInfo | None
    mapping: Mapping | None

    @property
    def command(self) -> _CommandView | None:
        return _CommandView(self.mapping) if self.mapping is not None else None


@dataclass(frozen=True)
class SessionView:
    seq: int  # views are numbered as they are made: a worker never goes back to an older one
    machine_state: MachineState
    phase: Phase
    target: np.ndarray
    settings: Settings
    sim_time: float
    input_age: float  # seconds since the trainee's last input (a clock both processes share is not needed)
    demo_phase: float
    playback: PlaybackView | None
    stick: StickView
    network: str | None  # the label of the network source followed, if any
    notices: tuple[str, ...]  # new since the last view (each is sent once)

    def same_state(self, other: SessionView | None) -> bool:
        """Equal but for the clocks and the notices: nothing a panel shows has changed."""
        if other is None:
            return False
        skip = {"seq", "sim_time", "input_age", "notices", "target", "playback"}
        if any(getattr(self, f.name) != getattr(other, f.name) for f in fields(self) if f.name not in skip):
            return False
        if not np.array_equal(self.target, other.target):
            return False
        a, b = self.playback, other.playback
        if (a is None) != (b is None):
            return False
        return a is None or (a.playing, a.loop, a.speed, a.title, a.finished) == (
            b.playing,
            b.loop,
            b.speed,
            b.title,
            b.finished,
        )


def playback_view(p: object) -> PlaybackView | None:
    if p is None:
        return None
    return PlaybackView(
        p.title, p.frames, p.duration_s, p.time_s, p.playing, p.loop, p.speed, p.finished, float(p.position)
    )


def stick_view(stick: JoystickSource) -> StickView:
    command = stick.command
    return StickView(stick.device, stick.lost, command.mapping if command is not None else None)


_seq = itertools.count(1)  # next() under the session's lock: a later view has the newer state


def view_of(s: Session, now: float, take_notices: bool = True) -> SessionView:
    """A snapshot of `s` (take its lock first); its notices are handed over (emptied) if asked."""
    notices = tuple(s.notices) if take_notices else ()
    if take_notices:
        s.notices.clear()
    follower = s.network
    return SessionView(
        next(_seq),
        s.machine_state,
        s.phase,
        np.array(s.target, dtype=float),
        Settings(**{f.name: getattr(s.settings, f.name) for f in fields(Settings)}),
        float(s.sim_time),
        max(0.0, now - s.last_input),
        float(s.demo_phase),
        playback_view(s.playback),
        stick_view(s.stick),
        getattr(follower, "label", None),
        notices,
    )


_FLAGS = ("violated", "excess", "danger", "moved", "force_over")
_NUMBERS = ("cycles", "dml", "factor")
_VECTORS = ("commanded", "dofs", "lengths", "input_lengths", "out_of_range", "telemetry")


@dataclass
class FrameRows:
    """N sessions' FrameReports of one tick as (N, ...) arrays, in the order of `ids`."""

    ids: np.ndarray  # (N,) int64 session ids
    times: np.ndarray  # (N,) each session's simulation time after this frame, s
    vectors: dict[str, np.ndarray]
    numbers: np.ndarray  # (N, 3) cycles, dml, factor
    flags: np.ndarray  # (N, 5) bool

    @classmethod
    def stack(cls, ids: list[int], times: list[float], reports: list[FrameReport]) -> FrameRows:
        return cls(
            np.array(ids, dtype=np.int64),
            np.array(times, dtype=float),
            {name: np.array([getattr(r, name) for r in reports]) for name in _VECTORS},
            np.array([[getattr(r, name) for name in _NUMBERS] for r in reports], dtype=float).reshape(-1, 3),
            np.array([[bool(getattr(r, name)) for name in _FLAGS] for r in reports], dtype=bool).reshape(-1, 5),
        )

    def take(self, rows: list[int]) -> FrameRows:
        return FrameRows(
            self.ids[rows],
            self.times[rows],
            {k: v[rows] for k, v in self.vectors.items()},
            self.numbers[rows],
            self.flags[rows],
        )

    def report(self, i: int) -> FrameReport:
        v, n, f = self.vectors, self.numbers[i], self.flags[i]
        return FrameReport(
            commanded=v["commanded"][i],
            dofs=v["dofs"][i],
            lengths=v["lengths"][i],
            input_lengths=v["input_lengths"][i],
            out_of_range=v["out_of_range"][i],
            violated=bool(f[0]),
            cycles=int(n[0]),
            dml=float(n[1]),
            excess=bool(f[1]),
            factor=float(n[2]),
            danger=bool(f[2]),
            moved=bool(f[3]),
            telemetry=v["telemetry"][i],
            force_over=bool(f[4]),
        )
