"""The fixed-rate loop that runs a tick 60 times a second, and its rolling figures.

Used by the one-process server (nvmp/web/server.py) and the real-time core (nvmp/io/rt_core.py).
A tick that raises is logged and the loop goes on; a loop far behind (a suspended machine)
resynchronises instead of bursting to catch up.
"""

from __future__ import annotations

import collections
import json
import os
import sys
import threading
import time
from collections.abc import Callable

import numpy as np

STATS_WINDOW = 600  # ticks (10 s at 60 Hz): bounded, so memory never grows with uptime


class TickStats:
    """Rolling figures of the simulation loop over the last STATS_WINDOW ticks."""

    def __init__(self) -> None:
        self.ticks = 0
        self.lateness = collections.deque(maxlen=STATS_WINDOW)
        self.work = collections.deque(maxlen=STATS_WINDOW)
        self.starts = collections.deque(maxlen=STATS_WINDOW)
        self.sessions = 0

    def record(self, start: float, lateness: float, work: float, sessions: int) -> None:
        self.ticks += 1
        self.starts.append(start)
        self.lateness.append(lateness)
        self.work.append(work)
        self.sessions = sessions

    def summary(self) -> dict:
        if len(self.starts) < 2:
            return {"ticks": self.ticks, "sessions": self.sessions, "rate_hz": 0.0}
        late = np.array(self.lateness) * 1e3
        work = np.array(self.work) * 1e3
        span = self.starts[-1] - self.starts[0]
        return {
            "ticks": self.ticks,
            "sessions": self.sessions,
            "rate_hz": (len(self.starts) - 1) / span if span > 0 else 0.0,
            "lateness_ms_p50": float(np.percentile(late, 50)),
            "lateness_ms_p99": float(np.percentile(late, 99)),
            "lateness_ms_max": float(late.max()),
            "work_ms_p50": float(np.percentile(work, 50)),
            "work_ms_p99": float(np.percentile(work, 99)),
        }


def run_at(
    rate_hz: float,
    stop: threading.Event,
    tick: Callable[[float], int],
    stats: TickStats,
    every_second: Callable[[float], None],
    sessions: Callable[[], int],
) -> None:
    """Call `tick(start)` every 1/rate_hz s until `stop` is set; `every_second(now)` once a second."""
    period = 1.0 / rate_hz
    deadline = time.perf_counter()
    last_second = deadline
    while not stop.is_set():
        now = time.perf_counter()
        if now < deadline:
            stop.wait(deadline - now)
            continue
        start = time.perf_counter()
        try:
            count = tick(start)
        except Exception as exc:  # one bad frame must never stop the simulator
            print(f"nvmp: frame failed: {exc!r}", file=sys.stderr)
            count = sessions()
        end = time.perf_counter()
        stats.record(start, start - deadline, end - start, count)
        deadline += period
        if end - deadline > 0.25:  # far behind (machine suspended?): resync, do not burst
            deadline = end
        if end - last_second >= 1.0:
            last_second = end
            every_second(end)


def print_summary(s: dict) -> None:
    print(
        f"nvmp: {s['sessions']} trainee(s), {s['rate_hz']:.1f} Hz, frame work p50 "
        f"{s.get('work_ms_p50', 0):.2f} ms p99 {s.get('work_ms_p99', 0):.2f} ms, "
        f"tick lateness p99 {s.get('lateness_ms_p99', 0):.2f} ms",
        flush=True,
    )


def stats_document(summary: dict, uptime_s: float, faults: int) -> str:
    """The --stats-file JSON: the loop's rolling figures (see tick_loop.TickStats)."""
    s = summary
    return json.dumps(
        {
            "ticks": s.get("ticks", 0),
            "sessions": s.get("sessions", 0),
            "rate_hz": s.get("rate_hz", 0.0),
            "tick_lateness_ms": {k: s.get(f"lateness_ms_{k}", 0.0) for k in ("p50", "p99", "max")},
            "tick_work_ms": {k: s.get(f"work_ms_{k}", 0.0) for k in ("p50", "p99")},
            "uptime_s": uptime_s,
            "pid": os.getpid(),
            "faults": faults,
        }
    )
