"""Benchmark of the NVMP numerical core, each figure next to a reference measured in the same run.

    python bench/bench_core.py            # full run (~20 s on a 2-core machine)
    python bench/bench_core.py --quick    # 10x smaller sizes, a quick smoke run
    python bench/bench_core.py --json     # the results as JSON on stdout (progress goes to stderr)

What is measured (DOF order roll, pitch, yaw, heave, surge, sway; heave up from settled):

- batch IK throughput on 10^6 random poses near neutral: `Platform.leg_lengths` (the compiled
  kernel, nvmp.core.ik_kernel) against scalar C (bench/ik_reference.c, compiled in this run with
  `cc -O2`, and with `-O3 -march=native`, loaded with ctypes, its results checked against nvmp's
  to 1e-12 m first; skipped with a note when there is no C compiler), the numpy formulation
  (`leg_lengths_numpy`, the fallback and the code before the kernel), a naive per-pose numpy
  loop (extrapolated from a small sample) and a straightforward vectorised np.einsum version;
- what the kernel costs a process at start (import numba, load or compile it, first call), in
  child processes with an empty numba cache (cold) and then the same cache (warm);
- IK latency for 1, 30 and 100 poses (the 60 Hz tick's sizes) against the numpy formulation;
- single-pose IK + heuristic scaling latency (a legal and an illegal pose);
- forward kinematics warm-started 0.001 off, against the same Newton iteration written naively
  (finite-difference Jacobian, np.linalg.solve);
- DOF scaling of a synthetic 45-minute ride (162,000 frames at 60 Hz) with both methods, against
  calling scale() frame by frame in a Python loop.

The C compiler is $CC or cc. The bench runs on trees from before the kernel too, for a before /
after comparison against the same C: `cd <old tree> && PYTHONPATH=. python <this>/bench_core.py`.

BLAS is limited to one thread (set before numpy is imported), so every figure is one core's.
Throughputs are the best of several repeats; latencies are the median of many calls after a
warm-up, with the garbage collector off while timing.
"""

from __future__ import annotations

import os

# One BLAS/OpenMP thread: must be set before numpy is imported anywhere in the process.
os.environ["OPENBLAS_NUM_THREADS"] = "1"
os.environ["OMP_NUM_THREADS"] = "1"
os.environ["MKL_NUM_THREADS"] = "1"

import argparse
import ctypes
import gc
import json
import math
import platform as pyplatform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

import nvmp
from nvmp import Platform, default_platform
from nvmp.core import kinematics
from nvmp.core.limits import LEG_TOLERANCE
from nvmp.core.scaling import CYCLE_BUDGET, MLIMIT, scale

# Trees before the compiled kernel (run with PYTHONPATH=<old tree>, from that tree's folder, to
# measure "before" against the same C reference): their leg_lengths is the numpy formulation.
numpy_leg_lengths = getattr(kinematics, "leg_lengths_numpy", kinematics.leg_lengths)
load_kernel = getattr(kinematics, "load_kernel", lambda: None)

THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
RATE_HZ = 60
RIDE_FRAMES = 45 * 60 * RATE_HZ  # 162,000
SEED = 2003
# Table 2 of the paper (rad, m): real poses near neutral, used as fixed test poses.
TABLE2 = np.array(
    [
        [-0.175, 0.035, 0.148, 0.251, 0.035, -0.013],
        [0.131, -0.105, -0.218, 0.260, -0.092, 0.006],
        [-0.087, -0.340, 0.061, 0.254, -0.114, 0.035],
    ]
)


def log(*args: object) -> None:
    print(*args, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------------------------
# Reference implementations (deliberately plain: they are what the fast paths are measured against)
# ---------------------------------------------------------------------------------------------


def naive_leg_lengths(p: Platform, pose) -> np.ndarray:
    """Paper eq. 3-7 for one pose, the textbook way: Q = Rz Ry Rx, then leg by leg."""
    roll, pitch, yaw, heave, surge, sway = pose
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    q = rz @ ry @ rx
    r = np.array([surge, sway, p.home_height + heave])
    out = np.empty(6)
    for i in range(6):
        out[i] = np.linalg.norm(r + q @ p.platform_joints[i] - p.base_joints[i])
    return out


def naive_batch(p: Platform, dofs: np.ndarray) -> np.ndarray:
    """naive_leg_lengths looped in Python over a batch (n, 6)."""
    return np.array([naive_leg_lengths(p, pose) for pose in dofs])


def einsum_leg_lengths(p: Platform, dofs: np.ndarray) -> np.ndarray:
    """Straightforward vectorised numpy over the whole batch: (n, 3, 3) rotations and np.einsum."""
    roll, pitch, yaw = dofs[:, 0], dofs[:, 1], dofs[:, 2]
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    q = np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
            np.stack([-sp, cp * sr, cp * cr], axis=-1),
        ],
        axis=-2,
    )
    r = np.stack([dofs[:, 4], dofs[:, 5], dofs[:, 3] + p.home_height], axis=-1)
    legs = r[:, None, :] + np.einsum("nij,kj->nki", q, p.platform_joints) - p.base_joints
    return np.sqrt(np.einsum("nki,nki->nk", legs, legs))


