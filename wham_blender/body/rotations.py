"""Rotation helpers in numpy (the torch ones are in rotations_torch.py). Quaternions are w-first,
(w, x, y, z), everywhere in the project, as in Blender; scipy's ``Rotation`` is called with
``scalar_first=True`` at its boundary."""
from __future__ import annotations

import numpy as np


def matrices_to_quaternions(rotations: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) → unit quaternions (..., 4), w first (Blender's order).

    Shepperd's method, vectorised: per matrix, the largest of (w, x, y, z) is recovered from the
    diagonal and the others from the off-diagonal sums, which keeps it accurate near 180°.
    (scipy's ``from_matrix`` re-orthogonalises every matrix with an SVD, 20× slower here.)
    """
    m = np.asarray(rotations, dtype=np.float64)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    trace = m00 + m11 + m22
    # Four candidate 4·q·q_k products; pick the best-conditioned one per matrix.
    cand = np.stack([
        np.stack([1 + trace, m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], -1),
        np.stack([m[:, 2, 1] - m[:, 1, 2], 1 + m00 - m11 - m22, m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0]], -1),
        np.stack([m[:, 0, 2] - m[:, 2, 0], m[:, 0, 1] + m[:, 1, 0], 1 - m00 + m11 - m22, m[:, 1, 2] + m[:, 2, 1]], -1),
        np.stack([m[:, 1, 0] - m[:, 0, 1], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1], 1 - m00 - m11 + m22], -1),
    ], axis=1)                                                           # (N, 4, 4)
    best = np.argmax(np.stack([trace, m00, m11, m22], -1), axis=-1)      # (N,)
    q = cand[np.arange(len(m)), best]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)                               # w ≥ 0
    return q.reshape(shape + (4,))


def make_continuous(quaternions: np.ndarray) -> np.ndarray:
    """Flip quaternion signs along axis 0 so neighbours lie in one hemisphere, (F, ..., 4).

    q and −q are the same rotation, but linear interpolation between keys of opposite sign
    swings through a large detour; keeping consecutive dot products ≥ 0 avoids that.
    """
    q = np.array(quaternions, dtype=np.float64, copy=True)
    if len(q) < 2:
        return q
    dots = np.sum(q[1:] * q[:-1], axis=-1)  # (F-1, ...)
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
    q[1:] *= flips[..., None]
    return q


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a · b`` of (..., 4) w-first quaternions."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def rotation_angles_deg(rotations: np.ndarray) -> np.ndarray:
    """Rotation angle in degrees of each matrix in (..., 3, 3)."""
    R = np.asarray(rotations, dtype=np.float64)
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
