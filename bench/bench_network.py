"""Network roles under load: the 60 Hz loop of 30 platforms while UDP traffic hits the virtual base.

    python bench/bench_network.py            # 10 s per phase
    python bench/bench_network.py -d 5

Phases, in one process, each against the same baseline (no traffic) run first:
  quiet      no packets at all
  stream     a host streaming NEW_POSITION at 60 Hz to the base one platform follows
  flood      the stream plus 10,000 malformed datagrams/s (wrong size, NaN, unknown word, 4 KB),
             sent by a separate process so the sender does not share this process's GIL
Per phase: tick work p50/p99 and lateness p99 of the loop (ms), the rate it held, this process's
CPU (100 % = one core), and what the base counted. Goal: the loop holds 60 Hz and every bad
packet is counted, not acted on. First, the STOP latency: stop() to the first PARK's arrival.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import socket
import struct
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from nvmp.formats.platform_file import default_platform
from nvmp.io.network import MoogBaseService, NetworkRoles  # noqa: E402
from nvmp.sim.session import Session
from nvmp.sim.simulation import Simulation  # noqa: E402

CMD = struct.Struct(">I6fI")
NEUTRAL = (0.0, 0.0, -0.2286, 0.0, 0.0, 0.0)


def flood(address: tuple[str, int], rate: int, seconds: float) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    bad = [
        b"\x01" * 31,
        CMD.pack(130, float("nan"), 0, -0.2286, 0, 0, 0, 0),
        CMD.pack(999, *NEUTRAL, 0),
        b"x" * 4096,
    ]
    start = time.perf_counter()
    sent = 0
    while time.perf_counter() - start < seconds:
        due = int((time.perf_counter() - start) * rate)
        while sent < due:
            sock.sendto(bad[sent % len(bad)], address)
            sent += 1
        time.sleep(0.001)
    sock.close()


def stream(address: tuple[str, int], seconds: float) -> None:
    """A host: ENGAGE until engaged, then NEW_POSITION of a slow roll sine at 60 Hz."""
    host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    host.settimeout(0.5)
    word, k, start = 180, 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        roll = 0.1 * np.sin(2 * np.pi * 0.2 * k / 60)
        host.sendto(CMD.pack(word, roll, 0, -0.2286, 0, 0, 0, 0), address)
        try:
            reply = host.recv(64)
            if len(reply) == 40 and (struct.unpack(">III", reply[:12])[2] & 0x0F) == 3:
                word = 130
        except OSError:
            pass
        k += 1
        time.sleep(max(0.0, start + k / 60 - time.perf_counter()))
    host.close()


def run_phase(label: str, seconds: float, traffic: str) -> dict:
    p = default_platform()
    base = MoogBaseService(p, port=0, engage_delay=0.2)
    roles = NetworkRoles(moog_base=base)
    sim = Simulation(p)
    sessions = [sim.add(Session(p)) for _ in range(30)]
    for s in sessions[1:]:
        s.demo_phase = 37.0 * s.id
        s.set_machine_state("demo")
    follower = sessions[0]
    base.claim(follower)
    follower.follow_network(base)
    threads = []
    if traffic in ("stream", "flood"):
        # The host is another program: its own process, as the flooder's.
        threads.append(multiprocessing.Process(target=stream, args=(base.endpoint.address, seconds + 1.5)))
    flooder = None
    if traffic == "flood":
        flooder = multiprocessing.Process(target=flood, args=(base.endpoint.address, 10_000, seconds + 0.5))
    for t in threads:
        t.start()
    if flooder is not None:
        flooder.start()
    work, late = [], []
    period = 1 / 60
    deadline = time.perf_counter()
    cpu0, wall0 = time.process_time(), time.perf_counter()
    ticks = 0
    while time.perf_counter() - wall0 < seconds:
        now = time.perf_counter()
        if now < deadline:
            time.sleep(deadline - now)
            continue
        start = time.perf_counter()
        roles.before_step()
        result = sim.step()
        roles.after_step(start, result.sessions, [r.dofs for r in result.reports])
        end = time.perf_counter()
        work.append(end - start)
        late.append(start - deadline)
        ticks += 1
        deadline += period
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    status = base.status()  # at the end of the window, while the host still streams
    for t in threads:
        t.join()
    if flooder is not None:
        flooder.join()
    legal = p.is_legal(follower.last.dofs)
    base.close()
    w, lt = np.array(work) * 1e3, np.array(late) * 1e3
    return {
        "label": label,
        "rate_hz": ticks / wall,
        "work_p50": float(np.percentile(w, 50)),
        "work_p99": float(np.percentile(w, 99)),
        "late_p99": float(np.percentile(lt, 99)),
        "cpu_pct": 100 * cpu / wall,
        "state": status["state"],
        "counters": {k: v for k, v in status["counters"].items() if v},
        "oversize": status["udp"]["oversize"],
        "kernel_drops": status["udp"]["kernel_drops"],
        "alive": status["udp"]["alive"],
        "legal": legal,
    }


def stop_latency(trials: int) -> None:
    """STOP: ms from MoogOutput.stop() to the first PARK's kernel arrival at a fake base (the
    tests' independent peer), quiet and with a thread hogging the GIL (tests/io/test_network.py)."""
    tests = Path(__file__).resolve().parent.parent / "tests"
    sys.path[:0] = [str(tests / "io"), str(tests)]  # test_network, and the peer it imports
    from test_network import _stop_to_park_ms  # noqa: PLC0415 (only for this phase)

    for hog in (False, True):
        ms = _stop_to_park_ms(trials, hog)
        p50, p99 = np.percentile(ms, [50, 99])
        what = "GIL hogged" if hog else "quiet"
        print(f"{'stop -> PARK':>17}: {what}, {trials} runs: p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {ms.max():.3f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", "-d", type=float, default=10.0)
    ap.add_argument("--stop-trials", type=int, default=200, help="trials of the STOP latency phase (0: skip)")
    args = ap.parse_args()
    if args.stop_trials:
        stop_latency(args.stop_trials)
    print(f"NVMP network benchmark: 30 platforms at 60 Hz, {args.duration:.0f} s per phase, {os.cpu_count()} CPUs")
    for label, traffic in (("baseline (quiet)", "quiet"), ("stream", "stream"), ("flood 10k/s", "flood")):
        r = run_phase(label, args.duration, traffic)
        print(
            f"{r['label']:>17}: {r['rate_hz']:.1f} Hz, tick work p50 {r['work_p50']:.2f} / p99 {r['work_p99']:.2f} ms, "
            f"lateness p99 {r['late_p99']:.2f} ms, process CPU {r['cpu_pct']:.0f} %; base {r['state']}, "
            f"counted {r['counters']}, oversize {r['oversize']}, kernel drops {r['kernel_drops']}, "
            f"listener alive {r['alive']}, follower legal {r['legal']}"
        )


if __name__ == "__main__":
    main()