def _naive_legal(p: Platform, lengths: np.ndarray) -> bool:
    return bool(lengths.min() >= p.leg_min - LEG_TOLERANCE and lengths.max() <= p.leg_max + LEG_TOLERANCE)


def naive_heuristic(p: Platform, pose: np.ndarray, mlimit: float = MLIMIT) -> tuple[np.ndarray, int]:
    """The paper's scaling heuristic for one pose on top of naive_leg_lengths: (scaled, cycles)."""
    dofs = np.minimum(np.maximum(pose, p.dof_min), p.dof_max)
    lengths = naive_leg_lengths(p, dofs)
    if _naive_legal(p, lengths):
        return dofs, 0
    neutral_heave = p.neutral[3]
    for cycno in range(1, math.ceil(1.0 / mlimit) + 1):
        keep = 1.0 - min(mlimit * cycno, 1.0)
        short = lengths.min() < p.leg_min - LEG_TOLERANCE
        heave = dofs[3]
        dofs = dofs * keep
        dofs[3] = neutral_heave + (heave - neutral_heave) * keep if short else heave
        lengths = naive_leg_lengths(p, dofs)
        if _naive_legal(p, lengths):
            return dofs, cycno
    return p.neutral.copy(), cycno


def naive_forward(
    p: Platform, lengths: np.ndarray, guess: np.ndarray, tolerance: float = 1e-10, max_iterations: int = 30
) -> tuple[np.ndarray, int]:
    """Newton-Raphson FK the textbook way: forward-difference Jacobian of naive IK, np.linalg.solve."""
    q = np.array(guess, dtype=float)
    h = 1e-7
    for it in range(max_iterations + 1):
        f0 = naive_leg_lengths(p, q)
        err = f0 - lengths
        if np.max(np.abs(err)) <= tolerance:
            return q, it
        jac = np.empty((6, 6))
        for k in range(6):
            dq = q.copy()
            dq[k] += h
            jac[:, k] = (naive_leg_lengths(p, dq) - f0) / h
        q = q - np.linalg.solve(jac, err)
    raise RuntimeError("naive FK did not converge")


# ---------------------------------------------------------------------------------------------
# The synthetic ride
# ---------------------------------------------------------------------------------------------

# Amplitude of the smooth motion, as a fraction of each DOF's half software range. Chosen so that
# about 18 % of the frames are beyond the leg limits after clamping (combined DOFs reach the leg
# limits long before any single DOF reaches its software limit).
RIDE_AMPLITUDE = 0.5


