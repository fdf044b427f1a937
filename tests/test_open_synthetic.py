"""On-the-fly synthetic sequences (wham_blender.synthetic) from a real retargeted CMU clip."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import shared_path

from wham_blender.training import retarget as cmu_retarget

from wham_blender.people import keypoints

from wham_blender.training import synthetic
from wham_blender.solvers.open_model import Kinematics, angvel_6d, camera_rotations, full_to_weak_camera, roll_out, rot6d_to_matrix, \
    weak_to_full_translation
from wham_blender.training.trainer import to_torch

# One torch thread: on the shared 2-core machine two threads are several times slower.
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def clip():
    return synthetic.MotionArrays.from_motion(
        cmu_retarget.load_cmu_motion(shared_path("data", "cmu", "005", "005_02.bvh"), fps=60.0))


@pytest.fixture(scope="module")
def batch(clip):
    return synthetic.WindowSampler([clip]).batch(np.random.default_rng(3), 6)


def test_window_shapes_and_init_frame(batch):
    assert batch["x"].shape == (6, 81, 37) and batch["mask"].shape == (6, 81, 17)
    assert batch["init_kp"].shape == (6, 88) and batch["init_pose"].shape == (6, 24, 6)
    assert batch["pose_cam"].shape == (6, 81, 24, 3, 3) and batch["contact"].shape == (6, 81, 4)
    assert np.all(np.isfinite(batch["x"])) and np.all(batch["bbox"][..., 2] > 0)
    blind = batch["blind"]
    assert np.all(batch["init_kp"][blind, :51] == 0)          # blind init: no 3D guess
    assert np.all(np.abs(batch["init_kp"][~blind, :51]).max(-1) > 0.1)


def test_targets_are_mutually_consistent(batch):
    b = to_torch(batch, "cpu")
    # world trajectory = roll-out of the ego-frame velocities with the previous root (spec §4.2)
    rolled = roll_out(b["root_world"], rot6d_to_matrix(b["init_root_true"]), b["vel"])
    assert torch.allclose(rolled, b["trans_world"], atol=1e-4)
    # the init frame's world root is built as the solver builds it: the camera-frame init root
    # (noisy truth or the blind guess) turned into the world by the first camera rotation
    y = torch.diag(torch.tensor([1.0, -1.0, -1.0]))
    solver_root = y @ b["cam_R_init"].transpose(-1, -2) @ rot6d_to_matrix(b["init_pose"][:, 0])
    assert torch.allclose(rot6d_to_matrix(b["init_root"]), solver_root, atol=1e-5)
    assert not torch.allclose(b["init_root"], b["init_root_true"])
    # with the true camera-frame root and the angular velocity, the camera implies the true world root
    w2c = camera_rotations(b["cam_R_init"] @ y, b["cam_angvel"])
    assert torch.allclose(w2c, b["cam_R"] @ y, atol=1e-4)
    assert torch.allclose(w2c.transpose(-1, -2) @ b["pose_cam"][:, :, 0], b["root_world"], atol=1e-4)
    # camera-frame root = camera rotation · world root (y-up world)
    assert torch.allclose(b["cam_R"] @ y @ b["root_world"], b["pose_cam"][:, :, 0], atol=1e-5)
    # the angular velocity is the virtual camera's, previous → current, ×30
    prev = torch.cat((b["cam_R_init"][:, None], b["cam_R"][:, :-1]), 1)
    assert torch.allclose(angvel_6d(prev, b["cam_R"]), b["cam_angvel"], atol=1e-4)
    # 3D keypoint targets are the camera-frame COCO points relative to the pelvis
    coco_cam = torch.einsum("btij,btkj->btki", b["cam_R"], b["world_coco"]) + b["cam_t"][:, :, None]
    assert torch.allclose(coco_cam - b["trans_cam"][:, :, None], b["kp3d"], atol=1e-4)
    # FK of the camera-frame pose reproduces the (interpolated) camera-frame joints within 1 cm
    joints, _, _ = Kinematics()(b["pose_cam"])
    assert (joints - b["joints_cam"]).norm(dim=-1).max() < 0.01
    # weak-perspective camera targets invert exactly
    cam = full_to_weak_camera(b["trans_cam"], b["bbox"], b["focal"], b["res"])
    assert torch.allclose(weak_to_full_translation(cam, b["bbox"], b["focal"], b["res"]), b["trans_cam"], atol=1e-3)


def test_inputs_follow_the_pipeline_keypoint_rules(batch):
    for i in range(2):
        kp = batch["kp2d"][i].astype(np.float32)
        track = synthetic.SyntheticTrack(0, np.arange(81), kp, batch["bbox"][i].astype(np.float32), None)
        x = keypoints.network_inputs(track, *batch["res"][i].astype(int))["x"]
        assert np.allclose(x, batch["x"][i], atol=1e-4)
        confident = (kp[..., 2] > keypoints.CONF_THRESHOLD).sum(-1) >= 2
        ref = keypoints.smooth_boxes(keypoints.keypoint_boxes(kp), 30.0)
        if confident.all():
            # the generator filtered 82 frames (with the init frame); from frame 7 on the
            # 15-frame median window no longer reaches that extra frame
            assert np.allclose(ref[7:], batch["bbox"][i][7:], rtol=1e-4, atol=1e-3)
        assert np.array_equal(batch["mask"][i], kp[..., 2] < keypoints.CONF_THRESHOLD)


def test_masking_rate_and_limb_propagation():
    rng = np.random.default_rng(0)
    mask = synthetic.keypoint_mask(rng, 20000, 0.15)
    assert abs(mask[:, 0].mean() - 0.15) < 0.01                 # nose: own draw only
    assert np.all(mask[mask[:, 7], 9])                           # masked elbow hides the wrist
    assert mask[:, 9].mean() > mask[:, 7].mean() > mask[:, 5].mean()


def test_virtual_camera_keeps_the_subject_in_view():
    rng = np.random.default_rng(1)
    path = np.stack([np.zeros(82), np.full(82, 0.9), np.linspace(0, 4, 82)], -1)
    for _ in range(40):
        R, t = synthetic.virtual_camera(rng, path, 1920, 1080)
        cam = np.einsum("tij,tj->ti", R, path) + t
        f = np.hypot(1920, 1080)
        assert cam[:, 2].min() >= 0.5
        assert np.all(np.abs(cam[:, 0] / cam[:, 2]) * f <= 960 * 0.9 + 1e-6)
        assert np.all(np.abs(cam[:, 1] / cam[:, 2]) * f <= 540 * 0.9 + 1e-6)
        assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-6)


def test_speed_augmentation_changes_step_size(clip):
    s = synthetic.SyntheticSettings(speed_min=1.5, speed_max=1.5)
    fast = synthetic.WindowSampler([clip], s).window(np.random.default_rng(0))
    s = synthetic.SyntheticSettings(speed_min=0.5, speed_max=0.5)
    slow = synthetic.WindowSampler([clip], s).window(np.random.default_rng(0))
    # same clip, same rng: the root moves about 3x further per frame at 1.5x than at 0.5x
    ratio = np.abs(fast["vel"]).sum() / np.abs(slow["vel"]).sum()
    assert 2.0 < ratio < 4.5


def test_same_seed_same_batch(clip):
    a = synthetic.WindowSampler([clip]).batch(np.random.default_rng(7), 2)
    b = synthetic.WindowSampler([clip]).batch(np.random.default_rng(7), 2)
    assert all(np.array_equal(a[k], b[k]) for k in a)


def test_held_out_clips_never_train():
    paths = sorted(shared_path("data", "cmu").glob("*/*.bvh"))
    train, held = cmu_retarget.split_clips(paths)
    assert {p.stem for p in held} == set(cmu_retarget.HELD_OUT)
    assert not {p.stem for p in train} & set(cmu_retarget.HELD_OUT)
    assert all(p.stem.startswith("007") is False for p in train)


def test_benchmark_sequence_is_reproducible_and_drifts_like_a_gyro():
    m = cmu_retarget.load_cmu_motion(shared_path("data", "cmu", "007", "007_03.bvh"))
    a, b = synthetic.benchmark_sequence(m, 0), synthetic.benchmark_sequence(m, 0)
    assert np.array_equal(a["track"].keypoints, b["track"].keypoints)
    assert a["track"].landmarks_world.shape == (len(a["x"]), 33, 4)
    from wham_blender.training.metrics import camera_rotation_error

    err = camera_rotation_error(a["cam_R_est"], a["cam_R_true"])
    assert err[0] < 1.0 and 0.0 < err[-1] < 10.0


def test_empty_corpus_and_bad_sequences_raise():
    from wham_blender.errors import InputError

    with pytest.raises(InputError, match="empty"):
        synthetic.WindowSampler([])
    with pytest.raises(InputError, match="at least 2 frames"):
        synthetic.synthesize({"root_pos": np.zeros((1, 3))}, np.random.default_rng(0))
