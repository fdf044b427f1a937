"""The open WHAM network (wham_blender.open_model) and its trainer on real synthetic batches."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import shared_path
from scipy.spatial.transform import Rotation

from wham_blender.body import kinematics
from wham_blender.training import retarget as cmu_retarget

from wham_blender.body import skeleton

from wham_blender.training import synthetic
from wham_blender.solvers.open_model import (Kinematics, OpenWham, OpenWhamConfig, Regressor, angvel_6d, blind_init,
                                     matrix_to_6d, reset_velocity, roll_out, rot6d_to_matrix)
from wham_blender.training.trainer import LOSS_WEIGHTS, TrainConfig, forward_batch, losses, to_torch, train

TINY = OpenWhamConfig(d_embed=32, n_layers=2, d_refiner=32, refiner_layers=1)

# One torch thread: on the shared 2-core machine two threads are several times slower.
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def sampler():
    clip = cmu_retarget.load_cmu_motion(shared_path("data", "cmu", "005", "005_03.bvh"), fps=60.0)
    # short windows keep the test quick; the trainer's own default is the paper's 81 frames
    return synthetic.WindowSampler([synthetic.MotionArrays.from_motion(clip)], synthetic.SyntheticSettings(window=24))


def test_6d_round_trip_and_angvel_of_static_camera():
    R = torch.as_tensor(Rotation.random(50, random_state=0).as_matrix(), dtype=torch.float32)
    assert torch.allclose(rot6d_to_matrix(matrix_to_6d(R)), R, atol=1e-5)
    assert torch.allclose(angvel_6d(R, R), torch.zeros(50, 6), atol=1e-5)


def test_step_matches_the_lstm_on_one_frame():
    torch.manual_seed(0)
    reg = Regressor(20, (3, 5), 16, 2, dropout=0.3).eval()
    x = torch.randn(4, 20)
    h = (torch.randn(2, 4, 16), torch.randn(2, 4, 16))
    (a, b), out, (hs, cs) = reg.step(x, h)
    (a2, b2), out2, (h2, c2) = reg(x[:, None], h)
    assert torch.allclose(a, a2[:, 0], atol=1e-6) and torch.allclose(b, b2[:, 0], atol=1e-6)
    assert torch.allclose(torch.stack(hs), h2, atol=1e-6) and torch.allclose(torch.stack(cs), c2, atol=1e-6)


def test_torch_kinematics_match_the_skeleton_module():
    rot = Rotation.random(3 * 24, random_state=1).as_matrix().reshape(3, 24, 3, 3)
    joints, sites, _ = Kinematics()(torch.as_tensor(rot, dtype=torch.float32))
    rest = skeleton.default_rest_joints()
    glob, ref = skeleton.forward_kinematics(rot, rest, np.zeros((3, 3)))
    assert np.allclose(joints.numpy(), ref, atol=1e-5)
    ref_sites = kinematics.sites_from_joints(ref, glob, rest)
    assert np.allclose(sites.numpy(), ref_sites, atol=1e-5)


def test_roll_out_uses_the_previous_orientation():
    init = torch.eye(3)[None]
    turn = torch.as_tensor(Rotation.from_euler("y", 90, degrees=True).as_matrix(), dtype=torch.float32)
    roots = torch.stack((turn, turn))[None]
    vel = torch.tensor([[[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]])
    out = roll_out(roots, init, vel)
    assert torch.allclose(out[0, 0], torch.tensor([0.0, 0.0, 1.0]))        # init orientation
    assert torch.allclose(out[0, 1], torch.tensor([1.0, 0.0, 1.0]), atol=1e-6)  # turned one


def test_velocity_reset_cancels_a_planted_foot_sliding():
    F = 6
    roots = torch.eye(3).repeat(1, F, 1, 1)
    vel = torch.tensor([0.0, 0.0, 0.05]).repeat(1, F, 1)
    feet = torch.zeros(1, F, 4, 3)
    feet[0, :, 0, 2] = -0.05 * torch.arange(F)   # the body passes over a planted heel
    contact = torch.zeros(1, F, 4)
    contact[0, :, 0] = 1.0
    reset = reset_velocity(roots, vel, feet, contact)
    assert torch.allclose(reset[0, 1:], vel[0, 1:], atol=1e-4)  # consistent: nothing to remove
    feet[0, :, 0, 2] = 0.0                                         # now the heel rides along: sliding
    reset = reset_velocity(roots, vel, feet, contact)
    assert torch.allclose(reset[0, 1:], torch.zeros(F - 1, 3), atol=1e-4)
    none = reset_velocity(roots, vel, feet, torch.zeros(1, F, 4))
    assert torch.equal(none, vel)


def test_forward_shapes_and_blind_init():
    model = OpenWham(TINY).eval()
    B, F = 2, 9
    kp, pose = blind_init(B)
    assert kp.shape == (B, 51) and pose.shape == (B, 24, 6)
    out = model(torch.zeros(B, F, 37), torch.zeros(B, F, 17, dtype=torch.bool), torch.cat((kp, torch.zeros(B, 37)), -1),
                pose, matrix_to_6d(torch.eye(3)).repeat(B, 1), torch.zeros(B, F, 6),
                torch.tensor([500.0, 400.0, 3.0]).repeat(B, F, 1), torch.full((B,), 1400.0),
                torch.tensor([[1000.0, 800.0]]).repeat(B, 1))
    assert out["pose"].shape == (B, F, 24, 3, 3) and out["trans_world"].shape == (B, F, 3)
    assert out["contact"].shape == (B, F, 4) and out["trans_cam"].shape == (B, F, 3)
    assert all(torch.isfinite(v).all() for v in out.values())


def test_camera_implied_world_root(sampler):
    """root_from_camera: with the decoder's correction at zero, the world root is exactly the
    motion decoder's camera-frame root turned into the world by the camera the angular velocity
    integrates to (from the init frame's Γc Γwᵀ), so the network implies the fed camera."""
    torch.manual_seed(0)
    model = OpenWham(OpenWhamConfig(**{**TINY.to_dict(), "root_from_camera": True})).eval()
    head = model.trajectory_decoder.regressor.declayer1
    torch.nn.init.zeros_(head.weight)
    torch.nn.init.zeros_(head.bias)
    b = to_torch(sampler.batch(np.random.default_rng(1), 3), "cpu")
    with torch.no_grad():
        out = forward_batch(model, b)
    y = torch.diag(torch.tensor([1.0, -1.0, -1.0]))
    w2c = b["cam_R"] @ y                                     # the true y-down world → camera
    implied = out["pose"][:, :, 0] @ out["root_world0"].transpose(-1, -2)
    assert torch.allclose(implied, w2c, atol=1e-4)
    # a static camera (angular velocity 0) keeps the init frame's camera
    b["cam_angvel"] = torch.zeros_like(b["cam_angvel"])
    with torch.no_grad():
        out = forward_batch(model, b)
    implied = out["pose"][:, :, 0] @ out["root_world0"].transpose(-1, -2)
    assert torch.allclose(implied, (b["cam_R_init"] @ y)[:, None].expand_as(implied), atol=1e-4)


def test_a_few_training_steps_reduce_the_loss(sampler):
    torch.manual_seed(0)
    model = OpenWham(TINY)
    batch = to_torch(sampler.batch(np.random.default_rng(0), 4), "cpu")
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    history = []
    for _ in range(10):
        terms = losses(model, forward_batch(model, batch), batch)
        total = sum(LOSS_WEIGHTS[k] * v for k, v in terms.items())
        opt.zero_grad()
        total.backward()
        opt.step()
        history.append(float(total.detach()))
    assert np.all(np.isfinite(history))
    assert history[-1] < 0.8 * history[0]


def test_train_command_writes_loadable_weights(tmp_path):
    from wham_blender.solvers.open_solver import load_open_model

    cfg = TrainConfig(steps=3, batch=2, log_every=1, save_every=5, model=TINY.to_dict(), synthetic={"window": 16})
    meta = train(0, cfg, tmp_path, shared_path("data", "cmu"), evaluate=False, log=lambda *_: None,
                 clips=["005_03", "006_01"], stop_after=2)
    assert meta["steps_done"] == 2 and len(meta["data_hash"]) == 64
    assert meta["train"]["steps"] == 3 and meta["train_clips"] == ["005_03", "006_01"]
    assert not set(meta["train_clips"]) & set(cmu_retarget.HELD_OUT)
    saved = json.loads((tmp_path / "open_wham.json").read_text())
    assert saved["network"] == TINY.to_dict() and saved["seed"] == 0
    model, meta2, sha = load_open_model(tmp_path / "open_wham.pt")
    assert isinstance(model, OpenWham) and len(sha) == 64 and meta2["data_hash"] == meta["data_hash"]


def test_bad_training_config_is_named(tmp_path):
    from wham_blender.errors import InputError, MissingAssetError

    with pytest.raises(MissingAssetError, match="not found"):
        TrainConfig.load(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"stepz": 3}))
    with pytest.raises(InputError, match="unknown keys"):
        TrainConfig.load(bad)
