"""Inverse and forward kinematics of a 6-6 Stewart platform (paper eq. 3-8).

Every function works on any leading batch shape: DOFs of shape (..., 6) give leg lengths of shape
(..., 6). Conventions (see docs/conventions.md):

- base frame R: right-handed, X forward (surge), Y left (sway), Z up (heave), origin at the centre
  of the base joint plane; the platform frame R' moves with the flying frame.
- position of R' in R: r = (surge, sway, home_height + heave), so heave is measured up from the
  settled position (heave 0) and a platform's neutral pose has heave ~ half the heave range.
- orientation: Q = Rz(yaw) @ Ry(pitch) @ Rx(roll) (paper eq. 3, aerospace 3-2-1 order).
- leg i runs from base joint a_i to platform joint B_i = r + Q b_i (eq. 4-6).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from nvmp.core.dofs import HEAVE, PITCH, ROLL, SURGE, SWAY, YAW, as_dofs
from nvmp.core.rotations import rotation_matrices

if TYPE_CHECKING:
    from nvmp.core.model import PlatformModel

_kernel: ModuleType | None = None
_kernel_tried = False


def load_kernel() -> ModuleType | None:
    """The compiled IK kernel (nvmp.core.ik_kernel), imported on first use; None without numba.

    Importing numba and loading the kernel from numba's cache costs ~0.3 s and ~110 MB of
    resident LLVM (the first time on a machine, compiling it, ~1.3 s): paid on the first IK call
    of a process, so code that never computes leg lengths does not pay it. Loading a platform
    file checks its poses, so `nvmp serve` pays it at start-up, never in a 60 Hz tick; a
    long-running process without a platform file calls this at start. None (the numpy path)
    when numba cannot be imported or NUMBA_DISABLE_JIT is set (the kernel would run as Python).
    """
    global _kernel, _kernel_tried
    if not _kernel_tried:
        _kernel_tried = True
        try:
            import numba

            if not numba.config.DISABLE_JIT:
                from nvmp.core import ik_kernel

                _kernel = ik_kernel
        except ImportError:
            pass
        except Exception as exc:  # e.g. no writable cache dir, an LLVM failure: slower, not broken
            warnings.warn(f"nvmp: compiled IK unavailable, using numpy ({exc!r})", RuntimeWarning, stacklevel=2)
    return _kernel


# numpy path: batches are processed in chunks this long: big enough that numpy's per-call overhead is
# negligible, small enough that the (chunk, 18) working arrays stay in the CPU cache.
_CHUNK = 16384


def positions(platform: PlatformModel, dofs: np.ndarray) -> np.ndarray:
    """Origin of the platform frame R' in the base frame R, (..., 3)."""
    dofs = as_dofs(dofs)
    return np.stack([dofs[..., SURGE], dofs[..., SWAY], dofs[..., HEAVE] + platform.home_height], axis=-1)


@dataclass(frozen=True)
class InverseKinematics:
    """Everything eq. 3-8 gives for a batch of poses; the scene draws from these arrays."""

    leg_vectors: np.ndarray  # (..., 6, 3) m, from base joint a_i to platform joint B_i, in R
    lengths: np.ndarray  # (..., 6) m
    directions: np.ndarray  # (..., 6, 3) unit leg vectors u_i
    base_joints: np.ndarray  # (6, 3) m, a_i in R (they do not move)
    platform_joints: np.ndarray  # (..., 6, 3) m, B_i in R
    rotations: np.ndarray  # (..., 3, 3) Q


def inverse(platform: PlatformModel, dofs: np.ndarray) -> InverseKinematics:
    """Full inverse kinematics: leg vectors, lengths, directions and joint positions in world."""
    dofs = as_dofs(dofs)
    q = rotation_matrices(dofs[..., ROLL], dofs[..., PITCH], dofs[..., YAW])
    top = positions(platform, dofs)[..., None, :] + np.einsum("...jk,ik->...ij", q, platform.platform_joints)
    legs = top - platform.base_joints
    lengths = np.sqrt(np.einsum("...ij,...ij->...i", legs, legs))
    return InverseKinematics(legs, lengths, legs / lengths[..., None], platform.base_joints, top, q)


