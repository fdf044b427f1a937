"""The paper's metrics (wham_blender.metrics) on constructed motions with known answers."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wham_blender.training import metrics
from wham_blender.errors import InputError
from wham_blender.body.skeleton import default_rest_joints


def _walk(n=120, seed=0):
    """A skeleton translating forward with a swinging offset per joint, (n, 24, 3) metres."""
    rng = np.random.default_rng(seed)
    rest = default_rest_joints()
    t = np.arange(n)[:, None, None]
    swing = 0.05 * np.sin(t / 5.0 + rng.uniform(0, 6, size=(1, 24, 1)))
    return rest[None] + swing + np.array([0.0, 0.0, 0.03]) * t


def test_identical_motion_scores_zero():
    j = _walk()
    for name, v in metrics.sequence_metrics(j, j, j, j, j[:, 0], j[:, 0], j[:, [7, 8]], j[:, [7, 8]]).items():
        if name in ("Jitter", "FS"):
            continue  # properties of the prediction alone
        assert np.allclose(v, 0.0, atol=1e-6), name


def test_mpjpe_is_root_relative_and_pa_removes_similarity():
    j = _walk()
    R = Rotation.from_euler("y", 30, degrees=True).as_matrix()
    moved = 1.3 * (j @ R.T) + np.array([2.0, 0.5, -1.0])
    assert np.allclose(metrics.pa_mpjpe(moved, j), 0.0, atol=1e-6)
    assert metrics.mpjpe(moved, j).mean() > 10.0
    shifted = j + np.array([0.4, -0.2, 3.0])
    assert np.allclose(metrics.mpjpe(shifted, j), 0.0, atol=1e-9)


def test_mpjpe_in_millimetres():
    j = _walk()
    pred = j.copy()
    pred[:, 5] += np.array([0.0, 0.03, 0.04])  # one knee off by 5 cm
    assert np.allclose(metrics.mpjpe(pred, j, root=0), 50.0 / 24)


def test_accel_error_ignores_constant_velocity_and_is_per_second_squared():
    j = _walk()
    drift = j + np.arange(len(j))[:, None, None] * np.array([0.01, 0.0, 0.0])  # same velocity on every joint
    assert np.allclose(metrics.accel_error(drift, j), 0.0, atol=1e-9)
    bumped = j.copy()
    bumped[60, 3] += np.array([0.0, 0.001, 0.0])  # 1 mm spike on one joint
    err = metrics.accel_error(bumped, j, fps=30.0, root=0)
    # the spike's second difference is -2 mm at frame 60 and +1 mm at its neighbours
    assert np.isclose(err.max(), 0.002 * 900 / 24)


def test_world_metrics_align_first_two_frames_or_whole_chunk():
    j = _walk(250)
    R = Rotation.from_euler("xyz", [5, 40, -3], degrees=True).as_matrix()
    moved = 0.9 * (j @ R.T) + np.array([1.0, 2.0, 3.0])
    w, wa = metrics.world_mpjpe(moved, j)
    assert w.shape == (250,) and np.allclose(w, 0, atol=1e-6) and np.allclose(wa, 0, atol=1e-6)
    drifted = j + np.linspace(0, 1, 250)[:, None, None] * np.array([0.3, 0.0, 0.0])
    w, wa = metrics.world_mpjpe(drifted, j)
    assert w.mean() > wa.mean() > 0  # aligning on two frames leaves the drift; the chunk fit halves it


def test_w_mpjpe_over_start_frames_is_not_held_by_the_first_two_frames():
    j = _walk(n=90)
    bent = j.copy()
    bent[:2, 15] += np.array([0.0, 0.0, 0.15])   # the head 15 cm forward in the first two frames only
    w, _ = metrics.world_mpjpe(bent, j)
    starts = metrics.world_mpjpe_starts(bent, j)
    assert w.mean() > 15.0                        # measured 22: the whole chunk aligned on the two bent frames
    assert starts < 0.2 * w.mean()                # measured 1/6: 1 of the 6 starts (0, 5, ... 25) is the bent one
    assert metrics.world_mpjpe_starts(j, j) < 1e-6
    assert np.isclose(metrics.world_mpjpe_starts(bent, j, share=0.01), w.mean())   # start 0 alone


def test_rte_is_rigid_and_relative_to_path_length():
    j = _walk(100)
    root = j[:, 0]
    R = Rotation.from_euler("y", 70, degrees=True).as_matrix()
    assert np.allclose(metrics.rte(root @ R.T + 5.0, root), 0.0, atol=1e-9)
    scaled = (root - root.mean(0)) * 1.2 + root.mean(0)
    err = metrics.rte(scaled, root)
    assert 0 < err.mean() < 20
    with pytest.raises(InputError, match="does not move"):
        metrics.rte(np.zeros((10, 3)), np.zeros((10, 3)))


def test_jitter_of_cubic_motion():
    t = np.arange(40, dtype=float)
    joints = np.zeros((40, 2, 3))
    joints[..., 0] = (0.001 * t ** 3)[:, None]
    # third difference of 0.001 t³ is 0.006 m/frame³
    assert np.allclose(metrics.jitter(joints, fps=30.0), 0.006 * 30 ** 3 / 10)


def test_foot_sliding_counts_only_true_contacts():
    n = 50
    true = np.zeros((n, 2, 3))
    true[:, 1, 2] = np.arange(n) * 0.05        # second foot swings (5 cm/frame): no contact
    pred = true.copy()
    pred[:, 0, 0] = np.arange(n) * 0.004       # planted foot slides 4 mm/frame
    fs = metrics.foot_sliding(pred, true)
    assert fs.shape == (n - 1,) and np.allclose(fs, 4.0)


def test_camera_rotation_error_reanchors_first_frame():
    rots = Rotation.from_euler("y", np.linspace(0, 90, 30)[:, None], degrees=True).as_matrix()
    offset = Rotation.from_euler("x", 25, degrees=True).as_matrix()
    assert np.allclose(metrics.camera_rotation_error(rots @ offset, rots), 0.0, atol=1e-5)
    wobble = rots @ Rotation.from_euler("z", np.linspace(0, 10, 30)[:, None], degrees=True).as_matrix()
    err = metrics.camera_rotation_error(wobble, rots)
    assert np.isclose(err[-1], 10.0, atol=1e-4)


def test_pool_averages_over_all_frames():
    pooled = metrics.pool([{"MPJPE": np.array([1.0, 1.0, 1.0])}, {"MPJPE": np.array([5.0])}])
    assert pooled["MPJPE"] == 2.0 and np.isnan(pooled["RTE"])


def test_bad_inputs_raise_named_errors():
    with pytest.raises(InputError, match="same shape"):
        metrics.mpjpe(np.zeros((5, 24, 3)), np.zeros((5, 17, 3)))
    with pytest.raises(InputError, match="NaN"):
        metrics.pa_mpjpe(np.full((5, 24, 3), np.nan), np.zeros((5, 24, 3)))
    with pytest.raises(InputError, match="at least 3 frames"):
        metrics.accel_error(np.zeros((2, 24, 3)), np.zeros((2, 24, 3)))
