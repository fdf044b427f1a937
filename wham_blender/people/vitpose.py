"""ViTPose-H (COCO-17, top-down heatmaps) as WHAM's demo runs it through mmpose.

State-dict keys follow the mmpose checkpoint ``vitpose-h-multi-coco.pth``: ``backbone.*`` (the
ViT-H of wham_blender/vit.py) and ``keypoint_head.*`` (two stride-2 transposed convolutions
without bias, each followed by BatchNorm and ReLU, then a 1×1 conv to 17 heatmaps of 64×48).
Pre/post-processing follows ../shared/golden/hmr2/README.md §7: box → centre/scale with the
+1 width convention, aspect 3:4 and ×1.25 padding; UDP affine crop to 192×256; flip test
averaging the flipped-back heatmaps without shift; UDP decoding with the DARK-style Newton
refinement on the log of the Gaussian-blurred heatmaps; score = heatmap maximum.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from .hmr2 import IMAGENET_MEAN, IMAGENET_STD
from ..body.skeleton import COCO_FLIP_PERMUTATION
from .vit import ViT, ViTConfig, load_strict, read_model_state, vit_config_from_state

INPUT_W, INPUT_H = 192, 256
HEATMAP_W, HEATMAP_H = 48, 64
ASPECT = INPUT_W / INPUT_H
BOX_PADDING = 1.25


class HeatmapHead(nn.Module):
    """mmpose TopdownHeatmapSimpleHead with 2 deconvolutions (256, 256) and a 1×1 final conv."""

    def __init__(self, in_channels: int = 1280, channels: int = 256, joints: int = 17):
        super().__init__()
        self.deconv_layers = nn.Sequential(
            nn.ConvTranspose2d(in_channels, channels, 4, stride=2, padding=1, output_padding=0, bias=False),
            nn.BatchNorm2d(channels), nn.ReLU(inplace=True),
            nn.ConvTranspose2d(channels, channels, 4, stride=2, padding=1, output_padding=0, bias=False),
            nn.BatchNorm2d(channels), nn.ReLU(inplace=True))
        self.final_layer = nn.Conv2d(channels, joints, kernel_size=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.final_layer(self.deconv_layers(x))


class ViTPose(nn.Module):
    """(B, 3, 256, 192) normalised RGB crops → (B, 17, 64, 48) heatmaps."""

    def __init__(self, vit: ViTConfig = ViTConfig()):
        super().__init__()
        self.backbone = ViT(vit)
        self.keypoint_head = HeatmapHead(vit.width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.keypoint_head(self.backbone(x))


VITPOSE_HINT = "put vitpose-h-multi-coco.pth there"


def load_vitpose_checkpoint(path, model: ViTPose) -> dict:
    """Load an mmpose checkpoint (``state_dict``, optional ``module.`` prefix) strictly on the
    model's keys; extra keys (e.g. other dataset heads) are ignored and reported."""
    state = read_model_state(path, "ViTPose-H", VITPOSE_HINT)
    ignored = load_strict(model, state, "ViTPose-H", Path(path).name)
    return {"keys": len(state) - len(ignored), "ignored": ignored}


def build_vitpose(path, device: str = "cpu") -> ViTPose:
    """ViTPose sized from the checkpoint (ViT-H for the official file), in eval mode."""
    state = read_model_state(path, "ViTPose-H", VITPOSE_HINT)
    model = ViTPose(vit_config_from_state(state))
    load_strict(model, state, "ViTPose-H", Path(path).name)
    return model.eval().to(device)


# --- box and crop -------------------------------------------------------------------------------

def box_to_center_scale(xyxy) -> tuple[np.ndarray, np.ndarray]:
    """Detector box (x1, y1, x2, y2) → centre (2,) and scale (2,) in units of 200 px, float32."""
    x1, y1, x2, y2 = (float(v) for v in xyxy[:4])
    w, h = x2 - x1 + 1.0, y2 - y1 + 1.0
    center = np.array([x1 + 0.5 * w, y1 + 0.5 * h], dtype=np.float32)
    if w > ASPECT * h:
        h = w / ASPECT
    elif w < ASPECT * h:
        w = h * ASPECT
    scale = (np.array([w / 200.0, h / 200.0], dtype=np.float32) * BOX_PADDING).astype(np.float32)
    return center, scale


def udp_affine(center, scale) -> np.ndarray:
    """2×3 matrix from image pixels to the 192×256 input (unbiased data processing)."""
    sx = (INPUT_W - 1.0) / (200.0 * float(scale[0]))
    sy = (INPUT_H - 1.0) / (200.0 * float(scale[1]))
    return np.array([[sx, 0.0, -float(center[0]) * sx + (INPUT_W - 1) / 2.0],
                     [0.0, sy, -float(center[1]) * sy + (INPUT_H - 1) / 2.0]])