def synthetic_ride(p: Platform, frames: int, seed: int = SEED) -> np.ndarray:
    """Reproducible ride (frames, 6) at 60 Hz: a few sinusoids per DOF plus occasional bumps."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / RATE_HZ
    half = (p.dof_max - p.dof_min) / 2
    ride = np.tile(p.neutral, (frames, 1))
    for dof in range(6):
        n_waves = int(rng.integers(2, 5))
        freq = rng.uniform(0.05, 1.5, n_waves)  # Hz
        phase = rng.uniform(0, 2 * np.pi, n_waves)
        weight = rng.dirichlet(np.ones(n_waves))  # the waves' amplitudes sum to RIDE_AMPLITUDE
        for f, ph, w in zip(freq, phase, weight, strict=True):
            ride[:, dof] += RIDE_AMPLITUDE * half[dof] * w * np.sin(2 * np.pi * f * t + ph)
    # Bumps: about one every 10 s, a Gaussian pulse of 0.1-0.5 s on all DOFs (a kerb, a landing).
    for _ in range(max(1, frames // (10 * RATE_HZ))):
        centre, width = rng.uniform(0, frames), rng.uniform(0.1, 0.5) * RATE_HZ
        lo, hi = max(0, int(centre - 4 * width)), min(frames, int(centre + 4 * width) + 1)
        pulse = np.exp(-0.5 * ((np.arange(lo, hi) - centre) / width) ** 2)
        ride[lo:hi] += pulse[:, None] * rng.normal(0.0, 0.5, 6) * half
    return ride


# ---------------------------------------------------------------------------------------------
# Timing helpers
# ---------------------------------------------------------------------------------------------


def best_seconds(fn, repeats: int) -> float:
    """Best (minimum) wall time of `repeats` calls of fn(), after one warm-up call."""
    fn()
    best = math.inf
    gc.disable()
    try:
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t0)
    finally:
        gc.enable()
    return best


def median_us(fn, calls: int, warmup: int = 200, budget_s: float = 0.5) -> float:
    """Median latency (us) of fn() over up to `calls` calls timed one by one with perf_counter_ns.

    Slow functions get fewer calls (at least 100) so that each measurement takes about `budget_s`.
    """
    t0 = time.perf_counter()
    for _ in range(warmup):
        fn()
    per_call = (time.perf_counter() - t0) / warmup
    calls = max(100, min(calls, int(budget_s / max(per_call, 1e-9))))
    samples = np.empty(calls, dtype=np.int64)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for i in range(calls):
            t0 = clock()
            fn()
            samples[i] = clock() - t0
    finally:
        gc.enable()
    return float(np.median(samples)) / 1e3


@dataclass
class Row:
    name: str
    value: float
    unit: str
    reference: float | None = None
    reference_name: str = ""
    higher_is_better: bool = True  # poses/s: higher; us and s: lower
    target: float | None = None
    stat: str = "median"  # "best" of repeats or "median" of calls
    key: str = ""  # short identifier for --json

    @property
    def speedup(self) -> float | None:
        if self.reference is None:
            return None
        return self.value / self.reference if self.higher_is_better else self.reference / self.value

    @property
    def verdict(self) -> str:
        if self.target is None:
            return "-"
        ok = self.value >= self.target if self.higher_is_better else self.value <= self.target
        return "PASS" if ok else "MISS"

    def to_dict(self) -> dict:
        return asdict(self) | {"speedup": self.speedup, "verdict": self.verdict}


def fmt(x: float | None) -> str:
    """4 significant digits; thousands and millions as k and M (13.8k, 5.06M)."""
    if x is None:
        return "-"
    for threshold, unit, suffix in ((1e9, 1e9, "G"), (1e6, 1e6, "M"), (1e4, 1e3, "k")):
        if abs(x) >= threshold:
            return f"{x / unit:.3g}{suffix}"
    return f"{x:.4g}"


# ---------------------------------------------------------------------------------------------
# The benchmarks
# ---------------------------------------------------------------------------------------------


C_SOURCE = Path(__file__).with_name("ik_reference.c")
C_BUILDS = (("-O2", ["-O2"]), ("-O3 -march=native", ["-O3", "-march=native"]))


def build_c_reference(workdir: str) -> tuple[dict, str]:
    """Compile bench/ik_reference.c with each of C_BUILDS into a shared library: ({flags: path}, note).

    The compiler is $CC or cc. An empty dict and the reason when there is none or it fails."""
    cc = os.environ.get("CC", "cc")
    if shutil.which(cc) is None:
        return {}, f"no C compiler ({cc!r} not found): the C reference is skipped"
    libs = {}
    for name, flags in C_BUILDS:
        out = os.path.join(workdir, f"ik_reference{flags[0]}{len(libs)}.so")
        cmd = [cc, *flags, "-shared", "-fPIC", "-o", out, str(C_SOURCE), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            if not libs:
                return {}, f"{' '.join(cmd)} failed: {proc.stderr.strip()[:300]}"
            continue
        libs[name] = out
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.split("\n", 1)[0]
    return libs, version


def c_leg_lengths(path: str, p: Platform):
    """ik_leg_lengths from the shared library at `path`, as fn(dofs (n, 6) C-contiguous, out (n, 6))."""
    lib = ctypes.CDLL(path)
    fn = lib.ik_leg_lengths
    ptr = ctypes.POINTER(ctypes.c_double)
    fn.argtypes = [ptr, ctypes.c_long, ptr, ptr, ctypes.c_double, ptr]
    fn.restype = None
    base = np.ascontiguousarray(p.base_joints, dtype=np.float64)
    plat = np.ascontiguousarray(p.platform_joints, dtype=np.float64)
    base_p, plat_p, home = base.ctypes.data_as(ptr), plat.ctypes.data_as(ptr), float(p.home_height)

    def run(dofs: np.ndarray, out: np.ndarray) -> None:
        assert dofs.flags.c_contiguous and out.flags.c_contiguous and dofs.shape == out.shape
        fn(dofs.ctypes.data_as(ptr), dofs.shape[0], base_p, plat_p, home, out.ctypes.data_as(ptr))

    run.keep = (lib, base, plat)  # the arrays the pointers point into live as long as fn
    return run


def best_interleaved(fns: dict, repeats: int) -> dict:
    """Best wall time of each fn over `repeats` rounds, one call of each per round (after a
    warm-up call): load on the shared machine shifts every contender alike, keeping ratios fair."""
    for fn in fns.values():
        fn()
    best = dict.fromkeys(fns, math.inf)
    gc.disable()
    try:
        for _ in range(repeats):
            for name, fn in fns.items():
                t0 = time.perf_counter()
                fn()
                best[name] = min(best[name], time.perf_counter() - t0)
    finally:
        gc.enable()
    return best


def bench_batch_ik(p: Platform, n: int, sample: int, rows: list[Row], info: dict) -> None:
    log(f"batch IK on {n:,} poses ...")
    rng = np.random.default_rng(SEED)
    spread = np.array([0.1, 0.1, 0.1, 0.05, 0.05, 0.05])  # rad, m about neutral
    dofs = p.neutral + rng.uniform(-1.0, 1.0, (n, 6)) * spread
    small = dofs[:sample]

    fast, ref, ein = p.leg_lengths(small), naive_batch(p, small), einsum_leg_lengths(p, small)
    err_fast, err_ein = float(np.max(np.abs(fast - ref))), float(np.max(np.abs(ein - ref)))
    assert err_fast <= 1e-12, f"fast IK differs from the naive reference by {err_fast:.3e} m"
    assert err_ein <= 1e-12, f"einsum IK differs from the naive reference by {err_ein:.3e} m"
    fast_all, numpy_all = p.leg_lengths(dofs), numpy_leg_lengths(p, dofs)
    err_numpy = float(np.max(np.abs(fast_all - numpy_all)))
    assert err_numpy <= 1e-12, f"fast IK differs from the numpy formulation by {err_numpy:.3e} m"
    info["ik_max_abs_error_vs_naive_m"] = {"fast": err_fast, "einsum": err_ein, "sample": sample}
    info["ik_max_abs_error_vs_numpy_m"] = err_numpy
    info["ik_kernel"] = load_kernel() is not None

    contenders = {"fast": lambda: p.leg_lengths(dofs), "numpy": lambda: numpy_leg_lengths(p, dofs)}
    workdir = tempfile.mkdtemp(prefix="nvmp-ik-c-")
    try:
        libs, note = build_c_reference(workdir)
        c_info: dict = {"compiler": note if libs else None, "skipped": None if libs else note, "builds": {}}
        if not libs:
            log(f"  {note}")
        c_in = np.ascontiguousarray(dofs)
        for flags, path in libs.items():
            run = c_leg_lengths(path, p)
            c_out = np.empty_like(c_in)
            run(c_in, c_out)
            err_c = float(np.max(np.abs(c_out - fast_all)))
            assert err_c <= 1e-12, f"C ({flags}) differs from nvmp by {err_c:.3e} m"
            c_info["builds"][flags] = {"max_abs_error_vs_nvmp_m": err_c}
            contenders[f"C {flags}"] = lambda run=run, c_out=c_out: run(c_in, c_out)
        best = best_interleaved(contenders, repeats=7)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    t_ein = best_seconds(lambda: einsum_leg_lengths(p, dofs), repeats=3)
    t_naive = best_seconds(lambda: naive_batch(p, small), repeats=3)
    fast_rate, numpy_rate, ein_rate, naive_rate = n / best["fast"], n / best["numpy"], n / t_ein, sample / t_naive
    label = f"IK batch {n:,} poses"
    naive_name = f"naive loop ({sample:,}, extrap.)"
    for flags in libs:
        c_rate = n / best[f"C {flags}"]
        c_info["builds"][flags]["poses_per_s"] = c_rate
        key = "o2" if flags == "-O2" else "o3_native"
        # The target: at least scalar C -O2 measured in this run, on one core.
        target = c_rate if flags == "-O2" else None
        rows.append(
            Row(f"{label}, fast path", fast_rate, "poses/s", c_rate, f"scalar C, cc {flags}, same run", target=target,
                stat="best", key=f"ik_batch_fast_vs_c_{key}")
        )  # fmt: skip
    if "-O2" in libs:
        rows.append(
            Row(f"{label}, numpy formulation", numpy_rate, "poses/s", n / best["C -O2"], "scalar C, cc -O2, same run",
                stat="best", key="ik_batch_numpy_vs_c_o2")
        )  # fmt: skip
    info["c_reference"] = c_info
    rows += [
        Row(f"{label}, fast path", fast_rate, "poses/s", numpy_rate, "numpy formulation (fallback), same batch",
            stat="best", key="ik_batch_fast_vs_numpy"),
        Row(f"{label}, fast path", fast_rate, "poses/s", naive_rate, naive_name, target=5e6, stat="best",
            key="ik_batch_fast_vs_naive"),
        Row(f"{label}, fast path", fast_rate, "poses/s", ein_rate, "einsum numpy, same batch", stat="best",
            key="ik_batch_fast_vs_einsum"),
        Row(f"{label}, einsum numpy", ein_rate, "poses/s", naive_rate, naive_name, stat="best",
            key="ik_batch_einsum_vs_naive"),
    ]  # fmt: skip


_STARTUP_CHILD = """
import json, time


