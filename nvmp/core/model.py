"""The platform model's data: joint geometry, leg limits, DOF software limits, neutral and park poses,
mass properties, and what is derived from them once (the leg map of the batched IK, the
characteristic length, the assembly mode).

The bottom of the core under `Platform` (nvmp/core/platform.py, which adds the methods):
kinematics, limits and dynamics take a `PlatformModel`, so they never import platform.py, and
platform.py imports them: no circle. numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nvmp.core.bodies import Dynamics
from nvmp.core.dofs import HEAVE, PITCH, ROLL, SURGE, SWAY, YAW
from nvmp.core.rotations import rotation_matrices


@dataclass(frozen=True, eq=False)
class PlatformModel:
    """A 6-6 Stewart platform's numbers. Arrays are in SI units, DOFs in NVMP order (see nvmp.core.dofs).

    Every kinematic function takes one; `nvmp.core.platform.Platform` is this with methods.
    """

    name: str
    base_joints: np.ndarray  # (6, 3) m, a_i in the base frame R
    platform_joints: np.ndarray  # (6, 3) m, b_i in the platform frame R'
    home_height: float  # m, height of R' above R when heave = 0 (settled)
    leg_min: float  # m
    leg_max: float  # m
    dof_min: np.ndarray  # (6,) software excursion limits, absolute (heave from settled)
    dof_max: np.ndarray  # (6,)
    velocity_min: np.ndarray  # (6,) rad/s, m/s
    velocity_max: np.ndarray  # (6,)
    acceleration_min: np.ndarray  # (6,) rad/s^2, m/s^2
    acceleration_max: np.ndarray  # (6,)
    neutral: np.ndarray  # (6,) the pose "Proceed to neutral" goes to; scaling scales about it
    park: np.ndarray  # (6,) the settled pose
    letters: tuple[str, ...] = ("A", "B", "C", "D", "E", "F")
    colors: tuple[str, ...] = ("#e6194b", "#f58231", "#ffe119", "#3cb44b", "#4363d8", "#911eb4")
    description: str = ""
    # Ride-file layout defaults for this platform ([ride] table: byte_order, channel_order, header,
    # rate_hz, span); nvmp.formats.ride.RideLayout.from_dict validates it. Empty: NVMP's defaults.
    ride_layout: dict = field(default_factory=dict)
    # Masses, inertias, rider head and leg force limits ([dynamics] table; nvmp.core.dynamics has the
    # model and the documented default assumptions). None: the defaults.
    dynamics: Dynamics = field(default_factory=Dynamics)
    # Derived once, used on every frame.
    _leg_map: np.ndarray = field(init=False, repr=False)
    characteristic_length: float = field(init=False, repr=False)
    assembly_mode: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in (
            "base_joints", "platform_joints", "dof_min", "dof_max", "velocity_min", "velocity_max",
            "acceleration_min", "acceleration_max", "neutral", "park",
        ):  # fmt: skip
            arr = np.array(getattr(self, name), dtype=np.float64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "letters", tuple(self.letters))
        object.__setattr__(self, "colors", tuple(self.colors))
        if self.dynamics is None:
            object.__setattr__(self, "dynamics", Dynamics())
        object.__setattr__(self, "_leg_map", _leg_map(self))
        radius = float(np.mean(np.linalg.norm(self.platform_joints[:, :2], axis=1)))
        object.__setattr__(self, "characteristic_length", radius if radius > 0 else 1.0)
        object.__setattr__(self, "assembly_mode", _assembly_mode(self))


def _leg_map(platform: PlatformModel) -> np.ndarray:
    """(18, 13) matrix M so that M @ [Q as 9 entries, r, 1] = the six leg vectors, flattened.

    Leg vector i, component j: sum_k Q[j, k] b[i, k] + r[j] - a[i, j]. Folding the whole of
    eq. 4 into one matrix product lets BLAS do the work for a batch in a single call.
    """
    b, a = platform.platform_joints, platform.base_joints
    m = np.zeros((18, 13))
    for i in range(6):
        for j in range(3):
            row = 3 * i + j
            m[row, 3 * j : 3 * j + 3] = b[i]
            m[row, 9 + j] = 1.0
            m[row, 12] = -a[i, j]
    m[2::3, 12] += platform.home_height  # heave is measured from the settled position
    return m


def _assembly_mode(platform: PlatformModel) -> float:
    """Sign of det of the twist Jacobian at neutral (`kinematics.twist_jacobian`, the same formula
    on one pose): forward kinematics rejects a solution in another assembly mode. 0: singular."""
    n = platform.neutral
    q = rotation_matrices(n[ROLL], n[PITCH], n[YAW])
    origin = np.array([n[SURGE], n[SWAY], n[HEAVE] + platform.home_height])
    top = origin + platform.platform_joints @ q.T
    legs = top - platform.base_joints
    directions = legs / np.sqrt(np.einsum("ij,ij->i", legs, legs))[:, None]
    moment = np.cross(top - origin, directions) / platform.characteristic_length
    return float(np.sign(np.linalg.det(np.concatenate([directions, moment], axis=-1))))
