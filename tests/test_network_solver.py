"""solve_track_wham: initial state, conversion to the results contract, flip test, angvel indexing."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import shared_path
from wham_blender.io import results
from wham_blender.body.lbs import BodyModel
from wham_blender.body.smpl import load_smpl
from wham_blender.errors import InputError
from wham_blender.solvers.network import Network
from wham_blender.body.rotations_torch import rotation_6d_to_matrix
from wham_blender.training.weight_generator import generate_state_dict, overrides_from_npz
from wham_blender.solvers.wham_solver import (WhamSettings, build_inits, mirror_keypoint_inputs, mirror_pose,
                                      solve_track_wham)

OFFICIAL = WhamSettings(flip_test=False, angvel_by_frame_id=False)


@pytest.fixture(scope="module")
def golden():
    with np.load(shared_path("golden", "wham_golden_public_saneheads.npz")) as npz:
        return {k: npz[k] for k in npz.files}


@pytest.fixture(scope="module")
def smpl():
    return load_smpl(shared_path("golden", "smpl_synthetic.npz"))


@pytest.fixture(scope="module")
def body_model(smpl):
    return BodyModel(smpl)


@pytest.fixture(scope="module")
def network(golden):
    torch.set_num_threads(min(2, torch.get_num_threads()))
    net = Network().eval()
    shapes = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    weights = generate_state_dict(shapes, int(golden["salt"]), overrides_from_npz(golden))
    net.load_state_dict({k: torch.from_numpy(v) for k, v in weights.items()})
    return net


def _track(golden, n=None, **overrides):
    n = n or golden["x"].shape[1]
    args = dict(x=golden["x"][0, :n], mask=golden["mask"][0, :n], bbox=golden["bbox"][0, :n],
                frame_ids=np.arange(n), cam_angvel=golden["cam_angvel"][0], intrinsics=golden["cam_intrinsics"][0, 0],
                res=golden["res"][0], init_pose=rotation_6d_to_matrix(torch.from_numpy(golden["init_smpl"][0, 0])).numpy(),
                init_betas=golden["init_betas_used_for_init_kp"][0], img_features=golden["img_features"][0, :n])
    args.update(overrides)
    return args


def test_initial_state_matches_the_golden_inputs(golden, body_model):
    pose = rotation_6d_to_matrix(torch.from_numpy(golden["init_smpl"][0, 0]))
    init_kp, init_smpl, init_root = build_inits(body_model, pose, torch.from_numpy(golden["init_betas_used_for_init_kp"][0]),
                                                torch.from_numpy(golden["x"][0, 0]))
    np.testing.assert_allclose(init_kp.numpy(), golden["init_kp"], atol=1e-5)
    np.testing.assert_allclose(init_smpl.numpy(), golden["init_smpl"], atol=1e-6)
    np.testing.assert_allclose(init_root.numpy(), golden["init_root"], atol=1e-6)


def test_official_mode_converts_golden_outputs_to_pelvis_contract(golden, smpl, network, body_model):
    person = solve_track_wham(network, body_model, **_track(golden), settings=OFFICIAL, track_id=3)
    f = golden["x"].shape[1]
    np.testing.assert_allclose(person.pose_cam[:, 0], golden["feat_poses_root_cam"][:, 0], atol=1e-5)
    np.testing.assert_allclose(person.pose_cam[:, 1:], golden["feat_poses_body"], atol=1e-5)
    np.testing.assert_allclose(person.pose_world[:, 0], golden["feat_poses_root_world"][0], atol=1e-5)
    np.testing.assert_allclose(person.pose_world[:, 1:], golden["feat_poses_body"], atol=1e-5)
    np.testing.assert_allclose(person.betas, golden["feat_betas"][0], atol=1e-5)
    np.testing.assert_allclose(person.contact, np.clip(golden["feat_contact"][0], 0, 1), atol=1e-5)
    # Pelvis = hip centre + (rest pelvis joint − hip midpoint); the root joint does not move under the pose.
    betas = golden["feat_betas"][0].astype(np.float64)
    pelvis_rest = np.einsum("v,fvc->fc", smpl.J_regressor[0].astype(np.float64),
                            smpl.v_template[None] + np.einsum("vcb,fb->fvc", smpl.shapedirs[:, :, :10], betas))
    pelvis_offset = pelvis_rest - golden["feat_aux_smpl_offset"]
    np.testing.assert_allclose(person.trans_cam, golden["feat_trans_cam"] + pelvis_offset, atol=1e-5)
    to_world = golden["feat_poses_root_world"][0] @ np.swapaxes(golden["feat_poses_root_cam"][:, 0], 1, 2)
    expected_world = golden["feat_trans_world"][0] + np.einsum("fab,fb->fa", to_world, pelvis_offset)
    np.testing.assert_allclose(person.trans_world, expected_world, atol=1e-5)
    np.testing.assert_allclose(person.joints_world[:, 0], person.trans_world, atol=1e-6)
    assert person.track_id == 3 and person.info["flip_test"] == "off"
    video = results.Results(fps=30.0, n_frames=f, width=1920, height=1080, intrinsics=golden["cam_intrinsics"][0, 0],
                            cam_R=np.tile(np.eye(3, dtype=np.float32), (f, 1, 1)), cam_angvel=golden["cam_angvel"][0],
                            camera_source="static", persons={3: person})
    results.validate(video)  # the person fits the results contract


def test_angvel_by_frame_id_reads_the_video_frames_of_the_track(golden, network, body_model):
    n, start = 12, 10
    video_angvel = np.concatenate((np.full((start, 6), 0.3, np.float32), golden["cam_angvel"][0]))
    base = solve_track_wham(network, body_model, **_track(golden, n), settings=OFFICIAL)
    fixed = solve_track_wham(network, body_model, **_track(golden, n, frame_ids=np.arange(start, start + n),
                                                           cam_angvel=video_angvel),
                             settings=WhamSettings(flip_test=False, angvel_by_frame_id=True))
    quirk = solve_track_wham(network, body_model, **_track(golden, n, frame_ids=np.arange(start, start + n),
                                                           cam_angvel=video_angvel), settings=OFFICIAL)
    np.testing.assert_allclose(fixed.pose_world, base.pose_world, atol=1e-6)
    np.testing.assert_allclose(fixed.trans_world, base.trans_world, atol=1e-6)
    np.testing.assert_allclose(quirk.pose_cam, base.pose_cam, atol=1e-6)  # angvel only drives the trajectory
    assert np.abs(quirk.pose_world[:, 0] - base.pose_world[:, 0]).max() > 1e-3
    np.testing.assert_array_equal(fixed.frame_ids, np.arange(start, start + n))


def test_flip_test_merge_is_mirror_symmetric(golden, network, body_model):
    """Merging (A, mirror A) and (mirror A, A) must give mirrored poses, equal betas, swapped contacts."""
    n = 12
    args = _track(golden, n, img_features=None)
    x_m, mask_m = mirror_keypoint_inputs(args["x"], args["mask"])
    bbox_m = args["bbox"].copy()
    bbox_m[:, 0] = args["res"][0] - bbox_m[:, 0]
    pose_m = mirror_pose(torch.from_numpy(args["init_pose"])).numpy()
    mirrored = dict(args, x=x_m, mask=mask_m, bbox=bbox_m, init_pose=pose_m)
    settings = WhamSettings(flip_test=True, angvel_by_frame_id=False)
    a = solve_track_wham(network, body_model, **args, settings=settings)
    b = solve_track_wham(network, body_model, **mirrored, settings=settings)
    plain = solve_track_wham(network, body_model, **args, settings=OFFICIAL)
    back = mirror_pose(torch.from_numpy(b.pose_cam)).numpy()
    # The generated weights give raw 6D outputs of norm ~0.05 with nearly parallel rows, so the
    # Gram–Schmidt decoding amplifies float32 rounding (~1e-8) of the two batch layouts ~1000×.
    np.testing.assert_allclose(back, a.pose_cam, atol=2e-4)
    np.testing.assert_allclose(b.betas, a.betas, atol=1e-5)
    np.testing.assert_allclose(b.contact[:, [2, 3, 0, 1]], a.contact, atol=1e-5)
    assert np.abs(plain.pose_cam - a.pose_cam).max() > 1e-2  # the merge did something
    assert a.info["flip_test"].startswith("on (derived")
    np.testing.assert_allclose(mirror_keypoint_inputs(x_m, mask_m)[0], args["x"])  # mirroring is an involution


def test_flip_skipped_without_mirrored_features(golden, network, body_model):
    with torch.inference_mode():  # the pipeline calls the solver like this
        person = solve_track_wham(network, body_model, **_track(golden, 8), settings=WhamSettings())
    assert person.info["flip_test"].startswith("skipped")
    assert person.pose_cam.shape == (8, 24, 3, 3) and person.info["angvel_index"] == "frame_id"


def test_unusable_device_is_a_clear_error(golden, network, body_model):
    device = "cuda" if not torch.cuda.is_available() else "no-such-device"
    with pytest.raises(InputError, match="device"):
        solve_track_wham(network, body_model, **_track(golden, 4), settings=WhamSettings(device=device))
    assert next(network.parameters()).device.type == "cpu"  # nothing was moved


@pytest.mark.parametrize("change, message", [
    ({"mask": np.zeros((7, 17), bool)}, "mask must have shape"),
    ({"frame_ids": np.array([0, 1, 1, 2, 3, 4, 5, 6, 7, 8])}, "strictly increasing"),
    ({"cam_angvel": np.zeros((5, 6), np.float32)}, "cam_angvel has 5 frames"),
    ({"x": np.full((10, 37), np.nan, np.float32)}, "NaN"),
    ({"init_pose": np.zeros((23, 3, 3))}, "init_pose must have shape"),
    ({"img_features": np.ones((10, 512), np.float32)}, "img_features must have shape"),
])
def test_bad_inputs_raise_input_error(golden, network, body_model, change, message):
    with pytest.raises(InputError, match=message):
        solve_track_wham(network, body_model, **_track(golden, 10, **change), settings=OFFICIAL)


def test_batched_tracks_equal_separate_solves(golden, network, body_model):
    """Several people of one video in one batch (different lengths and starts, one with flip) give
    each person's separate result."""
    from wham_blender.solvers.wham_solver import TrackInputs, solve_tracks_wham

    settings = WhamSettings(flip_test=True, angvel_by_frame_id=True)
    a = _track(golden, 10, img_features=None)
    b = _track(golden, 7, frame_ids=np.arange(3, 10), img_features=golden["img_features"][0, :7])
    batch = solve_tracks_wham(network, body_model, [
        TrackInputs(**{k: a[k] for k in ("x", "mask", "bbox", "frame_ids", "init_pose", "init_betas")}, track_id=1),
        TrackInputs(**{k: b[k] for k in ("x", "mask", "bbox", "frame_ids", "init_pose", "init_betas", "img_features")},
                    track_id=2)], a["cam_angvel"], a["intrinsics"], a["res"], settings=settings)
    alone = [solve_track_wham(network, body_model, **a, settings=settings, track_id=1),
             solve_track_wham(network, body_model, **b, settings=settings, track_id=2)]
    assert [p.track_id for p in batch] == [1, 2] and batch[0].info["batch_rows"] == 3
    assert batch[0].info["flip_test"].startswith("on") and batch[1].info["flip_test"].startswith("skipped")
    # 2e-4: the flip merge decodes ill-conditioned raw 6D of the generated weights (see the flip test).
    for got, want in zip(batch, alone):
        assert got.n_frames == want.n_frames
        for field in ("pose_cam", "pose_world", "betas", "trans_cam", "trans_world", "contact"):
            np.testing.assert_allclose(getattr(got, field), getattr(want, field), atol=2e-4, err_msg=field)