def rss_mb():  # current RSS; ru_maxrss would carry the parent's peak across fork and exec
    with open("/proc/self/status") as f:
        return next(int(ln.split()[1]) for ln in f if ln.startswith("VmRSS:")) / 1024


t0 = time.perf_counter()
import numpy
from nvmp.core import kinematics
t1 = time.perf_counter()
rss0 = rss_mb()
kernel = getattr(kinematics, "load_kernel", lambda: None)()  # a platform file's load would
t2 = time.perf_counter()
rss1 = rss_mb()
from nvmp import default_platform
p = default_platform()
t3 = time.perf_counter()
p.leg_lengths(p.neutral + 0.01)
t4 = time.perf_counter()
print(json.dumps({"import_nvmp_s": t1 - t0, "load_kernel_s": t2 - t1, "platform_s": t3 - t2, "first_call_s": t4 - t3,
                  "rss_added_mb": rss1 - rss0, "kernel": kernel is not None}))
"""


def bench_kernel_startup(rows: list[Row], info: dict) -> None:
    """What the kernel costs a process once: in child processes, cold (empty numba cache) then warm."""
    log("IK kernel start-up cost (child processes, cold and warm numba cache) ...")
    results = {}
    with tempfile.TemporaryDirectory(prefix="nvmp-numba-cache-") as cache:
        env = os.environ | {"NUMBA_CACHE_DIR": cache}
        for phase in ("cold", "warm", "warm again"):
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-c", _STARTUP_CHILD], env=env, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if proc.returncode != 0:
                info["kernel_startup"] = {"error": proc.stderr.strip()[-500:]}
                log(f"  start-up child failed: {proc.stderr.strip()[-300:]}")
                return
            results[phase] = json.loads(proc.stdout) | {"process_s": wall}
    info["kernel_startup"] = results
    if not results["cold"]["kernel"]:
        return
    for phase, key in (("cold", "cold"), ("warm", "warm")):
        r = results[phase]
        rows.append(
            Row(f"IK kernel first use, {phase} numba cache (import, load, 1st call)",
                r["load_kernel_s"] + r["first_call_s"], "s", None, "", False, stat="once",
                key=f"ik_kernel_start_{key}_s")
        )  # fmt: skip


def bench_small_batches(p: Platform, calls: int, rows: list[Row]) -> None:
    """IK latency for the tick's batch sizes, against the numpy formulation (the code before the kernel)."""
    log("IK latency for 1, 30 and 100 poses ...")
    rng = np.random.default_rng(SEED)
    for n in (1, 30, 100):
        dofs = p.neutral + rng.uniform(-0.05, 0.05, (n, 6))
        if n == 1:
            dofs = dofs[0]
        assert np.max(np.abs(p.leg_lengths(dofs) - numpy_leg_lengths(p, dofs))) <= 1e-12
        fast_us = median_us(lambda d=dofs: p.leg_lengths(d), calls)
        numpy_us = median_us(lambda d=dofs: numpy_leg_lengths(p, d), calls)
        rows.append(
            Row(f"IK {n} pose{'s' if n > 1 else ''}, leg_lengths", fast_us, "us", numpy_us,
                "numpy formulation (before the kernel)", False, key=f"ik_{n}_poses_us")
        )  # fmt: skip


