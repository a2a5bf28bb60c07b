"""Rigid-body inverse dynamics of the platform: leg forces and what the rider feels.

Model (the standard first model of a Stewart platform): **Newton-Euler on the top body with
massless legs.** The flying frame and the payload (cabin + rider) are one rigid body fixed to the
platform frame R'. Each leg is a massless two-force member between spherical/universal joints,
so it can only push or pull along its own axis: leg i applies f_i u_i at its platform joint B_i,
u_i the unit vector from base joint a_i to B_i. Leg inertia, joint friction and actuator dynamics
are left out. With the body's mass m, centre of mass c, inertia I_c about c (world axes
I_w = Q I Q^T) and gravity g = (0, 0, -g):

    sum_i f_i u_i                 = m (a_c - g)                       (Newton)
    sum_i (B_i - c) x f_i u_i     = I_w alpha + omega x (I_w omega)   (Euler, about c)

a_c = a_o + alpha x rho + omega x (omega x rho), rho = Q c_local, a_o the acceleration of the
platform frame origin. Written about the platform origin r this is J_u^T f = (F, M / L): the rows
of J_u are (u_i, (p_i x u_i) / L) with p_i = B_i - r, the unit-consistent twist Jacobian of
`kinematics.twist_jacobian`, L the platform's characteristic length. One 6x6 solve per pose gives
the six axial forces: vectorised Gaussian elimination on A0^-1 J_u^T (A0 the matrix at neutral, so
close to the identity that no pivoting is needed), LAPACK with pivoting for poses far from neutral.
A pose where |det J_u| < 1e-8 |det J_u(neutral)| is singular: NaN forces and a flag, no exception.

Sign convention: **f_i > 0 pushes the platform away from the base** (the actuator extends against
the load: the static load is positive), f_i < 0 pulls it toward the base. The actuator limits
`Dynamics.force_min` < 0 < `Dynamics.force_max` are in the same convention.

Angular motion from Euler angles (Q = Rz(yaw) Ry(pitch) Rx(roll)): omega = E(theta) theta_dot
with E = `kinematics.euler_rate_matrix`, and alpha = E theta_ddot + E_dot(theta, theta_dot)
theta_dot with E_dot differentiated analytically (the formula of `kinematics._angular`, here on
component-major arrays; tests check it against finite differences of omega and of Q: omega^ =
Q_dot Q^T).

What the rider feels is the **specific force** at the head, a_head - g: the force per unit mass
the seat and restraints apply. At rest it is (0, 0, +g), "1 g up"; in free fall it is zero.
`rider_head` gives it in the world frame and in the rider's (platform) frame, in m/s^2 and in g.

`sampled_rates` gives the DOF rates and accelerations of a motion sampled at a fixed rate
(central differences on the frames, from the same backward differences `nvmp.analysis.analysis` checks
the envelope with). Pure core: arrays in, arrays out, no I/O; the functions of a pose take any
leading batch shape (..., 6).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from nvmp.core.bodies import STANDARD_GRAVITY, Dynamics, RigidBody
from nvmp.core.dofs import HEAVE, SURGE, SWAY, as_dofs

if TYPE_CHECKING:
    from nvmp.core.model import PlatformModel

# A pose counts as singular when |det J_u| is below this fraction of its value at the neutral
# pose: the legs cannot hold some wrench there (forces unbounded), so its forces are NaN.
SINGULAR_DET_RATIO = 1e-8
# Poses per batched solve: bounds the (chunk, 6, 6) working arrays to a few MB.
_CHUNK = 8192


def _dynamics(platform: PlatformModel, mass: Dynamics | RigidBody | None) -> tuple[RigidBody, float, Dynamics]:
    """The body to move, the gravity and the Dynamics with the force limits: `mass` if given, else the platform's."""
    dyn = platform.dynamics
    if isinstance(mass, Dynamics):
        return mass.body, mass.gravity, mass
    return (dyn.body if mass is None else mass), dyn.gravity, dyn


# ---------------------------------------------------------------------------------------------
# Motion of the platform
# ---------------------------------------------------------------------------------------------
# Internally every quantity is stored component-major with the pose last, (3, n), (3, 3, n),
# (6, 3, n): each elementwise operation then runs on contiguous rows of n poses, which is what
# makes a 45-minute ride take a fraction of a second (einsum on (n, 3, 3) is ~5x slower).


