"""Structure of the WHAM network and the behaviour of its building blocks."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch

from conftest import shared_path
from wham_blender.errors import InputError
from wham_blender.solvers.network import Network, rollout, weak_perspective_to_translation
from wham_blender.solvers.network_modules import Integrator, NeuralInitialization, Regressor
from wham_blender.body.rotations_torch import axis_angle_to_matrix, matrix_to_rotation_6d
from wham_blender.training.weight_generator import generate_state_dict, generate_tensor, key_seed, uniform01

# Parameter counts per module, spec §2.4.
SPEC_MODULE_PARAMS = {"mask_embedding": 34, "motion_encoder": 12_009_011, "trajectory_decoder": 7_652_868,
                      "integrator": 3_252_787, "motion_decoder": 14_765_399, "trajectory_refiner": 4_354_569}


@pytest.fixture(scope="module")
def network():
    torch.set_num_threads(min(2, torch.get_num_threads()))
    return Network().eval()


def test_state_dict_has_the_83_official_tensors(network):
    sd = network.state_dict()
    assert len(sd) == 83
    assert sum(v.numel() for v in sd.values()) == sum(SPEC_MODULE_PARAMS.values()) == 42_034_668
    for module, count in SPEC_MODULE_PARAMS.items():
        assert sum(v.numel() for k, v in sd.items() if k.split(".")[0] == module) == count, module
    assert not any(k.startswith("smpl.") for k in sd)


def test_state_dict_keys_shapes_and_order_equal_golden_table(network):
    readme = shared_path("golden", "README.md").read_text()
    rows = re.findall(r"^\| (\d+) \| `([^`]+)` \| \(([\d, ]+)\) \| (\d+) \|$", readme, re.M)
    assert len(rows) == 83
    expected = [(key, tuple(int(s) for s in shape.replace(" ", "").strip(",").split(","))) for _, key, shape, _ in rows]
    got = [(k, tuple(v.shape)) for k, v in network.state_dict().items()]
    assert got == expected


def test_generator_reproduces_readme_check_values(network):
    readme = shared_path("golden", "README.md").read_text()
    checks = json.loads(re.search(r"last value of some tensors: (\{.*\})", readme).group(1))
    shapes = {k: tuple(v.shape) for k, v in network.state_dict().items()}
    for key, values in checks.items():
        flat = generate_tensor(key, shapes[key], salt=0).ravel()
        assert [float(v) for v in flat[:3]] == [float(v) for v in values[:3]], key
        assert float(flat[-1]) == float(values[3].split("=")[1]), key
    total = re.search(r"sum over all 83 tensors \(float64 accumulation\) = ([\d.]+), sum of absolute values = ([\d.]+)", readme)
    weights = generate_state_dict(shapes, salt=0)
    assert sum(float(v.sum(dtype=np.float64)) for v in weights.values()) == pytest.approx(float(total.group(1)), abs=5e-7)
    assert sum(float(np.abs(v).sum(dtype=np.float64)) for v in weights.values()) == pytest.approx(float(total.group(2)), abs=5e-3)


def test_generator_matches_scalar_splitmix64():
    """The vectorised generator equals a pure-integer scalar SplitMix64 at scattered indices."""
    mask = (1 << 64) - 1

    def scalar(seed, i):
        z = (seed + (i + 1) * 0x9E3779B97F4A7C15) & mask
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
        return ((z ^ (z >> 31)) >> 11) / 2.0 ** 53

    for salt in (0, 7):
        seed = key_seed("motion_decoder.regressor.rnn.weight_hh_l2", salt)
        u = uniform01(seed, 5_000_001)
        for i in (0, 1, 4_194_303, 4_194_304, 5_000_000):  # across the internal chunk boundary
            assert u[i] == scalar(seed, i)


def test_fast_autoregressive_loop_equals_stepwise_lstm_calls():
    """The precomputed-projection loop equals calling the LSTM one frame at a time (the official way)."""
    torch.manual_seed(0)
    reg = Regressor(in_dim=5, hid_dim=7, out_dims=[4, 2], init_dim=4, n_layers=3).eval()
    for p in reg.parameters():
        p.data.uniform_(-0.5, 0.5)
    b, f = 2, 9
    feats, fb0 = torch.randn(b, f, 5), torch.randn(b, 4)
    state = (torch.randn(3, b, 7), torch.randn(3, b, 7))
    with torch.no_grad():
        known = torch.cat((feats, torch.zeros(b, f, 4)), dim=-1)
        hidden, fed = reg.run_autoregressive(known, slice(5, 9), fb0, 0, state)
        # The explicit-gates path (used on CUDA) gives the same values.
        hidden2, fed2 = reg.run_autoregressive(known, slice(5, 9), fb0, 0, state, fused_first_layer=False)
        ref_hidden, ref_fed, prev, st = [], [], fb0[:, None], state
        for t in range(f):
            (out0, _), h, st = reg(feats[:, t:t + 1], [prev], st)
            ref_hidden.append(h)
            ref_fed.append(out0)
            prev = out0
    torch.testing.assert_close(hidden, torch.cat(ref_hidden, 1), atol=1e-6, rtol=0)
    torch.testing.assert_close(fed, torch.cat(ref_fed, 1), atol=1e-6, rtol=0)
    torch.testing.assert_close(hidden2, hidden, atol=1e-6, rtol=0)
    torch.testing.assert_close(fed2, fed, atol=1e-6, rtol=0)


def test_neural_init_layout_is_h_layers_then_c_layers():
    init = NeuralInitialization(in_dim=3, hid_dim=4, n_layers=3)
    with torch.no_grad():
        x = torch.randn(2, 1, 3)
        flat = init.linear3(init.relu2(init.linear2(init.relu1(init.linear1(x)))))[:, 0]
        h0, c0 = init(x)
    assert h0.shape == c0.shape == (3, 2, 4)
    torch.testing.assert_close(h0[1, 0], flat[0, 4:8])
    torch.testing.assert_close(c0[2, 1], flat[1, 20:24])


def test_integrator_residual_only_for_features_without_zeros():
    torch.manual_seed(1)
    integ = Integrator(in_channel=6 + 4, out_channel=6, hid_channel=8).eval()
    x = torch.randn(2, 3, 6)
    feat = torch.randn(2, 3, 4)
    feat[1, 2, 3] = 0.0  # one exact zero anywhere disables the residual for that sequence
    with torch.no_grad():
        out = integ(x, feat)
        mlp = integ.layer3(torch.relu(integ.layer2(torch.relu(integ.layer1(torch.cat((x, feat), -1))))))
    torch.testing.assert_close(out[0], mlp[0] + x[0])
    torch.testing.assert_close(out[1], mlp[1])


def test_mask_embedding_replaces_masked_coordinates(network):
    with torch.no_grad():
        network.mask_embedding.copy_(torch.arange(34.0).reshape(1, 1, 17, 2))
        x = torch.randn(1, 4, 37)
        mask = torch.zeros(1, 4, 17, dtype=torch.bool)
        mask[0, 2, 5] = True
        out = network.mask_keypoints(x, mask)
        network.mask_embedding.zero_()
    expected = x.clone()
    expected[0, 2, 10:12] = torch.tensor([10.0, 11.0])
    torch.testing.assert_close(out, expected)


def test_rollout_rotates_each_velocity_by_the_previous_orientation():
    rz = axis_angle_to_matrix(torch.tensor([0.0, 0.0, np.pi / 2]))
    roots = torch.stack([rz, torch.eye(3), torch.eye(3)])[None]
    vel = torch.tensor([[[1.0, 0, 0], [1.0, 0, 0]]])
    orient, trans = rollout(matrix_to_rotation_6d(roots), vel)
    torch.testing.assert_close(orient[0], roots[0, 1:])
    torch.testing.assert_close(trans[0], torch.tensor([[0.0, 1.0, 0.0], [1.0, 1.0, 0.0]]), atol=1e-6, rtol=0)


def test_weak_perspective_translation_projects_hip_to_bbox_centre():
    """With tx = ty = 0 the hip centre projects exactly onto the bbox centre (principal point = image centre)."""
    cam = torch.tensor([[[0.9, 0.0, 0.0], [1.1, 0.0, 0.0]]])
    bbox = torch.tensor([[[700.0, 300.0, 2.0], [1500.0, 800.0, 3.5]]])
    res, focal = torch.tensor([[1920.0, 1080.0]]), torch.tensor([[2000.0]])
    t = weak_perspective_to_translation(cam, bbox, res, focal)[0]
    u = focal[0] * t[:, 0] / t[:, 2] + 960.0
    v = focal[0] * t[:, 1] / t[:, 2] + 540.0
    torch.testing.assert_close(torch.stack((u, v), -1), bbox[0, :, :2])
    torch.testing.assert_close(t[:, 2], 2 * 2000.0 / (cam[0, :, 0] * bbox[0, :, 2] * 200.0))


def test_forward_rejects_bad_inputs_with_clear_errors(network):
    x = torch.zeros(1, 5, 37)
    inits = (torch.zeros(1, 1, 88), torch.zeros(1, 1, 24, 6))
    with pytest.raises(InputError, match="body model"):
        network(x, inits, init_root=torch.zeros(1, 1, 6))
    network.smpl = torch.nn.Identity()  # only reached after input validation
    try:
        with pytest.raises(InputError, match=r"x must be \(B, F≥1, 37\)"):
            network(torch.zeros(1, 5, 36), inits, init_root=torch.zeros(1, 1, 6))
        with pytest.raises(InputError, match="init_root"):
            network(x, inits)
        with pytest.raises(InputError, match="cam_angvel"):
            network(x, inits, init_root=torch.zeros(1, 1, 6), cam_angvel=torch.zeros(1, 3, 6))
        with pytest.raises(InputError, match=r"init_kp must have shape \(1, 1, 88\)"):
            network(x, (torch.zeros(1, 1, 87), inits[1]), init_root=torch.zeros(1, 1, 6))
        with pytest.raises(InputError, match="img_features"):
            network(x, inits, torch.ones(1, 5, 512), init_root=torch.zeros(1, 1, 6))
    finally:
        network.smpl = None


def test_exact_float32_forces_and_restores_matmul_precision():
    from wham_blender.solvers.network import exact_float32

    before = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision("high")
    try:
        with exact_float32():
            assert torch.get_float32_matmul_precision() == "highest"
            assert torch.backends.cudnn.allow_tf32 is False
        assert torch.get_float32_matmul_precision() == "high"
    finally:
        torch.set_float32_matmul_precision(before)