def bench_single_pose(p: Platform, calls: int, rows: list[Row], info: dict) -> None:
    log("single-pose IK and scaling latency ...")
    pose = TABLE2[0].copy()
    assert np.max(np.abs(p.leg_lengths(pose) - naive_leg_lengths(p, pose))) <= 1e-12
    fast_us = median_us(lambda: p.leg_lengths(pose), calls)
    naive_us = median_us(lambda: naive_leg_lengths(p, pose), calls)
    rows.append(Row("IK one pose, leg_lengths", fast_us, "us", naive_us, "naive per-pose", False, key="ik_one_pose_us"))

    # An illegal pose that needs a few cycles: Table 2 pose #3 pushed further out.
    illegal = p.neutral + 1.6 * (TABLE2[2] - p.neutral)
    for name, q in (("legal (Table 2 #1)", pose), ("illegal", illegal)):
        result = scale(p, q)
        ref_dofs, ref_cycles = naive_heuristic(p, q)
        assert int(result.cycles) == ref_cycles, (int(result.cycles), ref_cycles)
        assert np.max(np.abs(result.dofs - ref_dofs)) <= 1e-12
        label = f"{name}, {ref_cycles} cycles" if ref_cycles else name
        kind = "illegal" if ref_cycles else "legal"
        fast_us = median_us(lambda q=q: scale(p, q), calls)
        naive_us = median_us(lambda q=q: naive_heuristic(p, q), calls)
        target = None if ref_cycles else 50.0
        rows.append(
            Row(f"IK + heuristic scale, {label}", fast_us, "us", naive_us, "naive heuristic", False, target,
                key=f"scale_one_{kind}_us")
        )  # fmt: skip
        info[f"scale_one_{kind}"] = {"pose": q.tolist(), "cycles": ref_cycles}


