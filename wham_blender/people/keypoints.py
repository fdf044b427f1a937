"""2D keypoint conventions of WHAM's input: COCO-17 from BlazePose, the bbox rule, the 37-d vector.

Facts followed (the official demo, ../shared/spec/wham-network.md §3.1–3.2 and §7):
- keypoints are COCO-17 in COCO order (``skeleton.COCO_NAMES``), ``(x, y, score)`` in pixels of
  the upright frame;
- a detection counts when at least ``MIN_CONFIDENT_JOINTS`` (6) joints score > ``CONF_THRESHOLD``;
- the track bbox comes from the confident keypoints: centre = middle of their extent, size =
  max(width, height) × ``BBOX_SCALE`` (1.2), stored as (cx, cy, s) with s = size / 200, and each
  component median-filtered over time with kernel 2·⌊⌊fps/2⌋/2⌋ + 1 (``scipy.signal.medfilt``,
  zero-padded at the ends exactly like the official code);
- the network input per frame is the 34 interleaved (u, v) = ((x, y) − c) / (b/2) with b = 200·s,
  then (2cx − W)/M, (2cy − H)/M, b/M with M = max(W, H); mask = score < 0.3. Masked joints keep
  their coordinates here: the network zeroes them and adds its mask embedding (spec §2.3 step 1).
"""
from __future__ import annotations


import numpy as np

from ..errors import InputError
from ..body.skeleton import COCO_FLIP_PERMUTATION, COCO_NAMES

CONF_THRESHOLD = 0.3
MIN_CONFIDENT_JOINTS = 6
BBOX_SCALE = 1.2
BBOX_PIXELS_PER_SCALE = 200.0
NUM_COCO = len(COCO_NAMES)

# BlazePose landmark index of each COCO joint (both use the person's own left/right).
BLAZEPOSE_TO_COCO = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)


