"""BlazePose→COCO mapping, WHAM's bbox rule and median filter, the 37-d input and its mask."""
from __future__ import annotations

import numpy as np
import pytest

from wham_blender.people import keypoints as K
from wham_blender.errors import InputError
from wham_blender.body.skeleton import COCO_NAMES
from wham_blender.people.tracking import Track


def _random_keypoints(n=40, seed=0, width=640, height=360):
    rng = np.random.default_rng(seed)
    kp = np.empty((n, 17, 3), np.float32)
    kp[..., 0] = rng.uniform(100, width - 100, (n, 17))
    kp[..., 1] = rng.uniform(50, height - 50, (n, 17))
    kp[..., 2] = rng.uniform(0, 1, (n, 17))
    kp[:, :8, 2] = 0.9  # every frame has confident joints
    return kp


def test_blazepose_indices_name_the_coco_joints():
    pose = pytest.importorskip("mediapipe.python.solutions.pose")
    names = [pose.PoseLandmark(i).name.lower() for i in K.BLAZEPOSE_TO_COCO]
    assert names == list(COCO_NAMES)


def test_coco_from_blazepose_picks_points_and_scores():
    points = np.arange(33 * 2, dtype=np.float32).reshape(33, 2)
    scores = np.linspace(0, 1, 33, dtype=np.float32)
    coco = K.coco_from_blazepose(points, scores)
    assert coco.shape == (17, 3) and coco.dtype == np.float32
    np.testing.assert_array_equal(coco[:, :2], points[list(K.BLAZEPOSE_TO_COCO)])
    np.testing.assert_array_equal(coco[:, 2], scores[list(K.BLAZEPOSE_TO_COCO)])


def test_validity_needs_six_joints_strictly_above_threshold():
    kp = np.zeros((3, 17, 3), np.float32)
    kp[0, :6, 2] = 0.31
    kp[1, :5, 2] = 0.9
    kp[2, :6, 2] = 0.3  # equal to the threshold does not count
    np.testing.assert_array_equal(K.is_valid_detection(kp), [True, False, False])


def test_bbox_is_extent_of_confident_joints_times_1_2_over_200():
    kp = np.zeros((1, 17, 3), np.float32)
    kp[0, :4] = [[100, 50, 0.9], [140, 250, 0.9], [120, 90, 0.5], [900, 900, 0.2]]
    (cx, cy, s), = K.keypoint_boxes(kp)
    # the low-score joint at (900, 900) is ignored; extent is 40 x 200
    assert (cx, cy) == pytest.approx((120, 150))
    assert s == pytest.approx(200 * 1.2 / 200)


def test_bbox_refuses_a_frame_without_confident_joints():
    kp = _random_keypoints(3)
    kp[1, :, 2] = 0.1
    with pytest.raises(InputError, match="frame 1"):
        K.keypoint_boxes(kp)


@pytest.mark.parametrize("fps,kernel", [(30, 15), (29.97, 15), (60, 31), (25, 13), (24, 13),
                                        (10, 5), (2, 1)])
def test_median_kernel_follows_the_fps_rule(fps, kernel):
    assert K.median_kernel(fps) == kernel


def test_median_kernel_rejects_bad_fps():
    with pytest.raises(InputError):
        K.median_kernel(0)


def test_median_filter_removes_a_one_frame_spike_and_keeps_a_ramp():
    boxes = np.stack([np.linspace(100, 160, 61), np.full(61, 200.0), np.full(61, 1.5)], 1)
    spiky = boxes.copy()
    spiky[30] = [400, 20, 4.0]
    smooth = K.smooth_boxes(spiky, fps=30)
    inner = slice(7, -7)  # away from the zero-padded ends (as in the official code)
    # a median can shift by at most one sample (the ramp's step, 1 px) where the spike is inside
    # its window; the spike itself is gone
    np.testing.assert_allclose(smooth[inner], boxes[inner], atol=1.0 + 1e-4)
    np.testing.assert_allclose(smooth[:, 1:][inner], boxes[:, 1:][inner])


def test_normalisation_matches_an_affine_crop_to_a_224_patch():
    cv2 = pytest.importorskip("cv2")
    kp = _random_keypoints(5, seed=1)
    bbox = K.keypoint_boxes(kp)
    x, mask = K.normalise_keypoints(kp, bbox, 640, 360)
    assert x.shape == (5, 37) and mask.shape == (5, 17) and mask.dtype == bool
    for f in range(5):
        cx, cy, s = bbox[f]
        b = 200 * s
        src = np.float32([[cx - b / 2, cy - b / 2], [cx + b / 2, cy - b / 2], [cx - b / 2, cy + b / 2]])
        dst = np.float32([[0, 0], [224, 0], [0, 224]])
        affine = cv2.getAffineTransform(src, dst)
        patch = np.c_[kp[f, :, :2], np.ones(17)] @ affine.T  # (17, 2) in patch pixels
        expected = patch / 224 * 2 - 1
        np.testing.assert_allclose(x[f, :34].reshape(17, 2), expected, atol=1e-4)
        np.testing.assert_allclose(x[f, 34:], [(2 * cx - 640) / 640, (2 * cy - 360) / 640, b / 640],
                                   atol=1e-6)
    np.testing.assert_array_equal(mask, kp[..., 2] < 0.3)


def test_network_inputs_of_a_track():
    kp = _random_keypoints(40, seed=2)
    track = Track(3, np.arange(40) + 10, kp, K.track_boxes(kp, 30.0))
    out = K.network_inputs(track, 640, 360)
    assert out["x"].shape == (40, 37) and out["x"].dtype == np.float32
    assert out["mask"].shape == (40, 17)
    np.testing.assert_array_equal(out["frame_ids"], np.arange(40) + 10)
    np.testing.assert_array_equal(out["bbox"], track.bbox)


def test_flip_is_an_involution_and_mirrors_left_right():
    kp = _random_keypoints(4, seed=3)
    flipped = K.flip_keypoints(kp, 640)
    np.testing.assert_allclose(K.flip_keypoints(flipped, 640), kp, atol=1e-4)
    # the flipped left shoulder is the mirrored right shoulder
    np.testing.assert_allclose(flipped[:, 5, 0], 640 - kp[:, 6, 0], atol=1e-4)
    np.testing.assert_allclose(K.flip_boxes(K.flip_boxes(K.keypoint_boxes(kp), 640), 640),
                               K.keypoint_boxes(kp), atol=1e-4)


@pytest.mark.parametrize("bad", [np.zeros((5, 16, 3)), np.zeros((17, 3)), np.zeros((2, 17, 2))])
def test_wrong_shapes_are_refused(bad):
    with pytest.raises(InputError, match="keypoints must be"):
        K.keypoint_boxes(bad)


def test_wrong_bbox_or_frame_size_are_refused():
    kp = _random_keypoints(4)
    with pytest.raises(InputError, match="bbox"):
        K.normalise_keypoints(kp, np.zeros((3, 3)), 640, 360)
    with pytest.raises(InputError, match="frame size"):
        K.normalise_keypoints(kp, K.keypoint_boxes(kp), 0, 360)