def bench_forward(p: Platform, calls: int, rows: list[Row], info: dict) -> None:
    log("forward kinematics latency ...")
    true = TABLE2[0].copy()
    lengths = p.leg_lengths(true)
    guess = true + 0.001
    fk = kinematics.forward(p, lengths, guess=guess)
    assert bool(fk.converged), fk.reason
    ref_pose, ref_iter = naive_forward(p, lengths, guess)
    err, ref_err = float(np.max(np.abs(fk.dofs - true))), float(np.max(np.abs(ref_pose - true)))
    assert err < 1e-8 and ref_err < 1e-8, (err, ref_err)
    iters = int(fk.iterations)
    fast_us = median_us(lambda: kinematics.forward(p, lengths, guess=guess), calls, warmup=50)
    naive_us = median_us(lambda: naive_forward(p, lengths, guess), calls, warmup=50)
    name = f"FK warm start 0.001 off, {iters} iter (naive {ref_iter})"
    rows.append(Row(name, fast_us, "us", naive_us, "naive Newton, FD Jacobian", False, key="fk_warm_us"))
    info["fk"] = {"iterations": iters, "naive_iterations": ref_iter, "pose_error": err, "naive_pose_error": ref_err}


def bench_ride(p: Platform, frames: int, loop_frames: int, rows: list[Row], info: dict) -> None:
    log(f"scaling a synthetic {frames / RATE_HZ / 60:.1f}-minute ride ({frames:,} frames) ...")
    ride = synthetic_ride(p, frames)
    stride = max(1, frames // loop_frames)
    sample = ride[::stride][:loop_frames]  # spread over the whole ride, so representative of it
    minutes = frames / RATE_HZ / 60
    stats = {"frames": frames, "minutes": minutes, "loop_frames": len(sample), "loop_stride": stride}
    for method, repeats in (("heuristic", 5), ("exact", 3)):
        result = scale(p, ride, method=method)
        t_batch = best_seconds(lambda m=method: scale(p, ride, method=m), repeats)
        t0 = time.perf_counter()
        per_frame = [scale(p, pose, method=method) for pose in sample]  # timed once: it is long
        t_loop = time.perf_counter() - t0
        # The per-frame loop must give the same answer as the batch on the same frames.
        loop_dofs = np.array([r.dofs for r in per_frame])
        assert np.max(np.abs(loop_dofs - result.dofs[::stride][:loop_frames])) <= 1e-9, method
        t_loop_full = t_loop / len(sample) * frames
        v = result.violated
        stats[method] = {
            "seconds": t_batch,
            "frames_per_s": frames / t_batch,
            "loop_seconds_extrapolated": t_loop_full,
            "loop_frames_per_s": len(sample) / t_loop,
            "violated_fraction": float(v.mean()),
            "clamped_fraction": float(result.clamped.mean()),
            "max_cycles": int(result.cycles.max()),
            "mean_cycles_violated": float(result.cycles[v].mean()) if v.any() else 0.0,
            "excess_frames": int(result.excess.sum()),
            "mean_factor_violated": float(result.factor[v].mean()) if v.any() else 1.0,
            "min_factor": float(result.factor.min()),
            "all_legal": bool(np.all(p.is_legal(result.dofs))),
        }
        target = 0.1 if method == "heuristic" and frames == RIDE_FRAMES else None
        rows.append(
            Row(f"scale {minutes:g}-min ride ({frames:,} fr), {method}", t_batch, "s", t_loop_full,
                f"scale() per frame ({len(sample):,}, extrap.)", False, target, stat="best", key=f"ride_{method}_s")
        )  # fmt: skip
    info["ride"] = stats


def bench_dynamics(p: Platform, frames: int, rows: list[Row], info: dict) -> None:
    """Leg forces along a ride (what `nvmp analyze` adds) and per 60 Hz tick for 30 tabs."""
    from nvmp.analysis.analysis import analyze
    from nvmp.core.dynamics import frame_dynamics, sampled_rates, solve_dynamics
    from nvmp.core.kinematics import positions

    log(f"dynamics: {frames:,} frames and the live loop's 30 platforms ...")
    ride = synthetic_ride(p, frames)
    rates, accels = sampled_rates(ride, RATE_HZ)
    t_ride = best_seconds(lambda: solve_dynamics(p, ride, rates, accels), 3)
    t_analyze = best_seconds(lambda: analyze(p, ride), 2)
    t_scale = best_seconds(lambda: scale(p, ride), 3)
    minutes = frames / RATE_HZ / 60
    rows.append(
        Row(f"leg forces + head, {minutes:g}-min ride", t_ride, "s", None, "", False, stat="best", key="dyn_ride_s")
    )
    rows.append(
        Row(f"nvmp analyze, {minutes:g}-min ride (both methods, dynamics)", t_analyze, "s", t_scale,
            "heuristic scaling alone", False, stat="best", key="analyze_s")
    )  # fmt: skip
    rng = np.random.default_rng(SEED)
    x = p.neutral + rng.uniform(-0.05, 0.05, (30, 6))
    v, a = rng.uniform(-0.3, 0.3, (30, 6)), rng.uniform(-3, 3, (30, 6))
    ik = p.inverse(x)
    origins = positions(p, x)
    t_fast = median_us(lambda: frame_dynamics(p, ik, origins, x, v, a), 2_000)
    t_general = median_us(lambda: solve_dynamics(p, x, v, a), 500)
    rows.append(
        Row("dynamics of one tick, 30 platforms (live loop path)", t_fast, "us", t_general,
            "general solve_dynamics, same poses", False, key="dyn_tick_us")
    )  # fmt: skip
    # What one chart update costs the tick (plot_panel.refresh without viser): the 20 s window
    # of the columns the DOFs chart draws, decimated to 120 samples, as uPlot arrays.
    from nvmp.sim.telemetry import WIDTH, History, decimate
    from nvmp.web.charts import chart_arrays, chart_specs

    history = History()
    for i, row in enumerate(rng.normal(size=(3600, WIDTH))):
        history.append(i / RATE_HZ, row)
    spec = chart_specs(p)["dofs"]
    columns = np.array(sorted({s.column for s in spec.series}))

    def chart_update(cols: np.ndarray | None) -> tuple:
        t, rows = history.window(20.0, cols)
        t, small = decimate(t, rows, 120)
        full = np.zeros((len(t), WIDTH))
        full[:, cols if cols is not None else slice(None)] = small
        return chart_arrays(spec, t, full)

    t_chart = median_us(lambda: chart_update(columns), 1_000)
    t_whole = median_us(lambda: chart_update(None), 1_000)
    rows.append(
        Row("one chart update (DOFs, 20 s window)", t_chart, "us", t_whole, "window of every column", False,
            key="chart_us")
    )  # fmt: skip

    from nvmp.formats.ride import Ride, decode_binary, encode_binary

    data = encode_binary(Ride(ride), p)
    t_decode = best_seconds(lambda: decode_binary(data, p), 3)
    t_encode = best_seconds(lambda: encode_binary(Ride(ride), p), 3)
    rows.append(
        Row(f"decode a {minutes:g}-min 16-bit ride", t_decode, "s", None, "", False, stat="best", key="decode_s")
    )
    rows.append(
        Row(f"encode a {minutes:g}-min 16-bit ride", t_encode, "s", None, "", False, stat="best", key="encode_s")
    )
    info["dynamics"] = {"frames": frames}


def machine_info() -> dict:
    model = pyplatform.processor()
    if not model:
        try:
            with open("/proc/cpuinfo", encoding="utf-8") as f:
                model = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), "")
        except OSError:
            model = ""
    try:
        blas = np.__config__.CONFIG["Build Dependencies"]["blas"]
        blas = f"{blas.get('name')} {blas.get('version')}"
    except (AttributeError, KeyError, TypeError):
        blas = "unknown"
    try:
        import numba

        numba_version = numba.__version__
    except ImportError:
        numba_version = None
    return {
        "processor": pyplatform.processor(),
        "cpu_model": model,
        "cpu_count": os.cpu_count(),
        "machine": pyplatform.machine(),
        "system": f"{pyplatform.system()} {pyplatform.release()}",
        "python": pyplatform.python_version(),
        "numpy": np.__version__,
        "blas": blas,
        "numba": numba_version,
        "nvmp": nvmp.__version__,
        "nvmp_path": os.path.dirname(os.path.abspath(nvmp.__file__)),
        "threads_env": {k: os.environ.get(k) for k in THREAD_VARS},
    }


