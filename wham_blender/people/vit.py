"""The ViT-H backbone shared by HMR2.0 (image features) and ViTPose-H (2D keypoints).

Both official models use the same plain ViT (attribute names = checkpoint keys under
``backbone.``): a 16×16 patch convolution with padding 2 on a 256×192 input (16×12 tokens), a
193-slot absolute position table whose slot 0 is added to every token (there is no class
token), 32 pre-norm blocks (LayerNorm eps 1e-6, 16-head attention with qkv bias, GELU MLP ×4)
and a final LayerNorm. The output is a (B, 1280, 16, 12) feature map.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn
from ..errors import InputError


@dataclass(frozen=True)
class ViTConfig:
    """Hyper-parameters; the defaults are ViT-H as used by HMR2.0 and ViTPose-H."""

    image_size: tuple[int, int] = (256, 192)  # (H, W)
    patch: int = 16
    padding: int = 2
    width: int = 1280
    depth: int = 32
    heads: int = 16
    mlp_ratio: int = 4

    @property
    def grid(self) -> tuple[int, int]:
        h, w = self.image_size
        return ((h + 2 * self.padding - self.patch) // self.patch + 1,
                (w + 2 * self.padding - self.patch) // self.patch + 1)


class PatchEmbed(nn.Module):
    def __init__(self, cfg: ViTConfig):
        super().__init__()
        self.proj = nn.Conv2d(3, cfg.width, kernel_size=cfg.patch, stride=cfg.patch, padding=cfg.padding)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)  # (B, N, C), row-major over (h, w)


class Attention(nn.Module):
    def __init__(self, width: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(width, width * 3, bias=True)
        self.proj = nn.Linear(width, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])  # (B, heads, N, d)
        return self.proj(out.transpose(1, 2).reshape(b, n, c))


class Mlp(nn.Module):
    def __init__(self, width: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(width, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Block(nn.Module):
    def __init__(self, cfg: ViTConfig):
        super().__init__()
        self.norm1 = nn.LayerNorm(cfg.width, eps=1e-6)
        self.attn = Attention(cfg.width, cfg.heads)
        self.norm2 = nn.LayerNorm(cfg.width, eps=1e-6)
        self.mlp = Mlp(cfg.width, cfg.width * cfg.mlp_ratio)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class ViT(nn.Module):
    """ViT backbone: (B, 3, 256, 192) normalised RGB → (B, width, 16, 12) feature map."""

    def __init__(self, cfg: ViTConfig = ViTConfig()):
        super().__init__()
        self.cfg = cfg
        gh, gw = cfg.grid
        self.patch_embed = PatchEmbed(cfg)
        self.pos_embed = nn.Parameter(torch.zeros(1, gh * gw + 1, cfg.width))
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.depth))
        self.last_norm = nn.LayerNorm(cfg.width, eps=1e-6)

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        """Patch tokens plus positions, (B, N, C); slot 0 of the table is added to every token."""
        return self.patch_embed(x) + self.pos_embed[:, 1:] + self.pos_embed[:, :1]

    def forward(self, x: torch.Tensor, taps: dict | None = None) -> torch.Tensor:
        """Feature map (B, C, gh, gw). ``taps`` (optional dict) collects named intermediates."""
        tokens = self.embed(x)
        if taps is not None:
            taps["after_embed"] = tokens
        for i, block in enumerate(self.blocks):
            tokens = block(tokens)
            if taps is not None:
                taps[f"after_block{i}"] = tokens
        tokens = self.last_norm(tokens)
        gh, gw = self.cfg.grid
        return tokens.transpose(1, 2).reshape(x.shape[0], -1, gh, gw)


HEAD_DIM = 80  # ViT-H: 1280 channels in 16 heads


def vit_config_from_state(state: dict, prefix: str = "backbone.") -> ViTConfig:
    """The backbone's hyper-parameters read off a checkpoint's tensor shapes.

    Width and depth come from the tensors; the head count from ViT-H's 80-channel heads (one
    head for widths below 80, as in small test checkpoints).
    """
    width = int(state[prefix + "pos_embed"].shape[-1])
    depth = len({k.split(".")[2] for k in state if k.startswith(prefix + "blocks.")})
    patch = int(state[prefix + "patch_embed.proj.weight"].shape[-1])
    return ViTConfig(width=width, depth=depth, heads=max(1, width // HEAD_DIM), patch=patch)


def read_model_state(path, what: str, hint: str) -> dict:
    """A checkpoint's tensors, read without running pickled code.

    Takes ``state_dict`` when present (Lightning / mmcv layouts) and strips a leading ``module.``.
    ``what`` names the model in errors, ``hint`` says which file to put where.
    """

    from ..errors import MissingAssetError

    path = Path(path)
    if not path.is_file():
        raise MissingAssetError(f"{what} checkpoint not found: {path} ({hint})")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, foreign pickle, pickled code → refused by weights_only
        raise InputError(f"{path.name} is not a loadable {what} checkpoint: {exc}") from exc
    state = blob.get("state_dict", blob) if isinstance(blob, dict) else None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise InputError(f"{path.name}: expected a dict of tensors or a dict with 'state_dict'")
    return {k[len("module."):] if k.startswith("module.") else k: v for k, v in state.items()}


def load_strict(model: nn.Module, state: dict, what: str, name: str) -> list[str]:
    """Load the model's keys strictly from ``state``; return the ignored extra keys."""


    wanted = model.state_dict()
    missing = sorted(set(wanted) - set(state))
    bad = sorted(k for k in wanted if k in state and tuple(state[k].shape) != tuple(wanted[k].shape))
    if missing or bad:
        more = "…" if len(missing) > 5 else ""
        raise InputError(f"{name} does not match {what}: missing {missing[:5]}{more} ({len(missing)}), "
                              f"wrong shape {bad[:5]}")
    model.load_state_dict({k: state[k] for k in wanted}, strict=True)
    return sorted(set(state) - set(wanted))
