"""Leg lengths of the paper's Table 2 poses, and the leg-limit check for each.

Shows `Platform.leg_lengths` on single poses (and on a batch), and `Platform.check(dofs).describe()`,
which names every leg outside 0.739-1.019 m. The Table 2 poses were flown on the real Moog base, so
they are legal; a fourth pose, Table 2 #3 pushed 60 % further from neutral, is not.

Run: python examples/ik_single_pose.py
"""

import numpy as np

from nvmp import DOF_NAMES, default_platform

platform = default_platform()
table2 = np.array(
    [
        [-0.175, 0.035, 0.148, 0.251, 0.035, -0.013],
        [0.131, -0.105, -0.218, 0.260, -0.092, 0.006],
        [-0.087, -0.340, 0.061, 0.254, -0.114, 0.035],
    ]
)  # rad, m; heave up from settled
too_far = platform.neutral + 1.6 * (table2[2] - platform.neutral)
poses = {"Table 2 #1": table2[0], "Table 2 #2": table2[1], "Table 2 #3": table2[2], "#3 x 1.6": too_far}

print(f"{platform.name}: legs {platform.leg_min}-{platform.leg_max} m; DOFs {', '.join(DOF_NAMES)}")
for name, pose in poses.items():
    lengths = platform.leg_lengths(pose)  # (6,) -> (6,)
    report = platform.check(pose)
    legs = " ".join(f"{letter}={length:.4f}" for letter, length in zip(platform.letters, lengths, strict=True))
    print(f"\n{name}: {np.round(pose, 3).tolist()}\n  legs (m): {legs}, margin {report.margin:+.4f} m")
    for message in report.describe(platform.letters) or ["all legs within limits"]:
        print("  " + message)

# The same call takes a whole batch (..., 6) -> (..., 6).
print("\nbatch of all four, shape", platform.leg_lengths(np.array(list(poses.values()))).shape)
