"""Finger bones in a real bpy bake: 30 bones under the wrists, curls about local X, keys that
reproduce pose_hands, the finger mesh, FBX/GLB carrying the bones, and the off switch."""
from __future__ import annotations

import json
import struct

import numpy as np
import pytest

import conftest
from test_bake_data import walk_results

bpy = pytest.importorskip("bpy")
pkg = conftest.load_extension()
from wham_capture.core.capture import bake_file  # noqa: E402
from wham_capture.core.scene import coords, fingers  # noqa: E402
from wham_capture.core.export import export  # noqa: E402
from wham_capture.wham_blender.body import fingers as fg  # noqa: E402

pytestmark = pytest.mark.usefixtures("empty_scene")


def hand_results(curl_deg=60.0):
    """The synthetic walk with a left index curl ramping 0→curl and the right thumb spread."""
    res = walk_results(gap=None)
    person = res.persons[1]
    F = person.n_frames
    flex, spread = np.zeros((F, 15)), np.zeros((F, 15))
    flex[:, 0:3] = np.radians(np.linspace(0, curl_deg, F))[:, None]
    spread[:, 12] = np.radians(20.0)
    person.pose_hands = np.concatenate([fg.compose("left", flex, np.zeros((F, 15))),
                                        fg.compose("right", np.zeros((F, 15)), spread)], axis=1).astype(np.float32)
    person.hand_confidence = np.ones((F, 2), np.float32)
    person.hand_confidence[F // 2:, 1] = 0.25
    return res


def test_finger_bones_hang_under_the_wrists_and_curl_about_local_x():
    res = hand_results()
    cap = bake_file.bake_results(res, bake_file.BakeSettings(with_mesh=True))
    arm = bpy.data.objects[cap.armature_names[0]]
    bones = arm.data.bones
    assert all(n in bones for n in fg.HAND_JOINT_NAMES) and len(bones) == 54
    assert bones["left_index1"].parent.name == "left_wrist" and bones["left_index2"].parent.name == "left_index1"
    assert bones["right_thumb1"].parent.name == "right_wrist"
    for j, name in enumerate(fg.HAND_JOINT_NAMES):
        side = fg.SIDES[j // 15]
        x_axis = np.array(bones[name].matrix_local)[:3, 0]
        hinge = coords.points_to_blender(fg.joint_frames(side)[j % 15].e3[None])[0]
        assert x_axis @ hinge > 0.999, name
    # the last frame's left index: a pure +X rotation of 60° in the bone's own axes
    last = int(res.persons[1].frame_ids[-1]) + 1
    bpy.context.scene.frame_set(last)
    for name in ("left_index1", "left_index2", "left_index3"):
        q = np.array(arm.pose.bones[name].rotation_quaternion)
        angle = 2 * np.degrees(np.arccos(min(1.0, abs(q[0]))))
        assert angle == pytest.approx(60.0, abs=0.05)
        assert abs(q[1]) / np.linalg.norm(q[1:]) > 0.999 and np.sign(q[1]) == np.sign(q[0])
    assert arm["hand_confidence_right"] == pytest.approx(0.25)
    # the curled index tip moves towards the palm (the body's palm side, world space)
    tip = np.array(arm.matrix_world @ arm.pose.bones["left_index3"].tail)
    knuckle = np.array(arm.matrix_world @ arm.pose.bones["left_index1"].head)
    wrist_rot = np.array(arm.pose.bones["left_wrist"].matrix)[:3, :3] @ \
        np.array(bones["left_wrist"].matrix_local)[:3, :3].T
    palm = wrist_rot @ coords.points_to_blender(fg.palm_direction("left")[None])[0]
    assert (tip - knuckle) @ palm > 0.02
    mesh = bpy.data.objects[f"{arm.name} fingers"]
    assert mesh.parent == arm and set(g.name for g in mesh.vertex_groups) == set(fg.HAND_JOINT_NAMES)
    assert mesh.name in cap.mesh_names


def test_keys_reproduce_the_finger_rotations_through_forward_kinematics():
    res = hand_results(curl_deg=80.0)
    cap = bake_file.bake_results(res, bake_file.BakeSettings(with_mesh=False))
    arm = bpy.data.objects[cap.armature_names[0]]
    person = res.persons[1]
    row = person.n_frames - 3
    bpy.context.scene.frame_set(int(person.frame_ids[row]) + 1)
    pb = arm.pose.bones
    wrist_world = np.array(pb["left_wrist"].matrix)[:3, :3] @ np.array(arm.data.bones["left_wrist"].matrix_local)[:3, :3].T
    rot = wrist_world
    for k, name in enumerate(("left_index1", "left_index2", "left_index3")):
        rot = rot @ coords.rotations_to_blender(person.pose_hands[row, k].astype(np.float64))
        got = np.array(pb[name].matrix)[:3, :3] @ np.array(arm.data.bones[name].matrix_local)[:3, :3].T
        np.testing.assert_allclose(got, rot, atol=1e-4)


def test_no_hands_setting_and_old_results_bake_rigid_hands():
    cap = bake_file.bake_results(hand_results(), bake_file.BakeSettings(with_hands=False, with_mesh=False))
    arm = bpy.data.objects[cap.armature_names[0]]
    assert len(arm.data.bones) == 24 and "wham_fingers" not in arm
    bpy.ops.wm.read_factory_settings(use_empty=True)
    cap = bake_file.bake_results(walk_results(), bake_file.BakeSettings())  # no pose_hands (a version-1 file)
    assert len(bpy.data.objects[cap.armature_names[0]].data.bones) == 24


def _glb_json(path):
    data = open(path, "rb").read()
    length = struct.unpack_from("<I", data, 12)[0]
    return json.loads(data[20:20 + length])


def test_fbx_and_glb_carry_the_finger_bones(tmp_path):
    cap = bake_file.bake_results(hand_results(), bake_file.BakeSettings(with_camera=False))
    glb = export.export_glb(str(tmp_path / "c.glb"), cap)
    doc = _glb_json(glb)
    names = {n.get("name") for n in doc["nodes"]}
    assert set(fg.HAND_JOINT_NAMES) <= names
    joints = {doc["nodes"][j]["name"] for skin in doc["skins"] for j in skin["joints"]}
    assert set(fg.HAND_JOINT_NAMES) <= joints
    animated = {doc["nodes"][c["target"]["node"]]["name"] for a in doc["animations"] for c in a["channels"]}
    assert {"left_index1", "right_thumb1"} <= animated
    for preset in ("unreal", "unity"):
        fbx = export.export_fbx_files(str(tmp_path / f"c_{preset}.fbx"), cap, preset)[0]
        blob = open(fbx, "rb").read()
        assert all(n.encode() in blob for n in fg.HAND_JOINT_NAMES), preset


def test_retarget_name_maps_cover_every_finger():
    for target, table in fingers.FINGER_NAME_MAPS.items():
        assert set(table) == set(fg.HAND_JOINT_NAMES) and len(set(table.values())) == 30, target
    assert fingers.FINGER_NAME_MAPS["mixamo"]["left_index1"] == "mixamorig:LeftHandIndex1"
    assert fingers.FINGER_NAME_MAPS["rigify"]["right_thumb3"] == "thumb.03.R"
    assert fingers.FINGER_NAME_MAPS["ue5"]["left_pinky2"] == "pinky_02_l"


def test_the_sidebar_toggle_turns_off_hand_detection_and_finger_bones(tmp_path):
    import test_ui_support as support
    from wham_capture.core.jobs.settings import settings_from_props, step_keys
    from wham_capture.preferences import get_preferences
    prefs = support.fresh_scene(tmp_path / "cache")
    props = bpy.context.scene.wham_capture
    props.clip_path = str(tmp_path / "clip.mp4")
    on = settings_from_props(props, get_preferences())
    assert on.capture.hands is True and on.bake.with_hands is True
    keys_on = step_keys(props, prefs)
    props.with_hands = False
    off = settings_from_props(props, get_preferences())
    assert off.capture.hands is False and off.bake.with_hands is False
    keys_off = step_keys(props, prefs)
    assert keys_off["track"] == keys_on["track"] and keys_off["camera"] == keys_on["camera"]
    assert keys_off["solve"] != keys_on["solve"]  # the solve (and the bake) must run again


def test_headless_bake_and_its_no_hands_flag(tmp_path):
    from wham_capture.wham_blender import cli, headless
    path = tmp_path / "r.npz"
    hand_results().save(path)
    assert cli.build_parser().parse_args(["bake", str(path), "--glb", "x.glb", "--no-hands"]).no_hands is True
    for with_hands in (True, False):
        glb = tmp_path / f"h{with_hands}.glb"
        headless.bake(str(path), glb=str(glb), with_hands=with_hands)
        names = {n.get("name") for n in _glb_json(glb)["nodes"]}
        assert ("left_thumb3" in names) == with_hands
