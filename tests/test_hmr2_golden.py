"""HMR2.0 reproduces the official image path on every golden set in ../shared/golden/hmr2.

Weights are regenerated with the golden generator (wham_blender/weight_generator.py) and the
two LayerNorm exceptions of the hmr2 README; tolerances are the README's (1e-4 on outputs,
5e-4 on the ViT residual stream).
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from conftest import SHARED, shared_path
from wham_blender.people import hmr2

from wham_blender.errors import InputError, MissingAssetError
from wham_blender.training.weight_generator import generate_tensor, key_seed, uniform01

GOLDEN = sorted((SHARED / "golden" / "hmr2").glob("hmr2_golden_*.npz"))


def hmr2_weights(keys_json, salt: int) -> dict[str, torch.Tensor]:
    """The generated state dict: default rule, plus LayerNorm weights 1 + 0.05·(2u − 1)."""
    state = {}
    for key, shape, _dtype, rule in json.loads(keys_json.read_text()):
        if rule == "LN_weight":
            n = int(np.prod(shape))
            value = (1.0 + 0.05 * (2.0 * uniform01(key_seed(key, salt), n) - 1.0)).astype(np.float32).reshape(shape)
        else:  # "default" and "LN_bias" (which is the default 1-D rule)
            value = generate_tensor(key, shape, salt)
        state[key] = torch.from_numpy(value)
    return state


@pytest.fixture(scope="module", params=GOLDEN or [None], ids=lambda p: p.name if p else "absent")
def golden(request):
    if request.param is None:
        shared_path("golden", "hmr2", "hmr2_golden_public.npz")
    data = dict(np.load(request.param))
    torch.set_num_threads(2)
    model = hmr2.HMR2().eval()
    weights = hmr2_weights(shared_path("golden", "hmr2", "hmr2_state_dict_keys.json"), int(data["salt"]))
    model.load_state_dict(weights, strict=True)
    del weights
    x = torch.from_numpy(data["input_norm"])
    outputs = {}
    with torch.inference_mode():
        taps = {}
        tokens = model.backbone(x[:, :, :, 32:-32], taps=taps)
        outputs.update({"vit_" + k: taps[k] for k in ("after_embed", "after_block0", "after_block15", "after_block31")})
        for prefix, inp in (("", x), ("flip_", torch.flip(x, (3,)))):
            res = model(inp)
            for name in ("backbone_feat", "token", "pose6d", "global_orient", "body_pose", "betas", "pred_cam"):
                outputs[prefix + name] = res[name]
    del model
    return data, {k: v.numpy() for k, v in outputs.items()}, tokens.numpy()


OUTPUT_KEYS = ["backbone_feat", "token", "pose6d", "global_orient", "body_pose", "betas", "pred_cam"]


@pytest.mark.parametrize("key", OUTPUT_KEYS + ["flip_" + k for k in OUTPUT_KEYS])
def test_outputs_match(golden, key):
    data, outputs, _ = golden
    np.testing.assert_allclose(outputs[key], data[key], atol=1e-4, rtol=0)


@pytest.mark.parametrize("key", ["vit_after_embed", "vit_after_block0", "vit_after_block15", "vit_after_block31"])
def test_residual_stream_matches(golden, key):
    data, outputs, _ = golden
    np.testing.assert_allclose(outputs[key], data[key], atol=5e-4, rtol=0)


def test_backbone_features_are_the_token_context(golden):
    data, outputs, backbone_map = golden
    np.testing.assert_allclose(backbone_map, data["backbone_feat"], atol=1e-4)


def test_normalisation_matches_in_float32():
    path = GOLDEN[0] if GOLDEN else shared_path("golden", "hmr2", "hmr2_golden_public.npz")
    data = np.load(path)
    ours = np.stack([hmr2.normalize_crop(c) for c in data["crops_u8"]])
    np.testing.assert_allclose(ours, data["input_norm"], atol=1e-6, rtol=0)


def test_crop_matches_the_official_crop():
    path = GOLDEN[0] if GOLDEN else shared_path("golden", "hmr2", "hmr2_golden_public.npz")
    data = np.load(path)
    cx, cy, s = data["crop_bbox_cx_cy_s"]
    for frame_bgr, expected, expected_norm in zip(data["frames_bgr_u8"], data["crop_float"], data["crop_process_image_norm"]):
        crop = hmr2.crop_person(frame_bgr[..., ::-1].astype(np.float32), (cx, cy), s)
        np.testing.assert_allclose(crop, expected, atol=0.5)
        np.testing.assert_allclose(hmr2.normalize_crop(crop), expected_norm, atol=0.01)


def test_rows_and_columns_6d_conventions_differ_by_a_transpose():
    from scipy.spatial.transform import Rotation

    R = torch.from_numpy(Rotation.random(5, random_state=0).as_matrix()).float()
    columns_6d = torch.cat([R[..., :, 0], R[..., :, 1]], -1)
    torch.testing.assert_close(hmr2.rot6d_columns_to_matrix(columns_6d), R, atol=1e-6, rtol=0)


def test_lightning_checkpoint_loads_strictly_and_ignores_other_modules(tmp_path):
    from wham_blender.people.vit import ViTConfig

    tiny = ViTConfig(width=32, depth=1, heads=2)
    torch.manual_seed(0)
    source = hmr2.HMR2(tiny).eval()
    state = dict(source.state_dict())
    state["discriminator.fc.weight"] = torch.zeros(2, 2)  # other Lightning submodules are dropped
    torch.save({"state_dict": state, "epoch": 3}, tmp_path / "hmr2a.ckpt")
    target = hmr2.HMR2(tiny).eval()
    hmr2.load_hmr2_checkpoint(tmp_path / "hmr2a.ckpt", target)
    x = torch.randn(1, 3, 256, 256)
    with torch.inference_mode():
        torch.testing.assert_close(target.encode(x), source.encode(x))
    del state["smpl_head.deccam.weight"]
    torch.save({"state_dict": state}, tmp_path / "partial.ckpt")
    with pytest.raises(InputError, match="deccam"):
        hmr2.load_hmr2_checkpoint(tmp_path / "partial.ckpt", target)
    with pytest.raises(MissingAssetError, match="hmr2a.ckpt"):
        hmr2.load_hmr2_checkpoint(tmp_path / "absent.ckpt", target)
