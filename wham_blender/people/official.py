"""The official WHAM front end for users who own the weights: YOLO boxes (optional), ViTPose-H
keypoints, HMR2.0 image features and first-frame initialisation.

It plugs into the open pipeline's stages rather than duplicating them:
1. tracking runs as usual (``tracking.track_people``), with the user's YOLO as the box proposer
   when configured;
2. every track frame's box is re-measured with ViTPose-H (flip test on, as the demo), and the
   WHAM bbox rule is applied again to the new keypoints;
3. HMR2.0 encodes every track frame's crop (and its mirror, for the flip test) into the 1024-d
   feature and gives the first frame's SMPL pose and shape for the network's initialisation.
Frames are streamed once per pass and crops are batched, so memory stays bounded on long clips;
features are cached per clip content, track boxes and model file.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import progress as progress_mod
from ..errors import MissingAssetError
from ..io.cache import read_cache
from .keypoints import is_valid_detection
from .tracking import Track, Tracks
from ..io.atomic import write_npz
from ..io.cache import cache_file
from ..io.video import file_sha256
from ..io.video import iter_frames

BBOX_PIXELS_PER_SCALE = 200.0


@dataclass(frozen=True)
class OfficialModels:
    """Paths of the user's model files ("" = not configured)."""

    hmr2: str = ""        # hmr2a.ckpt
    vitpose: str = ""     # vitpose-h-multi-coco.pth
    yolo: str = ""        # yolov8x.pt (optional; needs the ultralytics package)
    device: str = "cpu"
    batch_size: int = 16

    @property
    def configured(self) -> bool:
        return bool(self.hmr2 and self.vitpose)

    def check(self) -> "OfficialModels":
        for path, what in ((self.hmr2, "HMR2.0 checkpoint hmr2a.ckpt"), (self.vitpose, "ViTPose-H checkpoint vitpose-h-multi-coco.pth"),
                           (self.yolo, "YOLO weights")):
            if path and not Path(path).is_file():
                raise MissingAssetError(f"{what} not found: {path}")
        return self


@dataclass
class TrackFeatures:
    """HMR2.0 outputs for one track's frames."""

    features: np.ndarray          # (F, 1024)
    flipped_features: np.ndarray  # (F, 1024) of the mirrored crops
    init_global_orient: np.ndarray  # (3, 3) camera-frame root of the first frame
    init_body_pose: np.ndarray      # (23, 3, 3)
    init_betas: np.ndarray          # (10,)

    @property
    def init_pose(self) -> np.ndarray:
        """(24, 3, 3) SMPL pose of the first frame."""
        return np.concatenate([self.init_global_orient[None], self.init_body_pose], 0)


def yolo_proposer(models: OfficialModels):
    """The user's YOLO as a tracking proposal detector, or None to keep the built-in one."""
    if not models.yolo:
        return None
    from .yolo_detector import YoloPersonDetector, YoloSettings

    return YoloPersonDetector(YoloSettings(weights=models.yolo, device=models.device))


def _xyxy_from_bbox(bbox: np.ndarray) -> np.ndarray:
    half = bbox[..., 2:3] * BBOX_PIXELS_PER_SCALE / 2.0
    return np.concatenate([bbox[..., :2] - half, bbox[..., :2] + half], -1)


def _frame_index(tracks: Tracks) -> dict[int, list[tuple[int, int]]]:
    """video frame → [(track id, row)] for every tracked frame."""
    index: dict[int, list[tuple[int, int]]] = {}
    for tid, track in tracks.tracks.items():
        for row, frame in enumerate(track.frame_ids):
            index.setdefault(int(frame), []).append((tid, row))
    return index


def refine_keypoints_with_vitpose(video_path, tracks: Tracks, models: OfficialModels, progress=None) -> Tracks:
    """Re-measure every track frame with ViTPose-H and re-apply WHAM's bbox rule."""
    import torch

    from .vitpose import build_vitpose, estimate_keypoints

    sink = progress_mod.ensure(progress)
    model = build_vitpose(models.vitpose, models.device)
    index = _frame_index(tracks)
    new_kp = {tid: np.array(t.keypoints, np.float32) for tid, t in tracks.tracks.items()}
    frames = sorted(index)
    with torch.inference_mode():
        for n, (frame, rgb) in enumerate(_frames_at(video_path, frames)):
            rows = index[frame]
            boxes = [_xyxy_from_bbox(tracks.tracks[tid].bbox[row]) for tid, row in rows]
            keypoints = estimate_keypoints(model, rgb, boxes, flip_test=True, device=models.device)
            for (tid, row), kp in zip(rows, keypoints):
                new_kp[tid][row] = kp
            sink.update("ViTPose keypoints", n + 1, len(frames))
    del model
    # WHAM's rules again on the new keypoints: frames need ≥ 6 confident joints, tracks 30 frames.
    min_frames = int(tracks.settings.get("min_track_frames", 30))
    refined = {}
    for tid, t in tracks.tracks.items():
        keep = is_valid_detection(new_kp[tid])
        if keep.sum() >= min_frames:
            remeasured = Track(tid, t.frame_ids, new_kp[tid], t.bbox, t.landmarks_world, t.landmarks_2d)
            refined[tid] = remeasured.subset(keep, tracks.fps)
    return Tracks(tracks.video, refined, dict(tracks.settings, keypoints="vitpose-h"))


