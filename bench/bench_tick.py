"""Benchmark of the simulation tick alone (no browser, no viser): `Simulation.step` for N trainees.

    python bench/bench_tick.py               # N = 1 and 30, 1,200 ticks each (~10 s)
    python bench/bench_tick.py --clients 60  # another N
    python bench/bench_tick.py --json

The trainees drive their platforms the way a classroom does: a third play a looping ride, a
third run the demo, a third press a hotkey now and then (keyboard), every one with DOF scaling
on. The N = 1 run is the baseline in the same process: the batched tick costs much less per
trainee at N = 30 than one trainee alone. Figures: median and p99 of the tick's wall time, and
the median per trainee. Run it on two trees (PYTHONPATH=that tree) to compare them.
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # one core's figures, as bench_core

import argparse
import gc
import json
import sys
import time

import numpy as np

try:
    from nvmp import default_platform
except ImportError:  # pragma: no cover - an older tree: Platform.default()
    from nvmp.platform import Platform

    default_platform = Platform.default
try:  # this tree; older trees kept Simulation in the session module
    from nvmp.sim.simulation import Simulation
except ImportError:  # pragma: no cover - only when timing an older tree
    try:
        from nvmp.sim.session import Simulation
    except ImportError:
        from nvmp.session import Simulation
try:
    from nvmp.sim.playback import Playback
except ImportError:  # pragma: no cover
    from nvmp.playback import Playback


def classroom(platform, n: int) -> tuple[Simulation, list]:
    sim = Simulation(platform)
    t = np.arange(0, 20, 1 / 60)[:, None]
    ride = platform.neutral + 0.6 * (platform.dof_max - platform.neutral) * np.sin(t * np.arange(1, 7) * 0.7)
    sessions = []
    for i in range(n):
        s = sim.add()
        s.demo_phase = 37.0 * s.id
        if i % 3 == 0:
            s.load_ride(Playback(ride, rate_hz=60.0, loop=True), play=True)
        elif i % 3 == 1:
            s.set_machine_state("demo")
        sessions.append(s)
    for _ in range(300):  # rise from park to neutral first
        sim.step()
    return sim, sessions


def run(n: int, ticks: int) -> dict:
    platform = default_platform()
    sim, sessions = classroom(platform, n)
    keyboard = [s for i, s in enumerate(sessions) if i % 3 == 2]
    times = np.empty(ticks)
    gc.disable()
    try:
        for k in range(ticks):
            if k % 30 == 0:
                for j, s in enumerate(keyboard):
                    s.press((k // 30 + j) % 6, 1 if (k // 180) % 2 == 0 else -1)
            start = time.perf_counter()
            sim.step()
            times[k] = time.perf_counter() - start
    finally:
        gc.enable()
    return {
        "clients": n,
        "ticks": ticks,
        "tick_ms_p50": float(np.median(times) * 1e3),
        "tick_ms_p99": float(np.percentile(times, 99) * 1e3),
        "per_client_us_p50": float(np.median(times) / n * 1e6),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", "-n", type=int, default=30)
    ap.add_argument("--ticks", type=int, default=1200)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    results = [run(1, args.ticks), run(args.clients, args.ticks)]
    if args.json:
        json.dump(results, sys.stdout, indent=1)
        print()
        return
    print(f"{'trainees':>8} {'tick p50 ms':>12} {'tick p99 ms':>12} {'per trainee µs':>15}")
    for r in results:
        print(f"{r['clients']:>8} {r['tick_ms_p50']:>12.3f} {r['tick_ms_p99']:>12.3f} {r['per_client_us_p50']:>15.1f}")
    base, load = results
    print(f"per trainee at N={load['clients']}: {load['per_client_us_p50'] / base['per_client_us_p50']:.2f}x of N=1")


if __name__ == "__main__":
    main()
