"""The capture pipeline with a user's WHAM checkpoint and SMPL folder, on real footage.

The "user files" are made here: the synthetic SMPL-format model from ../shared/golden laid out
like a user's body-model folder, and a checkpoint in the official layout filled by the golden
weight generator (with the saneheads biases, so the camera scale and contacts are sane).
"""
from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from conftest import REPO, shared_path
from wham_blender.solvers.network import Network
from wham_blender.pipeline import capture
from wham_blender.settings import CaptureSettings
from wham_blender.io.results import load
from wham_blender.training.weight_generator import generate_state_dict

CLIP = REPO / "tests" / "data" / "two_people_cross.mp4"


@pytest.fixture(scope="module")
def user_files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("user_files")
    smpl_dir = tmp / "smpl"
    smpl_dir.mkdir()
    shutil.copy(shared_path("golden", "smpl_synthetic.pkl"), smpl_dir / "SMPL_NEUTRAL.pkl")
    model = np.load(shared_path("golden", "smpl_synthetic.npz"))
    for name in ("J_regressor_wham", "J_regressor_feet"):
        np.save(smpl_dir / f"{name}.npy", model[name])
    shapes = {k: tuple(v.shape) for k, v in Network().state_dict().items()}
    weights = generate_state_dict(shapes, salt=0)
    weights["motion_decoder.regressor.declayer2.bias"] = np.array([1.0, 0.0, 0.0], np.float32)
    weights["motion_decoder.regressor.declayer3.bias"] = np.array([0.8, 0.2, 0.3, 0.7], np.float32)
    checkpoint = tmp / "wham_vit_w_3dpw.pth.tar"
    torch.save({"epoch": 1, "model": {k: torch.from_numpy(v) for k, v in weights.items()}}, checkpoint)
    return smpl_dir, checkpoint


def test_capture_with_the_official_network_writes_its_results(tmp_path, user_files):
    smpl_dir, checkpoint = user_files
    settings = CaptureSettings(smpl_dir=str(smpl_dir), checkpoint=str(checkpoint), camera="static",
                               cache_dir=str(tmp_path / "cache"))
    capture(CLIP, tmp_path / "r.npz", settings)
    results = load(tmp_path / "r.npz")
    assert results.info["solver"] == "wham"
    person = next(iter(results.persons.values()))
    assert person.model == "wham:wham_vit_w_3dpw.pth.tar" and len(person.weights_sha256) == 64
    assert person.info["flip_test"].startswith("on") and person.info["init"] == "baseline first frame"
    R = person.pose_world.astype(np.float64)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-4)
    assert np.all(person.trans_cam[:, 2] > 0)  # in front of the camera with the sane camera head
    assert np.all((person.contact >= 0) & (person.contact <= 1))


def test_checkpoint_without_smpl_is_refused_before_any_work(tmp_path, user_files):
    _, checkpoint = user_files
    from wham_blender.errors import InputError

    with pytest.raises(InputError, match="SMPL model folder"):
        capture(CLIP, tmp_path / "r.npz", CaptureSettings(checkpoint=str(checkpoint)))
    assert not (tmp_path / "r.npz").exists()


def test_detector_models_folder_is_searched_for_the_official_file_names(tmp_path):
    from wham_blender.settings import models_in_folder

    (tmp_path / "hmr2a.ckpt").write_bytes(b"x")
    (tmp_path / "vitpose-h-multi-coco.pth").write_bytes(b"x")
    found = models_in_folder(tmp_path)
    assert found == {"hmr2": str(tmp_path / "hmr2a.ckpt"), "vitpose": str(tmp_path / "vitpose-h-multi-coco.pth")}
    assert models_in_folder(tmp_path / "absent") == {}


def test_official_path_end_to_end_with_user_model_files(tmp_path, user_files):
    """WHAM with features: ViTPose-H keypoints, HMR2.0 features and init, flip test, recorded
    per person. The HMR2.0/ViTPose files are small checkpoints in the official layouts (their
    size is read off the file; the released ones give ViT-H)."""
    from wham_blender.people.hmr2 import HMR2
    from wham_blender.people.vit import ViTConfig
    from wham_blender.people.vitpose import ViTPose

    smpl_dir, checkpoint = user_files
    tiny = ViTConfig(width=32, depth=1, heads=1)
    torch.manual_seed(0)
    torch.save({"state_dict": HMR2(tiny).state_dict(), "epoch": 1}, tmp_path / "hmr2a.ckpt")
    vitpose = ViTPose(tiny)
    with torch.no_grad():  # confident heatmaps, so WHAM's frame rule keeps the frames
        vitpose.keypoint_head.final_layer.bias.fill_(0.9)
    torch.save({"state_dict": vitpose.state_dict()}, tmp_path / "vitpose-h-multi-coco.pth")
    settings = CaptureSettings(smpl_dir=str(smpl_dir), checkpoint=str(checkpoint), camera="static",
                               hmr2_checkpoint=str(tmp_path / "hmr2a.ckpt"),
                               vitpose_checkpoint=str(tmp_path / "vitpose-h-multi-coco.pth"),
                               cache_dir=str(tmp_path / "cache"))
    assert settings.official
    results = capture(CLIP, tmp_path / "r.npz", settings)
    person = next(iter(results.persons.values()))
    assert person.info["features"] == "hmr2" and person.info["init"] == "hmr2"
    assert person.info["keypoints"] == "vitpose-h" and person.info["flip_test"].startswith("on")
    assert load(tmp_path / "r.npz").persons[person.track_id].model.startswith("wham:")
