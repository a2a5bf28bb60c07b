"""Benchmark of `nvmp analyze` on a big ride: the whole-array path against the chunked one.

    python bench/bench_analyze.py            # 10 MB in-process comparison + the 99 MB ride via the CLI
    python bench/bench_analyze.py --quick    # 2 MB and 10 MB: a smoke run
    python bench/bench_analyze.py --mb 99 --compare-mb 20

What is measured (all in one run, on the same machine and load):

1. In process, on a `--compare-mb` ride (the shipped rides/daytona.ride tiled, 12 bytes a frame):
   the pre-chunking path, rebuilt from the whole-array helpers that analysis.py still has (the
   shown poses of the whole ride in one array, then `_envelope` and `_dynamics_summary` over the
   whole arrays, as `analyze` did before), against `analyze` as it is (everything per chunk of
   CHUNK frames). Wall time of each, then the peak of Python/numpy allocations of each under
   tracemalloc (a separate run: tracemalloc slows allocation), and whether the figures agree.
2. `nvmp analyze RIDE --no-progress` as a subprocess on a `--mb` ride (99 MB by default, in a
   temporary folder that is removed afterwards): wall time and the child's peak RSS (getrusage).

BLAS is limited to one thread. The machine's load (os.getloadavg) is printed with the figures:
on a shared machine the times move with it, the memory does not.
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"
os.environ["OMP_NUM_THREADS"] = "1"
os.environ["MKL_NUM_THREADS"] = "1"

import argparse
import math
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from nvmp import Platform, default_platform  # noqa: E402
from nvmp.analysis.analysis import CHUNK, _dynamics_summary, _envelope, analyze  # noqa: E402
from nvmp.core.limits import clamp_dofs  # noqa: E402
from nvmp.core.scaling import scale  # noqa: E402
from nvmp.formats.ride import decode_binary  # noqa: E402

SEED_RIDE = ROOT / "rides" / "daytona.ride"


def make_ride(megabytes: float) -> bytes:
    """The shipped Daytona ride repeated to about `megabytes` MB (whole frames)."""
    seed = SEED_RIDE.read_bytes()
    copies = max(1, round(megabytes * 1e6 / len(seed)))
    return seed * copies


def whole_array_figures(platform: Platform, dofs: np.ndarray, rate_hz: float) -> dict:
    """The envelope and dynamics figures as analyze computed them before chunking: whole arrays."""
    n = len(dofs)
    shown = np.empty((n, 6))
    for start in range(0, n, CHUNK):  # the scaling was already chunked; its output was kept whole
        shown[start : start + CHUNK] = scale(platform, dofs[start : start + CHUNK], "heuristic").dofs
        scale(platform, dofs[start : start + CHUNK], "exact")  # both methods ran, as --method both
        clamp_dofs(platform, dofs[start : start + CHUNK])
    return {**_envelope(platform, dofs, rate_hz), **_dynamics_summary(platform, shown, rate_hz)}


def chunked_figures(platform: Platform, dofs: np.ndarray, rate_hz: float) -> dict:
    """The same fields from `analyze` as it is (chunked). It does more than the old path: the ride's own
    dynamics (clamped input) are solved again near the scaled frames, for the report's scaling note."""
    a = analyze(platform, dofs, rate_hz, dynamics_on="scaled")
    return {k: getattr(a, k) for k in _FIELDS}


_FIELDS: list[str] = []  # the fields whole_array_figures returns, set on its first run


def timed(fn, *args) -> tuple[float, object]:
    t = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - t, out


def peak_mb(fn, *args) -> float:
    tracemalloc.start()
    try:
        fn(*args)
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def same(a: dict, b: dict) -> bool:
    for key, x in a.items():
        y = b[key]
        xs, ys = (x, y) if isinstance(x, tuple) else ((x,), (y,))
        for u, v in zip(xs, ys, strict=True):
            if isinstance(u, float) and isinstance(v, float):
                if not math.isclose(u, v, rel_tol=1e-12, abs_tol=1e-9):
                    return False
            elif u != v:
                return False
    return True


def cli_run(path: Path) -> tuple[float, float, int]:
    """(wall s, peak RSS MB of the child, exit status) of `nvmp analyze path`."""
    exe = Path(sys.executable).with_name("nvmp")
    argv = [str(exe)] if exe.exists() else [sys.executable, "-m", "nvmp.cli.cli"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t = time.perf_counter()
    done = subprocess.run([*argv, "analyze", str(path), "--no-progress"], capture_output=True, text=True)
    wall = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # KiB on Linux: the largest child so far
    if done.returncode:
        print(done.stderr, file=sys.stderr)
    return wall, max(rss, before) / 1024, done.returncode


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mb", type=float, default=99.0, help="size of the ride analyzed by the CLI (default 99 MB)")
    ap.add_argument("--compare-mb", type=float, default=10.0, help="size of the in-process comparison (10 MB)")
    ap.add_argument("--quick", action="store_true", help="2 MB comparison, 10 MB CLI ride")
    args = ap.parse_args()
    if args.quick:
        args.mb, args.compare_mb = 10.0, 2.0
    platform = default_platform()

    data = make_ride(args.compare_mb)
    ride = decode_binary(data, platform)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"in process: {len(data) / 1e6:.1f} MB ride, {ride.frames:,} frames at {ride.rate_hz:g} Hz")
    t_old, old = timed(whole_array_figures, platform, ride.dofs, ride.rate_hz)
    _FIELDS[:] = list(old)
    t_new, new = timed(chunked_figures, platform, ride.dofs, ride.rate_hz)
    m_old = peak_mb(whole_array_figures, platform, ride.dofs, ride.rate_hz)
    m_new = peak_mb(chunked_figures, platform, ride.dofs, ride.rate_hz)
    print(f"  whole arrays (before): {t_old:6.2f} s, peak allocations {m_old:8.1f} MB")
    print(f"  chunked (now):         {t_new:6.2f} s, peak allocations {m_new:8.1f} MB  (the ride itself: "
          f"{ride.dofs.nbytes / 1e6:.1f} MB, not counted: allocated before)")  # fmt: skip
    print(f"  figures agree: {same(old, new)}")

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "big.ride"
        path.write_bytes(make_ride(args.mb))
        frames = path.stat().st_size // 12
        print(f"nvmp analyze: {path.stat().st_size / 1e6:.1f} MB ride, {frames:,} frames ({frames / 60 / 3600:.1f} h)")
        wall, rss, status = cli_run(path)
        print(f"  now: {wall:6.1f} s wall, peak RSS {rss:7.0f} MB, exit status {status}")
    print(f"load average {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
