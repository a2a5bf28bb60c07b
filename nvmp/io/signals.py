"""The signals that end an NVMP process, and holding them off while something must not be cut."""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator

# The signals that end a server. Each takes the Ctrl+C path (park, complete recordings, exit):
# by default SIGTERM and SIGHUP would kill the process with a real base still streaming.
SHUTDOWN_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Shutdown(BaseException):  # noqa: N818 - like KeyboardInterrupt, not an error
    """A signal asked the server to end (BaseException, so no `except Exception` swallows it)."""


class ShutdownSignals:
    """SIGINT, SIGTERM and SIGHUP raise Shutdown in the main thread, except while `held()`:
    then one is remembered and raised when the held block ends. Starting the server and saving
    what trainees recorded are held, so a signal (or a second one) cannot leave either half done."""

    def __init__(self) -> None:
        self._held = False
        self.pending: int | None = None

    def install(self) -> None:
        for signum in SHUTDOWN_SIGNALS:
            signal.signal(signum, self._handle)

    def _handle(self, signum: int, frame: object) -> None:
        if self._held:
            self.pending = signum
            return
        raise Shutdown(signal.Signals(signum).name)

    @contextlib.contextmanager
    def held(self) -> Iterator[None]:
        was, self._held = self._held, True
        try:
            yield
        finally:
            self._held = was
            if not was and self.pending is not None:
                signum, self.pending = self.pending, None
                raise Shutdown(signal.Signals(signum).name)
