"""ViTPose-H: checkpoint layout, safe loading, crop geometry, flip test and heatmap decoding."""
from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from wham_blender.people import vitpose as vp

from wham_blender.errors import InputError, MissingAssetError
from wham_blender.people.vit import ViTConfig

TINY = ViTConfig(width=32, depth=2, heads=2)


def test_full_size_layout_matches_the_mmpose_checkpoint():
    with torch.device("meta"):
        model = vp.ViTPose()
    shapes = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    assert shapes["backbone.pos_embed"] == (1, 193, 1280)
    assert shapes["backbone.patch_embed.proj.weight"] == (1280, 3, 16, 16)
    assert shapes["backbone.blocks.31.attn.qkv.weight"] == (3840, 1280)
    assert shapes["keypoint_head.deconv_layers.0.weight"] == (1280, 256, 4, 4)
    assert shapes["keypoint_head.deconv_layers.3.weight"] == (256, 256, 4, 4)
    assert shapes["keypoint_head.deconv_layers.4.running_var"] == (256,)
    assert shapes["keypoint_head.final_layer.weight"] == (17, 256, 1, 1)
    assert "keypoint_head.deconv_layers.0.bias" not in shapes  # the deconvolutions have no bias
    assert len([k for k in shapes if k.startswith("backbone.blocks.")]) == 32 * 12


def test_heatmap_resolution():
    model = vp.ViTPose(TINY).eval()
    with torch.no_grad():
        out = model(torch.zeros(2, 3, 256, 192))
    assert out.shape == (2, 17, 64, 48)


def _write_checkpoint(path, model, prefix="module.", extra=True):
    state = {prefix + k: v.clone() for k, v in model.state_dict().items()}
    if extra:
        state["associate_keypoint_heads.0.final_layer.weight"] = torch.zeros(3)
    torch.save({"state_dict": state, "meta": {"epoch": 1}}, path)


def test_checkpoint_in_mmpose_layout_loads_strictly(tmp_path):
    torch.manual_seed(0)
    source = vp.ViTPose(TINY).eval()
    _write_checkpoint(tmp_path / "vitpose.pth", source)
    target = vp.ViTPose(TINY).eval()
    info = vp.load_vitpose_checkpoint(tmp_path / "vitpose.pth", target)
    assert info["ignored"] == ["associate_keypoint_heads.0.final_layer.weight"]
    x = torch.randn(1, 3, 256, 192)
    with torch.no_grad():
        torch.testing.assert_close(target(x), source(x))


def test_bad_checkpoints_are_refused_with_the_reason(tmp_path):
    model = vp.ViTPose(TINY)
    with pytest.raises(MissingAssetError, match="vitpose-h-multi-coco.pth"):
        vp.load_vitpose_checkpoint(tmp_path / "absent.pth", model)
    partial = {k: v for k, v in model.state_dict().items() if not k.startswith("keypoint_head.final_layer")}
    torch.save({"state_dict": partial}, tmp_path / "partial.pth")
    with pytest.raises(InputError, match="final_layer"):
        vp.load_vitpose_checkpoint(tmp_path / "partial.pth", model)
    _write_checkpoint(tmp_path / "full.pth", model)
    (tmp_path / "truncated.pth").write_bytes((tmp_path / "full.pth").read_bytes()[:2000])
    with pytest.raises(InputError, match="not a loadable"):
        vp.load_vitpose_checkpoint(tmp_path / "truncated.pth", model)

    class Exploit:
        def __reduce__(self):
            return (print, ("pickled code ran",))

    with open(tmp_path / "evil.pth", "wb") as fh:
        pickle.dump({"state_dict": Exploit()}, fh)
    with pytest.raises(InputError):
        vp.load_vitpose_checkpoint(tmp_path / "evil.pth", model)


def test_box_to_center_scale_pads_to_three_by_four():
    center, scale = vp.box_to_center_scale([100, 50, 149, 249])  # 50 × 200 px: too narrow
    np.testing.assert_allclose(center, [125, 150])
    np.testing.assert_allclose(scale, [0.75 * 200 / 200 * 1.25, 200 / 200 * 1.25], rtol=1e-6)
    _, wide = vp.box_to_center_scale([0, 0, 299, 99])  # too wide → height grows
    np.testing.assert_allclose(wide[1] / wide[0], 4 / 3, rtol=1e-6)