def _frames_at(video_path, frames: list[int]):
    """Decode only the wanted frames, in order, streaming."""
    if not frames:
        return
    wanted = set(frames)
    for index, rgb in iter_frames(video_path, start=frames[0], stop=frames[-1] + 1):
        if index in wanted:
            yield index, rgb


def _features_cache_file(cache_dir, video_path, tracks: Tracks, models: OfficialModels) -> str | None:
    boxes = hashlib.sha256()
    for tid in sorted(tracks.tracks):
        t = tracks.tracks[tid]
        boxes.update(np.asarray(t.frame_ids, np.int64).tobytes() + np.asarray(t.bbox, np.float32).tobytes())
    return cache_file(cache_dir, "hmr2_features", clip=file_sha256(video_path) if cache_dir else "",
                      model=[os.path.getsize(models.hmr2), Path(models.hmr2).name], tracks=boxes.hexdigest())


def extract_features(video_path, tracks: Tracks, models: OfficialModels, progress=None,
                     cache_dir=None) -> dict[int, TrackFeatures]:
    """HMR2.0 features (and mirrored features) of every track frame, plus first-frame SMPL."""
    cache = _features_cache_file(cache_dir, video_path, tracks, models)
    cached = read_cache(cache or None, lambda path: _load_features(path, tracks))
    if cached is not None:
        return cached
    import torch

    from .hmr2 import build_hmr2, crop_person, normalize_crop

    sink = progress_mod.ensure(progress)
    model = build_hmr2(models.hmr2, models.device)
    index = _frame_index(tracks)
    out = {tid: {"f": np.zeros((len(t), 1024), np.float32), "ff": np.zeros((len(t), 1024), np.float32)}
           for tid, t in tracks.tracks.items()}
    pending: list[tuple[int, int, np.ndarray]] = []

    def flush():
        if not pending:
            return
        x = torch.as_tensor(np.stack([c for _, _, c in pending]), device=models.device)
        res, res_flip = model(x), model(torch.flip(x, (3,)))
        for i, (tid, row, _) in enumerate(pending):
            out[tid]["f"][row] = res["token"][i].float().cpu().numpy()
            out[tid]["ff"][row] = res_flip["token"][i].float().cpu().numpy()
            if row == 0:
                out[tid]["init"] = {k: res[k][i].float().cpu().numpy() for k in ("global_orient", "body_pose", "betas")}
        pending.clear()

    frames = sorted(index)
    with torch.inference_mode():
        for n, (frame, rgb) in enumerate(_frames_at(video_path, frames)):
            for tid, row in index[frame]:
                cx, cy, s = tracks.tracks[tid].bbox[row]
                pending.append((tid, row, normalize_crop(crop_person(rgb, (cx, cy), s))))
            if len(pending) >= models.batch_size:
                flush()
            sink.update("HMR2 features", n + 1, len(frames))
        flush()
    del model
    result = {tid: TrackFeatures(v["f"], v["ff"], v["init"]["global_orient"][0], v["init"]["body_pose"], v["init"]["betas"])
              for tid, v in out.items()}
    if cache:
        _save_features(cache, result)
    return result


def _save_features(path: str, features: dict[int, TrackFeatures]) -> None:
    arrays = {}
    for tid, f in features.items():
        for name in ("features", "flipped_features", "init_global_orient", "init_body_pose", "init_betas"):
            arrays[f"{tid}.{name}"] = getattr(f, name)
    write_npz(path, arrays)


def _load_features(path: str, tracks: Tracks) -> dict[int, TrackFeatures]:
    with np.load(path, allow_pickle=False) as data:
        return {tid: TrackFeatures(*(data[f"{tid}.{name}"] for name in (
            "features", "flipped_features", "init_global_orient", "init_body_pose", "init_betas")))
            for tid in tracks.tracks}
