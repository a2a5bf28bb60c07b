"""Rotation helpers: Euler angles to rotation matrices, rotation matrices to quaternions, leg orientations.

Quaternions are (w, x, y, z), viser's `wxyz` order. Vectorised over any leading shape.
"""

from __future__ import annotations

import numpy as np


def rotation_matrices(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Q = Rz(yaw) Ry(pitch) Rx(roll) for any broadcastable angles (rad) -> (..., 3, 3)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    q = np.stack(
        [
            cy * cp,
            cy * sp * sr - sy * cr,
            cy * sp * cr + sy * sr,
            sy * cp,
            sy * sp * sr + cy * cr,
            sy * sp * cr - cy * sr,
            -sp,
            cp * sr,
            cp * cr,
        ],
        axis=-1,
    )
    return q.reshape(q.shape[:-1] + (3, 3))


def matrix_to_wxyz(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) of rotation matrices (..., 3, 3), with w >= 0.

    Shepperd's method: pick the largest of w, x, y, z to divide by, so the result stays
    accurate for every rotation (the plain trace formula loses precision near 180 degrees).
    """
    q = np.asarray(q, dtype=np.float64)
    m00, m01, m02 = q[..., 0, 0], q[..., 0, 1], q[..., 0, 2]
    m10, m11, m12 = q[..., 1, 0], q[..., 1, 1], q[..., 1, 2]
    m20, m21, m22 = q[..., 2, 0], q[..., 2, 1], q[..., 2, 2]
    candidates = np.stack(
        [
            1 + m00 + m11 + m22,  # 4 w^2
            1 + m00 - m11 - m22,  # 4 x^2
            1 - m00 + m11 - m22,  # 4 y^2
            1 - m00 - m11 + m22,  # 4 z^2
        ],
        axis=-1,
    )
    pick = np.argmax(candidates, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(candidates, pick[..., None], axis=-1)[..., 0], 1e-300)) * 2
    out = np.empty(q.shape[:-2] + (4,))
    # Each branch: the picked component is s/4, the others come from the off-diagonal sums.
    branches = [
        (s / 4, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s),
        ((m21 - m12) / s, s / 4, (m01 + m10) / s, (m02 + m20) / s),
        ((m02 - m20) / s, (m01 + m10) / s, s / 4, (m12 + m21) / s),
        ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, s / 4),
    ]
    for k, branch in enumerate(branches):
        mask = pick == k
        for c in range(4):
            out[..., c] = np.where(mask, branch[c], out[..., c]) if k else branch[c]
    out *= np.where(out[..., :1] < 0, -1.0, 1.0)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def wxyz_to_matrix(wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4)."""
    w, x, y, z = np.moveaxis(np.asarray(wxyz, dtype=np.float64), -1, 0)
    m = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )  # fmt: skip
    return m.reshape(m.shape[:-1] + (3, 3))


def euler_to_wxyz(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) of Q = Rz(yaw) Ry(pitch) Rx(roll), straight from the angles.

    Cheaper than building Q and converting it, and exact; w >= 0 for |angles| < pi/2.
    """
    cr, sr = np.cos(np.asarray(roll) / 2), np.sin(np.asarray(roll) / 2)
    cp, sp = np.cos(np.asarray(pitch) / 2), np.sin(np.asarray(pitch) / 2)
    cy, sy = np.cos(np.asarray(yaw) / 2), np.sin(np.asarray(yaw) / 2)
    return np.stack(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ],
        axis=-1,
    )


def wxyz_z_to(directions: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) of the shortest rotation taking +Z onto unit vectors (..., 3).

    For u = (x, y, z): q = (1 + z, -y, x, 0) normalised. Within ~1e-8 of u = -Z the result is only
    as accurate as 1 + z can be represented; at u = -Z exactly the shortest rotation is not unique
    and a half turn about +X is used (legs never point down, but the result stays defined).
    """
    u = np.asarray(directions, dtype=np.float64)
    x, y, z = u[..., 0], u[..., 1], u[..., 2]
    q = np.empty(u.shape[:-1] + (4,))
    q[..., 0] = 1 + z
    q[..., 1] = -y
    q[..., 2] = x
    q[..., 3] = 0.0
    norm = np.sqrt((1 + z) ** 2 + x * x + y * y)
    flipped = norm < 1e-12
    q /= np.where(flipped, 1.0, norm)[..., None]
    if np.any(flipped):
        q[flipped] = (0.0, 1.0, 0.0, 0.0)
    return q
