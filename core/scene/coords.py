"""Axis conventions between the results contract and Blender: the one place that knows them.

Results (wham_blender/results.py) use a **y-up** world in metres and OpenCV cameras (x right,
y down, z forward). Blender is **Z-up**, right-handed, and its cameras look down their local −Z
with +Y up. The body's canonical frame (skeleton.py) is +x = body left, +y = up, +z = body front.

``YUP_TO_ZUP`` is a +90° rotation about X: (x, y, z)_y-up → (x, −z, y)_Z-up. A body standing in
the canonical T-pose therefore faces Blender's −Y (what the Front view looks at) with its left
hand on +X, the usual orientation of a Blender character. This is the same map glTF's importer
uses, so a GLB written with ``export_yup`` returns exactly the results-world numbers.

No bpy here: pure numpy, so it is testable anywhere and shared by every core module.
"""
from __future__ import annotations

import numpy as np

# Rotation taking results-world (y-up) vectors to Blender world (Z-up) vectors.
YUP_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
# OpenCV camera axes (x right, y down, z forward) expressed in Blender camera axes
# (x right, y up, looking down −z): flip y and z.
OPENCV_TO_BLENDER_CAMERA = np.diag([1.0, -1.0, -1.0])


def points_to_blender(points: np.ndarray) -> np.ndarray:
    """Results-world points or vectors (..., 3) → Blender world (..., 3)."""
    return np.asarray(points, dtype=np.float64) @ YUP_TO_ZUP.T


_PERM, _SIGN = [0, 2, 1], np.array([1.0, -1.0, 1.0])  # YUP_TO_ZUP as a signed axis permutation


def rotations_to_blender(rotations: np.ndarray) -> np.ndarray:
    """World-frame rotations (..., 3, 3) in results axes → the same rotations in Blender axes.

    Computes ``C · R · Cᵀ``; C only swaps y/z and flips a sign, so it is done by indexing.
    """
    r = np.asarray(rotations, dtype=np.float64)
    return r[..., _PERM, :][..., :, _PERM] * np.outer(_SIGN, _SIGN)


def camera_world_rotation(cam_R: np.ndarray) -> np.ndarray:
    """Blender camera-object rotation in the world, (T, 3, 3), from world-to-camera ``cam_R``.

    ``cam_R`` maps results-world vectors to OpenCV camera vectors, so its transpose is the
    camera-to-world rotation; the OpenCV→Blender camera axis flip goes on the right.
    """
    cam_to_world = np.swapaxes(np.asarray(cam_R, dtype=np.float64), -1, -2)
    return YUP_TO_ZUP @ cam_to_world @ OPENCV_TO_BLENDER_CAMERA


def yaw_from_forward(forward: np.ndarray) -> np.ndarray:
    """Heading about Blender's +Z, radians (F,), unwrapped, of forward vectors (F, 3).

    Zero heading means facing Blender's −Y (the rest pose's facing direction).
    """
    forward = np.asarray(forward, dtype=np.float64)
    yaw = np.arctan2(forward[:, 0], -forward[:, 1])
    return np.unwrap(yaw)


def rotation_about_z(yaw: np.ndarray) -> np.ndarray:
    """Rotations about +Z by ``yaw`` radians, (F,) → (F, 3, 3)."""
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros(np.shape(yaw) + (3, 3))
    out[..., 0, 0], out[..., 0, 1] = c, -s
    out[..., 1, 0], out[..., 1, 1] = s, c
    out[..., 2, 2] = 1.0
    return out