def _pose_features(dofs: np.ndarray) -> np.ndarray:
    """(13, n) features [Q entries, surge, sway, heave, 1] of poses (n, 6), one pose per column.

    Column-per-pose (structure of arrays) keeps every elementwise operation on contiguous rows,
    about twice as fast as working on the columns of an (n, 13) array.
    """
    n = dofs.shape[0]
    x = np.empty((13, n))
    angles = np.ascontiguousarray(dofs[:, :3].T)  # trig on contiguous rows is ~30 % faster
    c, s = np.cos(angles), np.sin(angles)
    cr, cp, cy = c
    sr, sp, sy = s
    spcr, spsr = sp * cr, sp * sr
    np.multiply(cy, cp, out=x[0])
    np.subtract(cy * spsr, sy * cr, out=x[1])
    np.add(cy * spcr, sy * sr, out=x[2])
    np.multiply(sy, cp, out=x[3])
    np.add(sy * spsr, cy * cr, out=x[4])
    np.subtract(sy * spcr, cy * sr, out=x[5])
    np.negative(sp, out=x[6])
    np.multiply(cp, sr, out=x[7])
    np.multiply(cp, cr, out=x[8])
    x[9] = dofs[:, SURGE]
    x[10] = dofs[:, SWAY]
    x[11] = dofs[:, HEAVE]
    x[12] = 1.0
    return x


def one_pose_lengths(platform: PlatformModel, pose: list[float]) -> list[float]:
    """Leg lengths of one pose given as six Python floats, as a list of six floats.

    The interactive 60 Hz path and single-pose API calls use this. With the compiled kernel it is
    the kernel on a batch of one (~2 us), so a pose gets the same lengths, to the bit, alone or in
    any batch; without numba, plain floats and one small matrix product (~4 us: a numpy batch of
    one pays the per-call overhead of ~30 numpy operations).
    """
    kernel = load_kernel()
    if kernel is not None:
        out = np.empty((6, 1))
        kernel.leg_lengths_soa(np.array(pose, dtype=np.float64).reshape(1, 6), *_geometry(platform), out)
        return out.ravel().tolist()
    return _one_pose_lengths_numpy(platform, pose)


def _one_pose_lengths_numpy(platform: PlatformModel, pose: list[float]) -> list[float]:
    """one_pose_lengths without numba: plain floats for the features, one small matrix product."""
    roll, pitch, yaw, heave, surge, sway = pose
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    spcr, spsr = sp * cr, sp * sr
    x = np.array(
        [cy * cp, cy * spsr - sy * cr, cy * spcr + sy * sr, sy * cp, sy * spsr + cy * cr, sy * spcr - cy * sr,
         -sp, cp * sr, cp * cr, surge, sway, heave, 1.0]
    )  # fmt: skip
    v = (platform._leg_map @ x).tolist()
    return [math.sqrt(v[i] * v[i] + v[i + 1] * v[i + 1] + v[i + 2] * v[i + 2]) for i in range(0, 18, 3)]


def _geometry(platform: PlatformModel) -> tuple[np.ndarray, np.ndarray, float]:
    """The kernel's geometry arguments: base joints, platform joints, home height (the model's
    arrays are C-contiguous float64: PlatformModel.__post_init__ copies them so)."""
    return platform.base_joints, platform.platform_joints, platform.home_height


def leg_lengths(platform: PlatformModel, dofs: np.ndarray) -> np.ndarray:
    """The six leg lengths (m) for poses of shape (..., 6) -> (..., 6); the fast path.

    The compiled kernel (nvmp.core.ik_kernel) for any batch, one pose included; the numpy
    formulation `leg_lengths_numpy` when numba cannot be imported. Both return the transpose of a
    (6, n) leg-by-leg array, reshaped: a view, not a strided copy.
    """
    kernel = load_kernel()
    if kernel is None:
        return leg_lengths_numpy(platform, dofs)
    dofs = as_dofs(dofs)
    flat = np.ascontiguousarray(dofs.reshape(-1, 6))
    out = np.empty((6, flat.shape[0]))
    kernel.leg_lengths_soa(flat, *_geometry(platform), out)
    return out.T.reshape(dofs.shape)