@dataclass(frozen=True)
class PlatformMotion:
    """Rigid-body motion of the platform frame, all in the base (world) frame R."""

    rotation: np.ndarray  # (..., 3, 3) Q
    position: np.ndarray  # (..., 3) m, origin of R'
    velocity: np.ndarray  # (..., 3) m/s of the origin
    acceleration: np.ndarray  # (..., 3) m/s^2 of the origin
    angular_velocity: np.ndarray  # (..., 3) rad/s
    angular_acceleration: np.ndarray  # (..., 3) rad/s^2


@dataclass(frozen=True)
class _Motion:
    """PlatformMotion component-major: q (3, 3, n), the vectors (3, n)."""

    q: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    w: np.ndarray
    alpha: np.ndarray


def _motion(platform: PlatformModel, x: np.ndarray, v: np.ndarray, a: np.ndarray) -> _Motion:
    """Motion from DOFs, rates and accelerations given DOF-major, (6, n) each."""
    cr, cp, cy = np.cos(x[:3])
    sr, sp, sy = np.sin(x[:3])
    rd, pd, yd = v[:3]
    q = np.empty((3, 3, x.shape[1]))
    spcr, spsr = sp * cr, sp * sr
    q[0, 0], q[0, 1], q[0, 2] = cy * cp, cy * spsr - sy * cr, cy * spcr + sy * sr
    q[1, 0], q[1, 1], q[1, 2] = sy * cp, sy * spsr + cy * cr, sy * spcr - cy * sr
    q[2, 0], q[2, 1], q[2, 2] = -sp, cp * sr, cp * cr
    # omega = E theta_dot with the columns of E = (Rz Ry x, Rz y, z) (kinematics.euler_rate_matrix);
    # alpha = E theta_ddot + E_dot theta_dot, E_dot differentiated column by column:
    # d(Rz Ry x)/dt = (-sy cp yd - cy sp pd, cy cp yd - sy sp pd, -cp pd), d(Rz y)/dt = (-cy, -sy, 0) yd.
    cycp, sycp = cy * cp, sy * cp
    w = np.stack([cycp * rd - sy * pd, sycp * rd + cy * pd, yd - sp * rd])
    rdd, pdd, ydd = a[:3]
    alpha = np.stack(
        [
            cycp * rdd - sy * pdd - (sycp * yd + cy * sp * pd) * rd - cy * yd * pd,
            sycp * rdd + cy * pdd + (cycp * yd - sy * sp * pd) * rd - sy * yd * pd,
            ydd - sp * rdd - cp * pd * rd,
        ]
    )
    position = np.stack([x[SURGE], x[SWAY], x[HEAVE] + platform.home_height])
    return _Motion(q, position, _xyz(v), _xyz(a), w, alpha)


