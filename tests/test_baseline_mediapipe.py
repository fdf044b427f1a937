"""Baseline solver on real MediaPipe output: the rendered two-people clip of tests/data.

The clip (bench.render_footage.render_two_people_cross) shows a static, known camera; person 0
walks 3.9 m towards world +x along z = 0.6 m, facing +x, near the camera.  BlazePose runs here
for real (full frame, its tracking mode, as the front end runs it) and follows that person.
"""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from conftest import REPO
from wham_blender.solvers import baseline
from wham_blender.body import kinematics
from wham_blender.body import skeleton
from wham_blender.people.tracking import Track

CLIP = REPO / "tests" / "data" / "two_people_cross.mp4"
TRUTH = REPO / "tests" / "data" / "two_people_cross.json"
START_X, END_X, WALK_Z = -1.95, 1.91, 0.6  # person 0's pelvis path (render_footage.crossing_motions)


@pytest.fixture(scope="module")
def solved():
    if not CLIP.is_file():
        pytest.skip("tests/data/two_people_cross.mp4 is absent")
    detection = pytest.importorskip("wham_blender.people.detection")
    truth = json.loads(TRUTH.read_text())
    n = truth["n_frames"]
    pose = detection.BlazePose(tracking=True)
    cap = cv2.VideoCapture(str(CLIP))
    ids, estimates = [], []
    try:
        for i in range(n):
            ok, bgr = cap.read()
            if not ok:
                break
            est = pose.estimate(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            if est is not None:
                ids.append(i)
                estimates.append(est)
    finally:
        cap.release()
        pose.close()
    track = Track(0, np.array(ids, np.int64), np.stack([e.keypoints for e in estimates]),
                  np.zeros((len(ids), 3), np.float32), np.stack([e.landmarks_world for e in estimates]),
                  np.stack([e.landmarks_2d for e in estimates]))
    K = np.array(truth["intrinsics"])
    cam_R = np.tile(np.array(truth["cam_R"]), (n, 1, 1))
    cam_pos = np.tile(np.array(truth["cam_position"]), (n, 1))
    res = baseline.solve_baseline(track, cam_R, K, float(truth["fps"]), cam_position=cam_pos)
    return truth, track, res, K


def test_mediapipe_follows_the_near_walker(solved):
    truth, track, _, _ = solved
    assert len(track.frame_ids) > 0.8 * truth["n_frames"]
    kp = np.array(truth["persons"]["0"]["keypoints"])[track.frame_ids]
    seen = kp[..., 2] == 2
    err = np.linalg.norm(track.keypoints[..., :2] - kp[..., :2], axis=-1)[seen]
    assert np.median(err) < 8.0  # pixels, 640 × 360 frame


def test_solved_body_reprojects_onto_the_person(solved):
    truth, track, res, K = solved
    glob, joints = skeleton.forward_kinematics(res.pose_cam, res.rest_joints, res.trans_cam)
    coco = kinematics.coco_from_joints(joints, glob)
    uv = np.einsum("ij,fkj->fki", K, coco)
    uv = uv[..., :2] / uv[..., 2:]
    kp = np.array(truth["persons"]["0"]["keypoints"])[track.frame_ids]
    seen = kp[..., 2] == 2
    assert np.median(np.linalg.norm(uv - kp[..., :2], axis=-1)[seen]) < 12.0
    depth = np.array(truth["persons"]["0"]["depth"])[track.frame_ids]
    assert np.abs(res.trans_cam[:, 2] / depth - 1.0).mean() < 0.15  # scale: default 1.70 m body


def test_world_motion_walks_towards_plus_x(solved):
    truth, track, res, _ = solved
    t = track.frame_ids / truth["fps"]
    true_x = START_X + (END_X - START_X) * t / ((truth["n_frames"] - 1) / truth["fps"])
    assert np.abs(res.trans_world[:, 0] - true_x).mean() < 0.35
    assert np.abs(res.trans_world[:, 2] - WALK_Z).mean() < 0.6  # depth is the weak direction
    assert 0.7 < np.median(res.trans_world[:, 1]) < 1.1  # pelvis above a floor at y = 0
    front = res.pose_world[:, 0, :, 2]
    heading = np.degrees(np.arctan2(front[:, 0], front[:, 2]))
    assert abs(np.median(heading) - 90.0) < 25.0  # facing +x
    up = res.pose_world[:, 0, :, 1]
    assert np.median(up[:, 1]) > np.cos(np.radians(25.0))  # upright
    # The procedural walk slides its feet 1–4 cm per frame, so there is no contact truth to
    # score against; planted-looking feet must still be found in a fair share of frames.
    assert (res.contact > 0.5).any(axis=1).mean() > 0.2
