"""Compiled batch inverse kinematics: the six leg lengths of n poses in one numba kernel.

`nvmp.core.kinematics.leg_lengths` calls `leg_lengths_soa` for every batch when numba is
importable (it is a declared dependency); the numpy formulation stays as the fallback and as the
reference the tests hold this kernel to. The maths is eq. 3-7 as in kinematics.py: Q = Rz(yaw)
Ry(pitch) Rx(roll), r = (surge, sway, home_height + heave), leg i = |r + Q b_i - a_i|.

Why it is fast (one core, no threads, `fastmath=False`, so no reassociation and no FMA
contraction: the results do not depend on the CPU's vector width):

- poses are processed in chunks of `CHUNK` that stay in the L1 cache, column by column
  (structure of arrays), so every inner loop is a plain loop over contiguous float64 that LLVM
  vectorises (4 or 8 lanes);
- sine and cosine come from `_sincos`, a branch-free Cody-Waite reduction to [-pi/4, pi/4] and
  Cephes' minimax polynomials (within 2 ulp of libm), which vectorises where a call to libm's
  sin/cos cannot. Angles that are not finite or beyond `TRIG_BOUND` rad go through `math.sin`
  / `math.cos` instead (a NaN or infinite angle gives NaN lengths, as in the numpy path; a NaN
  translation NaN lengths too, an infinite one infinite lengths where numpy's matrix product
  makes NaN of 0 * inf);
- leg by leg, the joint coordinates are loop constants and the poses' Q entries rows in L1.

`cache=True` keeps the machine code in numba's cache (a `__pycache__` next to this file, or
numba's user-wide cache dir when that is read-only), so only the first import on a machine pays
the compilation; docs/performance.md has what import costs cold and warm.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

_IN2 = types.Array(types.float64, 2, "C", readonly=True)  # writable arrays convert to it
_OUT2 = types.Array(types.float64, 2, "C")

# Poses per chunk: 21 float64 rows of CHUNK (6 DOFs, 6 sines/cosines, 9 Q entries) = 21.5 KB at
# 128, inside any x86-64 L1 data cache (32-48 KB); 64 and 256 measured within 5 % of it.
CHUNK = 128

# pi/2 in three parts (Cephes' DP1-DP3 for pi/4, doubled, so exact; 23, 21 and 49 significant
# bits): q * P1 and q * P2 are exact for |q| < 2^30, the reduced argument good to ~1 ulp while
# |x| <= TRIG_BOUND.
_P1 = 1.57079625129699707031e0
_P2 = 7.54978941586159635335e-8
_P3 = 5.39030285815811905290e-15
_TWO_OVER_PI = 0.63661977236758134308
# Cephes sin.c / cos.c minimax coefficients on [-pi/4, pi/4].
_S0, _S1, _S2 = 1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6
_S3, _S4, _S5 = -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1
_C0, _C1, _C2 = -1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7
_C3, _C4, _C5 = 2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2
# Beyond this (rad) or not finite: libm. A platform's angles are within +-pi; 1e5 rad is far out,
# and well inside what the reduction is good for.
TRIG_BOUND = 1e5


@njit(cache=True, fastmath=False, inline="always")
def _sincos(x: float) -> tuple[float, float]:
    """(sin x, cos x) for |x| <= TRIG_BOUND, branch-free so that a loop of it vectorises."""
    q = math.floor(x * _TWO_OVER_PI + 0.5)  # the nearest quadrant
    r = ((x - q * _P1) - q * _P2) - q * _P3  # x - q pi/2, in [-pi/4, pi/4] (to rounding)
    z = r * r
    s = r + r * z * (((((_S0 * z + _S1) * z + _S2) * z + _S3) * z + _S4) * z + _S5)
    c = 1.0 - 0.5 * z + z * z * (((((_C0 * z + _C1) * z + _C2) * z + _C3) * z + _C4) * z + _C5)
    # The quadrant q mod 4 in float arithmetic (exact), not an int conversion: that would be
    # undefined for the NaN or huge x whose results the caller replaces anyway.
    m = q - 4.0 * math.floor(q * 0.25)
    swap = (m == 1.0) | (m == 3.0)  # odd quadrant: sin and cos trade places ...
    sign_s = -1.0 if m >= 2.0 else 1.0  # ... quadrants 2 and 3 negate sin, 1 and 2 cos
    sign_c = -1.0 if (m == 1.0) | (m == 2.0) else 1.0
    return (c if swap else s) * sign_s, (s if swap else c) * sign_c


@njit(cache=True, fastmath=False)  # for tests: compiled on its first call, not at import
def sincos(x: np.ndarray, s: np.ndarray, c: np.ndarray) -> None:
    """s, c = sin x, cos x elementwise over 1-D arrays, as the kernel computes them (for tests)."""
    for k in range(x.shape[0]):
        s[k], c[k] = _sincos(x[k])
    for k in range(x.shape[0]):
        if not abs(x[k]) <= TRIG_BOUND:
            s[k], c[k] = math.sin(x[k]), math.cos(x[k])


# An explicit signature: compiled (or loaded from the cache) when this module is imported, never
# in the middle of a 60 Hz tick, and no other specialisation can be compiled later by surprise.
@njit(types.void(_IN2, _IN2, _IN2, types.float64, _OUT2), cache=True, fastmath=False)
def leg_lengths_soa(dofs: np.ndarray, base: np.ndarray, plat: np.ndarray, home_height: float, out: np.ndarray) -> None:
    """out[i, k] = length of leg i for pose dofs[k]: dofs (n, 6), base and plat (6, 3), out (6, n)."""
    n = dofs.shape[0]
    x = np.empty((6, CHUNK))  # the chunk's DOFs, one row per DOF
    sc = np.empty((6, CHUNK))  # sin roll, pitch, yaw; cos roll, pitch, yaw
    q = np.empty((9, CHUNK))  # Q entries, row-major
    for start in range(0, n, CHUNK):
        w = min(CHUNK, n - start)
        for k in range(w):
            for j in range(6):
                x[j, k] = dofs[start + k, j]
        bad = 0
        for a in range(3):
            for k in range(w):
                sc[a, k], sc[3 + a, k] = _sincos(x[a, k])
            for k in range(w):
                bad += not abs(x[a, k]) <= TRIG_BOUND
        if bad:
            for a in range(3):
                for k in range(w):
                    if not abs(x[a, k]) <= TRIG_BOUND:
                        sc[a, k], sc[3 + a, k] = math.sin(x[a, k]), math.cos(x[a, k])
        for k in range(w):
            sr, sp, sy, cr, cp, cy = sc[0, k], sc[1, k], sc[2, k], sc[3, k], sc[4, k], sc[5, k]
            spcr, spsr = sp * cr, sp * sr
            q[0, k] = cy * cp
            q[1, k] = cy * spsr - sy * cr
            q[2, k] = cy * spcr + sy * sr
            q[3, k] = sy * cp
            q[4, k] = sy * spsr + cy * cr
            q[5, k] = sy * spcr - cy * sr
            q[6, k] = -sp
            q[7, k] = cp * sr
            q[8, k] = cp * cr
        for i in range(6):
            b0, b1, b2 = plat[i, 0], plat[i, 1], plat[i, 2]
            ax, ay, az = base[i, 0], base[i, 1], base[i, 2] - home_height
            for k in range(w):
                lx = x[4, k] + (q[0, k] * b0 + q[1, k] * b1 + q[2, k] * b2) - ax
                ly = x[5, k] + (q[3, k] * b0 + q[4, k] * b1 + q[5, k] * b2) - ay
                lz = x[3, k] + (q[6, k] * b0 + q[7, k] * b1 + q[8, k] * b2) - az
                out[i, start + k] = math.sqrt(lx * lx + ly * ly + lz * lz)
