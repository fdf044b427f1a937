"""Training-data augmentations of the open WHAM (synthetic.py): mirror, speed, bodies, focal spread,
detector dropouts — shapes and the invariants each must keep. Real retargeted CMU motion."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import shared_path

from wham_blender.body import skeleton
from wham_blender.body.kinematics import contact_labels
from wham_blender.training import retarget, synthetic

ON = replace(synthetic.SyntheticSettings(), mirror_prob=0.5, height_min=1.5, height_max=1.95, bone_std=0.04,
             focal_min=0.55, focal_max=1.25, dropout_prob=0.3, still_keep=0.3)


@pytest.fixture(scope="module")
def walk():
    """Training walk 002_01 (subject 2), kept at 60 fps as the trainer keeps it."""
    m = retarget.load_cmu_motion(shared_path("data", "cmu", "002", "002_01.bvh"), fps=60.0)
    return synthetic.MotionArrays.from_motion(m)


def _window(walk, speed=1.0, n=82):
    return synthetic.resample(walk, 10 + speed * 2 * np.arange(n))


def _path(p):
    return float(np.linalg.norm(np.diff(p[:, [0, 2]], axis=0), axis=-1).sum())


def test_mirror_is_a_valid_mirror_image(walk):
    w = _window(walk)
    m = synthetic.mirror_motion(w)
    # FK of the mirrored rotations on the (symmetric) skeleton gives the mirrored joints
    _, joints = skeleton.forward_kinematics(m["local_rot"], walk.rest_joints, m["root_pos"])
    assert np.abs(joints - m["joints"]).max() < 1e-3
    assert np.allclose(np.linalg.det(m["local_rot"]), 1.0)
    # twice is the identity; the path keeps its length; heights do not change
    back = synthetic.mirror_motion(m)
    assert all(np.allclose(back[k], w[k]) for k in ("local_rot", "root_pos", "coco", "sites", "joints"))
    assert _path(m["root_pos"]) == pytest.approx(_path(w["root_pos"]))
    assert np.allclose(m["joints"][..., 1], w["joints"][:, list(synthetic.SMPL_MIRROR), 1])
    # the left foot's contacts become the right foot's
    assert np.allclose(contact_labels(m["sites"], 30.0), contact_labels(w["sites"], 30.0)[:, [2, 3, 0, 1]])
    # a walk turning left turns right in the mirror (heading change flips sign)
    head = lambda r: np.unwrap(np.arctan2(r[:, 0, 0, 2], r[:, 0, 2, 2]))  # noqa: E731
    assert np.allclose(head(m["local_rot"]) - head(m["local_rot"])[0], -(head(w["local_rot"]) - head(w["local_rot"])[0]),
                       atol=1e-6)


@pytest.mark.parametrize("speed", [0.5, 1.5])
def test_speed_change_keeps_the_path_length(walk, speed):
    """The same stretch of the clip played at another speed: fewer or more frames, the same path."""
    span = 120.0  # source frames
    slow = synthetic.resample(walk, 10 + np.arange(0, span + 1e-9, speed * 2))
    full = synthetic.resample(walk, 10 + np.arange(0, span + 1))
    assert len(slow["root_pos"]) == int(span / (speed * 2)) + 1
    assert _path(slow["root_pos"]) == pytest.approx(_path(full["root_pos"]), rel=0.02)


def test_varied_bodies_are_symmetric_in_range_and_keep_feet_planted(walk):
    rng = np.random.default_rng(3)
    w = _window(walk)
    base = contact_labels(w["sites"], 30.0) > 0.5
    for _ in range(5):
        rest, h = synthetic.varied_rest_joints(rng, ON)
        assert 1.5 <= h <= 1.95
        off = np.linalg.norm(skeleton.bone_offsets(rest), axis=-1)
        assert np.allclose(off[1:], off[list(synthetic.SMPL_MIRROR)][1:])        # left = right
        ratio = off[1:] / np.linalg.norm(skeleton.bone_offsets(skeleton.default_rest_joints(h)), axis=-1)[1:]
        assert ratio.min() >= 0.7 - 1e-9 and ratio.max() <= 1.3 + 1e-9 and ratio.std() > 0
        b = synthetic.rebuild_body(w, rest, h, walk.rest_joints)
        _, joints = skeleton.forward_kinematics(b["local_rot"], rest, b["root_pos"])
        assert np.abs(joints - b["joints"]).max() < 1e-9
        # stride scales with the leg, so planted feet stay planted: label agreement measured
        # ≥ 0.970 over 80 bodies (seeds 0–3), threshold with a margin
        assert ((contact_labels(b["sites"], 30.0) > 0.5) == base).mean() > 0.93
        # the floor stays where it was (within a millimetre: the source floor is scaled with the path)
        assert abs(np.percentile(b["sites"][..., 1].min(1), 2.0) - np.percentile(w["sites"][..., 1].min(1), 2.0)) < 1e-3


def test_augmented_windows_have_the_plain_shapes_focal_spread_and_dropouts(walk):
    plain = synthetic.WindowSampler([walk]).batch(np.random.default_rng(0), 4)
    sampler = synthetic.WindowSampler([walk], ON)
    rng = np.random.default_rng(0)
    b = sampler.batch(rng, 4)
    assert {k: v.shape for k, v in b.items()} == {k: v.shape for k, v in plain.items()}
    focal, diag = [], []
    runs = []
    for _ in range(40):
        w = sampler.window(rng)
        focal.append(float(w["focal"]))
        diag.append(float(np.hypot(*w["res"])))
        gone = w["mask"].all(-1)
        runs.append(gone)
        # the projection uses the drawn focal: K and the focal agree
        assert w["K"][0, 0] == pytest.approx(float(w["focal"]))
    scale = np.array(focal) / np.array(diag)
    # log-uniform on [0.55, 1.25]: measured std 0.19–0.24 over seeds 0–3
    assert scale.min() >= 0.55 - 1e-9 and scale.max() <= 1.25 + 1e-9 and scale.std() > 0.1
    whole = np.array([r.any() for r in runs])
    assert 0.1 < whole.mean() < 0.6          # p = 0.3 (+ out of frame): measured 0.33–0.38, seeds 0–3
    for r in runs:                            # each lost run is at most dropout_max frames (runs may touch)
        assert r.sum() <= 3 * ON.dropout_max


def test_detector_dropouts_never_hide_the_initialisation_frame():
    rng = np.random.default_rng(0)
    s = replace(ON, dropout_prob=1.0)
    for _ in range(200):
        d = synthetic.detector_dropouts(rng, 82, s)
        assert not d[0] and 1 <= d.sum() <= 3 * s.dropout_max


def test_defaults_leave_the_shipped_training_data_unchanged(walk):
    """With the defaults the sampler draws exactly what it drew before the augmentations existed:
    the shipped weights stay reproducible from their command."""
    a = synthetic.WindowSampler([walk]).batch(np.random.default_rng(5), 2)
    s = replace(synthetic.SyntheticSettings(), mirror_prob=0.0, dropout_prob=0.0)
    b = synthetic.WindowSampler([walk], s).batch(np.random.default_rng(5), 2)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert float(a["focal"][0]) == pytest.approx(float(np.hypot(*a["res"][0])))


QUIET = replace(synthetic.SyntheticSettings(), bias_std=0.0, jitter_std=0.0, peak_prob=0.0)


def test_leg_swaps_exchange_only_the_knees_and_ankles_in_short_runs(walk):
    """MediaPipe swaps the legs when they cross (bench/keypoint_noise.py: 5.7 % of the renders'
    frames): the generator's swaps exchange left and right knee and ankle, nothing else."""
    coco = _window(walk)["coco"] + np.array([0.0, 0.0, 6.0])
    s = replace(QUIET, swap_prob=0.02, swap_max=8)
    shares = []
    for seed in range(20):
        noisy = synthetic.keypoint_noise(np.random.default_rng(seed), coco, s)
        moved = np.abs(noisy - coco).max(axis=-1) > 0
        assert not moved[:, [j for j in range(17) if j not in synthetic.LEG_POINTS]].any()
        swapped = moved[:, synthetic.LEG_POINTS].any(axis=1)
        for left, right in ((13, 14), (15, 16)):
            assert np.array_equal(noisy[swapped, left], coco[swapped, right])
            assert np.array_equal(noisy[swapped, right], coco[swapped, left])
        shares.append(swapped.mean())
    expected = s.swap_prob * (s.swap_max + 1) / 2           # runs start with p and last 4.5 frames
    assert 0.6 * expected < np.mean(shares) < 1.3 * expected