def _xyz(v: np.ndarray) -> np.ndarray:
    """DOF-major (6, n) -> the (surge, sway, heave) translation as (x, y, z), (3, n)."""
    return np.stack([v[SURGE], v[SWAY], v[HEAVE]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b with the components on axis -2 ((3, n), (k, 3, n); broadcasting)."""
    a0, a1, a2 = a[..., 0, :], a[..., 1, :], a[..., 2, :]
    b0, b1, b2 = b[..., 0, :], b[..., 1, :], b[..., 2, :]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-2)


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Q v for q (3, 3, n) and v (3, n) or a constant (3,)."""
    v = v[:, None] if v.ndim == 1 else v
    return q[:, 0] * v[0] + q[:, 1] * v[1] + q[:, 2] * v[2]


def _unrotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Q^T v for q (3, 3, n) and v (3, n)."""
    return q[0] * v[0] + q[1] * v[1] + q[2] * v[2]


def _point_acceleration(m: _Motion, offset: np.ndarray) -> np.ndarray:
    """Acceleration (3, n) of the point at world offset (3, n) from the platform origin."""
    return m.acceleration + _cross(m.alpha, offset) + _cross(m.w, _cross(m.w, offset))


def _dof_major(dofs: object, rates: object, accels: object) -> tuple:
    """Broadcast the three (..., 6) inputs (None = zeros) and return them as (6, n) contiguous."""
    dofs = as_dofs(dofs)
    arrays = [dofs] + [np.zeros(6) if r is None else as_dofs(r) for r in (rates, accels)]
    arrays = np.broadcast_arrays(*arrays)
    shape = arrays[0].shape[:-1]
    return (shape, *(np.ascontiguousarray(np.reshape(arr, (-1, 6)).T) for arr in arrays))


def _batch(values: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Component-major (c, n) or (c, d, n) -> (*shape, c) or (*shape, c, d)."""
    return np.moveaxis(values, -1, 0).reshape(shape + values.shape[:-1])


def platform_motion(
    platform: PlatformModel, dofs: np.ndarray, dof_rates: np.ndarray | None, dof_accels: np.ndarray | None
) -> PlatformMotion:
    """Velocities and accelerations of the platform frame from DOFs and their time derivatives (..., 6).

    omega = E(theta) theta_dot (E = `kinematics.euler_rate_matrix`), alpha = E theta_ddot +
    E_dot(theta, theta_dot) theta_dot; the origin moves with the translational DOF rates.
    """
    shape, x, v, a = _dof_major(dofs, dof_rates, dof_accels)
    m = _motion(platform, x, v, a)
    return PlatformMotion(*(_batch(arr, shape) for arr in (m.q, m.position, m.velocity, m.acceleration, m.w, m.alpha)))


# ---------------------------------------------------------------------------------------------
# Leg forces
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LegForces:
    """Axial leg forces along a motion, and the wrench the legs must apply to the top body."""

    forces: np.ndarray  # (..., 6) N, + pushes the platform away from the base; NaN where singular
    force: np.ndarray  # (..., 3) N, world: sum f_i u_i = m (a_c - g)
    moment: np.ndarray  # (..., 3) N m, world, about the platform frame origin: sum p_i x f_i u_i
    singular: np.ndarray  # (...,) bool: the legs cannot hold every wrench here (or the input is not finite)
    over_limit: np.ndarray  # (..., 6) bool: beyond [force_min, force_max] (False where singular)
    force_min: float  # N, the limits used
    force_max: float


def _wrench(m: _Motion, body: RigidBody, gravity: float) -> tuple[np.ndarray, np.ndarray]:
    """Force and moment about the platform origin (3, n) each, world: what the legs must apply."""
    rho = _rotate(m.q, body.com)  # COM offset from the origin, world
    specific = _point_acceleration(m, rho)
    specific[2] += gravity  # a_c - g with g = (0, 0, -gravity)
    force = body.mass * specific
    # Euler in body axes, where the inertia is constant: H = I alpha_b + omega_b x I omega_b.
    w_b, alpha_b = _unrotate(m.q, m.w), _unrotate(m.q, m.alpha)
    h = body.inertia @ alpha_b + _cross(w_b, body.inertia @ w_b)
    return force, _rotate(m.q, h) + _cross(rho, force)


def required_wrench(
    platform: PlatformModel,
    dofs: np.ndarray,
    dof_rates: np.ndarray | None = None,
    dof_accels: np.ndarray | None = None,
    mass: Dynamics | RigidBody | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(force, moment about the platform origin), (..., 3) each in world: what the six legs must apply.

    Force m (a_c - g); moment (c - r) x force + I_w alpha + omega x I_w omega.
    """
    shape, x, v, a = _dof_major(dofs, dof_rates, dof_accels)
    body, gravity, _ = _dynamics(platform, mass)
    force, moment = _wrench(_motion(platform, x, v, a), body, gravity)
    return _batch(force, shape), _batch(moment, shape)


def _force_matrix(platform: PlatformModel, m: _Motion) -> np.ndarray:
    """J_u^T (6, 6, n), rows (F, M / L), columns the legs: u_i and (p_i x u_i) / L, p_i = Q b_i."""
    p = np.tensordot(platform.platform_joints, m.q, axes=([1], [1]))  # (6 legs, 3, n)
    legs = p + m.position - platform.base_joints[:, :, None]
    u = legs / np.sqrt((legs * legs).sum(axis=1, keepdims=True))
    out = np.empty((6, 6, m.q.shape[-1]))
    out[:3] = u.transpose(1, 0, 2)
    out[3:] = _cross(p, u).transpose(1, 0, 2) / platform.characteristic_length
    return out


# Gaussian elimination is run on A0^-1 A (A0 the matrix at the neutral pose), which is the
# identity at neutral and close to it in the workspace, so it needs no pivoting; a pose whose
# pivot falls below this is solved again by LAPACK with partial pivoting.
_PIVOT_FLOOR = 0.05


def _neutral_inverse(platform: PlatformModel) -> tuple[np.ndarray, float]:
    """A0^-1 and |det A0| at the neutral pose; the identity and 1 if the neutral pose is itself singular.

    (Platform files reject a singular neutral; a Platform built in code may still have one, and the
    unit-consistent matrix has entries of order 1, so an absolute det then serves as well.)
    """
    x = np.ascontiguousarray(platform.neutral[:, None])
    a0 = _force_matrix(platform, _motion(platform, x, np.zeros_like(x), np.zeros_like(x)))[..., 0]
    det0 = abs(float(np.linalg.det(a0))) if np.isfinite(a0).all() else 0.0
    if not det0 > SINGULAR_DET_RATIO:
        return np.eye(6), 1.0
    return np.linalg.inv(a0), det0


def _solve(a: np.ndarray, b: np.ndarray, a0_inv: np.ndarray, det0: float) -> tuple[np.ndarray, np.ndarray]:
    """Solve a (6, 6, n) f = b (6, n) for every pose; (forces (6, n), singular (n,))."""
    n = a.shape[-1]
    m = np.empty((6, 7, n))
    m[:, :6] = (a0_inv @ a.reshape(6, -1)).reshape(6, 6, n)
    m[:, 6] = a0_inv @ b
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for k in range(6):
            pivot = m[k, k]
            m[k, k + 1 :] /= pivot
            m[k + 1 :, k + 1 :] -= m[k + 1 :, k, None] * m[k, None, k + 1 :]
        f = np.empty((6, n))
        for k in range(5, -1, -1):
            f[k] = m[k, 6] - (m[k, k + 1 : 6] * f[k + 1 :]).sum(axis=0)
        weak = ~(np.abs(np.diagonal(m[:, :6], axis1=0, axis2=1).T) >= _PIVOT_FLOOR).all(axis=0)
    weak |= ~np.isfinite(b).all(axis=0)
    singular = np.zeros(n, dtype=bool)
    if weak.any():
        idx = np.flatnonzero(weak)
        aw, bw = np.moveaxis(a[..., idx], -1, 0), b[:, idx].T
        with np.errstate(invalid="ignore", over="ignore"):
            det_w = np.abs(np.linalg.det(aw)) / det0
        bad = ~(det_w >= SINGULAR_DET_RATIO) | ~np.isfinite(bw).all(axis=1)
        aw[bad], bw[bad] = np.eye(6), 0.0
        fw = np.linalg.solve(aw, bw[..., None])[..., 0]
        fw[bad] = np.nan
        f[:, idx] = fw.T
        singular[idx] = bad
    return f, singular


# ---------------------------------------------------------------------------------------------
# Leg forces and the rider's head along a motion
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RiderHead:
    """Motion at the rider's head. Specific force (a - g) is what the rider feels: 1 g up at rest.

    `*_rider` arrays are in the platform frame (the rider's axes: x forward, y left, z up the
    spine); the others in the base (world) frame. Values in g divide by standard gravity.
    """

    position: np.ndarray  # (..., 3) m, world
    acceleration: np.ndarray  # (..., 3) m/s^2, world: kinematic acceleration of the head point
    specific_force: np.ndarray  # (..., 3) m/s^2, world: acceleration - gravity
    specific_force_rider: np.ndarray  # (..., 3) m/s^2, rider frame
    angular_velocity_rider: np.ndarray  # (..., 3) rad/s, rider frame (what the semicircular canals sense)

    @property
    def specific_force_g(self) -> np.ndarray:
        """Specific force in the rider frame, in g: (0, 0, 1) sitting still."""
        return self.specific_force_rider / STANDARD_GRAVITY


def leg_forces(
    platform: PlatformModel,
    dofs: np.ndarray,
    dof_rates: np.ndarray | None = None,
    dof_accels: np.ndarray | None = None,
    mass: Dynamics | RigidBody | None = None,
) -> LegForces:
    """Axial leg forces (..., 6) in N by Newton-Euler on the top body with massless legs.

    `dof_rates` and `dof_accels` (..., 6) are the first and second time derivatives of the DOFs
    (rad/s, m/s; rad/s^2, m/s^2); None is at rest (the static load). `mass` overrides the
    platform's `dynamics` (a `Dynamics`, or a `RigidBody` with the platform's gravity and
    limits). Singular poses get NaN forces and `singular` True; nothing raises for a batch.
    """
    return solve_dynamics(platform, dofs, dof_rates, dof_accels, mass)[0]


def rider_head(
    platform: PlatformModel,
    dofs: np.ndarray,
    dof_rates: np.ndarray | None = None,
    dof_accels: np.ndarray | None = None,
    mass: Dynamics | None = None,
) -> RiderHead:
    """Acceleration and specific force at the rider's head (`Dynamics.head`) along a motion (..., 6).

    a_head = a_o + alpha x r + omega x (omega x r), r = Q head; specific force = a_head - g.
    """
    return solve_dynamics(platform, dofs, dof_rates, dof_accels, mass, forces=False)[1]


def solve_dynamics(
    platform: PlatformModel,
    dofs: np.ndarray,
    dof_rates: np.ndarray | None = None,
    dof_accels: np.ndarray | None = None,
    mass: Dynamics | RigidBody | None = None,
    *,
    forces: bool = True,
) -> tuple[LegForces | None, RiderHead]:
    """`leg_forces` and `rider_head` in one pass over the motion (what `nvmp.analysis.analysis` uses)."""
    shape, x, v, a = _dof_major(dofs, dof_rates, dof_accels)
    body, gravity, dyn = _dynamics(platform, mass)
    n = x.shape[1]
    a0_inv, det0 = _neutral_inverse(platform)
    out = {k: np.empty((3, n)) for k in ("force", "moment", "position", "accel", "specific", "rider", "w")}
    f, singular = np.empty((6, n)), np.zeros(n, dtype=bool)
    for start in range(0, n, _CHUNK):
        part = slice(start, start + _CHUNK)
        m = _motion(platform, x[:, part], v[:, part], a[:, part])
        r = _rotate(m.q, dyn.head)
        accel = _point_acceleration(m, r)
        out["position"][:, part] = m.position + r
        out["accel"][:, part] = accel
        accel[2] += gravity
        out["specific"][:, part] = accel
        out["rider"][:, part] = _unrotate(m.q, accel)
        out["w"][:, part] = _unrotate(m.q, m.w)
        if forces:
            force, moment = _wrench(m, body, gravity)
            out["force"][:, part], out["moment"][:, part] = force, moment
            b = np.concatenate([force, moment / platform.characteristic_length])
            f[:, part], singular[part] = _solve(_force_matrix(platform, m), b, a0_inv, det0)
    head = RiderHead(*(_batch(out[k], shape) for k in ("position", "accel", "specific", "rider", "w")))
    if not forces:
        return None, head
    f = _batch(f, shape)
    with np.errstate(invalid="ignore"):
        over = (f < dyn.force_min) | (f > dyn.force_max)
    legs = LegForces(
        f, _batch(out["force"], shape), _batch(out["moment"], shape), singular.reshape(shape), over,
        dyn.force_min, dyn.force_max,
    )  # fmt: skip
    return legs, head


# ---------------------------------------------------------------------------------------------
# Rates along a sampled motion
# ---------------------------------------------------------------------------------------------
def backward_differences(series: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Backward differences of a channel-major series (channels, frames) sampled at `rate_hz`.

    Velocity (channels, frames - 1): v[:, j] = (x[:, j + 1] - x[:, j]) * rate, it belongs to frame
    j + 1; acceleration (channels, frames - 2): (v[:, j + 1] - v[:, j]) * rate, frame j + 2. Rates
    from infinite input that come out NaN (inf - inf) count as zero. `nvmp.analysis.analysis` checks the
    envelope on these; `sampled_rates` centres them on the frames for the dynamics.
    """
    x = np.asarray(series, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        velocity = np.diff(x, axis=1)
        velocity *= rate_hz
        acceleration = np.diff(velocity, axis=1)
        acceleration *= rate_hz
    for values in (velocity, acceleration):
        if not np.isfinite(values.sum()):  # infinite input only; inf - inf counts as no rate
            np.nan_to_num(values, copy=False, nan=0.0, posinf=np.inf, neginf=-np.inf)
    return velocity, acceleration


def sampled_rates(dofs: np.ndarray, rate_hz: float = 60.0) -> tuple[np.ndarray, np.ndarray]:
    """DOF rates and accelerations (frames, 6) of a motion sampled at `rate_hz`, centred on the frames.

    Central differences: v[k] = (x[k+1] - x[k-1]) rate / 2, a[k] = (x[k+1] - 2 x[k] + x[k-1]) rate^2
    (the acceleration is the backward difference of frame k + 1). The first and last frames take
    the derivatives of the parabola through their three frames (acceleration as the neighbour's).
    Two frames: one velocity, no acceleration; one frame: at rest.
    """
    x = as_dofs(dofs)
    if x.ndim != 2:
        raise ValueError(f"expected a motion of shape (frames, 6), got {x.shape}")
    n = x.shape[0]
    rates, accels = np.zeros((n, 6)), np.zeros((n, 6))
    if n < 2:
        return rates, accels
    v, a = backward_differences(np.ascontiguousarray(x.T), rate_hz)
    if n == 2:
        rates[:] = v[:, 0]
        return rates, accels
    half_step = 0.5 / rate_hz
    rates[1:-1] = (0.5 * (v[:, :-1] + v[:, 1:])).T
    rates[0] = v[:, 0] - a[:, 0] * half_step
    rates[-1] = v[:, -1] + a[:, -1] * half_step
    accels[1:-1] = a.T
    accels[0], accels[-1] = a[:, 0], a[:, -1]
    return rates, accels


# ---------------------------------------------------------------------------------------------
# The live loop's path: N platforms per frame, from the inverse kinematics it already has
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FrameDynamics:
    """One frame of N platforms: platform motion (world), leg forces, the rider's head."""

    velocity: np.ndarray  # (N, 3) m/s, platform frame origin
    angular_velocity: np.ndarray  # (N, 3) rad/s
    acceleration: np.ndarray  # (N, 3) m/s^2
    angular_acceleration: np.ndarray  # (N, 3) rad/s^2
    forces: np.ndarray  # (N, 6) N, as `leg_forces` (NaN where the pose is singular)
    over_limit: np.ndarray  # (N,) bool: some leg beyond [force_min, force_max]
    head_specific_force_rider: np.ndarray  # (N, 3) m/s^2, rider frame, as `RiderHead.specific_force_rider`


_NEUTRAL_DET: dict[int, tuple[PlatformModel, float]] = {}


def _neutral_det(platform: PlatformModel) -> float:
    """|det A0| at neutral, computed once per platform (platforms are immutable)."""
    cached = _NEUTRAL_DET.get(id(platform))
    if cached is None or cached[0] is not platform:
        cached = _NEUTRAL_DET[id(platform)] = (platform, _neutral_inverse(platform)[1])
    return cached[1]


def frame_dynamics(
    platform: PlatformModel,
    ik: object,
    origins: np.ndarray,
    dofs: np.ndarray,
    dof_rates: np.ndarray,
    dof_accels: np.ndarray,
) -> FrameDynamics:
    """`solve_dynamics` for the (N, 6) poses of one frame, reusing their `kinematics.inverse` and
    `kinematics.positions` (the platform frame origins, (N, 3)) results.

    The same model and conventions, written with row-major (N, ...) arrays and ~30 numpy calls
    whatever N: the general path costs ~1 ms per call in numpy overhead, too much for a 60 Hz
    tick that has ~3 ms for 30 platforms. Tests check both paths give the same numbers.
    """
    from nvmp.core.kinematics import _angular, _cross, _linear

    dyn = platform.dynamics
    body = dyn.body
    q = ik.rotations  # (N, 3, 3)
    w, alpha = _angular(dofs, dof_rates, dof_accels)
    velocity, accel = _linear(dof_rates), _linear(dof_accels)
    up = np.array([0.0, 0.0, dyn.gravity])

    def point_specific_force(local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = q @ local  # (N, 3) offset in world
        return r, accel + _cross(alpha, r) + _cross(w, _cross(w, r)) + up

    rho, specific = point_specific_force(body.com)
    force = body.mass * specific
    inertia = q @ body.inertia @ q.transpose(0, 2, 1)
    i_w = np.einsum("nij,nj->ni", inertia, w)
    moment = _cross(rho, force) + np.einsum("nij,nj->ni", inertia, alpha) + _cross(w, i_w)
    arms = ik.platform_joints - origins[:, None, :]
    u = ik.directions
    # Moments divided by the characteristic length, as in `_force_matrix`: unit-consistent rows,
    # so the singularity test compares like with like.
    length = platform.characteristic_length
    a = np.concatenate([u, _cross(arms, u) / length], axis=2).transpose(0, 2, 1)  # (N, 6 eqs, 6 legs)
    b = np.concatenate([force, moment / length], axis=1)
    with np.errstate(all="ignore"):
        det = np.abs(np.linalg.det(a))
        singular = ~(det > SINGULAR_DET_RATIO * _neutral_det(platform)) | ~np.isfinite(b).all(axis=1)
        safe = np.where(singular[:, None, None], np.eye(6), a)
        forces = np.linalg.solve(safe, b[..., None])[..., 0]
    forces[singular] = np.nan
    with np.errstate(invalid="ignore"):
        over = ((forces < dyn.force_min) | (forces > dyn.force_max)).any(axis=1)
    _, head = point_specific_force(dyn.head)
    head_rider = np.einsum("nji,nj->ni", q, head)  # Q^T specific force
    return FrameDynamics(velocity, w, accel, alpha, forces, over, head_rider)
