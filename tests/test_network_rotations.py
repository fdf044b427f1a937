"""Rotation conversions against scipy's independent implementation and their conventions."""
from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from wham_blender.body.rotations_torch import (axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_quaternion,
                                    matrix_to_rotation_6d, mirror_rotation_x, project_to_rotation,
                                    quaternion_to_matrix, rotation_6d_to_matrix)


def _random_rotvecs(n=500, seed=0):
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(0.0, np.pi * 0.999, size=(n, 1))
    angles[:3] = [[0.0], [1e-8], [np.pi * 0.999]]
    return axes * angles


def test_axis_angle_and_quaternion_agree_with_scipy():
    rv = _random_rotvecs()
    ref = Rotation.from_rotvec(rv)
    mats = axis_angle_to_matrix(torch.tensor(rv, dtype=torch.float64))
    np.testing.assert_allclose(mats.numpy(), ref.as_matrix(), atol=1e-12)
    quat = matrix_to_quaternion(mats).numpy()
    ref_q = ref.as_quat()[:, [3, 0, 1, 2]]  # scipy is scalar-last
    ref_q *= np.sign(ref_q[:, :1] + (ref_q[:, :1] == 0))
    np.testing.assert_allclose(quat, ref_q, atol=1e-9)
    np.testing.assert_allclose(quaternion_to_matrix(torch.tensor(ref_q)).numpy(), ref.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(matrix_to_axis_angle(mats).numpy(), rv, atol=1e-7)


def test_6d_is_first_two_rows_and_round_trips():
    mats = axis_angle_to_matrix(torch.tensor(_random_rotvecs(seed=1), dtype=torch.float32))
    d6 = matrix_to_rotation_6d(mats)
    torch.testing.assert_close(d6[:, :3], mats[:, 0, :])
    torch.testing.assert_close(d6[:, 3:], mats[:, 1, :])
    torch.testing.assert_close(rotation_6d_to_matrix(d6), mats, atol=1e-6, rtol=0)


def test_6d_decoding_orthonormalises_rows():
    d6 = torch.tensor([[2.0, 0.0, 0.0, 1.0, 3.0, 0.0]])
    expected = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]])
    torch.testing.assert_close(rotation_6d_to_matrix(d6), expected)


def test_mirror_equals_negating_axis_angle_y_and_z():
    rv = _random_rotvecs(seed=2)
    mirrored = rv * np.array([1.0, -1.0, -1.0])
    got = mirror_rotation_x(axis_angle_to_matrix(torch.tensor(rv)))
    np.testing.assert_allclose(got.numpy(), Rotation.from_rotvec(mirrored).as_matrix(), atol=1e-12)


def test_projection_to_rotation_of_a_mean():
    a = axis_angle_to_matrix(torch.tensor(_random_rotvecs(100, seed=3)))
    b = axis_angle_to_matrix(torch.tensor(_random_rotvecs(100, seed=4)) * 0.1) @ a
    r = project_to_rotation((a + b) / 2)
    torch.testing.assert_close(r @ r.transpose(-1, -2), torch.eye(3, dtype=r.dtype).expand_as(r), atol=1e-10, rtol=0)
    assert torch.all(torch.det(r) > 0.999)
    torch.testing.assert_close(project_to_rotation(a), a, atol=1e-10, rtol=0)
