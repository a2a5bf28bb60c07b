"""Benchmark of the ways the real-time core could hand each frame to web worker processes.

    python bench/bench_transport.py                 # 100 tabs, 2 workers, 10 s per way
    python bench/bench_transport.py --tabs 150 --workers 2 --seconds 5 --json

A core process ticks at 60 Hz and, every tick, hands each web worker the rows of its tabs (one
row per tab: pose, leg lengths, telemetry; WIDTH float64). Each worker waits for the frame, reads
its rows and notes how long after the core's stamp they arrived. The ways compared:

- `zmq-ipc`, `zmq-tcp`: one ZeroMQ PUB message per worker per tick (the rows as raw bytes, the
  worker's id as the topic) over ipc:// or tcp://127.0.0.1 (what a worker on another machine uses);
- `shm+pipe`: the rows in one shared-memory table, guarded by a sequence number (seqlock), and one
  byte per tick down a pipe to wake each worker.

Figures: delivery latency p50/p99/max (core stamp -> rows in the worker), the core's CPU per tick
for the hand-over (process time, so another process's load does not count), and torn or missed
frames. The in-process copy of the table (numpy) is the baseline every way is measured next to.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import struct
import sys
import time
from multiprocessing import shared_memory

import numpy as np

WIDTH = 64  # floats a tab's row carries (pose 6, lengths 6, telemetry ~45, flags): generous
HEADER = struct.Struct("<qd")  # tick number, core stamp (perf_counter: CLOCK_MONOTONIC, one per machine)


def _worker_zmq(address: str, worker: int, rows: int, result: mp.Queue, ready: mp.Event) -> None:
    import zmq

    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, struct.pack("<B", worker))
    sub.setsockopt(zmq.RCVHWM, 4)
    sub.connect(address)
    ready.set()
    lat, ticks, last = [], 0, None
    while True:
        topic, header, payload = sub.recv_multipart(copy=False)
        tick, stamp = HEADER.unpack(header.bytes)
        if tick < 0:
            break
        table = np.frombuffer(payload.buffer, dtype=np.float64).reshape(rows, WIDTH)
        _ = table[:, :6].copy()  # what a worker takes: its tabs' poses (and the rest)
        lat.append(time.perf_counter() - stamp)
        ticks += 1
        missed = 0 if last is None else tick - last - 1
        last = tick
        if missed:
            result.put(("missed", missed))
    result.put(("done", worker, np.array(lat), ticks))
    sub.close(0)
    ctx.term()


def _worker_shm(name: str, wake, worker: int, rows: int, first: int, result: mp.Queue, ready: mp.Event) -> None:
    shm = shared_memory.SharedMemory(name=name)
    seq = np.ndarray((1,), dtype=np.int64, buffer=shm.buf, offset=0)
    stamp_arr = np.ndarray((1,), dtype=np.float64, buffer=shm.buf, offset=8)
    table = np.ndarray((first + rows, WIDTH), dtype=np.float64, buffer=shm.buf, offset=16)
    ready.set()
    lat, ticks, torn = [], 0, 0
    while True:
        b = wake.recv_bytes()
        if b == b"q":
            break
        for _ in range(100):  # seqlock: an odd or changed number means a write was under way
            s0 = int(seq[0])
            if s0 % 2:
                continue
            mine = table[first : first + rows, :6].copy()
            stamp = float(stamp_arr[0])
            if int(seq[0]) == s0:
                break
            torn += 1
        lat.append(time.perf_counter() - stamp)
        ticks += 1
        del mine
    result.put(("done", worker, np.array(lat), ticks, torn))
    del seq, stamp_arr, table
    shm.close()


def run_way(way: str, tabs: int, workers: int, seconds: float) -> dict:
    ctx = mp.get_context("spawn")
    result = ctx.Queue()
    per = [tabs // workers + (1 if w < tabs % workers else 0) for w in range(workers)]
    firsts = np.cumsum([0] + per[:-1]).tolist()
    table = np.random.default_rng(0).standard_normal((tabs, WIDTH))
    procs, readies = [], []
    send_cpu = []
    period = 1 / 60
    if way.startswith("zmq"):
        import zmq

        address = f"ipc:///tmp/nvmp-bench-{os.getpid()}" if way == "zmq-ipc" else "tcp://127.0.0.1:0"
        zctx = zmq.Context()
        pub = zctx.socket(zmq.PUB)
        pub.setsockopt(zmq.SNDHWM, 4)
        if address.startswith("tcp"):
            pub.bind(address)
            address = pub.getsockopt(zmq.LAST_ENDPOINT).decode()
        else:
            pub.bind(address)
        for w in range(workers):
            ready = ctx.Event()
            p = ctx.Process(target=_worker_zmq, args=(address, w, per[w], result, ready), daemon=True)
            p.start()
            procs.append(p)
            readies.append(ready)
        for r in readies:
            r.wait(30)
        time.sleep(0.5)  # slow joiner: let the subscriptions reach the publisher
        topics = [struct.pack("<B", w) for w in range(workers)]
        n = int(seconds * 60)
        start = time.perf_counter()
        for tick in range(n):
            c0 = time.process_time()
            stamp = time.perf_counter()
            for w in range(workers):
                rows = table[firsts[w] : firsts[w] + per[w]]
                pub.send_multipart([topics[w], HEADER.pack(tick, stamp), rows], copy=False)
            send_cpu.append(time.process_time() - c0)
            time.sleep(max(0.0, start + (tick + 1) * period - time.perf_counter()))
        for w in range(workers):
            for _ in range(3):
                pub.send_multipart([topics[w], HEADER.pack(-1, 0.0), b""])
    else:
        shm = shared_memory.SharedMemory(create=True, size=16 + table.nbytes)
        seq = np.ndarray((1,), dtype=np.int64, buffer=shm.buf, offset=0)
        stamp_arr = np.ndarray((1,), dtype=np.float64, buffer=shm.buf, offset=8)
        shared = np.ndarray(table.shape, dtype=np.float64, buffer=shm.buf, offset=16)
        seq[0] = 0
        pipes = []
        for w in range(workers):
            r, wconn = ctx.Pipe(duplex=False)
            ready = ctx.Event()
            p = ctx.Process(target=_worker_shm, args=(shm.name, r, w, per[w], firsts[w], result, ready), daemon=True)
            p.start()
            procs.append(p)
            readies.append(ready)
            pipes.append(wconn)
        for r in readies:
            r.wait(30)
        n = int(seconds * 60)
        start = time.perf_counter()
        for tick in range(n):
            c0 = time.process_time()
            seq[0] += 1  # odd: writing
            shared[:] = table
            stamp_arr[0] = time.perf_counter()
            seq[0] += 1  # even: complete
            for wconn in pipes:
                wconn.send_bytes(b"t")
            send_cpu.append(time.process_time() - c0)
            time.sleep(max(0.0, start + (tick + 1) * period - time.perf_counter()))
        for wconn in pipes:
            wconn.send_bytes(b"q")
            wconn.close()
    lat, ticks, missed, torn = [], 0, 0, 0
    done = 0
    while done < workers:
        item = result.get(timeout=30)
        if item[0] == "missed":
            missed += item[1]
            continue
        done += 1
        lat.append(item[2])
        ticks += item[3]
        if len(item) > 4:
            torn += item[4]
    for p in procs:
        p.join(10)
    if way.startswith("zmq"):
        pub.close(0)
        zctx.term()
    else:
        del seq, stamp_arr, shared
        shm.close()
        shm.unlink()
    lat = np.concatenate(lat) * 1e3
    return {
        "way": way,
        "tabs": tabs,
        "workers": workers,
        "frames_expected": n * workers,
        "frames_received": ticks,
        "missed": missed,
        "torn": torn,
        "latency_ms_p50": float(np.median(lat)),
        "latency_ms_p99": float(np.percentile(lat, 99)),
        "latency_ms_max": float(lat.max()),
        "core_cpu_us_per_tick": float(np.median(send_cpu) * 1e6),
    }


def baseline(tabs: int) -> dict:
    """The hand-over's floor: copying the table once in this process."""
    table = np.random.default_rng(0).standard_normal((tabs, WIDTH))
    out = np.empty_like(table)
    t = []
    for _ in range(2000):
        c0 = time.perf_counter()
        out[:] = table
        t.append(time.perf_counter() - c0)
    return {"way": "in-process copy", "core_cpu_us_per_tick": float(np.median(t) * 1e6)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tabs", type=int, default=100)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--ways", default="zmq-ipc,zmq-tcp,shm+pipe")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    results = [baseline(args.tabs)]
    ways = args.ways.split(",")
    try:
        import zmq  # noqa: F401  (not an NVMP dependency yet: `pip install pyzmq` for these ways)
    except ImportError:
        print("pyzmq is not installed: the ZeroMQ ways are skipped (pip install pyzmq)", file=sys.stderr)
        ways = [w for w in ways if not w.startswith("zmq")]
    for way in ways:
        print(f"{way} ...", file=sys.stderr)
        results.append(run_way(way, args.tabs, args.workers, args.seconds))
    if args.json:
        json.dump(results, sys.stdout, indent=1)
        print()
        return
    print(f"{args.tabs} tabs, {args.workers} workers, {WIDTH} floats a row, 60 Hz")
    print(
        f"{'way':>16} {'core µs/tick':>13} {'lat p50 ms':>11} {'p99 ms':>8} {'max ms':>8} {'received':>10} {'torn':>5}"
    )
    for r in results:
        if "latency_ms_p50" not in r:
            print(f"{r['way']:>16} {r['core_cpu_us_per_tick']:>13.1f}")
            continue
        got = f"{r['frames_received']}/{r['frames_expected']}"
        print(
            f"{r['way']:>16} {r['core_cpu_us_per_tick']:>13.1f} {r['latency_ms_p50']:>11.3f} "
            f"{r['latency_ms_p99']:>8.3f} {r['latency_ms_max']:>8.2f} {got:>10} {r['torn']:>5}"
        )


if __name__ == "__main__":
    main()
