"""Baking results into a real bpy scene: bones, ground, timing, gaps, camera, collections, rollback."""
from __future__ import annotations

import numpy as np
import pytest

import conftest
from test_bake_data import GROUND_Y, walk_results, write_clip

bpy = pytest.importorskip("bpy")
pkg = conftest.load_extension()
from wham_capture.core.capture import bake_file  # noqa: E402
from wham_capture.core.scene import coords, markers  # noqa: E402
from wham_capture.wham_blender import errors  # noqa: E402
from wham_capture.wham_blender import progress  # noqa: E402
from wham_capture.wham_blender.body import skeleton  # noqa: E402


pytestmark = pytest.mark.usefixtures("empty_scene")


def expected_joints(person, ground):
    """Blender-world joint positions (F, 24, 3) and global rotations from the results themselves."""
    rot, pos = skeleton.forward_kinematics(person.pose_world, skeleton.default_rest_joints(), person.trans_world)
    pos = pos.copy()
    pos[..., 1] -= ground
    return coords.rotations_to_blender(rot), coords.points_to_blender(pos)


def pose_at(arm, frame):
    bpy.context.scene.frame_set(frame)
    bones = arm.pose.bones
    heads = np.array([np.array(arm.matrix_world @ bones[n].head) for n in skeleton.JOINT_NAMES])
    mats = np.array([np.array(bones[n].matrix)[:3, :3] for n in skeleton.JOINT_NAMES])
    return heads, mats


@pytest.mark.parametrize("root_mode", ["pelvis", "root_bone"])
def test_bones_follow_the_world_motion(root_mode):
    res = walk_results()
    cap = bake_file.bake_results(res, bake_file.BakeSettings(root_mode=root_mode, with_mesh=False))
    arm = bpy.data.objects[cap.armature_names[0]]
    person = res.persons[1]
    rot, pos = expected_joints(person, cap.ground_height)
    rest = np.array([np.array(arm.data.bones[n].matrix_local)[:3, :3] for n in skeleton.JOINT_NAMES])
    for row in (0, 7, 19, 30, person.n_frames - 1):
        heads, mats = pose_at(arm, 1 + int(person.frame_ids[row]))
        np.testing.assert_allclose(heads, pos[row], atol=1e-4)
        np.testing.assert_allclose(mats, rot[row] @ rest, atol=1e-4)
    assert ("root" in arm.pose.bones) == (root_mode == "root_bone")


def test_root_bone_carries_travel_and_heading_on_the_ground():
    res = walk_results(gap=None)
    cap = bake_file.bake_results(res, bake_file.BakeSettings(root_mode="root_bone", with_mesh=False))
    arm = bpy.data.objects[cap.armature_names[0]]
    heads, yaws = [], []
    for frame in (1, 24, 48):
        bpy.context.scene.frame_set(frame)
        m = np.array(arm.pose.bones["root"].matrix)
        heads.append(m[:3, 3])
        yaws.append(np.degrees(np.arctan2(m[0, 1], -m[1, 1])))   # bone +Y (front) heading
    heads = np.array(heads)
    np.testing.assert_allclose(heads[:, 2], 0.0, atol=1e-6)       # stays on the floor
    assert heads[2, 0] - heads[0, 0] > 1.5                         # walked ~1.9 m along +X
    np.testing.assert_allclose(np.abs(yaws), 90.0, atol=6.0)       # facing +X the whole time


def test_ground_from_contacts_puts_feet_on_z0():
    res = walk_results()
    cap = bake_file.bake_results(res, bake_file.BakeSettings(with_mesh=False))
    assert cap.ground_height == pytest.approx(GROUND_Y, abs=2e-3)
    coll = bpy.data.collections[cap.collection_name]
    prints = [o for o in coll.all_objects if "footprint" in o.name and not o.name.endswith(("ankle", "footprints"))]
    assert prints and all(abs(o.matrix_world.translation.z) < 1e-6 for o in prints)
    ankles = [o.matrix_world.translation.z for o in coll.all_objects if o.name.endswith("ankle")]
    assert 0.03 < np.mean(ankles) < 0.2    # ankles sit just above the floor during contact


def test_body_facing_and_bone_rolls_read_naturally():
    res = walk_results(gap=None)
    cap = bake_file.bake_results(res, bake_file.BakeSettings(with_mesh=False))
    arm = bpy.data.objects[cap.armature_names[0]]
    bones = arm.data.bones
    assert np.allclose(np.array(bones["spine1"].matrix_local)[:3, 2], [0, -1, 0], atol=0.2)  # Z to the front
    assert np.array(bones["left_shoulder"].head_local)[0] > 0              # left on +X
    bpy.context.scene.frame_set(10)
    q = np.array(arm.pose.bones["left_knee"].rotation_quaternion)
    assert abs(q[1]) > 0.05 and np.allclose(q[2:], 0.0, atol=1e-4)              # knee bends about X