def test_slow_noise_is_correlated_over_frames_at_its_set_size():
    """The correlated error has the set std and the lag-1 correlation of a Gaussian smoothing of
    white noise over slow_sigma frames (exp(−1 / 4σ²)), across seeds."""
    for sigma in (1.0, 2.0, 4.0):
        noise = np.concatenate([synthetic.slow_noise(np.random.default_rng(seed), 300, 0.017, sigma)
                                for seed in range(10)], axis=1)
        assert noise.std() == pytest.approx(0.017, rel=0.12)
        lag1 = np.corrcoef(noise[1:].ravel(), noise[:-1].ravel())[0, 1]
        assert lag1 == pytest.approx(np.exp(-1 / (4 * sigma ** 2)), abs=0.03)


def test_leg_jitter_scales_only_the_knees_and_ankles(walk):
    coco = _window(walk, n=300)["coco"] + np.array([0.0, 0.0, 6.0])
    s = replace(QUIET, jitter_std=0.004, leg_jitter=5.5)
    err = synthetic.keypoint_noise(np.random.default_rng(3), coco, s) - coco
    legs = synthetic.LEG_POINTS
    others = [j for j in range(17) if j not in legs]
    assert err[:, others].std() == pytest.approx(0.004, rel=0.05)
    assert err[:, legs].std() == pytest.approx(0.004 * 5.5, rel=0.08)


