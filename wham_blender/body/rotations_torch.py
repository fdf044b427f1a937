"""Rotation conversions in torch (batched over any leading dimensions).

Conventions (the ones WHAM and PyTorch3D use; the whole engine relies on them):

- Rotation matrices act on column vectors: ``p' = R @ p``. Shape ``(..., 3, 3)``.
- **6D** = the first two **rows** of the matrix, flattened row-major:
  ``(R00, R01, R02, R10, R11, R12)``. Decoding runs Gram–Schmidt on the two 3-vectors
  ``a1 = d6[..., :3]``, ``a2 = d6[..., 3:]`` and stacks ``b1, b2, b1 × b2`` **as rows**.
  (HMR 2.0 uses the columns variant internally; that one lives with the HMR 2.0 code.)
- **Axis-angle**: ``(..., 3)`` vector = unit axis × angle in radians (right-handed).
- **Quaternion**: ``(..., 4)`` with the real part **first**: ``(w, x, y, z)``.

All functions keep the input dtype and device and never modify their inputs.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """(..., 6) first-two-rows encoding → (..., 3, 3) rotation matrix (Gram–Schmidt)."""
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = F.normalize(a1, dim=-1)
    b2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = F.normalize(b2, dim=-1)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-2)


def matrix_to_rotation_6d(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) → (..., 6): the first two rows, row-major."""
    return matrix[..., :2, :].reshape(matrix.shape[:-2] + (6,))


def axis_angle_to_quaternion(axis_angle: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle → (..., 4) unit quaternion (w, x, y, z), stable near zero angle."""
    angles = torch.norm(axis_angle, p=2, dim=-1, keepdim=True)
    half = angles * 0.5
    small = angles.abs() < 1e-6
    # sin(θ/2)/θ, with its Taylor expansion where θ is tiny.
    safe = torch.where(small, torch.ones_like(angles), angles)
    sin_half_over_angle = torch.where(small, 0.5 - angles * angles / 48.0, torch.sin(half) / safe)
    return torch.cat((torch.cos(half), axis_angle * sin_half_over_angle), dim=-1)


def quaternion_to_axis_angle(quaternion: torch.Tensor) -> torch.Tensor:
    """(..., 4) quaternion (w, x, y, z) → (..., 3) axis-angle with angle in [0, π]."""
    # q and -q are the same rotation: pick w >= 0 so the angle lies in [0, π].
    q = torch.where(quaternion[..., :1] < 0, -quaternion, quaternion)
    norms = torch.norm(q[..., 1:], p=2, dim=-1, keepdim=True)
    half = torch.atan2(norms, q[..., :1])
    angles = 2.0 * half
    small = angles.abs() < 1e-6
    safe = torch.where(small, torch.ones_like(half), half)
    sin_half_over_angle = torch.where(small, 0.5 - angles * angles / 48.0, torch.sin(safe) / (2.0 * safe))
    return q[..., 1:] / sin_half_over_angle


def quaternion_to_matrix(quaternion: torch.Tensor) -> torch.Tensor:
    """(..., 4) quaternion (w, x, y, z), any non-zero norm → (..., 3, 3) rotation matrix."""
    w, x, y, z = torch.unbind(quaternion, -1)
    two_s = 2.0 / (quaternion * quaternion).sum(-1)
    rows = (
        1 - two_s * (y * y + z * z), two_s * (x * y - z * w), two_s * (x * z + y * w),
        two_s * (x * y + z * w), 1 - two_s * (x * x + z * z), two_s * (y * z - x * w),
        two_s * (x * z - y * w), two_s * (y * z + x * w), 1 - two_s * (x * x + y * y),
    )
    return torch.stack(rows, -1).reshape(quaternion.shape[:-1] + (3, 3))


def _sqrt_positive_part(x: torch.Tensor) -> torch.Tensor:
    """sqrt(max(0, x)) with a zero (not NaN) gradient at 0."""
    ret = torch.zeros_like(x)
    positive = x > 0
    ret[positive] = torch.sqrt(x[positive])
    return ret


def matrix_to_quaternion(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrix → (..., 4) unit quaternion (w, x, y, z) with w >= 0.

    Uses the best-conditioned of the four candidate solutions (largest diagonal term).
    """
    if matrix.shape[-2:] != (3, 3):
        raise ValueError(f"expected (..., 3, 3) matrices, got shape {tuple(matrix.shape)}")
    batch = matrix.shape[:-2]
    m = matrix.reshape(batch + (9,))
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = torch.unbind(m, -1)
    q_abs = _sqrt_positive_part(torch.stack((
        1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22,
        1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22), dim=-1))
    # Row k: the quaternion scaled by 2*q_abs[k]; dividing by that gives the solution.
    candidates = torch.stack((
        torch.stack((q_abs[..., 0] ** 2, m21 - m12, m02 - m20, m10 - m01), dim=-1),
        torch.stack((m21 - m12, q_abs[..., 1] ** 2, m10 + m01, m02 + m20), dim=-1),
        torch.stack((m02 - m20, m10 + m01, q_abs[..., 2] ** 2, m12 + m21), dim=-1),
        torch.stack((m10 - m01, m20 + m02, m21 + m12, q_abs[..., 3] ** 2), dim=-1),
    ), dim=-2)
    floor = torch.tensor(0.1, dtype=q_abs.dtype, device=q_abs.device)
    candidates = candidates / (2.0 * q_abs[..., None].maximum(floor))
    best = q_abs.argmax(dim=-1)
    quat = torch.gather(candidates, -2, best[..., None, None].expand(batch + (1, 4))).squeeze(-2)
    quat = F.normalize(quat, dim=-1)
    return torch.where(quat[..., :1] < 0, -quat, quat)


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle → (..., 3, 3) rotation matrix."""
    return quaternion_to_matrix(axis_angle_to_quaternion(axis_angle))


def matrix_to_axis_angle(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrix → (..., 3) axis-angle, angle in [0, π]."""
    return quaternion_to_axis_angle(matrix_to_quaternion(matrix))


def project_to_rotation(matrix: torch.Tensor) -> torch.Tensor:
    """Nearest rotation (Frobenius norm) to each (..., 3, 3) matrix: ``U diag(1, 1, det) Vᵀ``.

    The determinant correction only matters for nearly degenerate inputs (e.g. the mean of two
    rotations about 180° apart), where plain ``U Vᵀ`` would return a reflection.
    """
    u, _, vh = torch.linalg.svd(matrix)
    det = torch.det(u @ vh)
    fix = torch.ones(matrix.shape[:-2] + (3,), dtype=matrix.dtype, device=matrix.device)
    fix[..., 2] = torch.sign(det) + (det == 0).to(matrix.dtype)
    return (u * fix[..., None, :]) @ vh


def mirror_rotation_x(matrix: torch.Tensor) -> torch.Tensor:
    """Mirror rotations through the plane x = 0: ``S R S`` with ``S = diag(-1, 1, 1)``.

    Equal to negating the y and z components of the axis-angle, which is how a left/right
    image flip acts on a camera-frame rotation (and on SMPL's symmetric local joint frames).
    """
    sign = torch.tensor([-1.0, 1.0, 1.0], dtype=matrix.dtype, device=matrix.device)
    return matrix * sign[:, None] * sign[None, :]