def test_scene_timing_follows_the_clip():
    res = walk_results(fps=29.97)
    cap = bake_file.bake_results(res, bake_file.BakeSettings(frame_start=101, with_mesh=False))
    scene = bpy.context.scene
    assert scene.render.fps / scene.render.fps_base == pytest.approx(29.97)
    assert (scene.frame_start, scene.frame_end) == cap.frame_range == (101, 148)
    arm = bpy.data.objects[cap.armature_names[0]]
    fc = _fcurve(arm, 'pose.bones["pelvis"].location', 0)
    assert fc.keyframe_points[0].co.x == 101


def _fcurve(obj, path, index):
    action = obj.animation_data.action
    curves = action.fcurves if hasattr(action, "fcurves") else \
        action.layers[0].strips[0].channelbag(obj.animation_data.action_slot).fcurves
    return curves.find(path, index=index)


@pytest.mark.parametrize("interpolate", [False, True])
def test_untracked_frames_are_visible_gaps(interpolate):
    res = walk_results(gap=(20, 25))
    cap = bake_file.bake_results(res, bake_file.BakeSettings(interpolate_gaps=interpolate))
    arm, mesh = bpy.data.objects[cap.armature_names[0]], bpy.data.objects[cap.mesh_names[0]]
    fc = _fcurve(arm, 'pose.bones["left_hip"].rotation_quaternion', 1)
    keyed = {int(k.co.x) for k in fc.keyframe_points}
    assert not keyed & set(range(21, 26))                # video frames 20..24 → scene 21..25: no keys
    before_gap = [k for k in fc.keyframe_points if int(k.co.x) == 20][0]
    assert before_gap.interpolation == ("LINEAR" if interpolate else "CONSTANT")
    scene = bpy.context.scene
    scene.frame_set(23)
    assert mesh.hide_render is (not interpolate) and arm["tracked"] == (1.0 if interpolate else 0.0)
    scene.frame_set(30)
    assert mesh.hide_render is False and arm["tracked"] == 1.0
    names = {(m.name, m.frame) for m in scene.timeline_markers}
    assert {("P1 lost", 21), ("P1 found", 26)} <= names


def test_contacts_become_markers_properties_and_footprints():
    res = walk_results()
    cap = bake_file.bake_results(res, bake_file.BakeSettings(with_mesh=False))
    person = res.persons[1]
    arm = bpy.data.objects[cap.armature_names[0]]
    scene = bpy.context.scene
    for row in (3, 12, 33):
        scene.frame_set(1 + int(person.frame_ids[row]))
        got = [arm[p] for p in bake_file.CONTACT_PROPS]
        np.testing.assert_allclose(got, person.contact[row], atol=1e-6)
    intervals = markers.contact_intervals(person.contact, person.frame_ids)
    downs = sorted(m.frame for m in scene.timeline_markers if m.name == "P1 L down")
    assert downs == sorted(1 + int(person.frame_ids[iv.start]) for iv in intervals if iv.foot == "L")
    prints = [o for o in bpy.data.collections[cap.collection_name].all_objects if "foot" in o.keys()]
    assert len(prints) == len(intervals)
    assert {p["foot"] for p in prints} == {"left", "right"}


def test_trajectory_curve_traces_the_pelvis():
    res = walk_results(gap=(20, 25))
    cap = bake_file.bake_results(res, bake_file.BakeSettings(with_mesh=False))
    curve = bpy.data.objects[f"{cap.armature_names[0]} trajectory"].data
    assert len(curve.splines) == 2                                 # split at the gap
    pts = np.array([p.co[:3] for s in curve.splines for p in s.points])
    _, pos = expected_joints(res.persons[1], cap.ground_height)
    np.testing.assert_allclose(pts, pos[:, 0], atol=1e-5)


