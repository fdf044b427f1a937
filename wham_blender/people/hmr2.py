"""HMR2.0 (4D-Humans) as WHAM's demo uses it: per-frame 1024-d image features and the
first-frame SMPL initialisation.

Attribute names are the state-dict keys of ``hmr2a.ckpt`` (a Lightning checkpoint whose
``state_dict`` holds ``backbone.*`` and ``smpl_head.*``; other entries are dropped, the 503
model keys are loaded strictly). Conventions (../shared/golden/hmr2/README.md):
- input: a 256×256 crop (square box of side 200·s, black outside the image), RGB, ImageNet
  normalised; the model keeps columns 32…223, so the ViT sees 256×192;
- the SMPL head is a 6-layer transformer decoder over one zero token with the backbone tokens as
  context; its output token (B, 1024) is WHAM's image feature;
- HMR2's 6D convention is the first two **columns** of the rotation matrix (WHAM's is rows).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .vit import ViT, ViTConfig, load_strict, read_model_state, vit_config_from_state

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
CROP_SIZE = 256


class _PreNorm(nn.Module):
    def __init__(self, dim: int, fn: nn.Module):
        super().__init__()
        self.norm = nn.LayerNorm(dim)  # eps 1e-5, torch's default, as in HMR2's decoder
        self.fn = fn


class _SelfAttention(nn.Module):
    def __init__(self, dim: int, heads: int = 8, head_dim: int = 64):
        super().__init__()
        self.heads = heads
        self.to_qkv = nn.Linear(dim, heads * head_dim * 3, bias=False)
        self.to_out = nn.Sequential(nn.Linear(heads * head_dim, dim), nn.Dropout(0.0))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        q, k, v = (t.unflatten(-1, (self.heads, -1)).transpose(1, 2) for t in self.to_qkv(x).chunk(3, dim=-1))
        out = F.scaled_dot_product_attention(q, k, v)
        return self.to_out(out.transpose(1, 2).flatten(2))


class _CrossAttention(nn.Module):
    def __init__(self, dim: int, context_dim: int, heads: int = 8, head_dim: int = 64):
        super().__init__()
        self.heads = heads
        self.to_kv = nn.Linear(context_dim, heads * head_dim * 2, bias=False)
        self.to_q = nn.Linear(dim, heads * head_dim, bias=False)
        self.to_out = nn.Sequential(nn.Linear(heads * head_dim, dim), nn.Dropout(0.0))

    def forward(self, x: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        k, v = (t.unflatten(-1, (self.heads, -1)).transpose(1, 2) for t in self.to_kv(context).chunk(2, dim=-1))
        q = self.to_q(x).unflatten(-1, (self.heads, -1)).transpose(1, 2)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.to_out(out.transpose(1, 2).flatten(2))


class _FeedForward(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Dropout(0.0), nn.Linear(hidden, dim), nn.Dropout(0.0))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class _DecoderLayers(nn.Module):
    def __init__(self, dim: int, context_dim: int, depth: int):
        super().__init__()
        self.layers = nn.ModuleList(nn.ModuleList([
            _PreNorm(dim, _SelfAttention(dim)),
            _PreNorm(dim, _CrossAttention(dim, context_dim)),
            _PreNorm(dim, _FeedForward(dim, dim)),
        ]) for _ in range(depth))

    def forward(self, x: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        for self_attn, cross_attn, ff in self.layers:
            x = x + self_attn.fn(self_attn.norm(x))
            x = x + cross_attn.fn(cross_attn.norm(x), context)  # the context is not normalised
            x = x + ff.fn(ff.norm(x))
        return x


class _TokenDecoder(nn.Module):
    def __init__(self, dim: int = 1024, context_dim: int = 1280, depth: int = 6):
        super().__init__()
        self.to_token_embedding = nn.Linear(1, dim)
        self.pos_embedding = nn.Parameter(torch.zeros(1, 1, dim))
        self.transformer = _DecoderLayers(dim, context_dim, depth)

    def forward(self, context: torch.Tensor) -> torch.Tensor:
        token = torch.zeros(context.shape[0], 1, 1, dtype=context.dtype, device=context.device)
        x = self.to_token_embedding(token) + self.pos_embedding
        return self.transformer(x, context)


class SMPLHead(nn.Module):
    """Transformer-decoder SMPL head: backbone map → feature token and SMPL parameters."""

    def __init__(self, context_dim: int = 1280, dim: int = 1024, depth: int = 6):
        super().__init__()
        self.register_buffer("init_body_pose", torch.zeros(1, 144))
        self.register_buffer("init_betas", torch.zeros(1, 10))
        self.register_buffer("init_cam", torch.zeros(1, 3))
        self.transformer = _TokenDecoder(dim, context_dim, depth)
        self.decpose = nn.Linear(dim, 144)
        self.decshape = nn.Linear(dim, 10)
        self.deccam = nn.Linear(dim, 3)

    def token(self, feat: torch.Tensor) -> torch.Tensor:
        """(B, C, h, w) backbone map → (B, 1024) output token (WHAM's image feature)."""
        return self.transformer(feat.flatten(2).transpose(1, 2)).squeeze(1)

    def params(self, token: torch.Tensor) -> dict:
        pose6d = self.decpose(token) + self.init_body_pose
        rot = rot6d_columns_to_matrix(pose6d.reshape(-1, 24, 6))
        return {"pose6d": pose6d, "global_orient": rot[:, :1], "body_pose": rot[:, 1:],
                "betas": self.decshape(token) + self.init_betas, "pred_cam": self.deccam(token) + self.init_cam}


def rot6d_columns_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """HMR2's 6D (first two columns) → rotation matrices, (..., 6) → (..., 3, 3)."""
    a1, a2 = d6[..., 0:3], d6[..., 3:6]
    b1 = F.normalize(a1, dim=-1)
    b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    return torch.stack((b1, b2, torch.cross(b1, b2, dim=-1)), dim=-1)


class HMR2(nn.Module):
    """HMR2.0: ViT-H backbone + SMPL transformer head (keys ``backbone.*``, ``smpl_head.*``)."""

    def __init__(self, vit: ViTConfig = ViTConfig()):
        super().__init__()
        self.backbone = ViT(vit)
        self.smpl_head = SMPLHead(context_dim=vit.width)

    def backbone_features(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, 256, 256) normalised crops → (B, 1280, 16, 12); keeps columns 32…223."""
        return self.backbone(x[:, :, :, 32:-32])

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Per-frame WHAM image feature, (B, 1024)."""
        return self.smpl_head.token(self.backbone_features(x))

    def forward(self, x: torch.Tensor) -> dict:
        """Feature token and SMPL parameters (global_orient (B,1,3,3), body_pose (B,23,3,3), betas, pred_cam)."""
        feat = self.backbone_features(x)
        token = self.smpl_head.token(feat)
        return {"backbone_feat": feat, "token": token, **self.smpl_head.params(token)}


# --- preprocessing ------------------------------------------------------------------------------

def _crop_transform(center, scale: float, res: int) -> np.ndarray:
    """Similarity from image pixels to the res×res crop of a square box of side 200·scale."""
    h = 200.0 * scale
    return np.array([[res / h, 0.0, res * (-center[0] / h + 0.5)],
                     [0.0, res / h, res * (-center[1] / h + 0.5)],
                     [0.0, 0.0, 1.0]])


def _crop_corner(point, inverse: np.ndarray) -> np.ndarray:
    """Image pixel of a 1-based crop pixel, rounded half to even like Python's round()."""
    p = inverse @ np.array([point[0] - 1.0, point[1] - 1.0, 1.0])
    return np.array([round(p[0]), round(p[1])], dtype=np.int64) + 1


def crop_person(image_rgb: np.ndarray, center, scale: float, res: int = CROP_SIZE) -> np.ndarray:
    """Square crop (res, res, 3) float32 of the box (center, side 200·scale); black outside the image."""
    import cv2

    inverse = np.linalg.inv(_crop_transform(center, scale, res))
    ul = _crop_corner((1, 1), inverse) - 1
    br = _crop_corner((res + 1, res + 1), inverse) - 1
    h_img, w_img = image_rgb.shape[:2]
    canvas = np.zeros((br[1] - ul[1], br[0] - ul[0], 3), dtype=np.float32)
    x0, x1 = max(0, ul[0]), min(w_img, br[0])
    y0, y1 = max(0, ul[1]), min(h_img, br[1])
    if x1 > x0 and y1 > y0:
        canvas[y0 - ul[1]:y1 - ul[1], x0 - ul[0]:x1 - ul[0]] = image_rgb[y0:y1, x0:x1]
    return cv2.resize(canvas, (res, res))


def normalize_crop(crop_rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB 0…255 → (3, H, W) float32, ImageNet normalised in float32."""
    img = np.asarray(crop_rgb, dtype=np.float32) / np.float32(255.0)
    return ((img - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1).astype(np.float32)


# --- checkpoint ---------------------------------------------------------------------------------

HMR2_HINT = "put hmr2a.ckpt from 4D-Humans there"


def load_hmr2_checkpoint(path, model: HMR2) -> dict:
    """Load ``hmr2a.ckpt`` (Lightning ``state_dict``) strictly on the model's keys, safely;
    other Lightning entries (discriminator, SMPL buffers, …) are dropped."""
    state = read_model_state(path, "HMR2.0", HMR2_HINT)
    ignored = load_strict(model, state, "HMR2.0", Path(path).name)
    return {"keys": len(state) - len(ignored), "ignored": len(ignored)}


def build_hmr2(path, device: str = "cpu") -> HMR2:
    """HMR2.0 sized from the checkpoint (ViT-H for hmr2a.ckpt) with its weights, in eval mode."""
    state = read_model_state(path, "HMR2.0", HMR2_HINT)
    model = HMR2(vit_config_from_state(state))
    load_strict(model, state, "HMR2.0", Path(path).name)
    return model.eval().to(device)


@dataclass
class HMR2Output:
    """Per-crop outputs as numpy arrays."""

    features: np.ndarray          # (N, 1024)
    global_orient: np.ndarray     # (N, 3, 3) camera-frame root
    body_pose: np.ndarray         # (N, 23, 3, 3)
    betas: np.ndarray             # (N, 10)
    pred_cam: np.ndarray          # (N, 3)


@torch.inference_mode()
def run_hmr2(model: HMR2, crops: np.ndarray, batch_size: int = 16, device: str = "cpu") -> HMR2Output:
    """Run HMR2 on normalised crops (N, 3, 256, 256) in batches (bounded memory)."""
    out = {k: [] for k in ("token", "global_orient", "body_pose", "betas", "pred_cam")}
    for i in range(0, len(crops), batch_size):
        x = torch.as_tensor(crops[i:i + batch_size], device=device)
        res = model(x)
        for k in out:
            out[k].append(res[k].float().cpu().numpy())
    cat = {k: np.concatenate(v) if v else np.zeros((0,)) for k, v in out.items()}
    return HMR2Output(cat["token"], cat["global_orient"][:, 0], cat["body_pose"], cat["betas"], cat["pred_cam"])
