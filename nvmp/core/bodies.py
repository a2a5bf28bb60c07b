"""Mass properties of the moving platform: rigid bodies, the defaults, and `Dynamics`.

Plain data (a `PlatformModel` holds one `Dynamics`); nvmp/core/dynamics.py has the model that
uses them (leg forces, the rider's specific force). numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

STANDARD_GRAVITY = 9.80665  # m/s^2, also the unit "g" of every figure given in g


# ---------------------------------------------------------------------------------------------
# Mass properties
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class RigidBody:
    """Mass (kg), centre of mass (3,) in the platform frame (m), inertia (3, 3) about the COM in platform axes."""

    mass: float
    com: np.ndarray
    inertia: np.ndarray

    def __post_init__(self) -> None:
        com = np.array(self.com, dtype=np.float64).reshape(3)
        inertia = np.array(self.inertia, dtype=np.float64).reshape(3, 3)
        for arr in (com, inertia):
            arr.setflags(write=False)
        object.__setattr__(self, "mass", float(self.mass))
        object.__setattr__(self, "com", com)
        object.__setattr__(self, "inertia", inertia)

    def to_dict(self) -> dict:
        return {"mass": self.mass, "com": self.com.tolist(), "inertia": self.inertia.tolist()}


def combine(bodies: tuple[RigidBody, ...] | list[RigidBody]) -> RigidBody:
    """One rigid body from several fixed together: total mass, mass-weighted COM, inertia about it.

    Parallel axis theorem: I = sum_k I_k + m_k (|d_k|^2 1 - d_k d_k^T), d_k = c_k - c.
    """
    mass = sum(b.mass for b in bodies)
    com = sum(b.mass * b.com for b in bodies) / mass
    inertia = np.zeros((3, 3))
    for b in bodies:
        d = b.com - com
        inertia += b.inertia + b.mass * (d @ d * np.eye(3) - np.outer(d, d))
    return RigidBody(mass, com, inertia)


# Defaults [A]: Moog publishes no mass data for the 6DOF2000E (it is sold as a payload class of
# about 1000 kg). Platform frame origin = centre of the platform joint plane (docs/conventions.md).
# - flying frame 150 kg [A]: a welded steel frame about 1.2 m across carrying the six top joints;
#   COM 5 cm above the joint plane, inertia of a uniform box 1.2 x 1.2 x 0.1 m (m (a^2 + b^2) / 12).
# - payload 400 kg [A]: cabin with seat, screens and controls 320 kg plus an 80 kg rider, a box
#   1.4 m long, 1.2 m wide, 1.2 m high standing on the frame: COM 0.6 m above the joint plane,
#   inertia of that box as if uniform, rounded (a real cabin is hollower: more about its edges).
# - rider head at (0, 0, 1.1) m [A]: a seated rider on the axis, seat pan ~0.45 m above the joint
#   plane plus ~0.65 m seat to inner ear (a seated adult's eye height above the seat is 0.7-0.8 m).
# - leg force limits -10,000 / +10,000 N [A]: about twice the 5,100 N per leg that the rated
#   1000 kg payload plus the frame needs at neutral while accelerating up at the envelope's 0.7 g,
#   the margin standing for combined motion and the legs' lean away from neutral. The default
#   550 kg body needs 1,436 N per leg at rest at neutral (898.9 N vertical, legs 51 deg from vertical).
DEFAULT_FRAME = RigidBody(150.0, (0.0, 0.0, 0.05), np.diag([18.125, 18.125, 36.0]))
DEFAULT_PAYLOAD = RigidBody(400.0, (0.0, 0.0, 0.6), np.diag([96.0, 113.3, 113.3]))
DEFAULT_HEAD = (0.0, 0.0, 1.1)
DEFAULT_FORCE_LIMITS = (-10000.0, 10000.0)


@dataclass(frozen=True, eq=False)
class Dynamics:
    """Mass properties of the moving platform, the rider's head and the actuator force limits.

    Everything in SI units in the platform frame R' (x forward, y left, z up, origin at the centre
    of the platform joint plane). `force_min` < 0 < `force_max` (N): axial leg force, positive
    pushes the platform away from the base. `gravity` (m/s^2) points down (-z of the base frame).
    Platform files set it in their `[dynamics]` table (nvmp/formats/platform_file.py).
    """

    flying_frame: RigidBody = DEFAULT_FRAME
    payload: RigidBody = DEFAULT_PAYLOAD  # cabin + rider
    head: np.ndarray = field(default_factory=lambda: np.array(DEFAULT_HEAD))
    force_min: float = DEFAULT_FORCE_LIMITS[0]
    force_max: float = DEFAULT_FORCE_LIMITS[1]
    gravity: float = STANDARD_GRAVITY
    body: RigidBody = field(init=False, repr=False)  # the two combined, computed once

    def __post_init__(self) -> None:
        head = np.array(self.head, dtype=np.float64).reshape(3)
        head.setflags(write=False)
        object.__setattr__(self, "head", head)
        for name in ("force_min", "force_max", "gravity"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "body", combine((self.flying_frame, self.payload)))

    def to_dict(self) -> dict:
        body = self.body
        return {
            "flying_frame": self.flying_frame.to_dict(),
            "payload": self.payload.to_dict(),
            "rider_head": self.head.tolist(),
            "leg_force": [self.force_min, self.force_max],
            "gravity": self.gravity,
            "combined": body.to_dict(),
        }