@pytest.mark.parametrize("with_position", [True, False])
def test_camera_view_overlays_the_person_on_the_footage(tmp_path, with_position):
    from bpy_extras.object_utils import world_to_camera_view

    clip = write_clip(tmp_path / "walk.mp4", walk_results())
    res = walk_results(video_path=str(clip), with_cam_position=with_position)
    cap = bake_file.bake_results(res, bake_file.BakeSettings(with_mesh=False))
    scene = bpy.context.scene
    cam = bpy.data.objects[cap.camera_name]
    assert scene.camera == cam and cam.data.background_images[0].clip.filepath.endswith("walk.mp4")
    assert scene.active_clip.frame_duration == res.n_frames
    person, K = res.persons[1], res.intrinsics.astype(np.float64)
    arm = bpy.data.objects[cap.armature_names[0]]
    for row in (0, 25, person.n_frames - 1):
        scene.frame_set(1 + int(person.frame_ids[row]))
        ndc = world_to_camera_view(scene, cam, arm.matrix_world @ arm.pose.bones["pelvis"].head)
        got = np.array([ndc.x * res.width, (1 - ndc.y) * res.height])
        t = person.trans_cam[row].astype(np.float64)
        want = K[:2, :2] @ (t[:2] / t[2]) + K[:2, 2]
        np.testing.assert_allclose(got, want, atol=0.02)          # pixels


def test_rebake_replaces_only_its_own_collection():
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.object
    bpy.context.scene.timeline_markers.new("user marker", frame=5)
    res = walk_results(two_people=True)
    first = bake_file.bake_results(res, bake_file.BakeSettings())
    counts = (len(bpy.data.objects), len(bpy.data.actions), len(bpy.context.scene.timeline_markers))
    second = bake_file.bake_results(res, bake_file.BakeSettings())
    assert second.collection_name == first.collection_name
    assert (len(bpy.data.objects), len(bpy.data.actions), len(bpy.context.scene.timeline_markers)) == counts
    assert len(second.armature_names) == 2
    assert [c.name for c in bpy.context.scene.collection.children] == [first.collection_name]
    assert cube.name in bpy.data.objects and "user marker" in bpy.context.scene.timeline_markers


class CancelOnSecondPerson(progress.Progress):
    def emit(self):
        if self.message == "person 2":
            self.cancel()


def _scene_state():
    s = bpy.context.scene
    return (sorted(o.name for o in bpy.data.objects), sorted(a.name for a in bpy.data.actions),
            sorted(c.name for c in bpy.data.collections), [(m.name, m.frame) for m in s.timeline_markers],
            s.render.fps, s.frame_start, s.frame_end, s.camera)


def test_cancel_mid_bake_leaves_the_scene_as_it_was():
    res = walk_results(two_people=True)
    bake_file.bake_results(res, bake_file.BakeSettings())     # an earlier capture must survive
    before = _scene_state()
    changed = walk_results(two_people=True, fps=24.0)
    with pytest.raises(errors.CancelledError):
        bake_file.bake_results(changed, bake_file.BakeSettings(), progress=CancelOnSecondPerson())
    assert _scene_state() == before


@pytest.mark.parametrize("settings, error", [
    (dict(person_ids=(7,)), "person id"),
    (dict(root_mode="hips"), "root_mode"),
    (dict(clip_path="/nonexistent/clip.mp4"), "clip"),
    (dict(smpl_dir="/nonexistent/smpl"), "SMPL"),
])
def test_bad_settings_raise_named_errors_and_touch_nothing(settings, error):
    before = _scene_state()
    with pytest.raises(errors.WhamError, match=error):
        bake_file.bake_results(walk_results(), bake_file.BakeSettings(**settings))
    assert _scene_state() == before


def test_bad_results_file_raises_and_touches_nothing(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, something=np.zeros(3))
    before = _scene_state()
    with pytest.raises(errors.InputError):
        bake_file.bake_results(str(bad))
    assert _scene_state() == before


def test_clip_is_offset_by_the_results_start_frame(tmp_path):
    clip = write_clip(tmp_path / "walk.mp4", walk_results())
    res = walk_results(video_path=str(clip))
    res.start_frame = 3                    # the results begin at video frame 3 of the clip
    cap = bake_file.bake_results(res, bake_file.BakeSettings(frame_start=10, with_mesh=False))
    clip_block = bpy.data.objects[cap.camera_name].data.background_images[0].clip
    assert clip_block.frame_start == 10 - 3 and cap.frame_range == (10, 57)


def test_results_without_people_bake_the_camera_only():
    res = walk_results(with_cam_position=False)
    res.persons = {}
    cap = bake_file.bake_results(res, bake_file.BakeSettings())
    assert cap.armature_names == [] and cap.camera_name in bpy.data.objects
    coll = bpy.data.collections[cap.collection_name]
    assert [o.type for o in coll.objects] == ["CAMERA"]
