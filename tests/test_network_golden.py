"""Golden equivalence: our WHAM forward vs. the official code's stored outputs.

For every ``../shared/golden/wham_golden_*.npz`` (globbed, so new sets can be dropped in) the
weights are regenerated with the golden SplitMix64 generator (salt from the file, every
``override_<key>`` applied), the synthetic SMPL model is loaded, and both stored runs
(``feat_`` with image features, ``nofeat_`` keypoint-only) are compared key by key with the
tolerances of ../shared/golden/README.md §7.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from conftest import SHARED, shared_path
from wham_blender.body.lbs import BodyModel
from wham_blender.body.smpl import load_smpl
from wham_blender.solvers.network import Network
from wham_blender.training.weight_generator import generate_state_dict, overrides_from_npz

GOLDEN_DIR = SHARED / "golden"
GOLDEN_FILES = sorted(GOLDEN_DIR.glob("wham_golden_*.npz")) if GOLDEN_DIR.is_dir() else []
RUNS = ("feat_", "nofeat_")
# README §7, main (ill-conditioned) files: keys that inherit the float32 noise of the official
# feet computation (trans_cam hundreds of metres behind the camera).
FEET_NOISE_TOL = 2e-3
REFINED_TOL = 1e-4
REFINED_KEYS = {"poses_root_world", "poses_root_r6d_refined", "vel_root_refined", "trans_world"}
BASE_TOL = 1e-5
# trans_cam beyond this depth makes the official float32 feet noisy (README §6).
WELL_CONDITIONED_DEPTH = 100.0


def tolerance(key: str, well_conditioned: bool) -> tuple[float, float]:
    """(atol, rtol) for one stored output key."""
    feet_tol = BASE_TOL if well_conditioned else FEET_NOISE_TOL
    if key == "trans_cam":
        return (BASE_TOL, BASE_TOL)
    if key == "feet":
        return (feet_tol, 0.0)
    if key == "aux_refiner_in_feat":  # its last 12 columns are feet velocities × 30
        return (30.0 * feet_tol, 0.0)
    if key in REFINED_KEYS and not well_conditioned:
        return (REFINED_TOL, 0.0)
    return (BASE_TOL, 0.0)


@pytest.fixture(scope="module")
def body_model():
    return BodyModel(load_smpl(shared_path("golden", "smpl_synthetic.npz")))


@functools.lru_cache(maxsize=2)
def _base_weights(salt: int) -> dict:
    shapes = {k: tuple(v.shape) for k, v in Network().state_dict().items()}
    return generate_state_dict(shapes, salt)


def golden_network(golden) -> Network:
    weights = dict(_base_weights(int(golden["salt"])))
    for key, value in overrides_from_npz(golden).items():
        if key not in weights or weights[key].shape != value.shape:
            raise AssertionError(f"override_{key} does not name a network tensor of that shape")
        weights[key] = value.astype(np.float32)
    net = Network().eval()
    net.load_state_dict({k: torch.from_numpy(v) for k, v in weights.items()}, strict=True)
    return net


def run_golden(net, body_model, golden, with_features: bool) -> dict:
    return net(golden["x"], (golden["init_kp"], golden["init_smpl"]),
               golden["img_features"] if with_features else None, mask=golden["mask"],
               init_root=golden["init_root"], cam_angvel=golden["cam_angvel"],
               cam_intrinsics=golden["cam_intrinsics"], bbox=golden["bbox"], res=golden["res"],
               return_y_up=True, body_model=body_model, return_aux=True)


@pytest.mark.parametrize("path", GOLDEN_FILES or [None], ids=lambda p: p.name if p else "absent")
def test_golden_outputs_match_official(path, body_model):
    if path is None:
        shared_path("golden", "wham_golden_public.npz")  # skips with a clear message
        pytest.skip("no wham_golden_*.npz in ../shared/golden")
    torch.set_num_threads(min(2, torch.get_num_threads()))
    with np.load(path) as npz:
        golden = {k: npz[k] for k in npz.files}
    net = golden_network(golden)
    failures, compared = [], 0
    for prefix in RUNS:
        stored = {k[len(prefix):]: v for k, v in golden.items() if k.startswith(prefix)}
        if not stored:
            continue
        depth = np.abs(stored["trans_cam"][:, 2]).max() if "trans_cam" in stored else np.inf
        well_conditioned = depth < WELL_CONDITIONED_DEPTH
        out = run_golden(net, body_model, golden, with_features=prefix == "feat_")
        for key, expected in stored.items():
            if key not in out:
                failures.append(f"{prefix}{key}: not produced")
                continue
            got = out[key].detach().cpu().numpy()
            if got.shape != expected.shape:
                failures.append(f"{prefix}{key}: shape {got.shape} != {expected.shape}")
                continue
            atol, rtol = tolerance(key, well_conditioned)
            err = np.abs(got.astype(np.float64) - expected)
            excess = err - (atol + rtol * np.abs(expected))
            compared += 1
            if not np.all(np.isfinite(got)) or excess.max() > 0:
                failures.append(f"{prefix}{key}: max |diff| {err.max():.3g} > atol {atol:g} + rtol {rtol:g}")
    assert compared >= 40, f"only {compared} stored outputs were compared in {path.name}"
    assert not failures, f"{path.name}:\n" + "\n".join(failures)


def test_golden_inputs_are_not_modified(body_model):
    path = shared_path("golden", "wham_golden_public_saneheads.npz")
    with np.load(path) as npz:
        golden = {k: npz[k] for k in npz.files}
    x = torch.from_numpy(golden["x"].copy())
    net = golden_network(golden)
    short = {k: (v[:, :6] if k in ("x", "mask", "bbox", "cam_angvel", "img_features") else v)
             for k, v in golden.items()}
    out = net(x[:, :6], (short["init_kp"], short["init_smpl"]), short["img_features"], mask=short["mask"],
              init_root=short["init_root"], cam_angvel=short["cam_angvel"], body_model=body_model)
    assert torch.equal(x, torch.from_numpy(golden["x"]))  # official forward masks x in place; ours must not
    assert out["pose"].shape == (1, 6, 144) and "trans_cam" not in out  # no bbox/res/K → no trans_cam