def test_udp_affine_maps_box_corners_to_input_corners():
    center, scale = np.array([320.0, 240.0]), np.array([1.0, 4 / 3])
    M = vp.udp_affine(center, scale)
    corners = np.array([[center[0] - 100 * scale[0], center[1] - 100 * scale[1], 1],
                        [center[0] + 100 * scale[0], center[1] + 100 * scale[1], 1]])
    np.testing.assert_allclose(corners @ M.T, [[0, 0], [191, 255]], atol=1e-9)


def _gaussian_maps(peaks, sigma=2.0):
    ys, xs = np.mgrid[0:vp.HEATMAP_H, 0:vp.HEATMAP_W]
    maps = [np.exp(-((xs - x) ** 2 + (ys - y) ** 2) / (2 * sigma ** 2)) for x, y in peaks]
    return np.stack(maps)[None].astype(np.float32)


def test_decoding_recovers_sub_pixel_peaks_in_image_pixels():
    rng = np.random.default_rng(3)
    peaks = np.column_stack([rng.uniform(5, 42, 17), rng.uniform(5, 58, 17)])
    heat = _gaussian_maps(peaks) * 0.8
    center, scale = np.array([[400.0, 300.0]]), np.array([[1.2, 1.6]])
    kp = vp.decode_heatmaps(heat, center, scale)
    expected_x = peaks[:, 0] * 200 * 1.2 / 47 + 400 - 120
    expected_y = peaks[:, 1] * 200 * 1.6 / 63 + 300 - 160
    # One pixel of heatmap is ~5 image pixels here; the refinement must get well below that.
    assert np.abs(kp[0, :, 0] - expected_x).max() < 0.5
    assert np.abs(kp[0, :, 1] - expected_y).max() < 0.5
    # The score is the heatmap value at the integer argmax, before any blur.
    np.testing.assert_allclose(kp[0, :, 2], heat[0].reshape(17, -1).max(-1))


def test_empty_heatmap_gives_zero_score():
    heat = np.zeros((1, 17, vp.HEATMAP_H, vp.HEATMAP_W), np.float32)
    kp = vp.decode_heatmaps(heat, np.array([[0.0, 0.0]]), np.array([[1.0, 1.0]]))
    assert np.all(kp[..., 2] <= 0)


def test_flip_back_undoes_mirroring_and_swaps_sides():
    rng = np.random.default_rng(0)
    peaks = np.column_stack([rng.uniform(5, 42, 17), rng.uniform(5, 58, 17)])
    heat = _gaussian_maps(peaks)
    # What the network would see for the mirrored crop: mirrored image, left and right swapped.
    mirrored = heat[:, list(vp.COCO_FLIP_PERMUTATION)][..., ::-1]
    np.testing.assert_allclose(vp.flip_back(mirrored), heat)


def test_estimate_keypoints_runs_flip_test_end_to_end():
    model = vp.ViTPose(TINY).eval()
    image = np.random.default_rng(1).integers(0, 255, (360, 640, 3), dtype=np.uint8)
    kp = vp.estimate_keypoints(model, image, [[100, 50, 200, 300], [300, 60, 420, 340]])
    assert kp.shape == (2, 17, 3) and np.isfinite(kp).all()
    assert vp.estimate_keypoints(model, image, []).shape == (0, 17, 3)


def test_model_size_is_read_off_the_checkpoint(tmp_path):
    from wham_blender.people.vit import vit_config_from_state

    torch.save({"state_dict": vp.ViTPose(TINY).state_dict()}, tmp_path / "small.pth")
    model = vp.build_vitpose(tmp_path / "small.pth")
    assert model.backbone.cfg.width == 32 and model.backbone.cfg.depth == 2 and not model.training
    with torch.device("meta"):
        full = vp.ViTPose().state_dict()
    cfg = vit_config_from_state(full)
    assert (cfg.width, cfg.depth, cfg.heads, cfg.patch) == (1280, 32, 16, 16)