def leg_lengths_numpy(platform: PlatformModel, dofs: np.ndarray) -> np.ndarray:
    """leg_lengths in numpy alone: 13 pose features and one BLAS matrix product per chunk.

    The fallback when numba is missing (or NUMBA_DISABLE_JIT is set) and the reference the
    kernel's tests compare against; within ~1e-15 m of the kernel.
    """
    dofs = as_dofs(dofs)
    if dofs.size == 6:
        return np.array(_one_pose_lengths_numpy(platform, dofs.reshape(6).tolist())).reshape(dofs.shape)
    m = platform._leg_map
    flat = dofs.reshape(-1, 6)
    # Filled leg by leg (contiguous rows) and returned transposed: a view, not a strided copy.
    out = np.empty((6, flat.shape[0]))
    for start in range(0, flat.shape[0], _CHUNK):
        chunk = flat[start : start + _CHUNK]
        legs = (m @ _pose_features(chunk)).reshape(6, 3, -1)  # leg, component, pose
        legs *= legs
        squared = out[:, start : start + chunk.shape[0]]
        np.add(legs[:, 0], legs[:, 1], out=squared)
        squared += legs[:, 2]
        np.sqrt(squared, out=squared)
    return out.T.reshape(dofs.shape)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis; np.cross costs ~100 us per call on the small arrays used here."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2])
    return out


def euler_rate_matrix(dofs: np.ndarray) -> np.ndarray:
    """E (..., 3, 3) with omega_world = E @ (roll_rate, pitch_rate, yaw_rate) for Q = Rz Ry Rx."""
    dofs = as_dofs(dofs)
    pitch, yaw = dofs[..., PITCH], dofs[..., YAW]
    cp, sp, cy, sy = np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    zero, one = np.zeros_like(pitch), np.ones_like(pitch)
    # Columns: Rz Ry x_hat (roll axis), Rz y_hat (pitch axis), z_hat (yaw axis).
    e = np.stack([cy * cp, -sy, zero, sy * cp, cy, zero, -sp, zero, one], axis=-1)
    return e.reshape(e.shape[:-1] + (3, 3))


