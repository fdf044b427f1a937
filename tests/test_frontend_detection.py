"""Per-frame detection pieces: IoU, tiles, windows, painting people out, HOG and BlazePose on
real frames, and the search finding both people of the rendered clip's first frame."""
from __future__ import annotations

import json

import numpy as np
import pytest

from test_frontend_clips import CROSSING_CLIP
from wham_blender.people.detection import (BlazePose, FrameDetector, HogPersonDetector, box_iou,
                                    detection_score, frame_tiles, paint_out, square_region)
from wham_blender.io.video import iter_frames


def test_box_iou_from_its_definition():
    a = np.array([[0, 0, 10, 10]], np.float32)
    b = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30], [2, 2, 4, 4]], np.float32)
    np.testing.assert_allclose(box_iou(a, b)[0], [1.0, 50 / 150, 0.0, 4 / 100])
    assert box_iou(np.zeros((0, 4)), b).shape == (0, 4)


@pytest.mark.parametrize("shape", [(360, 640), (1080, 1920), (640, 360), (480, 480), (100, 1000)])
def test_tiles_are_squares_that_cover_the_frame(shape):
    height, width = shape
    tiles = frame_tiles(shape, overlap=0.5)
    side = min(height, width)
    assert np.allclose(tiles[:, 2] - tiles[:, 0], side) and np.allclose(tiles[:, 3] - tiles[:, 1], side)
    covered = np.zeros(shape, bool)
    for x0, y0, x1, y1 in tiles.astype(int):
        covered[y0:y1, x0:x1] = True
    assert covered.all() and tiles.min() >= 0
    assert (tiles[:, 2] <= width).all() and (tiles[:, 3] <= height).all()
    if len(tiles) > 1:  # neighbours share at least half a tile
        starts = np.sort(tiles[:, 0] if width > height else tiles[:, 1])
        assert np.diff(starts).max() <= side * 0.5 + 1e-3


def test_square_region_is_centred_and_scaled():
    region = square_region(np.array([100, 50, 140, 250], np.float32), 2.0)
    np.testing.assert_allclose(region, [-80, -50, 320, 350])


class _Person:
    """Just what paint_out reads: landmarks (33, 3) and a box."""

    def __init__(self, points):
        self.landmarks_2d = np.c_[points, np.ones(len(points))].astype(np.float32)
        self.box = np.r_[points.min(axis=0), points.max(axis=0)].astype(np.float32)


def test_paint_out_covers_the_person_and_nothing_far_away():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (200, 300, 3), dtype=np.uint8)
    points = np.c_[rng.uniform(100, 140, 33), rng.uniform(40, 160, 33)]
    person = _Person(points)
    painted = paint_out(image, [person])
    assert painted is not image
    inside = painted[90:110, 115:125]
    assert (inside == 114).all()
    np.testing.assert_array_equal(painted[:, :60], image[:, :60])   # far left untouched
    np.testing.assert_array_equal(painted[:, 200:], image[:, 200:])  # far right untouched
    assert paint_out(image, []) is image
    # in a crop, the same person lands at the same place relative to the crop
    crop = image[50:150, 80:180]
    np.testing.assert_array_equal(paint_out(crop, [person], origin=(80, 50)), painted[50:150, 80:180])


def test_detection_score_is_the_mean_of_the_six_best_joints():
    kp = np.zeros((17, 3), np.float32)
    kp[:6, 2] = [1.0, 0.9, 0.8, 0.7, 0.6, 0.5]
    kp[6:, 2] = 0.1
    assert detection_score(kp) == pytest.approx(0.75)


def test_empty_frames_find_nobody_without_error():
    blank = np.full((360, 640, 3), 90, np.uint8)
    boxes, scores = HogPersonDetector().detect(blank)
    assert boxes.shape == (0, 4) and scores.shape == (0,)
    pose = BlazePose(tracking=False)
    try:
        assert pose.estimate(blank) is None
        assert pose.estimate(blank, np.array([-50, -50, 100, 100], np.float32)) is None
    finally:
        pose.close()


@pytest.mark.skipif(not CROSSING_CLIP.exists(), reason="rendered clip not in the repo")
def test_search_finds_both_people_of_the_first_frame():
    truth = json.loads(CROSSING_CLIP.with_suffix(".json").read_text())["persons"]
    _, frame = next(iter_frames(CROSSING_CLIP, stop=1))
    with FrameDetector() as finder:
        people = finder.detect(frame, {})
    assert len(people) == 2
    for pid in ("0", "1"):
        x0, y0, x1, y1 = truth[pid]["boxes"][0]
        inside = [((p.keypoints[:, 0] > x0 - 5) & (p.keypoints[:, 0] < x1 + 5) &
                   (p.keypoints[:, 1] > y0 - 5) & (p.keypoints[:, 1] < y1 + 5)).mean()
                  for p in people]
        assert max(inside) > 0.9, f"person {pid} not found"
    assert all(p.source == -1 and p.score > 0.5 for p in people)
