"""Heavy work in worker processes, bounded per tab (nvmp/io/jobs.py)."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

from nvmp.io.jobs import PER_TAB, QUEUED_PER_WORKER, BusyError, JobPool
from nvmp.sim.telemetry import WIDTH
from nvmp.web.charts import chart_specs, render_png, window_csv


@pytest.fixture(scope="module")
def pool():
    jobs = JobPool(workers=1)
    yield jobs
    jobs.close()


def run(pool, owner, fn, *args, timeout=60.0):
    done = threading.Event()
    out = {}

    def finished(result, error):
        out["result"], out["error"] = result, error
        done.set()

    pool.submit(owner, fn, *args, done=finished)
    assert done.wait(timeout)
    return out["result"], out["error"]


def test_a_job_runs_in_another_process_and_gives_what_it_would_give_here(pool, platform):
    pid, error = run(pool, "tab", os.getpid)
    assert error is None and pid != os.getpid()
    spec = chart_specs(platform)["dofs"]
    t, rows = np.arange(120) / 60, np.random.default_rng(1).normal(size=(120, WIDTH)).astype(np.float32)
    png, error = run(pool, "tab", render_png, spec, t, rows)
    assert error is None and png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    csv_bytes, _ = run(pool, "tab", window_csv, platform, t, rows)
    assert csv_bytes == window_csv(platform, t, rows)


def test_each_tab_has_one_job_at_a_time_and_the_others_are_not_held_up(pool):
    assert PER_TAB == 1
    started = time.monotonic()
    slow = threading.Event()
    pool.submit("flooder", time.sleep, 1.0, done=lambda r, e: slow.set())
    refused = 0
    for _ in range(20):  # a tab clicking Export 20 times
        with pytest.raises(BusyError, match="previous request"):
            pool.submit("flooder", time.sleep, 1.0, done=lambda r, e: None)
        refused += 1
    assert refused == 20 and pool.running("flooder") == 1
    # Another tab's job is accepted meanwhile (it waits for the one worker, not for the clicks).
    _, error = run(pool, "other", os.getpid)
    assert error is None and slow.wait(10)
    assert time.monotonic() - started < 5
    assert pool.running("flooder") == 0


def test_too_many_tabs_at_once_are_told_the_server_is_busy(pool):
    finished = []
    for i in range(pool.workers * QUEUED_PER_WORKER):
        pool.submit(f"tab{i}", time.sleep, 0.3, done=lambda r, e: finished.append(e))
    with pytest.raises(BusyError, match="busy"):
        pool.submit("late", os.getpid, done=lambda r, e: None)
    deadline = time.monotonic() + 20
    while len(finished) < pool.workers * QUEUED_PER_WORKER and time.monotonic() < deadline:
        time.sleep(0.05)
    assert finished == [None] * (pool.workers * QUEUED_PER_WORKER)
    _, error = run(pool, "late", os.getpid)  # room again
    assert error is None


def test_a_worker_that_dies_is_replaced_and_its_tab_told(pool):
    result, error = run(pool, "tab", os._exit, 3)
    assert result is None and type(error).__name__ == "BrokenProcessPool"
    pid, error = run(pool, "tab", os.getpid)
    assert error is None and pid != os.getpid()  # a new worker took over


def test_a_job_that_raises_gives_its_error_to_its_tab(pool):
    _, error = run(pool, "tab", int, "not a number")
    assert isinstance(error, ValueError)
