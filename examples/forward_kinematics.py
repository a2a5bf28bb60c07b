"""Forward kinematics: pose -> leg lengths -> pose, and what happens with impossible lengths.

`nvmp.core.kinematics.forward` returns a ForwardKinematics result (pose, converged, iterations,
residual, reason) per row and never raises; `Platform.forward` returns the poses and raises
ForwardKinematicsError if any row has no trustworthy pose.

Run: python examples/forward_kinematics.py
"""

import numpy as np

from nvmp import ForwardKinematicsError, default_platform
from nvmp.core import kinematics

platform = default_platform()
pose = np.array([-0.175, 0.035, 0.148, 0.251, 0.035, -0.013])  # Table 2 #1 (rad, m)
lengths = platform.leg_lengths(pose)
back = platform.forward(lengths, guess=pose + 0.001)  # warm start, as from the previous frame
print("pose     ", np.round(pose, 6).tolist())
print("lengths  ", np.round(lengths, 6).tolist())
print("recovered", np.round(back, 6).tolist(), f"error {np.max(np.abs(back - pose)):.1e}")

cases = {
    "legal lengths, no guess (starts at neutral)": lengths,
    "one leg 3 m, the rest neutral": np.r_[3.0, platform.leg_lengths(platform.neutral)[1:]],
    "all legs 0.1 m": np.full(6, 0.1),
    "a NaN length": np.r_[np.nan, lengths[1:]],
}
result = kinematics.forward(platform, np.array(list(cases.values())))  # a batch of 4 rows
for name, ok, its, res, why in zip(
    cases, result.converged, result.iterations, result.residual, result.reason, strict=True
):
    print(f"{name:45s} converged={ok!s:5s} iterations={its:2d} residual={res:.1e} {why!r}")

try:
    platform.forward(np.full(6, 0.1))
except ForwardKinematicsError as err:
    print("\nPlatform.forward raised ForwardKinematicsError:", err)
