"""Real-time recording of a platform's motion to disk (the paper's proposal), crash-safe to 1 s.

Every simulation frame the session's displayed pose (what the platform did, after limits and
scaling) is appended to a CSV file in NVMP's ride CSV layout (time, roll, pitch, yaw, heave,
surge, sway). Rows are written to the operating system at least every `FLUSH_S` seconds, so a
crash of NVMP loses at most that much; stopping fsyncs the file. Each recording gets a fresh,
unique file name (session id, time stamp, exclusive create), so tabs never collide.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from nvmp.dofs import DOF_NAMES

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
        self.frames = 0
        self._rows: list[str] = []
        self._last_flush = time.monotonic()
        self._file.write(f"# title: {title or path.stem}\n# rate_hz: {rate_hz:g}\n")
        self._file.write("time," + ",".join(DOF_NAMES) + "\n")
        self._file.flush()

    @property
    def duration_s(self) -> float:
        return self.frames / self.rate_hz

    def add(self, dofs: np.ndarray) -> None:
        t = self.frames / self.rate_hz
        self._rows.append(f"{t:.6f}," + ",".join(repr(float(v)) for v in dofs) + "\n")
        self.frames += 1
        now = time.monotonic()
        if now - self._last_flush >= FLUSH_S:
            self.flush(now)

    def flush(self, now: float | None = None) -> None:
        if self._rows:
            self._file.write("".join(self._rows))
            self._rows.clear()
        self._file.flush()
        self._last_flush = time.monotonic() if now is None else now

    def stop(self) -> Path:
        """Write what is left, fsync and close; returns the file's path."""
        if not self._file.closed:
            self.flush()
            os.fsync(self._file.fileno())
            self._file.close()
        return self.path
