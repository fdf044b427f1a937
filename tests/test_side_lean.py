"""The baseline's lean away from a side camera, undone in the world stage (wham_blender/world/lean.py):
on a hand-made body, then on a rendered side view captured end to end (tests/test_camera_travel.py
holds the render's numbers)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wham_blender.body import skeleton
from wham_blender.io.results import PersonResult
from wham_blender.world.lean import SideLean, side_lean_angles, upright_side_lean

F = 5
PELVIS = np.array([0.0, 0.95, 0.0])


def _look_at(centre, target):
    """World-to-camera rotation (x right, y down, z forward) of a camera at ``centre`` looking at ``target``."""
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def _person(tilt: np.ndarray, cam_R: np.ndarray) -> PersonResult:
    """A standing body facing +z (its left +x), its root turned by ``tilt`` (3,) rotation vector,
    seen through world-to-camera rotations ``cam_R``."""
    pose = np.tile(np.eye(3), (F, 24, 1, 1))
    pose[:, 0] = Rotation.from_rotvec(tilt).as_matrix()
    pose[:, 15] = Rotation.from_rotvec([0.3, 0.1, 0.0]).as_matrix()   # a nodding head: its own orientation
    pose_cam = pose.copy()
    pose_cam[:, 0] = cam_R @ pose[:, 0]
    return PersonResult(track_id=1, frame_ids=np.arange(F), pose_cam=pose_cam, pose_world=pose.copy(),
                        betas=np.zeros((F, 10)), trans_cam=np.zeros((F, 3)), trans_world=np.tile(PELVIS, (F, 1)),
                        contact=np.zeros((F, 4)), rest_joints=skeleton.default_rest_joints())


def _world(person):
    glob, joints = skeleton.forward_kinematics(np.asarray(person.pose_world, np.float64), person.rest_joints,
                                               np.asarray(person.trans_world, np.float64))
    return glob, joints


def _trunk_tilt_deg(joints, towards):
    v = joints[:, 12] - joints[:, 3]   # lowest spine joint -> neck
    return np.degrees(np.arctan2(v @ towards, v[:, 1]))


@pytest.mark.parametrize("height", [1.5, 2.6])
def test_a_body_leaning_away_from_a_side_camera_is_stood_up(height):
    centre = np.array([-4.0, height, 0.0])         # on the body's right, looking at its pelvis
    cam_R = np.tile(_look_at(centre, PELVIS), (F, 1, 1))
    centres = np.tile(centre, (F, 1))
    elevation = np.degrees(np.arctan2(height - PELVIS[1], 4.0))
    lean = SideLean()
    away = np.radians(lean.per_elevation * elevation + lean.offset_deg)
    person = _person(np.array([0.0, 0.0, -away]), cam_R)  # about +z, top towards +x: away from the camera
    before_glob, before = _world(person)
    assert _trunk_tilt_deg(before, np.array([1.0, 0.0, 0.0]))[0] == pytest.approx(np.degrees(away), abs=0.5)
    fixed = upright_side_lean(person, cam_R, centres, lean)
    glob, joints = _world(fixed)
    assert np.abs(_trunk_tilt_deg(joints, np.array([1.0, 0.0, 0.0]))).max() < 0.6   # upright (the tilt's own side-on share)
    head_turn = Rotation.from_matrix(glob[:, 15] @ np.swapaxes(before_glob[:, 15], 1, 2)).magnitude()
    assert np.allclose(head_turn, lean.head_share * away, atol=np.radians(0.6))   # the head takes its share
    kept = upright_side_lean(person, cam_R, centres, SideLean(head_share=0.0))
    assert np.allclose(_world(kept)[0][:, 15], before_glob[:, 15], atol=1e-5)    # or keeps its orientation
    legs = [1, 2, 4, 5, 7, 8, 10, 11]   # hips, knees, ankles, feet
    assert np.allclose(glob[:, legs], before_glob[:, legs], atol=1e-5)   # the legs keep theirs: the feet
    assert np.abs(joints[:, [7, 8, 10, 11]] - before[:, [7, 8, 10, 11]]).max() < 0.03   # move with the hips only
    # the camera-frame root is the world root seen through the camera
    assert np.allclose(np.asarray(fixed.pose_cam)[:, 0], cam_R @ np.asarray(fixed.pose_world)[:, 0], atol=1e-5)
    assert fixed.info["side_lean"]["median_deg"] == pytest.approx(np.degrees(away), abs=0.6)
    with_joints = upright_side_lean(replace(person, joints_world=before.astype(np.float32)), cam_R, centres, lean)
    assert np.allclose(with_joints.joints_world, _world(with_joints)[1], atol=1e-5)   # solved joints follow the turn
    assert person.pose_world[0, 0, 0, 1] == pytest.approx(Rotation.from_rotvec([0, 0, -away]).as_matrix()[0, 1])  # input untouched


def test_a_body_seen_from_the_front_is_left_as_it_is():
    centre = np.array([0.0, 2.3, 4.0])            # ahead of it, looking down at it
    cam_R = np.tile(_look_at(centre, PELVIS), (F, 1, 1))
    person = _person(np.array([np.radians(8.0), 0.0, 0.0]), cam_R)   # bent forward 8°: the pixels see that
    angles, _ = side_lean_angles(person, np.tile(centre, (F, 1)), SideLean())
    assert np.abs(np.degrees(angles)).max() < 0.05
    fixed = upright_side_lean(person, cam_R, np.tile(centre, (F, 1)))
    assert np.allclose(fixed.pose_world, person.pose_world, atol=1e-4)
