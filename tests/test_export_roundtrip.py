"""Export each preset, re-import the file, and compare world-space bone and camera matrices."""
from __future__ import annotations

import os

import numpy as np
import pytest

import clients
import conftest
from test_bake_data import walk_results

bpy = pytest.importorskip("bpy")
pkg = conftest.load_extension()
from wham_capture.core.capture import bake_file  # noqa: E402
from wham_capture.core.export import export  # noqa: E402
from wham_capture.wham_blender import errors  # noqa: E402

TOL = 1e-4


pytestmark = pytest.mark.usefixtures("empty_scene")


def record(arm, cam, frames, names=None):
    """World bone heads (F, B, 3) and unit bone axes (F, B, 3, 3) by name order, camera (F, 4, 4).

    Axes are normalised: the Unreal file comes back in a metre scene as a cm armature with
    object scale 0.01, so world matrices carry that scale.
    """
    names = sorted(b.name for b in arm.pose.bones) if names is None else names
    heads, axes, cams = [], [], []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        mats = np.array([np.array(arm.matrix_world @ arm.pose.bones[n].matrix) for n in names])
        heads.append(mats[:, :3, 3])
        axes.append(mats[:, :3, :3] / np.linalg.norm(mats[:, :3, :3], axis=1, keepdims=True))
        cams.append(np.array(cam.matrix_world) if cam is not None else np.eye(4))
    return names, np.array(heads), np.array(axes), np.array(cams)


def reimport(path, take=None):
    """Import ``path``; with several FBX takes, give each armature the action of ``take``."""
    before = set(bpy.data.objects)
    if path.endswith(".glb"):
        bpy.ops.import_scene.gltf(filepath=path)
    else:
        bpy.ops.import_scene.fbx(filepath=path)   # takes start at 0: the default offset puts them on frame 1
    new = [o for o in bpy.data.objects if o not in before]
    arms = [o for o in new if o.type == "ARMATURE"]
    cams = [o for o in new if o.type == "CAMERA"]
    for obj in arms + cams:   # glTF: animations come as NLA tracks; FBX: one action per take
        ad = obj.animation_data
        if ad is None:
            continue
        wanted = [a for a in bpy.data.actions if a.name.startswith(obj.name + "|") and
                  (take is None or a.name.endswith(take if obj.type == "ARMATURE" else "camera motion"))]
        if wanted and not path.endswith(".glb"):
            ad.action = wanted[0]
        elif ad.action is None and ad.nla_tracks:
            ad.action = ad.nla_tracks[0].strips[0].action
        if ad.action is not None and hasattr(ad.action, "slots") and ad.action_slot is None:
            ad.action_slot = ad.action.slots[0]
    return arms, cams, new


@pytest.mark.parametrize("root_mode", ["pelvis", "root_bone"])
@pytest.mark.parametrize("preset", ["unity", "unreal", "generic"])
@pytest.mark.parametrize("fmt", ["fbx", "glb"])
def test_round_trip_keeps_world_matrices(tmp_path, fmt, preset, root_mode):
    res = walk_results(gap=None)
    cap = bake_file.bake_results(res, bake_file.BakeSettings(root_mode=root_mode))
    arm, cam = bpy.data.objects[cap.armature_names[0]], bpy.data.objects[cap.camera_name]
    frames = np.arange(cap.frame_range[0], cap.frame_range[1] + 1)
    names, heads, axes, cams = record(arm, cam, frames)
    if fmt == "glb":
        path = export.export_glb(str(tmp_path / f"capture_{preset}.glb"), cap, preset)
    else:
        path = export.export_fbx(str(tmp_path / f"capture_{preset}.fbx"), cap, preset)
    assert arm.name == cap.armature_names[0]            # the originals keep their names
    helpers = [lc for lc in bpy.context.view_layer.layer_collection.children[0].children]
    assert helpers and not any(lc.exclude for lc in helpers)   # footprints stay in the view layer
    if fmt == "glb":
        clients.assert_glb_clean(path)
    assert [a["start_s"] for a in clients.animations(clients.assimp_read(path))][0] == 0.0
    arms, cams2, new = reimport(path, take=f"{arm.name} motion")
    with_camera = preset == "generic"
    assert len(arms) == 1 and len(cams2) == int(with_camera)
    assert any(o.type == "MESH" for o in new)
    if fmt == "fbx" and preset == "unreal":
        assert arms[0].name.startswith("Armature")       # UE drops this node instead of adding a root
    got_names = sorted(b.name for b in arms[0].pose.bones)
    if preset == "unreal":
        assert "root" in got_names                       # the ground root bone, added when missing
        assert arms[0].data.bones["root"].head_local.length < 1e-6
    else:
        assert got_names == names                        # 24 SMPL bones (+ root), no leaf bones
    shift = -1 if fmt == "glb" else 0                    # glTF clips land on frame 0, FBX takes on 1
    _, heads2, axes2, cams_got = record(arms[0], cams2[0] if with_camera else None, frames + shift, names)
    assert np.abs(heads2 - heads).max() < TOL
    assert np.abs(axes2 - axes).max() < TOL
    if with_camera:
        assert np.abs(cams_got - cams).max() < TOL
        proj, proj2 = projection(cam), projection(cams2[0])
        np.testing.assert_allclose(np.diag(proj2)[:2], np.diag(proj)[:2], atol=1e-4)   # same field of view
        if fmt != "glb":   # glTF cameras have no principal-point shift
            np.testing.assert_allclose(proj2[:2, 2], proj[:2, 2], atol=1e-4)


