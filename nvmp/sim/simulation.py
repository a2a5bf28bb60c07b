"""The 60 Hz tick over every session of one server: gather -> the batched stages -> report.

`Simulation.step` advances every session by one frame: each session's source gives its target
(`_gather`, under the session's lock), `nvmp/sim/pipeline.py` runs the pure batched stages for
all of them at once, and each session takes its frame back (`_report`, under its lock). A
failure in one session's part, or in a batched stage because of one session's data, costs that
session alone (`_contained`, `_fault`). The viser shell (nvmp/web/server.py) only forwards GUI
events into sessions and the frame reports out to the browsers.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from nvmp.core.limits import clamp_dofs
from nvmp.core.platform import Platform
from nvmp.core.scene_pose import ScenePose
from nvmp.sim.park import RETURN_SPEED, Phase, on_base_phase
from nvmp.sim.pipeline import Frame, Gathered, TargetStage, run_frame
from nvmp.sim.recorder import record_frame
from nvmp.sim.session import FrameReport, Session
from nvmp.sim.sources import KeyboardSource, Source

# How often a session's failure is printed to the server log: the first one of each kind, then a
# count at most this often (a failure repeating every frame must not print 60 lines a second).
FAULT_LOG_S = 10.0


@dataclass
class StepResult:
    """Per-session reports and the batch of scene transforms of one tick (same order).

    A session whose part of the tick failed is absent (it holds and was told, see
    `Simulation.step`), so `sessions` may be fewer than were connected."""

    sessions: list[Session]
    reports: list[FrameReport]
    scene: ScenePose | None


@dataclass
class _Row:
    """One session's gathered inputs; `source` set: its target is computed with its kind's."""

    pose: np.ndarray
    velocity: np.ndarray
    target: np.ndarray | None
    source: Source | None
    speed: float
    bypass: bool
    scaling: str | None
    previous: np.ndarray
    dof_rates: np.ndarray


class Simulation:
    """All sessions of one server on one platform; `step` advances them all by one frame.

    `target_stages` run between gathering and the guard (the motion-cueing slot, see
    nvmp/sim/pipeline.py)."""

    def __init__(
        self,
        platform: Platform,
        rate_hz: float = 60.0,
        target_stages: Sequence[TargetStage] = (),
        keep_history: bool = True,
    ) -> None:
        self.platform = platform
        # Each session's 60 s chart history; the real-time core keeps none (its web workers keep
        # their tabs' histories from the frames it sends them).
        self.keep_history = keep_history
        self.dt = 1.0 / rate_hz
        self.target_stages = tuple(target_stages)
        self._sessions: dict[int, Session] = {}
        self._lock = threading.Lock()
        self.faults = 0  # session failures contained since start (each one held that session)
        self._fault_log: dict[tuple[int, str, str], list[float]] = {}  # key -> [last printed, count since]

    def add(self, session: Session | None = None) -> Session:
        session = session or Session(self.platform)
        with self._lock:
            self._sessions[session.id] = session
        return session

    def remove(self, session_id: int) -> None:
        with self._lock:
            self._sessions.pop(session_id, None)
            for key in [k for k in self._fault_log if k[0] == session_id]:
                del self._fault_log[key]

    def get(self, session_id: int) -> Session | None:
        with self._lock:
            return self._sessions.get(session_id)

    @property
    def sessions(self) -> list[Session]:
        with self._lock:
            return list(self._sessions.values())

    def step(self) -> StepResult:
        """One frame for every session: gather -> (target stages) -> guard -> clamp -> limit ->
        clamp -> scale -> IK -> telemetry -> scene -> report."""
        sessions, rows = [], []
        for s in self.sessions:
            row = self._contained(s, "input", self._gather, s)
            if row is not None:
                sessions.append(s)
                rows.append(row)
        if not sessions:
            return StepResult([], [], None)
        gathered = self._stack(rows)
        sessions, gathered, frame = self._frame(sessions, gathered)
        if frame is None:
            return StepResult([], [], None)
        kept, reports = [], []
        for i, s in enumerate(sessions):
            report = self._contained(s, "report", self._report, s, frame, i)
            if report is not None:
                kept.append(i)
                reports.append(report)
        scene = frame.scene if len(kept) == len(sessions) else frame.scene.take(kept)
        return StepResult([sessions[i] for i in kept], reports, scene)

    # ---- gather (per session, under its lock) --------------------------------------------------
    def _gather(self, s: Session) -> _Row:
        """Advance the session's source by dt; read what the batched stages need."""
        with s.lock:
            s.sim_time += self.dt
            source = s.source
            source.advance(s.sim_time, self.dt, s.pose, s.phase is Phase.NORMAL)
            if source.parking is not None:
                s.phase = on_base_phase(s.phase, source.parking)
            heading = s.heading_for()
            if heading is not None:
                target, batch = heading, None
            elif source.batched:
                target, batch = None, source
            else:
                target, batch = np.asarray(source.target(), dtype=float), None
            previous = s.last.telemetry if s.last is not None else s.start_row
            settings = s.settings
            return _Row(
                s.pose, s.velocity, target, batch, s.speed, s.phase.pure_heave,
                settings.method if settings.scaling else None, previous, s.dof_rates,
            )  # fmt: skip

    def _stack(self, rows: list[_Row]) -> Gathered:
        """The gathered rows as (N, ...) arrays; batched sources' targets computed per kind at once."""
        n = len(rows)
        target = np.empty((n, 6))
        kinds: dict[type, list[int]] = {}
        for i, r in enumerate(rows):
            if r.source is None:
                target[i] = r.target
            else:
                kinds.setdefault(type(r.source), []).append(i)
        for kind, idx in kinds.items():
            target[idx] = kind.targets(self.platform, [rows[i].source for i in idx])
        return Gathered(
            np.array([r.pose for r in rows], dtype=float), np.array([r.velocity for r in rows], dtype=float),
            target, np.array([r.speed for r in rows], dtype=float).reshape(n, 1),
            np.array([r.bypass for r in rows], dtype=bool), [r.scaling for r in rows],
            np.array([r.previous for r in rows], dtype=float), np.array([r.dof_rates for r in rows], dtype=float),
        )  # fmt: skip

    # ---- the batched stages (nvmp/sim/pipeline.py), contained ----------------------------------
    def _frame(self, sessions: list[Session], g: Gathered) -> tuple[list[Session], Gathered, Frame | None]:
        try:
            return sessions, g, run_frame(self.platform, self.dt, g, self.target_stages)
        except Exception:
            # One session's state broke a batched stage: find it by stepping each alone (pure,
            # so re-running is harmless), hold it, and step the rest together.
            keep = []
            for i, s in enumerate(sessions):
                try:
                    run_frame(self.platform, self.dt, g.take([i]), self.target_stages)
                except Exception as exc:
                    self._fault(s, "motion", exc, reset=True)
                else:
                    keep.append(i)
            sessions, g = [sessions[i] for i in keep], g.take(keep)
            if not sessions:
                return sessions, g, None
            return sessions, g, run_frame(self.platform, self.dt, g, self.target_stages)

    # ---- report (per session, under its lock) --------------------------------------------------
    def _report(self, s: Session, f: Frame, i: int) -> FrameReport:
        report = FrameReport(
            commanded=f.commanded[i],
            dofs=f.shown[i],
            lengths=f.legs.ik.lengths[i],
            input_lengths=f.legs.input_lengths[i],
            out_of_range=f.legs.out_of_range[i],
            violated=f.violated[i],
            cycles=f.scaled.cycles[i],
            dml=f.scaled.dml[i],
            excess=f.scaled.excess[i],
            factor=f.scaled.factor[i],
            danger=s.settings.color_coding and f.violated[i],
            moved=f.moved[i],
            telemetry=f.rows[i],
            force_over=f.force_over[i],
        )
        with s.lock:
            if bool(f.broken[i]) != s.target_broken:
                self._broken_input(s, bool(f.broken[i]))
            s.pose, s.velocity = f.new_pose[i], f.new_velocity[i]
            s.last = report
            s.dof_rates = f.dof_rates[i]
            if self.keep_history:
                s.history.append(s.sim_time, f.rows[i])
            s.advance()
            recorder = s.recorder
        if recorder is not None:
            record_frame(s, recorder, f.shown[i])
        return report

    def _broken_input(self, s: Session, broken: bool) -> None:
        """A source's target or speed stopped (or started again) being finite: one notice per spell."""
        s.target_broken = broken
        if broken:
            if isinstance(s.source, KeyboardSource) and not np.isfinite(s.source.target()).all():
                s.source.set(clamp_dofs(self.platform, s.pose), RETURN_SPEED)  # the keyboard's own: held
            s.notices.append(f"the {s.machine_state} input gave a pose that is not a finite number; holding")

    # ---- containment ---------------------------------------------------------------------------
    def _contained(self, s: Session, stage: str, fn: Callable, *args: object) -> object | None:
        try:
            return fn(*args)
        except Exception as exc:
            self._fault(s, stage, exc)
            return None

    def _fault(self, s: Session, stage: str, exc: Exception, reset: bool = False) -> None:
        """Hold a session whose part of a tick failed, tell its tab, log it without flooding."""
        self.faults += 1
        p = self.platform
        with s.lock:
            state = s.machine_state
            if reset or not np.isfinite(s.pose).all() or not np.isfinite(s.velocity).all():
                # Its motion state broke a batched stage: back to the last pose it showed, at rest.
                s.pose = (s.last.commanded if s.last is not None else p.park).copy()
                s.velocity = np.zeros(6)
            # The failing source is let go (it cannot fail every frame): the keyboard holds. On
            # the pure-heave stretch between park and neutral (a new tab rising, a park) the
            # session goes on along it: clamping its pose into the software range there would
            # lift heave in one frame. Elsewhere it holds where it is.
            hold = p.neutral.copy() if s.bypass_limits else clamp_dofs(p, s.pose)
            s.source = KeyboardSource(hold, RETURN_SPEED)
            s.notices.append(
                f"the {state} input failed ({type(exc).__name__}: {exc}); the platform holds where it is "
                "(machine state keyboard)"
            )
        key = (s.id, stage, type(exc).__name__)
        now = time.monotonic()
        last = self._fault_log.get(key)
        if last is None or now - last[0] >= FAULT_LOG_S:
            again = f" ({last[1]} more since)" if last is not None and last[1] else ""
            print(f"nvmp: trainee #{s.id}'s {stage} failed, held: {exc!r}{again}", file=sys.stderr)
            self._fault_log[key] = [now, 0]
        else:
            last[1] += 1
