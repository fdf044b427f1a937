"""Gravity from the footage's vertical lines (issue 27: the floor's tilt under a travelling camera).

A walker crossing a dolly's view spreads the planted feet along one line, so the feet cannot fix
the camera's pitch, and the camera's horizon fixes only its roll when it does not pan. Buildings,
doors, poles and box edges do: they are vertical, so every image segment of one lies in a plane
through the camera centre that contains the down direction. Each segment gives that plane's normal
``n`` (the cross product of its two end rays); the down direction ``d`` is the one with ``n·d = 0``
for all of them.

The segments (OpenCV's line segment detector, off the masked people) are kept from every
``every``-th frame of the camera's own decode, in clip pixels, with the camera (``CameraMotion.
line_segments``, saved with it). The world stage turns their normals into the capture's world with
the rotations it uses (``n_world = Rᵀ n``: plane normals turn with the camera and do not move with
its travel), pools all frames and finds the one direction most segments contain: RANSAC over
pairs (``d = n_i × n_j``), restricted to within ``max_tilt_deg`` of the first frame's image down,
scored by segment length, then refined as the least eigenvector of the inliers' ``Σ L n nᵀ``. Lines
of the floor and of horizontal edges meet on the horizon, 60-90° from that cone, and do not count.

On the bench renders (true rotations) the pooled direction lies 0.1-0.2° from gravity on the
travelling clips and the sample, 1.0° on pan15 and 1.5° on the level still clip, where a single
frame's estimate scatters over tens of degrees (3-6 inlier segments per 480×270 frame).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VerticalSettings:
    every: int = 5                 # frames between the frames whose segments are kept ...
    max_frames: int = 60           # ... at most this many frames over the clip (longer clips: sparser)
    per_frame: int = 150           # the longest this many segments of each frame
    min_length: float = 0.03       # segments shorter than this share of the frame width are dropped
    max_tilt_deg: float = 35.0     # gravity within this of the first frame's image down
    inlier_deg: float = 0.75       # a segment's plane within this of the direction counts for it
    min_lines: float = 15.0        # fewer distinct supporting lines: no direction
    repeat_deg: float = 0.3        # segments whose planes lie this close are one line seen again
    min_spread: float = 0.01       # the inliers' normals must spread (second / largest eigenvalue of
                                   # Σ L n nᵀ): segments all along one image line do not fix a direction
    iterations: int = 2000
    seed: int = 0


def line_detector():
    """OpenCV's line segment detector, or None where this OpenCV build has none."""
    import cv2

    try:
        return cv2.createLineSegmentDetector()
    except (AttributeError, cv2.error):
        return None


def frame_segments(detector, gray: np.ndarray, ignore: np.ndarray | None, min_length_px: float,
                   keep: int = 150) -> np.ndarray:
    """(N, 4) float32 segments ``x0 y0 x1 y1`` of ``gray`` (pixels) longer than ``min_length_px``
    (the ``keep`` longest) that do not touch ``ignore`` (True = a masked pixel: people). The mask is tested along each
    segment, not painted into the image, whose painted edges would be lines themselves."""
    found = detector.detect(gray)[0]
    if found is None:
        return np.zeros((0, 4), np.float32)
    seg = found[:, 0, :].astype(np.float32)
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    seg = seg[length >= min_length_px]
    if ignore is not None and ignore.any() and len(seg):
        h, w = ignore.shape
        t = np.linspace(0.0, 1.0, 7)[None, :]
        xs = np.clip(np.rint(seg[:, :1] + t * (seg[:, 2:3] - seg[:, :1])), 0, w - 1).astype(int)
        ys = np.clip(np.rint(seg[:, 1:2] + t * (seg[:, 3:4] - seg[:, 1:2])), 0, h - 1).astype(int)
        seg = seg[~ignore[ys, xs].any(axis=1)]
    order = np.argsort(-np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]), kind="stable")
    return seg[order[:keep]]


