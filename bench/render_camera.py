"""Camera paths of the rendered clips (numpy only): where the camera stands and where it looks.

Conventions: y-up world, metres; rotations are world-to-camera with OpenCV camera axes
(x right, y down, z forward), as in the results contract.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from wham_blender.errors import InputError

VARIANTS = ("pan_tilt", "moving", "dolly", "static", "front")


def look_at(positions: np.ndarray, targets: np.ndarray, roll: np.ndarray | None = None) -> np.ndarray:
    """World-to-camera rotations (F, 3, 3), OpenCV camera axes, y-up world, no roll unless given."""
    fwd = targets - positions
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    right = np.cross(fwd, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    down = np.cross(fwd, right)
    rot = np.stack([right, down, fwd], axis=1)
    if roll is not None:
        c, s = np.cos(roll), np.sin(roll)
        z = np.zeros_like(c)
        rz = np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, z + 1], -1)], 1)
        rot = rz @ rot
    return rot



@dataclass(frozen=True)
class CameraPath:
    """How the camera follows the subject (all lengths metres, angles degrees)."""

    variant: str = "pan_tilt"
    distance: float = 4.0        # from the subject path's centre line
    height: float = 1.5
    lag_s: float = 0.45          # smoothing of the pan target (the operator lags the subject)
    tilt_deg: float = 3.0        # amplitude of a slow deliberate tilt
    tilt_period_s: float = 3.5
    jitter_deg: float = 0.3      # hand-held shake (smooth noise) on pan, tilt and roll
    dolly_fraction: float = 0.6  # moving variant: camera travel / subject travel along the path
                                 # (dolly: the camera tracks sideways with the subject, all of its travel)
    seed: int = 0


def camera_track(pelvis: np.ndarray, fps: float, path: CameraPath) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres (F, 3) and world-to-camera rotations (F, 3, 3) that keep ``pelvis`` in view."""
    if path.variant not in VARIANTS:
        raise InputError(f"camera variant must be one of {', '.join(VARIANTS)}, got {path.variant!r}")
    n = len(pelvis)
    t = np.arange(n) / fps
    xz = pelvis[:, [0, 2]]
    centre = xz.mean(0)
    spread = xz - centre
    # main travel direction of the subject; the camera stands to its side
    _, _, vt = np.linalg.svd(spread if np.ptp(spread) > 1e-3 else np.eye(2), full_matrices=False)
    along = vt[0]
    side = np.array([-along[1], along[0]])
    distance = path.distance + 0.5 * float(np.abs(spread @ side).max())
    pos_xz = np.tile(centre + side * distance, (n, 1))
    if path.variant == "moving":
        travel = spread @ along
        pos_xz = pos_xz + path.dolly_fraction * gaussian_filter1d(travel, fps * 0.5, mode="nearest")[:, None] * along
        pos_xz = pos_xz + 0.6 * np.sin(2 * np.pi * t / 7.0)[:, None] * side  # push in / pull out
    if path.variant == "dolly":   # a tracking shot: level, at a fixed distance, keeping pace with the subject
        travel = spread @ along
        pos_xz = pos_xz + gaussian_filter1d(travel, fps * 0.5, mode="nearest")[:, None] * along
    if path.variant == "front":   # ahead of the subject on its line of travel, facing it as it walks in
        travel = spread @ along
        forward = 1.0 if travel[-1] >= travel[0] else -1.0
        end = travel.max() if forward > 0 else travel.min()
        pos_xz = np.tile(centre + along * (end + forward * path.distance), (n, 1))
    height = np.full(n, path.height)
    if path.variant == "moving":
        height = path.height + 0.25 * np.sin(2 * np.pi * t / 5.0)
    positions = np.stack([pos_xz[:, 0], height, pos_xz[:, 1]], axis=1)
    if path.variant == "static":
        target = np.tile(np.array([centre[0], 0.9, centre[1]]), (n, 1))
        return positions, look_at(positions, target)
    target = gaussian_filter1d(pelvis, sigma=max(1.0, path.lag_s * fps), axis=0, mode="nearest")
    target = target * np.array([1.0, 0.0, 1.0]) + np.array([0.0, 0.95, 0.0])
    dist = np.linalg.norm(target - positions, axis=1)
    rng = np.random.default_rng(path.seed)
    def shake(scale):
        return gaussian_filter1d(rng.standard_normal(n), fps * 0.25, mode="nearest") * scale * 4.0
    jit = np.radians(path.jitter_deg)
    tilt = np.radians(path.tilt_deg) * np.sin(2 * np.pi * t / path.tilt_period_s) + shake(jit)
    target[:, 1] += dist * np.tan(tilt)
    lateral = np.cross(target - positions, [0.0, 1.0, 0.0])
    lateral /= np.linalg.norm(lateral, axis=1, keepdims=True)
    target += lateral * (dist * np.tan(shake(jit)))[:, None]
    return positions, look_at(positions, target, roll=shake(jit))
