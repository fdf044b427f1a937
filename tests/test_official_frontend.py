"""The official front end's wiring on a real clip, with small generated checkpoints in the
official layouts (the licensed files are never used in tests)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from wham_blender.people import official as of
from wham_blender.errors import MissingAssetError
from wham_blender.people.hmr2 import HMR2
from wham_blender.people.tracking import Track, Tracks
from wham_blender.io.video import probe_video
from wham_blender.people.vit import ViTConfig
from wham_blender.people.vitpose import ViTPose

TINY = ViTConfig(width=32, depth=1, heads=2)


@pytest.fixture
def clip(tmp_path):
    import cv2

    path = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30, (160, 120))
    rng = np.random.default_rng(0)
    for i in range(12):
        frame = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
        writer.write(frame)
    writer.release()
    return path


@pytest.fixture
def checkpoints(tmp_path):
    torch.manual_seed(0)
    torch.save({"state_dict": HMR2(TINY).state_dict()}, tmp_path / "hmr2a.ckpt")
    vitpose = ViTPose(TINY)
    with torch.no_grad():  # confident heatmaps, so WHAM's keypoint rule keeps the frames
        vitpose.keypoint_head.final_layer.bias.fill_(0.9)
    torch.save({"state_dict": {"module." + k: v for k, v in vitpose.state_dict().items()}},
               tmp_path / "vitpose.pth")
    return of.OfficialModels(hmr2=str(tmp_path / "hmr2a.ckpt"), vitpose=str(tmp_path / "vitpose.pth"),
                             batch_size=4)


def _tracks(clip) -> Tracks:
    info = probe_video(clip)
    frames = np.arange(2, 10)
    kp = np.zeros((len(frames), 17, 3), np.float32)
    kp[..., 0] = np.linspace(60, 100, 17)
    kp[..., 1] = np.linspace(20, 100, 17)[None]
    kp[..., 2] = 0.9
    bbox = np.tile(np.array([80, 60, 0.5], np.float32), (len(frames), 1))
    return Tracks(info, {0: Track(0, frames, kp, bbox)}, {"stride": 1, "min_track_frames": 5})


def test_features_cover_every_track_frame_and_are_cached(clip, checkpoints, tmp_path):
    tracks = _tracks(clip)
    feats = of.extract_features(clip, tracks, checkpoints, cache_dir=tmp_path / "cache")[0]
    assert feats.features.shape == (8, 1024) and feats.flipped_features.shape == (8, 1024)
    assert np.abs(feats.features).sum(1).min() > 0  # every row was filled
    assert not np.allclose(feats.features, feats.flipped_features)
    assert feats.init_pose.shape == (24, 3, 3) and feats.init_betas.shape == (10,)
    np.testing.assert_allclose(feats.init_global_orient @ feats.init_global_orient.T, np.eye(3), atol=1e-5)
    again = of.extract_features(clip, tracks, checkpoints, cache_dir=tmp_path / "cache")[0]
    np.testing.assert_array_equal(again.features, feats.features)


def test_vitpose_remeasures_keypoints_and_boxes(clip, checkpoints):
    tracks = _tracks(clip)
    refined = of.refine_keypoints_with_vitpose(clip, tracks, checkpoints).tracks[0]
    assert refined.keypoints.shape == (8, 17, 3)
    np.testing.assert_array_equal(refined.frame_ids, tracks.tracks[0].frame_ids)
    assert not np.allclose(refined.keypoints, tracks.tracks[0].keypoints)
    assert refined.bbox.shape == (8, 3) and np.isfinite(refined.bbox).all()
    assert (refined.keypoints[..., 2] > 0.3).sum(1).min() >= 6


def test_missing_model_files_are_named(tmp_path):
    with pytest.raises(MissingAssetError, match="hmr2a.ckpt"):
        of.OfficialModels(hmr2=str(tmp_path / "nope.ckpt"), vitpose=str(tmp_path / "v.pth")).check()
    assert not of.OfficialModels(hmr2="x").configured