def crop_for_pose(image_rgb: np.ndarray, center, scale) -> np.ndarray:
    """(256, 192, 3) uint8 crop → normalised (3, 256, 192) float32."""
    import cv2

    crop = cv2.warpAffine(image_rgb, udp_affine(center, scale), (INPUT_W, INPUT_H), flags=cv2.INTER_LINEAR)
    img = crop.astype(np.float32) / 255.0
    return ((img - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1).astype(np.float32)


# --- flip test and decoding ---------------------------------------------------------------------

def flip_back(heatmaps: np.ndarray) -> np.ndarray:
    """Heatmaps of a mirrored crop → heatmaps of the original: swap left/right joints, flip W."""
    return heatmaps[:, list(COCO_FLIP_PERMUTATION)][..., ::-1]


def _dark_udp(heatmaps: np.ndarray, coords: np.ndarray, kernel: int = 11) -> np.ndarray:
    """Sub-pixel refinement: one Newton step on the log of the blurred heatmap."""
    import cv2

    n, k, h, w = heatmaps.shape
    blurred = np.empty_like(heatmaps)
    for i in range(n):
        for j in range(k):
            blurred[i, j] = cv2.GaussianBlur(heatmaps[i, j], (kernel, kernel), 0)
    log = np.log(np.clip(blurred, 0.001, 50.0))
    padded = np.pad(log, ((0, 0), (0, 0), (1, 1), (1, 1)), mode="edge")
    out = coords.copy()
    for i in range(n):
        for j in range(k):
            x, y = int(coords[i, j, 0]) + 1, int(coords[i, j, 1]) + 1  # index in the padded map
            if x < 1 or y < 1:
                continue
            L = padded[i, j]
            dx = 0.5 * (L[y, x + 1] - L[y, x - 1])
            dy = 0.5 * (L[y + 1, x] - L[y - 1, x])
            dxx = L[y, x + 1] - 2 * L[y, x] + L[y, x - 1]
            dyy = L[y + 1, x] - 2 * L[y, x] + L[y - 1, x]
            dxy = 0.5 * (L[y + 1, x + 1] - L[y, x + 1] - L[y + 1, x] + 2 * L[y, x]
                         - L[y, x - 1] - L[y - 1, x] + L[y - 1, x - 1])
            hessian = np.array([[dxx, dxy], [dxy, dyy]]) + np.finfo(np.float32).eps * np.eye(2)
            out[i, j] -= np.linalg.solve(hessian, np.array([dx, dy]))
    return out


def decode_heatmaps(heatmaps: np.ndarray, centers: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """(N, 17, 64, 48) heatmaps → (N, 17, 3) keypoints (x, y in image pixels, score)."""
    heatmaps = np.asarray(heatmaps, dtype=np.float32)
    n, k, h, w = heatmaps.shape
    flat = heatmaps.reshape(n, k, -1)
    idx = flat.argmax(-1)
    maxval = np.take_along_axis(flat, idx[..., None], -1)[..., 0]
    coords = np.stack([idx % w, idx // w], -1).astype(np.float64)
    coords[maxval <= 0] = -1
    coords = _dark_udp(heatmaps, coords)
    centers = np.asarray(centers, dtype=np.float64)[:, None]
    scales = np.asarray(scales, dtype=np.float64)[:, None]
    x = coords[..., 0] * (200 * scales[..., 0]) / (w - 1) + centers[..., 0] - 100 * scales[..., 0]
    y = coords[..., 1] * (200 * scales[..., 1]) / (h - 1) + centers[..., 1] - 100 * scales[..., 1]
    return np.stack([x, y, maxval], -1).astype(np.float32)


@torch.inference_mode()
def estimate_keypoints(model: ViTPose, image_rgb: np.ndarray, boxes_xyxy, flip_test: bool = True,
                       device: str = "cpu") -> np.ndarray:
    """COCO-17 keypoints (N, 17, 3) for every detector box in one RGB frame."""
    if len(boxes_xyxy) == 0:
        return np.zeros((0, 17, 3), np.float32)
    cs = [box_to_center_scale(b) for b in boxes_xyxy]
    centers = np.stack([c for c, _ in cs])
    scales = np.stack([s for _, s in cs])
    crops = torch.as_tensor(np.stack([crop_for_pose(image_rgb, c, s) for c, s in cs]), device=device)
    heat = model(crops).float().cpu().numpy()
    if flip_test:
        heat = 0.5 * (heat + flip_back(model(torch.flip(crops, (3,))).float().cpu().numpy()))
    return decode_heatmaps(heat, centers, scales)
