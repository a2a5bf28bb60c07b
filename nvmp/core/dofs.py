"""The six degrees of freedom: their order, names and units, used everywhere in NVMP.

Order is the paper's: roll, pitch, yaw (rad), heave, surge, sway (m). Moog's own interface
orders them roll, pitch, heave, surge, yaw, sway; converting to and from that order belongs to
the ride-file and network modules, never to the core.
"""

from __future__ import annotations

import numpy as np

DOF_NAMES: tuple[str, ...] = ("roll", "pitch", "yaw", "heave", "surge", "sway")
DOF_UNITS: tuple[str, ...] = ("rad", "rad", "rad", "m", "m", "m")
ROLL, PITCH, YAW, HEAVE, SURGE, SWAY = range(6)
ANGLES = slice(0, 3)


def as_dofs(values: object) -> np.ndarray:
    """Return `values` as a float64 array whose last axis holds the six DOFs."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 6:
        raise ValueError(f"expected DOFs with a last axis of 6 ({', '.join(DOF_NAMES)}), got shape {arr.shape}")
    return arr