def print_report(machine: dict, rows: list[Row], info: dict, args: argparse.Namespace, elapsed: float) -> None:
    print("NVMP core benchmark" + (" (--quick: 10x smaller sizes)" if args.quick else ""))
    print(
        f"machine: processor()={machine['processor']!r}, cpu {machine['cpu_model']!r}, "
        f"os.cpu_count()={machine['cpu_count']}, {machine['system']}"
    )
    print(
        f"python {machine['python']}, numpy {machine['numpy']} ({machine['blas']}), numba {machine['numba']}, "
        f"nvmp {machine['nvmp']} "
        f"from {machine['nvmp_path']}"
    )
    print("BLAS limited to ONE thread: " + ", ".join(f"{k}=1" for k in THREAD_VARS) + " set before importing numpy")
    print("throughputs and ride times: best of repeats; latencies: median of many calls after warm-up (gc off)")
    print()
    headers = ("benchmark", "value", "unit", "reference", "reference is", "speed-up", "target", "result")
    table = [
        (
            r.name,
            fmt(r.value),
            r.unit,
            fmt(r.reference),
            r.reference_name,
            "-" if r.speedup is None else f"{r.speedup:.1f}x",
            "-" if r.target is None else ("≥ " if r.higher_is_better else "≤ ") + fmt(r.target),
            r.verdict,
        )
        for r in rows
    ]
    widths = [max(len(h), *(len(t[i]) for t in table)) for i, h in enumerate(headers)]
    right = {1, 3, 5, 6}

    def render(cells: tuple[str, ...]) -> str:
        padded = (c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths, strict=True)))
        return "  ".join(padded).rstrip()

    print(render(headers))
    print("-" * len(render(headers)))
    for t in table:
        print(render(t))
    print()
    err = info["ik_max_abs_error_vs_naive_m"]
    print(
        f"IK check: max |fast - naive| = {err['fast']:.1e} m, |einsum - naive| = {err['einsum']:.1e} m "
        f"on {err['sample']:,} poses (asserted <= 1e-12 m); |fast - numpy formulation| = "
        f"{info['ik_max_abs_error_vs_numpy_m']:.1e} m on the whole batch; compiled kernel in use: {info['ik_kernel']}"
    )
    c = info["c_reference"]
    if c["skipped"]:
        print(f"C reference: SKIPPED, {c['skipped']}")
    else:
        checks = ", ".join(f"{flags}: {b['max_abs_error_vs_nvmp_m']:.1e} m" for flags, b in c["builds"].items())
        print(
            f"C reference: bench/ik_reference.c, {c['compiler']}, scalar, one core, preallocated output; "
            f"max |C - nvmp| on the whole batch {checks} (asserted <= 1e-12 m)"
        )
    start = info.get("kernel_startup", {})
    if "error" in start:
        print(f"IK kernel start-up: child failed: {start['error'][-200:]}")
    elif start:
        parts = [
            f"{phase} {r['load_kernel_s']:.2f} s import numba + load kernel, "
            f"{1e3 * r['first_call_s']:.2f} ms 1st call, "
            f"+{r['rss_added_mb']:.0f} MB RSS (process {r['process_s']:.2f} s)"
            for phase, r in start.items()
        ]
        print("IK kernel start-up (child processes, fresh NUMBA_CACHE_DIR): " + "; ".join(parts))
    fk = info["fk"]
    print(
        f"FK check: Table 2 pose #1 recovered to {fk['pose_error']:.1e} (naive {fk['naive_pose_error']:.1e}) "
        f"in {fk['iterations']} Newton iterations (naive {fk['naive_iterations']})"
    )
    ride = info["ride"]
    print(
        f"ride: {ride['frames']:,} frames ({ride['minutes']:.1f} min at {RATE_HZ} Hz, seed {SEED}), per-frame loop "
        f"over {ride['loop_frames']:,} frames (stride {ride['loop_stride']}) and extrapolated"
    )
    for method in ("heuristic", "exact"):
        s = ride[method]
        cycles = (
            f"cycles max {s['max_cycles']}, mean {s['mean_cycles_violated']:.2f} over violated frames"
            if method == "heuristic"
            else "cycles: n/a (exact marches to the boundary, reports 0 cycles)"
        )
        print(
            f"  {method:9s}: {s['frames_per_s']:,.0f} frames/s batch, {s['loop_frames_per_s']:,.0f} frames/s "
            f"per-frame loop; violated {100 * s['violated_fraction']:.1f} % after clamping "
            f"(clamped {100 * s['clamped_fraction']:.1f} %)"
        )
        print(
            f"  {'':9s}  {cycles}; excess (> {CYCLE_BUDGET} cycles) {s['excess_frames']}; motion kept "
            f"(factor) over violated frames: mean {s['mean_factor_violated']:.3f}, min {s['min_factor']:.3f}; "
            f"all frames legal after: {s['all_legal']}"
        )
    print(f"\ntotal bench time {elapsed:.1f} s")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--quick", action="store_true", help="10x smaller sizes")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    args = parser.parse_args(argv)
    k = 10 if args.quick else 1
    start = time.perf_counter()
    p = default_platform()
    rows: list[Row] = []
    info: dict = {}
    bench_batch_ik(p, n=1_000_000 // k, sample=2_000 // k, rows=rows, info=info)
    bench_kernel_startup(rows=rows, info=info)
    bench_small_batches(p, calls=20_000 // k, rows=rows)
    bench_single_pose(p, calls=20_000 // k, rows=rows, info=info)
    bench_forward(p, calls=1_000 // k, rows=rows, info=info)
    bench_ride(p, frames=RIDE_FRAMES // k, loop_frames=5_000 // k, rows=rows, info=info)
    bench_dynamics(p, frames=RIDE_FRAMES // k, rows=rows, info=info)
    elapsed = time.perf_counter() - start
    machine = machine_info()
    if args.json:
        doc = {"quick": args.quick, "machine": machine, "results": [r.to_dict() for r in rows], "checks": info}
        print(json.dumps(doc | {"elapsed_s": elapsed}, indent=2))
    else:
        print_report(machine, rows, info, args, elapsed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