def projection(cam):
    """The camera's effective projection matrix at the scene's render size (4, 4)."""
    r = bpy.context.scene.render
    return np.array(cam.calc_matrix_camera(bpy.context.evaluated_depsgraph_get(),
                                           x=r.resolution_x, y=r.resolution_y))


def test_unreal_writes_one_skeleton_per_file(tmp_path):
    bpy.ops.object.armature_add()                   # the user's own object called "Armature"
    user_rig = bpy.context.object
    assert user_rig.name == "Armature"
    cap = bake_file.bake_results(walk_results(two_people=True), bake_file.BakeSettings(with_mesh=False))
    with pytest.raises(errors.InputError, match="one skeleton"):
        export.export_fbx(str(tmp_path / "both.fbx"), cap, "unreal")
    assert not (tmp_path / "both.fbx").exists()
    written = export.export_fbx_files(str(tmp_path / "people.fbx"), cap, "unreal")
    assert [os.path.basename(p) for p in written] == ["people.fbx", "people_2.fbx"]
    assert user_rig.name == "Armature" and sorted(cap.armature_names) == sorted(
        o.name for o in bpy.data.objects if o.name.startswith("WHAM") and o.type == "ARMATURE")
    for path in written:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        arms, _, _ = reimport(path)
        assert [a.name for a in arms] == ["Armature"]


def test_export_errors_leave_files_and_scene_alone(tmp_path):
    cap = bake_file.bake_results(walk_results(), bake_file.BakeSettings(with_mesh=False))
    existing = tmp_path / "keep.fbx"
    existing.write_bytes(b"previous export")
    footprint = next(o for o in bpy.data.objects if "footprint 000" in o.name)
    footprint.select_set(True)                       # the user's selection includes a helper
    selected = [o.name for o in bpy.context.view_layer.objects if o.select_get()]
    export.export_fbx(str(tmp_path / "ok.fbx"), cap, "generic")
    assert [o.name for o in bpy.context.view_layer.objects if o.select_get()] == selected
    with pytest.raises(export.InputError, match="unknown FBX preset"):
        export.export_fbx(str(existing), cap, "maya")
    with pytest.raises(export.ExportError, match="does not exist"):
        export.export_glb(str(tmp_path / "missing" / "x.glb"), cap)
    with pytest.raises(export.ExportError, match="folder"):
        export.export_fbx(str(tmp_path), cap)
    with pytest.raises(errors.WhamError):
        bake_file.bake_file(str(tmp_path / "nothing.npz"), fbx=str(existing))
    assert existing.read_bytes() == b"previous export"
    assert [o.name for o in bpy.context.view_layer.objects if o.select_get()] == selected
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]   # no temp files left


def test_bake_file_checks_preset_and_paths_before_baking(tmp_path):
    res = walk_results()
    path = res.save(tmp_path / "walk.npz")
    with pytest.raises(export.InputError):
        bake_file.bake_file(str(path), fbx=str(tmp_path / "x.fbx"), preset="maya")
    with pytest.raises(export.ExportError):
        bake_file.bake_file(str(path), glb=str(tmp_path / "no" / "x.glb"))
    assert len(bpy.data.objects) == 0 and not list(tmp_path.glob("x.*"))


def test_presets_are_frozen_and_documented():
    assert set(export.FBX_PRESETS) == {"unity", "unreal", "generic"}
    for preset in export.FBX_PRESETS.values():
        with pytest.raises(Exception):
            preset.add_leaf_bones = True                # frozen dataclass
        kw = preset.keywords()
        assert kw["add_leaf_bones"] is False and kw["bake_anim_simplify_factor"] == 0.0
    assert export.FBX_PRESETS["unity"].apply_scale_options == "FBX_SCALE_ALL"
    assert export.FBX_PRESETS["unreal"].ground_root and export.FBX_PRESETS["unreal"].centimetres