def test_a_following_camera_keeps_the_walker_where_it_began_and_a_static_one_does_not(walk):
    """The camera operator who follows the subject (pans and tilts about a fixed centre): the
    pelvis stays near its first-frame pixel while the walker crosses a static view; the camera's
    centre does not move; with the aim error on, the subject wanders a little, as by hand."""
    window = _window(walk)
    size = (480, 270)
    drift = {"follow": [], "static": [], "aim error": []}
    for seed in range(6):
        for name, s in (("follow", replace(QUIET, follow_prob=1.0, follow_error=0.0)),
                        ("static", replace(QUIET, motion_prob=0.0)),
                        ("aim error", replace(QUIET, follow_prob=1.0, follow_error=0.01))):
            seq = synthetic.synthesize(window, np.random.default_rng(seed), s, image_size=size)
            pelvis = seq["kp2d"][:, [11, 12], :2].mean(1)
            drift[name].append(np.abs(pelvis - pelvis[0]).max())
            if name == "follow":
                centres = -np.einsum("tji,tj->ti", seq["cam_R"], seq["cam_t"])
                assert np.ptp(centres, axis=0).max() < 1e-6
    follow, static, aimed = (np.array(drift[k]) for k in ("follow", "static", "aim error"))
    print("drift px: follow", follow.round(1), "static", static.round(1), "aim error", aimed.round(1))
    assert np.median(follow) < 3.0 and follow.max() < 20.0   # px on a 480 px frame; the most where the
    #                                                          walker passes 0.6 m from the camera
    assert np.median(static) > 10 * np.median(follow)        # the walker crosses a still view
    assert np.median(follow) < np.median(aimed) < np.median(static)
