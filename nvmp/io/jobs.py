"""The tabs' heavy work (chart PNGs and CSVs, ride decoding) in worker processes, bounded per tab.

A PNG render takes ~0.3 s of CPU and decoding a 32 MB ride several seconds. Run on viser's shared
callback threads they held the 60 Hz process's GIL: a tab clicking Export 20 times a second
took every other tab to 5 frames/s and delayed the operator's STOP by 37 s. Here each job runs in
a worker process (off this process's GIL, on the other core), and each tab may have only
`PER_TAB` jobs waiting or running: a tab asking for more is told to wait, and only it waits.

Workers are started with "spawn" (never fork a process that runs threads, SDL and an event
loop) when the first job comes, at a lower priority than the server (`WORKER_NICE`); the first
export pays for starting them and importing matplotlib (~1-2 s), later ones do not.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from nvmp.io.heap import give_back_memory, keep_large_blocks_separate

PER_TAB = 1  # jobs a tab may have waiting or running
QUEUED_PER_WORKER = 4  # jobs of all tabs together per worker, beyond which new ones are refused


def default_workers() -> int:
    """One worker per core the 60 Hz process does not need (at least one)."""
    return max(1, (os.cpu_count() or 2) - 1)


WORKER_NICE = 10  # the workers yield the cores to the 60 Hz loop, the browsers and viser


def _worker_started() -> None:
    keep_large_blocks_separate()
    # Ctrl+C and a terminal's hangup reach the whole process group: the server decides when its
    # workers end (JobPool.close), they must not die mid-job with a traceback each.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        os.nice(WORKER_NICE)
    except OSError:
        pass


def _job(fn: Callable, args: tuple) -> object:
    """Run in a worker: the job, then its freed memory back to the system (a decoded 32 MB
    ride peaks at a few hundred MB in the worker; without this the worker kept that RSS)."""
    try:
        return fn(*args)
    finally:
        give_back_memory()


class BusyError(Exception):
    """A job was refused: the tab already has one running, or the server is saturated."""


class JobPool:
    """Worker processes shared by all tabs; `submit` runs `fn(*args)` and calls `done(result,
    error)` from a pool thread (error is the exception, or None)."""

    def __init__(self, workers: int | None = None, inline: bool = False) -> None:
        self.workers = workers or default_workers()
        self.inline = inline  # run in the caller's thread (tests, tools): same bounds, no processes
        self._lock = threading.Lock()
        self._running: dict[object, int] = {}
        self._total = 0
        self._executor: ProcessPoolExecutor | None = None
        self._generation = 0  # which executor a job went to: only a broken one is replaced
        self.refused = 0

    def _start(self) -> ProcessPoolExecutor:
        if self._executor is None:
            self._executor = ProcessPoolExecutor(
                self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_started
            )
        return self._executor

    def submit(
        self, owner: object, fn: Callable, *args: object, done: Callable[[object, Exception | None], None]
    ) -> None:
        """Run a job for `owner` (a tab); raises BusyError if it may not run now."""
        with self._lock:
            if self._running.get(owner, 0) >= PER_TAB:
                self.refused += 1
                raise BusyError("still working on your previous request; try again when it is done")
            if self._total >= self.workers * QUEUED_PER_WORKER:
                self.refused += 1
                raise BusyError("the server is busy with other trainees' exports; try again in a few seconds")
            self._running[owner] = self._running.get(owner, 0) + 1
            self._total += 1
        if self.inline:
            try:
                result, error = fn(*args), None
            except Exception as exc:  # the job's own failure goes to its tab, like a worker's
                result, error = None, exc
            self._finish(owner, done, result, error)
            return
        try:
            with self._lock:
                generation = self._generation
                future = self._start().submit(_job, fn, args)
        except (BrokenProcessPool, RuntimeError) as exc:
            self._restart(generation, exc)
            self._finish(owner, done, None, exc)
            return
        future.add_done_callback(lambda f: self._completed(owner, done, f, generation))

    def _completed(self, owner: object, done: Callable, future: Future, generation: int) -> None:
        try:
            result, error = future.result(), None
        except BrokenProcessPool as exc:  # a worker died (killed, out of memory): start afresh
            self._restart(generation, exc)
            result, error = None, exc
        except Exception as exc:
            result, error = None, exc
        self._finish(owner, done, result, error)

    def _finish(self, owner: object, done: Callable, result: object, error: Exception | None) -> None:
        with self._lock:
            left = self._running.get(owner, 1) - 1
            if left:
                self._running[owner] = left
            else:
                self._running.pop(owner, None)
            self._total -= 1
        try:
            done(result, error)
        except Exception as exc:  # a tab closed meanwhile: nothing to deliver to
            print(f"nvmp: a job's result was not delivered: {exc!r}", file=sys.stderr)

    def _restart(self, generation: int, exc: Exception) -> None:
        with self._lock:
            if generation != self._generation:
                return  # already replaced (every job of the broken pool reports it)
            self._generation += 1
            executor, self._executor = self._executor, None
        print(f"nvmp: worker pool broken ({exc!r}); starting new workers", file=sys.stderr)
        if executor is not None:
            executor.shutdown(wait=False, cancel_futures=True)

    def running(self, owner: object) -> int:
        with self._lock:
            return self._running.get(owner, 0)

    def close(self) -> None:
        """Stop at once: queued jobs are cancelled and running ones killed (a decode of a big
        ride must not hold up the server's exit; its tab is gone anyway)."""
        with self._lock:
            executor, self._executor = self._executor, None
            self._generation += 1
        if executor is None:
            return
        # The executor has no public way to end running jobs before Python 3.14's
        # terminate_workers(); without this its exit hook waits for them.
        workers = list(getattr(executor, "_processes", {}).values())
        executor.shutdown(wait=False, cancel_futures=True)
        for worker in workers:
            worker.terminate()
        for worker in workers:
            worker.join(timeout=2)
