"""The scene's active camera as the capture's camera, and the solved camera out as .chan (issue 27,
deliverable 4, in Blender): a camera animated in the scene (as Blender's motion tracker leaves it)
goes through Estimate Camera and Solve Motion; Export Camera (.chan) in the camera's own world gives
it back within 1 mm and 0.01°. Real decoding, tracking and solve on the 40-frame people clip."""
from __future__ import annotations

import math

import numpy as np
import pytest

import test_ui_support as support

bpy = pytest.importorskip("bpy")


def travelling_scene_camera(scene, n: int):
    """A camera that dollies 1.2 m sideways and pans 10° over ``n`` frames from scene frame 1."""
    data = bpy.data.cameras.new("Tracked")
    data.lens, data.sensor_width = 30.0, 36.0
    cam = bpy.data.objects.new("Tracked Camera", data)
    scene.collection.objects.link(cam)
    for i in range(n):
        frame = 1 + i
        cam.location = (-0.6 + 1.2 * i / (n - 1), -6.0, 1.5 + 0.02 * math.sin(i))
        cam.rotation_euler = (math.radians(85.0), 0.0, math.radians(-5.0 + 10.0 * i / (n - 1)))
        cam.keyframe_insert("location", frame=frame)
        cam.keyframe_insert("rotation_euler", frame=frame)
    scene.camera = cam
    return cam


def test_the_scene_camera_is_imported_and_comes_back_as_chan(tmp_path):
    clip = support.people_clip(tmp_path / "people.mp4")
    support.fresh_scene(tmp_path / "cache")
    from wham_capture.core.scene.camera import scene_camera_rows
    from wham_capture.wham_blender.camera.chan import FLIP_YZ, parse_chan, read_chan

    scene, props = bpy.context.scene, bpy.context.scene.wham_capture
    assert bpy.ops.wham.import_clip(filepath=str(clip)) == {'FINISHED'}
    cam = travelling_scene_camera(scene, props.clip_frames)
    props.camera_mode = 'SCENE'
    assert bpy.ops.wham.track() == {'FINISHED'}
    assert bpy.ops.wham.estimate_camera() == {'FINISHED'} and props.camera_source == "imported"
    assert bpy.ops.wham.solve() == {'FINISHED'}
    out = tmp_path / "solved.chan"
    assert bpy.ops.wham.export_camera(filepath=str(out), world='camera') == {'FINISHED'}
    rows = parse_chan(out)
    assert len(rows) == 40 and rows[0, 0] == 1
    cam_R, centres, K = scene_camera_rows(scene, cam, 40, 1, 640, 360)
    assert np.abs(rows[:, 1:4] - centres).max() < 1e-3                                     # 1 mm
    back = read_chan(out, 40, 30.0, 640, 360)
    R = back.cam_R @ FLIP_YZ
    cos = (np.trace(np.swapaxes(R, 1, 2) @ cam_R, axis1=1, axis2=2) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.01                          # 0.01°
    assert abs(back.intrinsics[0, 0] - 30.0 / 36.0 * 640) < 0.01                             # the lens
    # a changed camera animation makes the camera step stale
    from wham_capture.core.jobs.settings import step_keys, step_state
    from wham_capture.preferences import get_preferences
    cam.location = (5.0, 0.0, 0.0)
    cam.keyframe_insert("location", frame=20)
    assert step_state(props, step_keys(props, get_preferences()), "camera") == 'STALE'


def test_camera_file_mode_without_a_file_is_one_line(tmp_path):
    clip = support.people_clip(tmp_path / "people.mp4")
    support.fresh_scene(tmp_path / "cache")
    props = bpy.context.scene.wham_capture
    assert bpy.ops.wham.import_clip(filepath=str(clip)) == {'FINISHED'}
    props.camera_mode = 'FILE'
    with pytest.raises(RuntimeError, match="no .chan file is chosen"):
        bpy.ops.wham.estimate_camera()