def coco_from_blazepose(points: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """Pick the COCO-17 joints out of BlazePose's 33 landmarks.

    Args:
        points: (..., 33, 2) pixel coordinates.
        scores: (..., 33) confidences in [0, 1] (BlazePose visibility).
    Returns:
        (..., 17, 3) float32 ``(x, y, score)`` in COCO order.
    """
    idx = list(BLAZEPOSE_TO_COCO)
    out = np.concatenate([points[..., idx, :2], scores[..., idx, None]], axis=-1)
    return out.astype(np.float32)


def confident_joint_count(keypoints: np.ndarray) -> np.ndarray:
    """Number of joints scoring above the threshold: (..., 17, 3) → (...,) int."""
    return (keypoints[..., 2] > CONF_THRESHOLD).sum(axis=-1)


def is_valid_detection(keypoints: np.ndarray) -> np.ndarray:
    """WHAM's detection rule (≥ 6 joints with score > 0.3): (..., 17, 3) → (...,) bool."""
    return confident_joint_count(keypoints) >= MIN_CONFIDENT_JOINTS


def keypoint_boxes(keypoints: np.ndarray) -> np.ndarray:
    """Unsmoothed per-frame bbox from the confident keypoints.

    Args:
        keypoints: (F, 17, 3) pixels + score; every frame needs at least one confident joint.
    Returns:
        (F, 3) float32 ``(cx, cy, s)`` with s = 1.2 · max(extent) / 200.
    Raises:
        InputError: a frame has no joint above the threshold.
    """
    keypoints = _as_keypoints(keypoints)
    confident = keypoints[..., 2] > CONF_THRESHOLD  # (F, 17)
    if not confident.any(axis=1).all():
        bad = int(np.flatnonzero(~confident.any(axis=1))[0])
        raise InputError(f"frame {bad} has no keypoint scoring above {CONF_THRESHOLD}")
    xy = keypoints[..., :2]
    low = np.where(confident[..., None], xy, np.inf).min(axis=1)  # (F, 2)
    high = np.where(confident[..., None], xy, -np.inf).max(axis=1)
    centre = (low + high) / 2.0
    size = (high - low).max(axis=1) * BBOX_SCALE
    return np.concatenate([centre, size[:, None] / BBOX_PIXELS_PER_SCALE], axis=1).astype(np.float32)


def median_kernel(fps: float) -> int:
    """Odd median-filter length for the bbox: 2·⌊⌊fps/2⌋/2⌋ + 1 (15 at 30 fps, 31 at 60 fps)."""
    if not np.isfinite(fps) or fps <= 0:
        raise InputError(f"frame rate must be positive, got {fps}")
    return int(int(fps / 2) / 2) * 2 + 1


def smooth_boxes(boxes: np.ndarray, fps: float) -> np.ndarray:
    """Median-filter each bbox component over time: (F, 3) → (F, 3) float32.

    Zero padding at both ends, as ``scipy.signal.medfilt`` in the official code (a track shorter
    than the kernel is zero-padded too); ``scipy.ndimage.median_filter`` gives the same values
    two orders of magnitude faster.
    """
    from scipy.ndimage import median_filter

    boxes = np.asarray(boxes, np.float64)
    kernel = median_kernel(fps)
    if kernel <= 1 or len(boxes) == 0:
        return boxes.astype(np.float32)
    return median_filter(boxes, size=(kernel, 1), mode="constant", cval=0.0).astype(np.float32)


def track_boxes(keypoints: np.ndarray, fps: float) -> np.ndarray:
    """The final WHAM bbox of a track: keypoint extent × 1.2, s = size/200, median-filtered.

    Args:
        keypoints: (F, 17, 3) of one track's frames, in order.
        fps: clip frame rate (sets the filter length).
    Returns:
        (F, 3) float32 ``(cx, cy, s)``.
    """
    return smooth_boxes(keypoint_boxes(keypoints), fps)


def normalise_keypoints(keypoints: np.ndarray, bbox: np.ndarray, width: int,
                        height: int) -> tuple[np.ndarray, np.ndarray]:
    """WHAM's 37-d per-frame input and its joint mask.

    Args:
        keypoints: (F, 17, 3) pixels + score.
        bbox: (F, 3) ``(cx, cy, s)``.
        width, height: upright frame size in pixels.
    Returns:
        x: (F, 37) float32 — 34 interleaved (u, v), then the 3 CLIFF-style bbox values.
        mask: (F, 17) bool — True where the score is below 0.3.
    """
    keypoints = _as_keypoints(keypoints)
    bbox = np.asarray(bbox, np.float64)
    if bbox.shape != (len(keypoints), 3):
        raise InputError(f"bbox must be ({len(keypoints)}, 3), got {bbox.shape}")
    if width <= 0 or height <= 0:
        raise InputError(f"frame size must be positive, got {width}x{height}")
    half = bbox[:, 2:3, None] * BBOX_PIXELS_PER_SCALE / 2.0  # (F, 1, 1) = b/2
    uv = (keypoints[..., :2].astype(np.float64) - bbox[:, None, :2]) / half  # (F, 17, 2)
    longest = float(max(width, height))
    info = np.stack([(2 * bbox[:, 0] - width) / longest, (2 * bbox[:, 1] - height) / longest,
                     bbox[:, 2] * BBOX_PIXELS_PER_SCALE / longest], axis=1)  # (F, 3)
    x = np.concatenate([uv.reshape(len(uv), -1), info], axis=1).astype(np.float32)
    return x, keypoints[..., 2] < CONF_THRESHOLD


def network_inputs(track, width: int, height: int) -> dict:
    """Inputs of the WHAM network for one track.

    Args:
        track: a ``tracking.Track`` (``keypoints`` (F, 17, 3), ``bbox`` (F, 3) already smoothed).
        width, height: upright frame size.
    Returns:
        ``{"x": (F, 37) float32, "mask": (F, 17) bool, "bbox": (F, 3) float32,
        "frame_ids": (F,) int64}``.
    """
    x, mask = normalise_keypoints(track.keypoints, track.bbox, width, height)
    return {"x": x, "mask": mask, "bbox": np.asarray(track.bbox, np.float32),
            "frame_ids": np.asarray(track.frame_ids, np.int64)}


def flip_keypoints(keypoints: np.ndarray, width: int) -> np.ndarray:
    """Mirror COCO keypoints for WHAM's flip test: swap left/right, then x → W − x.

    Args:
        keypoints: (..., 17, 3).
    Returns:
        (..., 17, 3) float32.
    """
    flipped = np.array(keypoints, np.float32)[..., list(COCO_FLIP_PERMUTATION), :]
    flipped[..., 0] = width - flipped[..., 0]
    return flipped


def flip_boxes(bbox: np.ndarray, width: int) -> np.ndarray:
    """Mirror (cx, cy, s) boxes: cx → W − cx. (..., 3) → (..., 3) float32."""
    flipped = np.array(bbox, np.float32)
    flipped[..., 0] = width - flipped[..., 0]
    return flipped


def _as_keypoints(keypoints) -> np.ndarray:
    keypoints = np.asarray(keypoints, np.float32)
    if keypoints.ndim != 3 or keypoints.shape[1:] != (NUM_COCO, 3):
        raise InputError(f"keypoints must be (F, 17, 3), got {keypoints.shape}")
    return keypoints
