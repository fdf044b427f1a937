"""Plug-in point for a stronger person detector exported to ONNX (e.g. YOLOv8), run by onnxruntime.

Nothing is bundled or downloaded: the user points ``model_path`` at a file they have. The
detector replaces OpenCV's HOG as the source of person proposals
(``track_people(..., detector=OnnxPersonDetector(path))``); BlazePose still gives the keypoints.

Model contract:
- **input**: one float32 tensor (1, 3, H, W), RGB scaled to [0, 1]. The frame is letterboxed
  (aspect kept, grey 114 padding, centred) to (H, W), taken from the model when its input shape
  is static, else from ``input_size``.
- **output** (the first one), in input-tensor pixels, one of:
  - ``"yolo"``: (1, 4 + C, A) or (1, A, 4 + C), rows cx, cy, w, h then C class scores
    (Ultralytics' export); the person class is ``person_class`` (COCO: 0);
  - ``"boxes"``: (N, K) or (1, N, K) with K ∈ {5, 6}: x1, y1, x2, y2, score[, class].
  ``output_format="auto"`` picks ``boxes`` when the last axis has 5 or 6 entries, else ``yolo``
  (the anchor axis is the longer one).
- boxes scoring below ``score_threshold`` (WHAM's YOLO threshold, 0.5) are dropped, then
  non-maximum suppression at ``nms_iou``.
"""
from __future__ import annotations

import os

import numpy as np


from ..errors import InputError, MissingAssetError
from ..io.video import file_sha256

LETTERBOX_FILL = 114


class OnnxPersonDetector:
    """Person boxes from a user-supplied ONNX detector.

    Args:
        model_path: the ``.onnx`` file.
        input_size: (H, W) used when the model's input shape is dynamic.
        score_threshold: minimum person score.
        nms_iou: IoU above which overlapping boxes are suppressed.
        person_class: class index of "person" (YOLO layouts and 6-column boxes).
        output_format: ``"auto"``, ``"yolo"`` or ``"boxes"``.
        threads: onnxruntime intra-op threads.
    Raises:
        MissingAssetError: onnxruntime or the model file is missing.
        InputError: the model has not exactly one image-like input.
    """

    def __init__(self, model_path, input_size=(640, 640), score_threshold: float = 0.5,
                 nms_iou: float = 0.45, person_class: int = 0, output_format: str = "auto",
                 threads: int = 2):
        model_path = os.path.abspath(os.fspath(model_path))
        if not os.path.isfile(model_path):
            raise MissingAssetError(
                f"ONNX detector model not found: {model_path} (export your detector to ONNX and "
                "give its path; no model is bundled or downloaded)")
        if output_format not in ("auto", "yolo", "boxes"):
            raise InputError(f"output_format must be auto, yolo or boxes, not {output_format!r}")
        try:
            import onnxruntime as ort
        except ImportError as exc:
            raise MissingAssetError("onnxruntime is not installed in this Python: run Preferences → Add-ons → "
                                    "WHAM Capture → Install Engine (a source checkout: bash scripts/setup.sh)") from exc
        options = ort.SessionOptions()
        options.intra_op_num_threads = int(threads)
        try:
            self._session = ort.InferenceSession(model_path, options,
                                                 providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own untyped errors for bad files
            raise InputError(f"onnxruntime cannot load {model_path}: {exc}") from exc
        inputs = self._session.get_inputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4:
            raise InputError(f"{model_path}: expected one (1, 3, H, W) input, found "
                                 f"{[(i.name, i.shape) for i in inputs]}")
        self._input = inputs[0].name
        h, w = inputs[0].shape[2:]
        self.input_size = (int(h), int(w)) if isinstance(h, int) and isinstance(w, int) \
            else tuple(int(v) for v in input_size)
        self.model_path = model_path
        self.score_threshold, self.nms_iou = float(score_threshold), float(nms_iou)
        self.person_class, self.output_format = int(person_class), output_format
        self.cache_key = (f"onnx:{file_sha256(model_path)}:{self.input_size}:{score_threshold}:"
                          f"{nms_iou}:{person_class}:{output_format}")

    def detect(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Person boxes in one upright RGB frame: (H, W, 3) → boxes (N, 4) xyxy px, scores (N,)."""
        tensor, scale, offset = letterbox(rgb, self.input_size)
        raw = self._session.run(None, {self._input: tensor})[0]
        boxes, scores = self._decode(np.asarray(raw, np.float32))
        if len(boxes):
            boxes = (boxes - np.tile(offset, 2)) / scale  # back to frame pixels
            height, width = rgb.shape[:2]
            boxes = np.clip(boxes, 0, [width, height, width, height])
        return self._suppress(boxes, scores)

    def _decode(self, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Candidate person boxes (M, 4) xyxy in input pixels and scores (M,)."""
        table = raw[0] if raw.ndim == 3 else raw
        if table.ndim != 2:
            raise InputError(f"detector output must be 2-D or (1, ·, ·), got {raw.shape}")
        fmt = self.output_format
        if fmt == "auto":
            fmt = "boxes" if table.shape[-1] in (5, 6) else "yolo"
        if fmt == "boxes":
            if table.shape[-1] not in (5, 6):
                raise InputError(f"'boxes' output needs 5 or 6 columns, got {table.shape}")
            keep = np.ones(len(table), bool) if table.shape[1] == 5 \
                else np.round(table[:, 5]) == self.person_class
            boxes, scores = table[keep, :4], table[keep, 4]
        else:
            if table.shape[0] > table.shape[1]:
                table = table.T  # (A, 4 + C) → (4 + C, A)
            if table.shape[0] <= 4 + self.person_class:
                raise InputError(f"YOLO output {raw.shape} has no class {self.person_class}")
            cx, cy, w, h = table[:4]
            scores = table[4 + self.person_class]
            boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
        good = scores >= self.score_threshold
        return boxes[good].astype(np.float32), scores[good].astype(np.float32)

    def _suppress(self, boxes, scores):
        import cv2

        if not len(boxes):
            return np.zeros((0, 4), np.float32), np.zeros(0, np.float32)
        xywh = np.concatenate([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]], axis=1)
        keep = np.asarray(cv2.dnn.NMSBoxes(xywh.tolist(), scores.tolist(), self.score_threshold,
                                           self.nms_iou), np.int64).reshape(-1)
        return boxes[keep].astype(np.float32), scores[keep].astype(np.float32)


def letterbox(rgb: np.ndarray, size) -> tuple[np.ndarray, float, np.ndarray]:
    """Resize keeping aspect and pad to ``size`` = (H, W).

    Returns:
        tensor (1, 3, H, W) float32 in [0, 1]; scale (input px per frame px); offset (2,) = (x, y)
        of the frame's top-left inside the input.
    """
    import cv2

    out_h, out_w = int(size[0]), int(size[1])
    height, width = rgb.shape[:2]
    scale = min(out_w / width, out_h / height)
    new_w, new_h = max(1, int(round(width * scale))), max(1, int(round(height * scale)))
    resized = cv2.resize(rgb, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    canvas = np.full((out_h, out_w, 3), LETTERBOX_FILL, np.uint8)
    x0, y0 = (out_w - new_w) // 2, (out_h - new_h) // 2
    canvas[y0:y0 + new_h, x0:x0 + new_w] = resized
    tensor = canvas.transpose(2, 0, 1)[None].astype(np.float32) / 255.0
    return tensor, float(scale), np.array([x0, y0], np.float32)
