"""Scale a short synthetic ride with both methods and print the paper's Table 1 columns.

A 2-minute ride at 60 Hz (a few sinusoids per DOF about neutral, seeded) is first clamped to the
software limits, then scaled until every leg is legal: "heuristic" is the paper's cycles
(dml = 0.01 x cycle), "exact" the largest uniform factor toward neutral. Table 1 columns: frames,
violated, excess (over the 60-cycle budget), max dml, average dml over violated frames.

Run: python examples/scale_a_ride.py
"""

import numpy as np

from nvmp import default_platform
from nvmp.core.scaling import scale

platform = default_platform()
rng = np.random.default_rng(7)
t = np.arange(2 * 60 * 60) / 60.0  # 2 minutes of 1/60 s frames
half_range = (platform.dof_max - platform.dof_min) / 2
freqs, phases = rng.uniform(0.05, 1.5, (3, 6)), rng.uniform(0, 2 * np.pi, (3, 6))
waves = np.sin(2 * np.pi * freqs[:, None, :] * t[None, :, None] + phases[:, None, :]).sum(axis=0) / 3
ride = platform.neutral + 0.7 * half_range * waves  # (frames, 6)

print(f"{'method':10s} {'frames':>7s} {'violated':>8s} {'excess':>6s} {'max dml':>7s} {'avg dml':>7s}  motion kept")
for method in ("heuristic", "exact"):
    r = scale(platform, ride, method=method)
    v = r.violated
    avg_dml = r.dml[v].mean() if v.any() else 0.0
    print(
        f"{method:10s} {len(ride):7d} {v.sum():8d} {r.excess.sum():6d} {r.dml.max():7.2f} {avg_dml:7.3f}"
        f"  {r.factor[v].mean():.3f} (mean over violated frames)"
    )
    assert platform.is_legal(r.dofs).all()
print("(dml is the heuristic's; the exact method uses no cycles, so its dml and excess are 0)")