def _angular(dofs: np.ndarray, rates: np.ndarray, accels: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Angular velocity and acceleration in R from Euler angles, rates and accelerations."""
    e = euler_rate_matrix(dofs)
    w = np.einsum("...ij,...j->...i", e, rates[..., :3])
    if accels is None:
        return w, np.zeros_like(w)
    pitch, yaw = dofs[..., PITCH], dofs[..., YAW]
    pd, yd = rates[..., PITCH], rates[..., YAW]
    cp, sp, cy, sy = np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    zero = np.zeros_like(pitch)
    # dE/dt, column by column (the yaw column is constant).
    edot = np.stack(
        [
            -sy * cp * yd - cy * sp * pd,
            -cy * yd,
            zero,
            cy * cp * yd - sy * sp * pd,
            -sy * yd,
            zero,
            -cp * pd,
            zero,
            zero,
        ],
        axis=-1,
    ).reshape(e.shape)
    alpha = np.einsum("...ij,...j->...i", e, accels[..., :3]) + np.einsum("...ij,...j->...i", edot, rates[..., :3])
    return w, alpha


def _linear(v: np.ndarray) -> np.ndarray:
    """DOF-ordered (heave, surge, sway) rates -> (x, y, z) vector in R."""
    return np.stack([v[..., SURGE], v[..., SWAY], v[..., HEAVE]], axis=-1)


def jacobian(platform: PlatformModel, dofs: np.ndarray) -> np.ndarray:
    """d(leg lengths)/d(DOFs), (..., 6, 6): row = leg, column = DOF in NVMP order.

    From rho_i' = u_i . (v + omega x p_i) with p_i = Q b_i: the translational columns are the
    unit leg vectors, the rotational ones (p_i x u_i) mapped through the Euler-rate matrix.
    """
    return _lengths_and_jacobian(platform, dofs)[1]


def _lengths_and_jacobian(platform: PlatformModel, dofs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Leg lengths and the DOF Jacobian from one inverse-kinematics pass (Newton needs both)."""
    ik = inverse(platform, dofs)
    p = ik.platform_joints - positions(platform, dofs)[..., None, :]
    moment = _cross(p, ik.directions)
    e = euler_rate_matrix(dofs)
    j = np.empty(ik.lengths.shape + (6,))
    j[..., :3] = np.einsum("...ik,...kj->...ij", moment, e)
    j[..., HEAVE] = ik.directions[..., 2]
    j[..., SURGE] = ik.directions[..., 0]
    j[..., SWAY] = ik.directions[..., 1]
    return ik.lengths, j


def twist_jacobian(platform: PlatformModel, dofs: np.ndarray) -> np.ndarray:
    """Leg rates from the platform twist, (..., 6, 6): columns vx, vy, vz, and wx, wy, wz times L.

    The angular columns are divided by the platform's characteristic length L (mean radius of
    the platform joints) so that all six columns are in metres and the condition number does
    not depend on the choice of units.
    """
    ik = inverse(platform, dofs)
    p = ik.platform_joints - positions(platform, dofs)[..., None, :]
    moment = _cross(p, ik.directions) / platform.characteristic_length
    return np.concatenate([ik.directions, moment], axis=-1)


def condition_number(platform: PlatformModel, dofs: np.ndarray) -> np.ndarray:
    """2-norm condition number of the (unit-consistent) twist Jacobian: large near singularity."""
    return np.linalg.cond(twist_jacobian(platform, dofs))


def leg_rates(
    platform: PlatformModel, dofs: np.ndarray, dof_rates: np.ndarray, dof_accels: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Leg velocities and accelerations (..., 6) from DOFs and their first and second derivatives.

    Exact rigid-body kinematics: the platform joint moves with v_B = v + w x p and
    a_B = a + alpha x p + w x (w x p); a leg's length changes at u . v_B, and its rate changes at
    u . a_B + (|v_B|^2 - (u . v_B)^2) / rho (the second term is the leg's swing).
    """
    dofs, dof_rates = as_dofs(dofs), as_dofs(dof_rates)
    ik = inverse(platform, dofs)
    p = ik.platform_joints - positions(platform, dofs)[..., None, :]
    w, alpha = _angular(dofs, dof_rates, None if dof_accels is None else as_dofs(dof_accels))
    v_b = _linear(dof_rates)[..., None, :] + _cross(w[..., None, :], p)
    velocity = np.einsum("...ij,...ij->...i", ik.directions, v_b)
    if dof_accels is None:
        return velocity, np.full_like(velocity, np.nan)
    a_b = (
        _linear(as_dofs(dof_accels))[..., None, :]
        + _cross(alpha[..., None, :], p)
        + _cross(w[..., None, :], _cross(w[..., None, :], p))
    )
    swing = (np.einsum("...ij,...ij->...i", v_b, v_b) - velocity**2) / ik.lengths
    return velocity, np.einsum("...ij,...ij->...i", ik.directions, a_b) + swing


def finite_difference_rates(series: np.ndarray, rate_hz: float = 60.0) -> tuple[np.ndarray, np.ndarray]:
    """First and second time derivatives of a (frames, ...) series sampled at `rate_hz`.

    Second-order central differences inside, one-sided at the ends (numpy.gradient), so a ride of
    leg lengths or DOFs gives velocities and accelerations on the same frames.
    """
    series = np.asarray(series, dtype=np.float64)
    if series.shape[0] < 3:
        raise ValueError(f"need at least 3 frames to differentiate, got {series.shape[0]}")
    dt = 1.0 / rate_hz
    first = np.gradient(series, dt, axis=0, edge_order=2)
    return first, np.gradient(first, dt, axis=0, edge_order=2)


@dataclass(frozen=True)
class ForwardKinematics:
    """Result of Newton-Raphson forward kinematics for a batch of leg-length sets."""

    dofs: np.ndarray  # (..., 6) the pose found (NaN where not converged)
    converged: np.ndarray  # (...,) bool
    iterations: np.ndarray  # (...,) Newton iterations used
    residual: np.ndarray  # (...,) max |leg length error| (m) at the end
    reason: np.ndarray  # (...,) str: "" when converged, else why not
    within_limits: np.ndarray  # (...,) bool: the given lengths are inside [leg_min, leg_max]


def forward(
    platform: PlatformModel,
    lengths: np.ndarray,
    guess: np.ndarray | None = None,
    tolerance: float = 1e-10,
    max_iterations: int = 30,
) -> ForwardKinematics:
    """Pose(s) whose leg lengths are `lengths` (..., 6), by Newton-Raphson on the Jacobian.

    Warm-start with `guess` (the previous frame's pose) for 2-4 iterations; without it the
    neutral pose is the guess. A solution counts only if the legs match to `tolerance` (m) and it
    lies in the same assembly mode as the neutral pose (same sign of det J): a 6-6 platform has
    up to 40 poses for one set of lengths and Newton can jump to a mirrored one, which would be a
    wrong answer delivered confidently. Rows that fail carry NaN and a reason. Lengths no pose
    can have (the residual stops falling) are given up early rather than after every iteration.
    FK is geometry: lengths outside the leg limits are solved too and flagged `within_limits`.
    """
    target = np.asarray(lengths, dtype=np.float64)
    if target.ndim == 0 or target.shape[-1] != 6:
        raise ValueError(f"expected six leg lengths on the last axis, got shape {target.shape}")
    shape = target.shape[:-1]
    target = target.reshape(-1, 6)
    n = target.shape[0]
    q = np.broadcast_to(platform.neutral if guess is None else as_dofs(guess), shape + (6,)).reshape(-1, 6).copy()
    iterations = np.zeros(n, dtype=np.int64)
    residual = np.full(n, np.inf)
    history = np.full((n, 4), np.inf)  # residuals of the last four iterations, for stall detection
    active = np.isfinite(target).all(axis=1) & np.isfinite(q).all(axis=1)
    reason = np.where(active, "", "non-finite input").astype(object)
    idx = np.flatnonzero(active)
    while idx.size:
        current, j = _lengths_and_jacobian(platform, q[idx])
        err = current - target[idx]
        res = np.abs(err).max(axis=1)
        residual[idx] = res
        history[idx, iterations[idx] % 4] = res
        # Stop: converged; out of iterations; or stalled (no 30 % gain over the last 3 steps).
        stalled = (iterations[idx] >= 6) & (res > 0.7 * history[idx, (iterations[idx] + 1) % 4])
        stop = (res <= tolerance) | (iterations[idx] >= max_iterations) | stalled
        reason[idx[stalled & (res > tolerance)]] = "no pose found: the residual stopped falling"
        keep = ~stop
        idx, err, j = idx[keep], err[keep], j[keep]
        if idx.size == 0:
            break
        singular = np.abs(np.linalg.det(j)) < 1e-12
        if singular.any():
            reason[idx[singular]] = "singular Jacobian"
            idx, err, j = idx[~singular], err[~singular], j[~singular]
        step = np.linalg.solve(j, err[..., None])[..., 0]
        # Damp huge steps (a far guess): Newton's full step can throw the pose into another
        # assembly mode; a step of at most ~0.1 m / 0.1 rad keeps it on this branch.
        biggest = np.abs(step).max(axis=1, keepdims=True)
        step *= np.minimum(1.0, 0.1 / np.maximum(biggest, 1e-300))
        q[idx] -= step
        iterations[idx] += 1
    converged = residual <= tolerance
    if converged.any():
        idx = np.flatnonzero(converged)
        mode = np.sign(np.linalg.det(twist_jacobian(platform, q[idx])))
        wrong = mode != platform.assembly_mode
        converged[idx[wrong]] = False
        reason[idx[wrong]] = "converged to a different assembly mode"
    reason[(~converged) & (reason == "")] = "did not converge"
    q[~converged] = np.nan
    within = ((target >= platform.leg_min) & (target <= platform.leg_max)).all(axis=1)
    return ForwardKinematics(
        q.reshape(shape + (6,)),
        converged.reshape(shape),
        iterations.reshape(shape),
        residual.reshape(shape),
        reason.reshape(shape),
        within.reshape(shape),
    )
