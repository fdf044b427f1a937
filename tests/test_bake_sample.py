"""Bake the bundled sample (samples/sample_truth.npz over samples/sample.mp4) and check it
against the truth stored in the file: joint positions in the world and keypoints in the image."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import conftest

bpy = pytest.importorskip("bpy")
pkg = conftest.load_extension()
from bpy_extras.object_utils import world_to_camera_view  # noqa: E402

from wham_capture.core.capture import bake_file  # noqa: E402
from wham_capture.core.scene import coords  # noqa: E402
from wham_capture.wham_blender.io import results  # noqa: E402
from wham_capture.wham_blender.body import skeleton  # noqa: E402

SAMPLE = conftest.REPO / "samples" / "sample_truth.npz"
COCO_FROM_SMPL = {5: 16, 6: 17, 7: 18, 8: 19, 9: 20, 10: 21, 13: 4, 14: 5, 15: 7, 16: 8}


@pytest.fixture(scope="module")
def baked():
    if not SAMPLE.is_file():
        pytest.skip("samples/sample_truth.npz is not in this checkout")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    cap = bake_file.bake_results(str(SAMPLE), bake_file.BakeSettings(with_mesh=False))
    yield cap, results.load(SAMPLE)
    bpy.ops.wm.read_factory_settings(use_empty=True)


def test_sample_bones_match_the_true_joints(baked):
    cap, truth = baked
    person = truth.persons[0]
    arm = bpy.data.objects[cap.armature_names[0]]
    assert Path(bpy.data.objects[cap.camera_name].data.background_images[0].clip.filepath).name == "sample.mp4"
    for frame in (0, 60, 179):
        bpy.context.scene.frame_set(cap.frame_range[0] + frame)
        got = np.array([np.array(arm.pose.bones[n].head) for n in skeleton.JOINT_NAMES])
        want = person.joints_world[frame].astype(np.float64)
        want[:, 1] -= cap.ground_height
        np.testing.assert_allclose(got, coords.points_to_blender(want), atol=1e-4)


def test_sample_ground_is_the_floor_the_feet_touch(baked):
    cap, truth = baked
    person = truth.persons[0]
    assert abs(cap.ground_height) < 0.015                # the truth's floor is y = 0
    lowest = person.joints_world[:, [7, 8, 10, 11], 1].min()
    assert 0.0 < lowest - cap.ground_height < 0.1        # ankles/balls just above the found floor


def test_sample_camera_reprojects_the_true_keypoints(baked):
    cap, truth = baked
    person = truth.persons[0]
    scene = bpy.context.scene
    cam, arm = bpy.data.objects[cap.camera_name], bpy.data.objects[cap.armature_names[0]]
    K = truth.intrinsics.astype(np.float64)
    for frame in (10, 90, 170):
        scene.frame_set(cap.frame_range[0] + frame)
        for coco, joint in COCO_FROM_SMPL.items():
            ndc = world_to_camera_view(scene, cam, arm.matrix_world @ arm.pose.bones[skeleton.JOINT_NAMES[joint]].head)
            got = np.array([ndc.x * truth.width, (1 - ndc.y) * truth.height])
            # The truth's own projection of the same joint (pinhole, OpenCV camera).
            p = truth.cam_R[frame].astype(np.float64) @ (person.joints_world[frame, joint] - truth.cam_position[frame])
            want = K[:2, :2] @ (p[:2] / p[2]) + K[:2, 2]
            np.testing.assert_allclose(got, want, atol=0.05)
