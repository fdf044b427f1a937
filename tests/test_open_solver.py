"""The shipped open WHAM weights and the open solver on a held-out clip (real network forward)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import shared_path

from wham_blender.training import retarget as cmu_retarget

from wham_blender.training import metrics

from wham_blender.io import results

from wham_blender.training import synthetic
from wham_blender.errors import InputError, MissingAssetError
from wham_blender.solvers.open_model import angvel_6d
from wham_blender.solvers.open_solver import DEFAULT_WEIGHTS, load_open_model, solve_track_open, track_rotations

SHIPPED = DEFAULT_WEIGHTS.is_file()
needs_weights = pytest.mark.skipif(not SHIPPED, reason="wham_blender/models/open_wham.pt is not shipped yet")

# One torch thread: on the shared 2-core machine two threads are several times slower.
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def walk():
    """Held-out walk 007_03 as a fixed-seed synthetic benchmark sequence."""
    return synthetic.benchmark_sequence(cmu_retarget.load_cmu_motion(shared_path("data", "cmu", "007", "007_03.bvh")), 0)


@needs_weights
def test_shipped_weights_are_small_documented_and_load_safely():
    assert DEFAULT_WEIGHTS.stat().st_size <= 20 * 1024 * 1024
    meta = json.loads(DEFAULT_WEIGHTS.with_suffix(".json").read_text())
    for key in ("network", "train", "seed", "data_hash", "train_clips", "metrics_held_out"):
        assert key in meta, key
    assert not set(meta["train_clips"]) & set(cmu_retarget.HELD_OUT)
    state = torch.load(DEFAULT_WEIGHTS, weights_only=True)
    assert all(torch.isfinite(v).all() for v in state.values())
    model, _, sha = load_open_model()
    assert len(sha) == 64 and not model.training


@needs_weights
def test_held_out_walk_gives_plausible_motion(walk):
    person = solve_track_open(walk["track"], walk["cam_R_true"], walk["K"], 30.0, width=1920, height=1080)
    n = len(walk["x"])
    res = results.Results(fps=30.0, n_frames=n, width=1920, height=1080, intrinsics=walk["K"].astype(np.float32),
                          cam_R=walk["cam_R_true"].astype(np.float32), cam_angvel=np.zeros((n, 6), np.float32),
                          camera_source="truth", persons={0: person})
    results.validate(res)  # the contract's shapes, dtypes and finiteness
    assert person.model == "open_wham" and len(person.weights_sha256) == 64
    # plausibility, not a stored number: rotations are rotations, bones keep their length
    R = person.pose_cam.astype(np.float64)
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-4)
    scores = metrics.score_person(person, walk)
    assert np.mean(scores["PA-MPJPE"]) < 250.0           # a body, not noise (T-pose ≈ 300+ mm)
    assert np.all((person.contact >= 0) & (person.contact <= 1))
    assert np.mean(person.contact) > 0.15                # a walk keeps some foot on the ground


@needs_weights
@pytest.mark.xfail(reason="the shipped weights have not learned the root velocity yet: the walk covers "
                          "0.6 m of 3.4 m (docs/stage-solvers.md, known limitations)", strict=True)
def test_held_out_walk_travels(walk):
    person = solve_track_open(walk["track"], walk["cam_R_true"], walk["K"], 30.0, width=1920, height=1080)
    true_path = np.linalg.norm(walk["world_pelvis"][-1] - walk["world_pelvis"][0])
    pred_path = np.linalg.norm(person.trans_world[-1] - person.trans_world[0])
    assert true_path > 2.0 and 0.3 * true_path < pred_path < 2.0 * true_path   # it walks somewhere


def test_missing_weights_name_the_file(tmp_path, walk):
    with pytest.raises(MissingAssetError, match="open_wham.pt"):
        solve_track_open(walk["track"], walk["cam_R_true"], walk["K"], 30.0, weights=tmp_path / "open_wham.pt")


def test_bad_inputs_raise_before_any_work(walk):
    track = walk["track"]
    bad = synthetic.SyntheticTrack(0, track.frame_ids, track.keypoints[:, :5], track.bbox, None)
    with pytest.raises(InputError, match="keypoints"):
        solve_track_open(bad, walk["cam_R_true"], walk["K"], 30.0)
    with pytest.raises(InputError, match="fps"):
        solve_track_open(track, walk["cam_R_true"], walk["K"], 0.0)
    with pytest.raises(InputError, match="cam_R"):
        solve_track_open(track, np.eye(3), walk["K"], 30.0)
    with pytest.raises(InputError, match="past the camera"):
        solve_track_open(track, walk["cam_R_true"][:10], walk["K"], 30.0)
    with pytest.raises(InputError, match="intrinsics"):
        solve_track_open(track, walk["cam_R_true"], np.eye(2), 30.0)


def test_contract_angular_velocity_integrates_back_to_rotations(walk):
    R = walk["cam_R_true"]
    # the contract's encoding (spec §3.5): entry t = 6D(R_t R_{t+1}ᵀ) − I, × fps
    av = angvel_6d(torch.as_tensor(R[:-1]), torch.as_tensor(R[1:]), scale=30.0).numpy()
    av = np.concatenate((av, av[-1:]))
    ids = np.arange(len(R))
    rebuilt = track_rotations(None, ids, av, fps=30.0)
    expected = R @ R[0].T  # world anchored at the first camera
    assert np.allclose(rebuilt, expected, atol=1e-3)
    assert np.allclose(track_rotations(None, ids), np.eye(3))
