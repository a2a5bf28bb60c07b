"""Real-time recording of a platform's motion to disk (the paper's proposal), crash-safe to 1 s.

Every simulation frame the session's displayed pose (what the platform did, after limits and
scaling) is appended to a CSV file in NVMP's ride CSV layout (time, roll, pitch, yaw, heave,
surge, sway). Rows are written to the operating system at least every `FLUSH_S` seconds, so a
crash of NVMP loses at most that much; stopping fsyncs the file. Each recording gets a fresh,
unique file name (session id, time stamp, exclusive create), so tabs never collide. Rows go
through the csv module and the title through `ride.title_comment` (a JSON string literal unless
plain one-line text), so no title can add lines and every recording reads back with `read_ride`.
"""

from __future__ import annotations

import csv
import os
import threading
import time
from pathlib import Path

import numpy as np

from nvmp.formats.ride import CSV_COLUMNS, title_comment

FLUSH_S = 0.5


class Recorder:
    """One recording: open on creation, `add` per frame, `stop` to close."""

    def __init__(self, directory: Path, session_id: int, title: str = "", rate_hz: float = 60.0) -> None:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        for n in range(1000):
            suffix = f"-{n}" if n else ""
            path = directory / f"nvmp-{stamp}-tab{session_id}{suffix}.csv"
            try:
                self._file = open(path, "x", encoding="utf-8", newline="\n")  # noqa: SIM115 - closed in stop()
                break
            except FileExistsError:
                continue
        else:  # pragma: no cover - a thousand recordings in one second by one tab
            raise OSError(f"no free recording file name in {directory}")
        self.path = path
        self.rate_hz = rate_hz
        # The 60 Hz loop adds frames while a GUI thread (Stop recording, a closing tab) may stop it.
        self._lock = threading.Lock()
        self.frames = 0
        self._rows: list[list[str | float]] = []
        self._last_flush = time.monotonic()
        self._writer = csv.writer(self._file, lineterminator="\n")
        self._file.write(title_comment(title or path.stem) + f"# rate_hz: {float(rate_hz)!r}\n")
        self._writer.writerow(CSV_COLUMNS)
        self._file.flush()

    @property
    def duration_s(self) -> float:
        return self.frames / self.rate_hz

    def add(self, dofs: np.ndarray) -> None:
        """One frame; a recording already stopped takes no more (ValueError, as a closed file)."""
        with self._lock:
            if self._file.closed:
                raise ValueError("the recording was stopped")
            t = self.frames / self.rate_hz
            self._rows.append([f"{t:.6f}", *(float(v) for v in dofs)])  # floats: the csv module writes repr
            self.frames += 1
            now = time.monotonic()
            if now - self._last_flush >= FLUSH_S:
                self._flush(now)

    def flush(self, now: float | None = None) -> None:
        with self._lock:
            self._flush(now)

    def _flush(self, now: float | None = None) -> None:
        if self._rows:
            self._writer.writerows(self._rows)
            self._rows.clear()
        self._file.flush()
        self._last_flush = time.monotonic() if now is None else now

    def stop(self) -> Path:
        """Write what is left, fsync and close; returns the file's path."""
        with self._lock:
            if not self._file.closed:
                self._flush()
                os.fsync(self._file.fileno())
                self._file.close()
        return self.path


def record_frame(holder: object, recorder: Recorder, dofs: np.ndarray) -> None:
    """Append a frame to the recording `holder` (a session: `lock`, `recorder`, `notices`) has
    going; a failing disk stops it with a notice, never the loop.

    Called outside the holder's lock: a slow disk's write must not hold up the GUI callbacks
    that take that lock (some run on viser's event loop, which every tab shares)."""
    try:
        recorder.add(dofs)
    except (OSError, ValueError) as exc:
        with holder.lock:
            if holder.recorder is not recorder:
                return  # stopped meanwhile (Stop recording, a tab closing): nothing lost, nothing to say
            holder.recorder = None
            holder.notices.append(f"recording stopped: {exc}; frames so far are in {recorder.path}")
        try:
            recorder.stop()
        except (OSError, ValueError):
            pass