def sampled(row: int, n_frames: int, settings: VerticalSettings = VerticalSettings()) -> bool:
    """Whether motion row ``row`` of an ``n_frames`` clip keeps its segments."""
    step = max(int(settings.every), -(-int(n_frames) // max(int(settings.max_frames), 1)))
    return row % step == 0


def plane_normals(segments: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (N, 3) of the planes through the camera centre and each segment (camera axes),
    and the segments' lengths in pixels."""
    seg = np.asarray(segments, np.float64).reshape(-1, 4)
    K_inv = np.linalg.inv(np.asarray(K, np.float64))
    a = np.column_stack([seg[:, :2], np.ones(len(seg))]) @ K_inv.T
    b = np.column_stack([seg[:, 2:], np.ones(len(seg))]) @ K_inv.T
    n = np.cross(a, b)
    return n / np.linalg.norm(n, axis=1, keepdims=True), np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])


def down_from_lines(line_segments: np.ndarray | None, cam_R: np.ndarray, K: np.ndarray,
                    settings: VerticalSettings = VerticalSettings()) -> tuple[np.ndarray | None, dict]:
    """Gravity's direction (unit, pointing down) in the world of ``cam_R`` (T, 3, 3) world-to-camera
    (OpenCV camera axes), from ``line_segments`` (N, 5: motion row, x0 y0 x1 y1 in clip pixels), or
    None with the reason in the info."""
    if line_segments is None or len(line_segments) == 0:
        return None, {"used": False, "reason": "no line segments"}
    seg = np.asarray(line_segments, np.float64)
    R = np.asarray(cam_R, np.float64)
    rows = seg[:, 0].astype(int)
    ok = (rows >= 0) & (rows < len(R))
    seg, rows = seg[ok], rows[ok]
    if len(seg) < settings.min_lines:
        return None, {"used": False, "reason": f"{len(seg)} segments", "segments": int(len(seg))}
    n_cam, length = plane_normals(seg[:, 1:], K)
    n = np.einsum("ni,nij->nj", n_cam, R[rows])          # n_world = Rᵀ n_cam, row form
    # a turning camera sees one physical line in many frames with one and the same plane: such
    # repeats count once, else one long floor seam outweighs every vertical in the view
    from scipy.spatial import cKDTree

    tree = cKDTree(n)
    radius = 2.0 * np.sin(np.radians(settings.repeat_deg) / 2.0)
    repeats = (tree.query_ball_point(n, radius, return_length=True)
               + tree.query_ball_point(-n, radius, return_length=True))
    share = 1.0 / np.maximum(repeats, 1)
    length = length * share
    prior = R[0].T @ np.array([0.0, 1.0, 0.0])            # the first frame's image down
    cos_max = np.cos(np.radians(settings.max_tilt_deg))
    s_in = np.sin(np.radians(settings.inlier_deg))
    rng = np.random.default_rng(settings.seed)
    p = length / length.sum()
    pairs = rng.choice(len(n), size=(settings.iterations, 2), p=p)
    d = np.cross(n[pairs[:, 0]], n[pairs[:, 1]])
    norm = np.linalg.norm(d, axis=1)
    keep = norm > 1e-3
    d = d[keep] / norm[keep, None]
    d *= np.sign(d @ prior)[:, None]
    d = d[d @ prior >= cos_max]
    if not len(d):
        return None, {"used": False, "reason": "no pair of segments meets near the image down",
                      "segments": int(len(seg))}
    scores = np.concatenate([(np.abs(d[k:k + 256] @ n.T) < s_in) @ length for k in range(0, len(d), 256)])
    best = d[int(np.argmax(scores))]
    for _ in range(5):
        inl = np.abs(n @ best) < s_in
        M = (n[inl] * length[inl, None]).T @ n[inl]
        w, v = np.linalg.eigh(M)
        best = v[:, 0] * np.sign(v[:, 0] @ prior)
    inl = np.abs(n @ best) < s_in
    spread = float(w[1] / max(w[2], 1e-12))
    distinct = float(share[inl].sum())
    info = {"segments": int(len(seg)), "inliers": int(inl.sum()), "distinct_lines": round(distinct, 1),
            "frames": int(len(np.unique(rows[inl]))),
            "spread": round(spread, 4),
            "tilt_from_first_frame_deg": round(float(np.degrees(np.arccos(np.clip(best @ prior, -1, 1)))), 3)}
    if distinct < settings.min_lines or spread < settings.min_spread:
        return None, {**info, "used": False, "reason": "too few vertical segments, or all along one line"}
    return best, {**info, "used": True}


# --------------------------------------------------------------------------------------------
# The focal length from vanishing points


@dataclass(frozen=True)
class FocalLinesSettings:
    vertical_deg: float = 20.0     # segments within this of the image's vertical may meet at the vertical VP
    horizontal_deg: float = 30.0   # segments further than this from it may meet at a horizontal VP
    inlier_deg: float = 1.0        # a segment points at a VP within this
    min_inliers: int = 4           # segments per vanishing point
    horizontals: int = 2           # horizontal VPs sought per frame
    iterations: int = 300
    sigma_deg: float = 1.0         # Cauchy scale of the right angles' residuals
    min_pairs: int = 8             # vertical-horizontal pairs needed over the clip
    max_range: float = 1.35        # the focal lengths within 2 of the best cost span at most this ratio
    seed: int = 0


def _vanishing_point(seg: np.ndarray, candidates: np.ndarray, rng, s: FocalLinesSettings):
    """(homogeneous point (3,), inlier mask) where most of the ``candidates`` segments meet, or None."""
    idx = np.flatnonzero(candidates)
    if len(idx) < max(s.min_inliers, 2):
        return None, None
    lines = plane_normals(seg, np.eye(3))[0]                   # the image lines, homogeneous
    lines /= np.linalg.norm(lines[:, :2], axis=1, keepdims=True)
    mid = 0.5 * (seg[:, :2] + seg[:, 2:])
    direction = seg[:, 2:] - seg[:, :2]
    length = np.linalg.norm(direction, axis=1)
    direction /= length[:, None]
    cos_in = np.cos(np.radians(s.inlier_deg))
    pairs = rng.choice(idx, size=(s.iterations, 2))
    V = np.cross(lines[pairs[:, 0]], lines[pairs[:, 1]])                      # (I, 3) hypotheses
    to = V[:, None, :2] - mid[None] * V[:, None, 2:3]                         # (I, N, 2) midpoint → point
    norm = np.linalg.norm(to, axis=2)
    with np.errstate(invalid="ignore"):
        inl = candidates[None] & (np.abs(np.einsum("ind,nd->in", to, direction)) >= cos_in * np.maximum(norm, 1e-12))
    valid = (pairs[:, 0] != pairs[:, 1]) & np.all(np.isfinite(norm), axis=1) & (norm.max(axis=1) >= 1e-12)
    scores = np.where(valid, inl.astype(np.float64) @ length, 0.0)
    k = int(np.argmax(scores))
    best, best_inl = (V[k], inl[k]) if scores[k] > 0 else (None, None)
    if best is None or best_inl.sum() < s.min_inliers:
        return None, None
    v = np.linalg.svd(lines[best_inl] * length[best_inl, None])[2][-1]   # least squares through the inliers
    return v, best_inl


def can_be_perpendicular(v: np.ndarray, h: np.ndarray, principal: np.ndarray) -> bool:
    """Whether some focal length puts the homogeneous vanishing points ``v`` and ``h`` at right
    angles: f² = −(v − c)·(h − c) > 0, i.e. they lie on opposite sides of the principal point c.
    Texture lines meeting on the vertical VP's side (floor tiles on the held-out render `moving_e`)
    are no horizontal VP under any focal length, and paired with it they pull the estimate short
    (286 px for 400 there)."""
    c = np.asarray(principal, np.float64)
    return bool(np.dot(v[:2] - c * v[2], h[:2] - c * h[2]) * v[2] * h[2] < 0)


def manhattan_focal(line_segments: np.ndarray | None, principal: np.ndarray,
                    settings: FocalLinesSettings = FocalLinesSettings()) -> tuple[float | None, dict]:
    """The focal length (pixels) under which each frame's vertical vanishing point is at right
    angles to its horizontal ones, from ``line_segments`` (N, 5: row, x0 y0 x1 y1, clip pixels)
    around the principal point ``principal`` (2,); None when the lines do not fix it.

    Any horizontal family of lines is perpendicular to gravity, so no more than "there are
    vertical and horizontal edges" is assumed. The right angles are compared as angles between the
    back-projected directions (not through f² = −(v − c)·(h − c), which a far vanishing point makes
    ill-conditioned), summed over every frame with a Cauchy loss, and minimised over a log grid."""
    s = settings
    if line_segments is None or len(line_segments) == 0:
        return None, {"used": False, "reason": "no line segments"}
    seg_all = np.asarray(line_segments, np.float64)
    c = np.asarray(principal, np.float64)
    diag = float(np.hypot(*(2.0 * c)))
    rng = np.random.default_rng(s.seed)
    found = []
    for row in np.unique(seg_all[:, 0]):
        seg = seg_all[seg_all[:, 0] == row, 1:]
        d = seg[:, 2:] - seg[:, :2]
        from_vertical = np.degrees(np.arctan2(np.abs(d[:, 0]), np.abs(d[:, 1])))
        v, v_in = _vanishing_point(seg, from_vertical < s.vertical_deg, rng, s)
        if v is None:
            continue
        rest = ~v_in & (from_vertical > s.horizontal_deg)
        for _ in range(s.horizontals):
            h, h_in = _vanishing_point(seg, rest, rng, s)
            if h is None:
                break
            rest &= ~h_in
            if can_be_perpendicular(v, h, c):
                found.append((v, h))
    info = {"pairs": len(found)}
    if len(found) < s.min_pairs:
        return None, {**info, "used": False, "reason": f"{len(found)} vertical-horizontal vanishing-point pairs"}
    V = np.array([p[0] for p in found])
    Hh = np.array([p[1] for p in found])

    def directions(P, f):
        return np.column_stack([P[:, 0] - c[0] * P[:, 2], P[:, 1] - c[1] * P[:, 2], f * P[:, 2]])

    grid = np.exp(np.linspace(np.log(0.3 * diag), np.log(3.0 * diag), 240))
    costs = []
    for f in grid:
        a, b = directions(V, f), directions(Hh, f)
        cos = np.abs(np.sum(a * b, axis=1)) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        err = np.degrees(np.arcsin(np.clip(cos, 0.0, 1.0)))
        costs.append(float(np.sum(np.log1p((err / s.sigma_deg) ** 2))))
    costs = np.asarray(costs)
    k = int(np.argmin(costs))
    near = grid[costs <= costs[k] + 2.0]
    spread = float(near.max() / near.min())
    info.update(focal_px=round(float(grid[k]), 1), range_px=[round(float(near.min()), 1), round(float(near.max()), 1)])
    if k in (0, len(grid) - 1) or spread > s.max_range:
        return None, {**info, "used": False, "reason": "the right angles do not fix the focal length"}
    return float(grid[k]), {**info, "used": True}
