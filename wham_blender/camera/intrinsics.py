"""Pinhole intrinsics of the upright video frame.

WHAM itself always assumes a focal length of sqrt(W² + H²) pixels with the principal point at the
image centre (spec wham-network.md §3.5). The camera-motion stage and the Blender camera may use a
user-given focal length instead, stated in one of three ways:

- ``focal_px``: focal length in pixels of the upright frame;
- ``focal_mm`` together with ``sensor_width_mm``: the lens focal length and the width of the
  sensor area that the video's width covers;
- ``fov_deg``: the horizontal field of view of the frame, in degrees.

Exactly one may be given. Pixels are square and there is no skew, so ``K`` is
``[[f, 0, W/2], [0, f, H/2], [0, 0, 1]]``.
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import InputError


def default_focal_px(width: int, height: int) -> float:
    """WHAM's default focal length in pixels: the frame diagonal sqrt(W² + H²)."""
    return float(math.hypot(width, height))


def focal_px_from(width: int, height: int, focal_px: float | None = None,
                  focal_mm: float | None = None, sensor_width_mm: float | None = None,
                  fov_deg: float | None = None) -> float:
    """Focal length in pixels from whichever single description the user gave (or the default)."""
    _check_size(width, height)
    given = [name for name, value in (("focal_px", focal_px), ("focal_mm", focal_mm),
                                      ("fov_deg", fov_deg)) if value is not None]
    if len(given) > 1:
        raise InputError(f"give only one of focal_px, focal_mm (+ sensor_width_mm) or fov_deg, "
                              f"got {', '.join(given)}")
    if sensor_width_mm is not None and focal_mm is None:
        raise InputError("sensor_width_mm is only used together with focal_mm")
    if focal_px is not None:
        return _positive("focal_px", focal_px)
    if focal_mm is not None:
        if sensor_width_mm is None:
            raise InputError("focal_mm needs sensor_width_mm (the sensor width the video covers, "
                                  "e.g. 36 for full frame) to convert to pixels")
        return _positive("focal_mm", focal_mm) * width / _positive("sensor_width_mm", sensor_width_mm)
    if fov_deg is not None:
        fov = float(fov_deg)
        if not 0.0 < fov < 180.0 or not math.isfinite(fov):
            raise InputError(f"fov_deg must lie strictly between 0 and 180 degrees, got {fov_deg}")
        return 0.5 * width / math.tan(math.radians(fov) / 2.0)
    return default_focal_px(width, height)


def intrinsics_matrix(width: int, height: int, focal_px: float | None = None,
                      focal_mm: float | None = None, sensor_width_mm: float | None = None,
                      fov_deg: float | None = None) -> np.ndarray:
    """Return the (3, 3) float64 pinhole matrix K of a ``width`` × ``height`` upright frame."""
    f = focal_px_from(width, height, focal_px, focal_mm, sensor_width_mm, fov_deg)
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]], dtype=np.float64)


def focal_mm_for_sensor(K: np.ndarray, width: int, sensor_width_mm: float = 36.0) -> float:
    """The lens focal length in mm that gives K's focal length on a sensor ``sensor_width_mm`` wide.

    This is what a Blender camera needs (``lens`` with ``sensor_fit='HORIZONTAL'``).
    """
    return float(np.asarray(K)[0, 0]) * _positive("sensor_width_mm", sensor_width_mm) / float(width)


def horizontal_fov_deg(K: np.ndarray, width: int) -> float:
    """Horizontal field of view in degrees of a frame ``width`` pixels wide."""
    return math.degrees(2.0 * math.atan(0.5 * width / float(np.asarray(K)[0, 0])))


def check_intrinsics(K, width: int | None = None, height: int | None = None) -> np.ndarray:
    """Return K as a (3, 3) float64 array or raise InputError saying what is wrong."""
    arr = np.asarray(K, dtype=np.float64)
    if arr.shape != (3, 3):
        raise InputError(f"intrinsics must be a (3, 3) matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or arr[0, 0] <= 0 or arr[1, 1] <= 0:
        raise InputError("intrinsics must be finite with positive focal lengths")
    if not np.allclose(arr[2], [0.0, 0.0, 1.0]):
        raise InputError(f"intrinsics last row must be [0, 0, 1], got {arr[2].tolist()}")
    if width is not None and height is not None:
        _check_size(width, height)
    return arr


def _check_size(width, height) -> None:
    if not (int(width) > 0 and int(height) > 0):
        raise InputError(f"frame size must be positive, got {width}×{height}")


def _positive(name: str, value) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0:
        raise InputError(f"{name} must be a positive number, got {value}")
    return v
