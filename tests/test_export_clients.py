"""Each preset's FBX and GLB as other programs read them: the Khronos glTF-Validator and assimp.

One bake of the synthetic walk (travel on the pelvis, the bake's default), exported with every
preset, then checked the way a game developer would: node tree and transforms, units, the ground
root bone, animation names, start and length, the body's material, validator issues.
"""
from __future__ import annotations

import numpy as np
import pytest

import clients
import conftest
from test_bake_data import walk_results

bpy = pytest.importorskip("bpy")
pkg = conftest.load_extension()
from wham_capture.core.capture import bake_file  # noqa: E402
from wham_capture.core.export import export  # noqa: E402

PRESETS = ("unreal", "unity", "generic")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("exports")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    res = walk_results(gap=None)
    cap = bake_file.bake_results(res, bake_file.BakeSettings())
    files = {}
    for preset in PRESETS:
        files[preset, "fbx"] = export.export_fbx(str(folder / f"{preset}.fbx"), cap, preset)
        files[preset, "glb"] = export.export_glb(str(folder / f"{preset}.glb"), cap, preset)
    names = sorted(o.name for o in bpy.data.objects)
    yield cap, res, files, names
    bpy.ops.wm.read_factory_settings(use_empty=True)


def test_export_leaves_the_scene_as_it_was(exported):
    cap, _, _, names = exported
    assert names == sorted(o.name for o in bpy.data.objects)
    assert [s.name for s in bpy.data.scenes] == ["Scene"]
    assert not [a for a in bpy.data.actions if "exporting" in a.name or a.name.endswith(".001")]
    assert "root" not in bpy.data.objects[cap.armature_names[0]].data.bones   # only the copy got one


def test_glbs_are_validator_clean_and_differ_by_preset(exported):
    _, _, files, _ = exported
    glbs = [files[p, "glb"] for p in PRESETS]
    clients.assert_glb_clean(*glbs)
    blobs = [open(p, "rb").read() for p in glbs]
    assert len(set(blobs)) == 3


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("fmt", ["fbx", "glb"])
def test_assimp_reads_identity_nodes_named_takes_from_zero(exported, preset, fmt):
    cap, res, files, _ = exported
    scene = clients.assimp_read(files[preset, fmt])
    root = scene["rootnode"]
    arm_name, mesh_name, cam_name = cap.armature_names[0], cap.mesh_names[0], cap.camera_name
    top = [c["name"] for c in root["children"]]
    # No scale-100 or −90° nodes above the bones (bones carry the pose; the camera its own path).
    for child in [c for c in root["children"] if c["name"] != cam_name]:
        np.testing.assert_allclose(clients.node_matrix(child), np.eye(4), atol=1e-6, err_msg=child["name"])
    for node, _, _ in clients.walk_nodes(root):
        np.testing.assert_allclose(clients.node_scales(node), 1.0, atol=1e-4, err_msg=node["name"])
    want_anims = [f"{arm_name} motion"] + ([f"{cam_name} motion"] if preset == "generic" else [])
    anims = clients.animations(scene)
    assert sorted(a["name"] for a in anims) == sorted(want_anims)
    length = (res.n_frames - 1) / res.fps
    for a in anims:
        assert abs(a["start_s"]) < 1e-6 and abs(a["end_s"] - length) < 2e-3, a
    assert "WHAM body" in clients.material_names(scene)
    body = next(m for m in scene["meshes"] if m["name"].startswith(mesh_name))
    assert len(body["bones"]) >= 24                                           # skinned to the skeleton
    verts = np.array(body["vertices"]).reshape(-1, 3)
    has_root = clients.find_node(root, "root")[0] is not None
    if fmt == "fbx" and preset == "unreal":
        assert sorted(top) == sorted(["Armature", mesh_name])
        arm_node, _ = clients.find_node(root, "Armature")
        assert [c["name"] for c in arm_node["children"]] == ["root"]          # the ground root bone
        assert [c["name"] for c in arm_node["children"][0]["children"]] == ["pelvis"]
        height = np.ptp(verts[:, 2])                                          # Z up, centimetres
        assert 150 < height < 200, height
    elif fmt == "fbx" and preset == "unity":
        assert top == [f"{arm_name} character"]                               # one root per character
        assert sorted(c["name"] for c in root["children"][0]["children"]) == sorted([arm_name, mesh_name])
        assert 1.5 < np.ptp(verts[:, 1]) < 2.0                                # Y up, metres
        assert not has_root
    elif fmt == "fbx":
        assert sorted(top) == sorted([arm_name, mesh_name, cam_name])
        assert 1.5 < np.ptp(verts[:, 2]) < 2.0                                # Z up, metres
    else:   # glTF: metres, Y up; the skinned mesh is a root node
        assert mesh_name in top and (cam_name in top) == (preset == "generic")
        assert 1.5 < np.ptp(verts[:, 1]) < 2.0
        assert has_root == (preset == "unreal")
