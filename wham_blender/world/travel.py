"""The camera's travel in metres, from the people (issue 27).

The camera stage gives the shape of the camera's path with no scale (camera/translation.py from
the footage's background, or a COLMAP reconstruction in its own units). A planted foot does not
move in the world, and a person's camera-frame motion is in metres (the body's size fixes it).
With the camera at the origin a person's heel and toe points are g_t = R_tᵀ f_t (f_t: camera
frame); with the camera travelling along s·c_t they are g_t + s·c_t. The right s is the one
under which the stance foot stands still: at each frame the slowest of the four heel/toe points
is nearly still in walking, standing and turning alike. ``metric_scale`` searches s for the
smallest robust sum of those slowest speeds (a log grid, then a golden-section refinement).
"""
from __future__ import annotations

import numpy as np

from ..body import skeleton
from ..body.ground import foot_sites, person_rest

SPEED_CAP_M = 0.05   # a frame's slowest-point speed counts at most this (m/frame at 30 fps)
# The travel is used only when the feet stand clearly stiller with it: at most this share of their
# speed with the camera held still. Measured: 0.44–0.66 on the four travelling renders of
# bench/motion_quality.py, 0.86 and 0.94 on the still and turning views of the real street clip
# (bench/real_crop.py), whose handheld camera the people cannot tell from a still one.
CONFIRM_RATIO = 0.75


def camera_frame_sites(person, cam_R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(frame ids (F,), heel/toe points (F, 4, 3) with the camera at the origin: R_tᵀ × camera frame)."""
    rest = person_rest(person)
    glob, joints = skeleton.forward_kinematics(np.asarray(person.pose_cam, np.float64), rest,
                                               np.asarray(person.trans_cam, np.float64))
    sites = foot_sites(joints, glob, rest)
    ids = np.asarray(person.frame_ids)
    return ids, np.einsum("fji,fsj->fsi", np.asarray(cam_R, np.float64)[ids], sites)


def _smoothed(people: list, shape: np.ndarray, sigma: float) -> tuple[list, np.ndarray]:
    """The per-frame depth noise of a monocular solve is larger than a planted foot's motion:
    the points (and the camera path with them) are smoothed over a few frames first."""
    from scipy.ndimage import gaussian_filter1d

    if sigma <= 0:
        return people, shape
    return ([(ids, gaussian_filter1d(g, sigma, axis=0, mode="nearest")) for ids, g in people],
            gaussian_filter1d(shape, sigma, axis=0, mode="nearest"))


def stance_cost(scale: float, people: list, shape: np.ndarray, fps: float) -> float:
    """Mean over frames of the slowest heel/toe point's capped speed with the camera at ``scale``·shape."""
    total, count = 0.0, 0
    for ids, g in people:
        w = g + scale * shape[ids][:, None, :]
        step = np.diff(ids)
        speed = np.linalg.norm(np.diff(w, axis=0), axis=-1) / np.maximum(step, 1)[:, None] * (fps / 30.0)
        speed = speed[step == 1]
        if len(speed) == 0:
            continue
        slowest = speed.min(axis=1)
        total += float(np.minimum(slowest, SPEED_CAP_M).sum())
        count += len(slowest)
    return total / max(count, 1)


def metric_scale(persons: dict, cam_R: np.ndarray, shape: np.ndarray, fps: float,
                 max_scale: float = 500.0, smoothing_s: float = 0.1) -> tuple[float | None, dict]:
    """(s, info): metres per unit of the camera path ``shape`` (T, 3) in the y-up world of ``cam_R``
    (T, 3, 3), from every person's planted feet; None when the feet stand no clearly stiller with
    the travel than with the camera held still (``CONFIRM_RATIO``; too few frames, nobody stands or
    walks, or a path the background could not tell from noise)."""
    from scipy.optimize import minimize_scalar

    shape = np.asarray(shape, np.float64)
    people = [camera_frame_sites(p, cam_R) for p in persons.values() if len(p.frame_ids) >= 10]
    people = [(ids, g) for ids, g in people if np.count_nonzero(np.diff(ids) == 1) >= 8]
    reach = float(np.linalg.norm(shape - shape[0], axis=1).max()) if len(shape) else 0.0
    if not people or reach <= 0:
        return None, {"reason": "no person with 10 consecutive frames" if not people else "no travel"}
    people, shape = _smoothed(people, shape, smoothing_s * fps)
    grid = np.r_[0.0, np.geomspace(0.05, max_scale, 60)]
    costs = np.array([stance_cost(s, people, shape, fps) for s in grid])
    k = int(np.argmin(costs))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    best = minimize_scalar(lambda s: stance_cost(s, people, shape, fps), bounds=(lo, hi), method="bounded",
                           options={"xatol": 1e-3 * max(hi, 1e-3)})
    s = float(best.x) if best.fun <= costs[k] else float(grid[k])
    cost, still = stance_cost(s, people, shape, fps), float(costs[0])
    info = {"scale_m": round(s, 4), "stance_speed_mm": round(1000 * cost, 2),
            "stance_speed_still_mm": round(1000 * still, 2), "travel_m": round(s * reach, 3)}
    if s <= 0 or cost > CONFIRM_RATIO * still:
        info["reason"] = (f"the feet stand no clearly stiller with the camera travelling ({1000 * cost:.1f} mm/frame) "
                          f"than held still ({1000 * still:.1f})")
        return None, info
    return s, info
