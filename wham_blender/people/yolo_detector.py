"""Optional person detector: a user-supplied YOLOv8 ``.pt`` run through the ``ultralytics`` package.

WHAM's demo detects people with YOLOv8x (confidence 0.5). ultralytics is not part of the default
environment (it needs torchvision, which does not co-install with the pinned CPU torch here, and
it is AGPL-3.0), so this detector is used only when the package imports and the weights file
exists locally. Ultralytics downloads missing weights by name; we never pass a bare name, only
an existing path, so nothing is fetched at run time.
"""
from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import MissingAssetError
from ..io.video import file_sha256

PERSON_CLASS = 0  # COCO class id of "person"


@dataclass(frozen=True)
class YoloSettings:
    weights: str                 # path to a local YOLOv8 .pt file, e.g. checkpoints/yolov8x.pt
    confidence: float = 0.5      # WHAM's demo threshold
    device: str = "cpu"
    image_size: int = 640


def yolo_available() -> bool:
    return importlib.util.find_spec("ultralytics") is not None


class YoloPersonDetector:
    """Person proposals for tracking: ``detect(rgb) -> (boxes (N, 4) xyxy, scores (N,))``."""

    def __init__(self, settings: YoloSettings):
        path = Path(settings.weights)
        if not path.is_file():
            raise MissingAssetError(f"YOLO weights not found: {path} (put your yolov8x.pt there; nothing is downloaded)")
        if not yolo_available():
            raise MissingAssetError(
                "the YOLO detector needs the 'ultralytics' package in the engine's Python "
                "(pip install ultralytics torchvision); the built-in MediaPipe/HOG detector works without it")
        from ultralytics import YOLO

        self.settings = settings
        self.model = YOLO(str(path.resolve()))
        self.cache_key = f"yolo:{file_sha256(path)}:{settings.confidence}:{settings.image_size}"

    def detect(self, frame_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        result = self.model.predict(frame_rgb[..., ::-1], conf=self.settings.confidence, classes=[PERSON_CLASS],
                                    device=self.settings.device, imgsz=self.settings.image_size, verbose=False)[0]
        boxes = result.boxes
        if boxes is None or len(boxes) == 0:
            return np.zeros((0, 4), np.float32), np.zeros((0,), np.float32)
        return boxes.xyxy.cpu().numpy().astype(np.float32), boxes.conf.cpu().numpy().astype(np.float32)
