"""Where people are, so the camera stages track only the background: track boxes and MediaPipe's
selfie segmentation."""
from __future__ import annotations

import numpy as np

from ..errors import InputError, MissingAssetError



def person_boxes_by_frame(tracks) -> dict[int, list[tuple[float, float, float, float]]]:
    """``{frame: [(x0, y0, x1, y1), ...]}`` from ``tracking.Tracks``: the boxes the camera masked
    while tracking ran (``Tracks.masked``), else each track's box (bbox cx, cy, s; side 200·s).

    A dict in that form is passed through; None gives no boxes.
    """
    if tracks is None:
        return {}
    if isinstance(tracks, dict) and all(isinstance(k, (int, np.integer)) for k in tracks):
        if not tracks or isinstance(next(iter(tracks.values())), (list, tuple, np.ndarray)):
            return {int(k): [tuple(map(float, b)) for b in v] for k, v in tracks.items()}
    masked = getattr(tracks, "masked", None)
    if masked is not None and len(masked):   # the boxes tracking masked while it ran: the live camera's
        out: dict[int, list] = {}
        for f, x0, y0, x1, y1 in np.asarray(masked, np.float64):
            out.setdefault(int(f), []).append((x0, y0, x1, y1))
        return out
    per_track = getattr(tracks, "tracks", None)
    if per_track is None:
        raise InputError("tracks must be a tracking.Tracks or a {frame: [(x0, y0, x1, y1), ...]} dict")
    out: dict[int, list] = {}
    for track in per_track.values():
        ids = np.asarray(track.frame_ids).astype(int)
        bbox = np.asarray(track.bbox, np.float64).reshape(len(ids), -1)
        for f, (cx, cy, s) in zip(ids, bbox[:, :3]):
            half = 100.0 * s
            out.setdefault(int(f), []).append((cx - half, cy - half, cx + half, cy + half))
    return out


def ignore_mask(shape, boxes, scale: float, margin: float) -> np.ndarray:
    """Bool (H, W), True inside the (enlarged, scaled) person boxes."""
    mask = np.zeros(shape, bool)
    h, w = shape
    for x0, y0, x1, y1 in boxes:
        mx, my = margin * (x1 - x0), margin * (y1 - y0)
        c0 = int(max(0, np.floor((x0 - mx) * scale)))
        c1 = int(min(w, np.ceil((x1 + mx) * scale)))
        r0 = int(max(0, np.floor((y0 - my) * scale)))
        r1 = int(min(h, np.ceil((y1 + my) * scale)))
        if c1 > c0 and r1 > r0:
            mask[r0:r1, c0:c1] = True
    return mask


def resize_mask(mask: np.ndarray, shape, cv2) -> np.ndarray:
    mask = np.asarray(mask, bool)
    if mask.shape != tuple(shape):
        mask = cv2.resize(mask.astype(np.uint8), (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST) > 0
    return mask


class PersonSegmenter:
    """MediaPipe selfie segmentation (its model ships inside the wheel): True where a person is."""

    def __init__(self, threshold: float = 0.3):
        try:
            import mediapipe as mp
        except ImportError as exc:
            raise MissingAssetError("segment_people needs the 'mediapipe' package") from exc
        self.threshold = threshold
        self.model = mp.solutions.selfie_segmentation.SelfieSegmentation(model_selection=1)

    def mask(self, rgb: np.ndarray) -> np.ndarray:
        import cv2

        result = self.model.process(np.ascontiguousarray(rgb))
        if result.segmentation_mask is None:
            return np.zeros(rgb.shape[:2], bool)
        person = result.segmentation_mask > self.threshold
        return cv2.dilate(person.astype(np.uint8), np.ones((15, 15), np.uint8)) > 0

    def close(self) -> None:
        self.model.close()
