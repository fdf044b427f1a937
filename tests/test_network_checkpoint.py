"""Official-layout WHAM checkpoints: strict loading, clear errors, no pickled code execution."""
from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from wham_blender.io.checkpoint import load_checkpoint
from wham_blender.errors import InputError, MissingAssetError
from wham_blender.solvers.network import Network
from wham_blender.training.weight_generator import generate_state_dict

SALT = 3


@pytest.fixture(scope="module")
def weights():
    shapes = {k: tuple(v.shape) for k, v in Network().state_dict().items()}
    return {k: torch.from_numpy(v) for k, v in generate_state_dict(shapes, SALT).items()}


def _official(model: dict, **extra) -> dict:
    """The layout lib/core/trainer.py writes, SMPL wrapper buffers included."""
    smpl = {"smpl.betas": torch.zeros(1, 10), "smpl.global_orient": torch.zeros(1, 3),
            "smpl.body_pose": torch.zeros(1, 69), "smpl.parents": torch.arange(24),
            "smpl.J_regressor_wham": torch.full((31, 20), 0.05)}
    return {"epoch": 37, "model": {**model, **smpl}, "performance": np.float64(71.25),
            "optimizer": {"state": {}, "param_groups": [{"lr": 1e-4}]}, **extra}


@pytest.fixture(scope="module")
def official_file(tmp_path_factory, weights):
    path = tmp_path_factory.mktemp("ckpt") / "wham_vit_bedlam_w_3dpw.pth.tar"
    torch.save(_official(weights), path)
    return path


def test_official_layout_loads_strictly(official_file, weights):
    net = Network()
    info = load_checkpoint(official_file, net)
    assert info["n_tensors"] == 83 and info["dropped_smpl_keys"] == 5
    assert info["epoch"] == 37 and info["performance"] == 71.25 and len(info["sha256"]) == 64
    for key, value in net.state_dict().items():
        assert torch.equal(value, weights[key]), key


def test_missing_unexpected_and_misshaped_keys_are_listed(tmp_path, weights):
    broken = dict(weights)
    del broken["integrator.layer2.bias"]
    broken["motion_encoder.extra_head.weight"] = torch.zeros(3)
    broken["trajectory_refiner.refiner.declayer1.bias"] = torch.zeros(4)
    path = tmp_path / "broken.pth.tar"
    torch.save(_official(broken), path)
    net = Network()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    with pytest.raises(InputError) as err:
        load_checkpoint(path, net)
    msg = str(err.value)
    assert "missing keys (1): integrator.layer2.bias" in msg
    assert "unexpected keys (1): motion_encoder.extra_head.weight" in msg
    assert "trajectory_refiner.refiner.declayer1.bias (4,) != (3,)" in msg
    assert all(torch.equal(v, before[k]) for k, v in net.state_dict().items())  # untouched


def test_other_models_checkpoint_is_rejected_with_key_listing(tmp_path):
    path = tmp_path / "hmr2a.ckpt"
    torch.save({"state_dict": {"backbone.patch_embed.proj.weight": torch.zeros(2, 2)}}, path)
    with pytest.raises(InputError, match="expected the official layout with a 'model' entry, got state_dict"):
        load_checkpoint(path, Network())


def test_truncated_and_absent_files(tmp_path, official_file):
    data = official_file.read_bytes()
    cut = tmp_path / "cut.pth.tar"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="not a readable PyTorch checkpoint"):
        load_checkpoint(cut, Network())
    with pytest.raises(MissingAssetError, match="wham_vit_bedlam_w_3dpw.pth.tar"):
        load_checkpoint(tmp_path / "nothing.pth.tar", Network())


class _Exploit:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_pickled_code_is_refused_and_never_runs(tmp_path, weights):
    marker = tmp_path / "pwned"
    small = {"mask_embedding": weights["mask_embedding"]}
    path = tmp_path / "evil.pth.tar"
    torch.save({"model": small, "epoch": _Exploit(marker)}, path)
    with pytest.raises(InputError, match="refused to load"):
        load_checkpoint(path, Network())
    assert not marker.exists()


def test_build_wham_from_user_folders(tmp_path, weights):
    """Checkpoint + SMPL pickle + regressor .npy files side by side, as the user installs them."""
    from conftest import shared_path
    from wham_blender.solvers.wham_solver import build_wham

    golden = shared_path("golden")
    folder = tmp_path / "body_models"
    folder.mkdir()
    (folder / "SMPL_NEUTRAL.pkl").write_bytes((golden / "smpl_synthetic.pkl").read_bytes())
    with np.load(golden / "smpl_synthetic.npz") as npz:
        regs = {name: npz[name] for name in ("J_regressor_wham", "J_regressor_feet")}
    for name, reg in regs.items():
        np.save(folder / f"{name}.npy", reg)
    model = dict(weights) | {f"smpl.{name}": torch.from_numpy(reg) for name, reg in regs.items()}
    ckpt = tmp_path / "wham_vit_w_3dpw.pth.tar"
    torch.save({"epoch": 1, "model": model}, ckpt)
    net, body_model, info = build_wham(ckpt, folder)
    assert info["regressors_match"] == {"J_regressor_wham": True, "J_regressor_feet": True}
    assert torch.equal(net.state_dict()["integrator.layer3.bias"], weights["integrator.layer3.bias"])
    assert body_model.has_wham_regressors and not net.training
