"""How sure the capture is, per person and frame (issue 30, deliverable 1): what the tracker saw and
how well the solved body explains it.

From a results file alone (no extra contract fields), for every frame of the clip:

- ``keypoint_score``: mean score of the person's 17 COCO keypoints (0 in frames where they were
  not tracked);
- ``visible``: share of those keypoints scoring above 0.3 (an occlusion measure: a person half
  hidden behind another has half their joints unseen);
- ``reprojection``: median distance, over the confident body joints (shoulders to ankles),
  between the solved world joints seen through the results' own camera and the 2D keypoints, as a
  fraction of the person's box size (NaN where not tracked);
- ``confidence`` in [0, 1]: ``keypoint_score × visible × exp(−½ (excess / REPROJ_SCALE)²)``, where
  ``excess`` is how far a frame's reprojection error lies above the person's own median (a body that
  is off its keypoints in a few frames is unsure there; one that is a little off everywhere, e.g. a
  far person whose size is assumed, is not flagged everywhere), 0 where not tracked. The bake keys it on the armature (``wham_confidence``) and the sidebar
  jumps between the stretches below ``LOW`` (``operators/review.py``).
"""
from __future__ import annotations

import numpy as np

from ..body.ground import frame_runs

# COCO-17 body joints 5..16 (shoulders, elbows, wrists, hips, knees, ankles) and the same joints of
# the SMPL-topology skeleton (body/skeleton.JOINT_NAMES)
COCO_BODY = np.arange(5, 17)
SMPL_BODY = np.array([16, 17, 18, 19, 20, 21, 1, 2, 4, 5, 7, 8])
SCORE_SEEN = 0.3
REPROJ_SCALE = 0.05   # box sizes: a frame this much further off its keypoints than usual has confidence × e^-½
LOW = 0.5             # below this a frame counts as unsure


def person_confidence(results, person) -> dict[str, np.ndarray]:
    """``{name: (T,) float32}`` over every frame of the clip (see the module docstring)."""
    T = int(results.n_frames)
    ids = np.asarray(person.frame_ids, np.int64)
    out = {name: np.zeros(T, np.float32) for name in ("keypoint_score", "visible", "confidence")}
    out["reprojection"] = np.full(T, np.nan, np.float32)
    kp = None if person.keypoints_2d is None else np.asarray(person.keypoints_2d, np.float64)
    if kp is None or not len(ids):
        return out
    score = kp[..., 2]
    out["keypoint_score"][ids] = score.mean(axis=1)
    out["visible"][ids] = (score > SCORE_SEEN).mean(axis=1)
    residual = _reprojection(results, person, kp)
    out["reprojection"][ids] = residual
    usual = np.nanmedian(residual) if np.isfinite(residual).any() else 0.0
    excess = np.maximum(np.nan_to_num(residual, nan=np.inf) - usual, 0.0)
    fit = np.exp(-0.5 * (excess / REPROJ_SCALE) ** 2)
    out["confidence"][ids] = np.clip(out["keypoint_score"][ids] * out["visible"][ids] * fit, 0.0, 1.0)
    return out


def _reprojection(results, person, kp: np.ndarray) -> np.ndarray:
    """(F,) median reprojection error of the confident body joints over the box size (NaN: none)."""
    ids = np.asarray(person.frame_ids, np.int64)
    if person.joints_world is None:
        return np.full(len(ids), np.nan)
    joints = np.asarray(person.joints_world, np.float64)[:, SMPL_BODY]          # (F, 12, 3) y-up world
    R = np.asarray(results.cam_R, np.float64)[ids]
    c = np.zeros((len(ids), 3)) if results.cam_position is None else np.asarray(results.cam_position, np.float64)[ids]
    cam = np.einsum("fij,fnj->fni", R, joints - c[:, None])
    K = np.asarray(results.intrinsics, np.float64)
    z = np.maximum(cam[..., 2], 1e-6)
    uv = np.stack([K[0, 0] * cam[..., 0] / z + K[0, 2], K[1, 1] * cam[..., 1] / z + K[1, 2]], axis=-1)
    body = kp[:, COCO_BODY]
    seen = body[..., 2] > SCORE_SEEN
    pts = np.where(seen[..., None], body[..., :2], np.nan)
    size = np.nanmax(pts, axis=1) - np.nanmin(pts, axis=1) if seen.any() else np.zeros((len(ids), 2))
    size = np.maximum(np.nan_to_num(np.max(size, axis=1), nan=0.0), 1.0)
    error = np.linalg.norm(uv - body[..., :2], axis=-1)
    error = np.where(seen & (cam[..., 2] > 0), error, np.nan)
    with np.errstate(all="ignore"):
        return np.nanmedian(error, axis=1) / size if seen.any() else np.full(len(ids), np.nan)


def low_stretches(confidence: np.ndarray, low: float = LOW, min_frames: int = 3) -> list[tuple[int, int]]:
    """(first, last) frame indices of the runs of at least ``min_frames`` frames below ``low``."""
    below = np.asarray(confidence) < low
    return [(a, b - 1) for a, b in frame_runs(below, np.arange(len(below))) if b - a >= min_frames]
