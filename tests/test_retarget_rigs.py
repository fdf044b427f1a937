"""Retarget round trips onto Blender's own Rigify human metarig and onto a Mixamo-named armature
with other proportions, checked in real bpy scenes by evaluating the posed bones frame by frame:
limb directions follow the source, travel scales with leg length, planted feet slide no more
than the source's (scaled), unmapped bones stay at rest; then the CLI path and the exports of a
retargeted rig through the external clients."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import clients
import conftest
from test_bake_data import walk_results

bpy = pytest.importorskip("bpy")
pkg = conftest.load_extension()
from mathutils import Vector  # noqa: E402

from wham_capture.core.export import export  # noqa: E402
from wham_capture.core.retarget import retarget  # noqa: E402

pytestmark = pytest.mark.usefixtures("empty_scene")

DIRECTION_TOL_DEG = 10.0   # issue 16; measured max 1.48° (metarig) and 0.82° (Mixamo-named), walk
TRAVEL_TOL = 0.15          # issue 16; measured 0.0 % (both rigs)
SLIDE_MARGIN_M = 0.002     # over the walk, on top of the scaled source slide (measured equal to 0.1 mm)

# SMPL joint pairs (bone head → child) per limb, and the bone that should point the same way.
LIMBS = {"left_hip": 4, "left_knee": 7, "right_hip": 5, "right_knee": 8,
         "left_shoulder": 18, "left_elbow": 20, "right_shoulder": 19, "right_elbow": 21, "spine3": 12}
J = {n: i for i, n in enumerate(("pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
                                 "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
                                 "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
                                 "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand",
                                 "right_hand"))}


def metarig():
    if not hasattr(bpy.types, "RIGIFY_OT_get_frame_range"):   # rigify ships inside bpy; enable it once
        bpy.ops.preferences.addon_enable(module="rigify")    # (as a preference: generation needs it)
    bpy.ops.object.armature_human_metarig_add()
    return bpy.context.object


def _body(bones: dict) -> dict:
    """The map's body joints (the 24 SMPL ones), without the finger joints."""
    return {j: b for j, b in bones.items() if j in J}


def mixamo_rig(leg=1.25, arm=0.85, name="Character"):
    """A Mixamo-named armature in T-pose: legs ×``leg``, arms ×``arm`` of a 1.75 m body, odd rolls."""
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    hip_z = 0.08 + leg * 0.86
    pts = {"Hips": ((0, 0, hip_z), (0, 0, hip_z + 0.1)), "Spine": ((0, 0, hip_z + 0.1), (0, 0, hip_z + 0.22)),
           "Spine1": ((0, 0, hip_z + 0.22), (0, 0, hip_z + 0.34)), "Spine2": ((0, 0, hip_z + 0.34), (0, 0, hip_z + 0.48)),
           "Neck": ((0, 0, hip_z + 0.48), (0, 0, hip_z + 0.58)), "Head": ((0, 0, hip_z + 0.58), (0, 0, hip_z + 0.78)),
           "HeadTop_End": ((0, 0, hip_z + 0.78), (0, 0, hip_z + 0.8))}
    sh_z = hip_z + 0.45
    for side, sx in (("Left", 1.0), ("Right", -1.0)):
        pts.update({
            f"{side}UpLeg": ((sx * 0.09, 0, hip_z - 0.02), (sx * 0.09, 0, 0.08 + leg * 0.44)),
            f"{side}Leg": ((sx * 0.09, 0, 0.08 + leg * 0.44), (sx * 0.09, 0.01, 0.08)),
            f"{side}Foot": ((sx * 0.09, 0.01, 0.08), (sx * 0.09, -0.12, 0.02)),
            f"{side}ToeBase": ((sx * 0.09, -0.12, 0.02), (sx * 0.09, -0.19, 0.02)),
            f"{side}Shoulder": ((sx * 0.04, 0, sh_z), (sx * 0.17, 0, sh_z + 0.01)),
            f"{side}Arm": ((sx * 0.17, 0, sh_z + 0.01), (sx * (0.17 + arm * 0.29), 0, sh_z + 0.01)),
            f"{side}ForeArm": ((sx * (0.17 + arm * 0.29), 0, sh_z + 0.01), (sx * (0.17 + arm * 0.54), 0, sh_z + 0.01)),
            f"{side}Hand": ((sx * (0.17 + arm * 0.54), 0, sh_z + 0.01), (sx * (0.17 + arm * 0.62), 0, sh_z + 0.01)),
            f"{side}HandMiddle1": ((sx * (0.17 + arm * 0.62), 0, sh_z + 0.01), (sx * (0.17 + arm * 0.66), 0, sh_z + 0.01)),
        })
    parents = {"Spine": "Hips", "Spine1": "Spine", "Spine2": "Spine1", "Neck": "Spine2", "Head": "Neck",
               "HeadTop_End": "Head"}
    for side in ("Left", "Right"):
        parents.update({f"{side}UpLeg": "Hips", f"{side}Leg": f"{side}UpLeg", f"{side}Foot": f"{side}Leg",
                        f"{side}ToeBase": f"{side}Foot", f"{side}Shoulder": "Spine2", f"{side}Arm": f"{side}Shoulder",
                        f"{side}ForeArm": f"{side}Arm", f"{side}Hand": f"{side}ForeArm",
                        f"{side}HandMiddle1": f"{side}Hand"})
    rng = np.random.default_rng(16)
    bones = {}
    for short, (head, tail) in pts.items():
        b = data.edit_bones.new(f"mixamorig:{short}")
        b.head, b.tail = Vector(head), Vector(tail)
        b.roll = float(rng.uniform(-np.pi, np.pi))           # rolls unlike the source's
        bones[short] = b
    for child, parent in parents.items():
        bones[child].parent = bones[parent]
        bones[child].use_connect = (bones[child].head - bones[parent].tail).length < 1e-6
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def sample(arm, frames, bones):
    """World heads and tails (F, B, 3) of the posed ``bones``."""
    heads, tails = [], []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        heads.append([np.array(arm.matrix_world @ arm.pose.bones[b].head) for b in bones])
        tails.append([np.array(arm.matrix_world @ arm.pose.bones[b].tail) for b in bones])
    return np.array(heads), np.array(tails)


def slide(points, mask):
    """Horizontal path length (m) of ``points`` (F, 3) between consecutive frames both in ``mask``."""
    step = np.linalg.norm(np.diff(points[:, :2], axis=0), axis=1)
    return float(step[mask[1:] & mask[:-1]].sum())


def check_round_trip(arm, res, result):
    _, src = retarget.source_motion(res, result.person_id)
    bmap = result.bone_map.bones
    frames = np.arange(result.frame_range[0], result.frame_range[1] + 1)
    limbs = [j for j in LIMBS if j in bmap]
    names = [bmap[j] for j in limbs] + [bmap["pelvis"], bmap["left_ankle"], bmap["right_ankle"]]
    heads, tails = sample(arm, frames, names)
    worst = 0.0
    for k, joint in enumerate(limbs):
        got = tails[:, k] - heads[:, k]
        want = src.joints[:, LIMBS[joint]] - src.joints[:, J[joint]]
        cos = np.sum(got * want, 1) / np.linalg.norm(got, axis=1) / np.linalg.norm(want, axis=1)
        worst = max(worst, float(np.degrees(np.arccos(np.clip(cos, -1, 1))).max()))
    assert worst < DIRECTION_TOL_DEG, worst
    hips = heads[:, len(limbs)]
    travel = np.linalg.norm(hips[-1, :2] - hips[0, :2]) / np.linalg.norm(src.joints[-1, 0, :2] - src.joints[0, 0, :2])
    assert abs(travel / result.leg_scale - 1) < TRAVEL_TOL, (travel, result.leg_scale)
    for k, (joint, contacts) in enumerate(((7, [0, 1]), (8, [2, 3]))):
        planted = (src.contact[:, contacts] > 0.5).any(axis=1)
        assert planted.sum() > 5
        got = slide(heads[:, len(limbs) + 1 + k], planted)
        assert got <= result.leg_scale * slide(src.joints[:, joint], planted) + SLIDE_MARGIN_M
    return worst


def test_metarig_round_trip_auto_maps_rigify_and_keeps_unmapped_bones_at_rest():
    arm = metarig()
    assert len(arm.data.bones) == 159 and arm.data.bones["upper_arm.L"].vector.z < 0   # A-pose
    res = walk_results(gap=None)
    result = retarget.retarget(res, arm, "auto", capture_name="WHAM walk")
    assert result.bone_map.name == "rigify" and len(result.bone_map.bones) == 22   # no hands: fingers at rest
    assert arm.animation_data.action.name == result.action_name == f"WHAM walk P{result.person_id} retarget"
    check_round_trip(arm, res, result)
    bpy.context.scene.frame_set(20)
    for name in ("heel.02.L", "breast.L", "f_index.01.L", "nose", "spine.005", "palm.01.R"):
        np.testing.assert_allclose(np.array(arm.pose.bones[name].matrix_basis), np.eye(4), atol=1e-6)


def test_mixamo_named_rig_with_other_proportions():
    arm = mixamo_rig()
    res = walk_results(gap=None)
    result = retarget.retarget(res, arm, "auto")
    assert result.bone_map.name == "mixamo" and len(result.bone_map.bones) == 24
    assert 1.2 < result.leg_scale < 1.4                      # the legs are 25 % longer
    check_round_trip(arm, res, result)
    # "pin" holds planted ankles still where the leg can reach: on this walk (whose source feet
    # slide 1.6 m while planted) the pinned slide is < 10 % of the followed one (measured 6.6 %).
    frames = np.arange(result.frame_range[0], result.frame_range[1] + 1)
    planted = (retarget.source_motion(res, None)[1].contact[:, [0, 1]] > 0.5).any(axis=1)
    followed = slide(sample(arm, frames, ["mixamorig:LeftFoot"])[0][:, 0], planted)
    again = retarget.retarget(res, arm, "mixamo", feet="pin")
    assert again.action_name == result.action_name and len(bpy.data.actions) == 1   # a re-run replaces it
    pinned = slide(sample(arm, frames, ["mixamorig:LeftFoot"])[0][:, 0], planted)
    assert pinned < 0.1 * followed, (pinned, followed)


def test_maps_save_load_and_auto_map_by_names_and_sides(tmp_path):
    arm = mixamo_rig()
    bpy.ops.object.mode_set(mode="EDIT")
    rename = {"Hips": "Pelvis", "LeftUpLeg": "Thigh.Left", "LeftLeg": "Shin.Left", "LeftFoot": "Ankle.Left",
              "RightUpLeg": "Thigh.Right", "RightLeg": "Shin.Right", "RightFoot": "Ankle.Right",
              "LeftArm": "UpperArm.Left", "LeftForeArm": "LowerArm.Left", "RightArm": "UpperArm.Right",
              "RightForeArm": "LowerArm.Right", "Spine": "Torso1", "Spine1": "Torso2", "Spine2": "Torso3",
              "Neck": "Neck", "Head": "Head"}
    for old, new in rename.items():
        arm.data.edit_bones[f"mixamorig:{old}"].name = new
    bpy.ops.object.mode_set(mode="OBJECT")
    bmap = retarget.auto_map(arm)
    assert bmap.name == "auto"
    want = {"pelvis": "Pelvis", "left_hip": "Thigh.Left", "left_knee": "Shin.Left", "left_ankle": "Ankle.Left",
            "right_hip": "Thigh.Right", "right_knee": "Shin.Right", "left_shoulder": "UpperArm.Left",
            "right_elbow": "LowerArm.Right", "spine1": "Torso1", "spine3": "Torso3", "head": "Head"}
    assert {k: bmap.bones.get(k) for k in want} == want
    path = bmap.save(tmp_path / "mine.json")
    loaded = retarget.load_map(str(path))
    assert loaded.bones == bmap.bones
    result = retarget.retarget(walk_results(gap=None), arm, str(path))
    assert result.bone_map.bones == bmap.bones
    (tmp_path / "bad.json").write_text(json.dumps({"bones": {"elbow": "x"}}))
    with pytest.raises(retarget.RetargetError, match="not SMPL joints"):
        retarget.load_map(str(tmp_path / "bad.json"))
    for name in retarget.BUILTIN_MAPS:             # every shipped map names SMPL joints only
        assert len(retarget.load_map(name).bones) >= 22


def test_bad_inputs_leave_the_rig_untouched():
    arm = mixamo_rig()
    before = [np.array(pb.matrix_basis) for pb in arm.pose.bones]
    res = walk_results(gap=None)
    with pytest.raises(retarget.RetargetError, match="finds only"):
        retarget.retarget(res, arm, "rigify")
    with pytest.raises(retarget.RetargetError, match="person id 7"):
        retarget.retarget(res, arm, "auto", person_id=7)
    assert arm.animation_data is None and not bpy.data.actions
    assert all(np.allclose(np.array(pb.matrix_basis), b) for pb, b in zip(arm.pose.bones, before))


def test_cli_retargets_a_blend_rig_and_exports_clean_files(tmp_path):
    metarig()
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "rig.blend"))
    res_path = walk_results(gap=None).save(tmp_path / "walk.npz")
    out = {k: tmp_path / f"walk_on_rig.{k}" for k in ("fbx", "glb", "blend")}
    cmd = [sys.executable, "-m", "wham_blender", "retarget", str(res_path), "--rig", str(tmp_path / "rig.blend"),
           "--fbx", str(out["fbx"]), "--glb", str(out["glb"]), "--blend", str(out["blend"]), "--preset", "unreal",
           "--save-map", str(tmp_path / "used.json")]
    done = subprocess.run(cmd, cwd=conftest.REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "onto metarig (map rigify, 22 bones" in done.stdout
    assert json.loads((tmp_path / "used.json").read_text())["name"] == "rigify"
    clients.assert_glb_clean(out["glb"])
    scene = clients.assimp_read(out["fbx"])
    top = scene["rootnode"]["children"]
    assert [c["name"] for c in top] == ["Armature"]
    np.testing.assert_allclose(clients.node_matrix(top[0]), np.eye(4), atol=1e-6)
    assert [c["name"] for c in top[0]["children"]] == ["root"] and top[0]["children"][0]["children"][0]["name"] == "spine"
    anims = clients.animations(scene)
    assert [a["name"] for a in anims] == ["WHAM walk P1 retarget"]
    assert abs(anims[0]["start_s"]) < 1e-6 and abs(anims[0]["end_s"] - 47 / 30) < 2e-3
    glb = clients.assimp_read(out["glb"])
    assert [a["name"] for a in clients.animations(glb)] == ["WHAM walk P1 retarget"]
    bad = subprocess.run(cmd[:7] + ["--map", "nosuch", "--glb", str(tmp_path / "x.glb")], cwd=conftest.REPO,
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 1 and bad.stderr.strip().splitlines()[-1].startswith("error: bone map 'nosuch'")
    assert len(bad.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.glb").exists()


@pytest.mark.parametrize("preset", ["unity", "generic"])
def test_retargeted_mixamo_rig_exports_with_presets(tmp_path, preset):
    arm = mixamo_rig()
    result = retarget.retarget(walk_results(gap=None), arm, "auto", capture_name="WHAM walk")
    target = retarget.rig_export(arm, result)
    fbx = export.export_fbx(str(tmp_path / f"{preset}.fbx"), target, preset)
    glb = export.export_glb(str(tmp_path / f"{preset}.glb"), target, preset)
    clients.assert_glb_clean(glb)
    for path in (fbx, glb):
        scene = clients.assimp_read(path)
        for child in scene["rootnode"]["children"]:   # object nodes; a rig without mesh may start at Hips in glTF
            if not child["name"].startswith("mixamorig:"):
                np.testing.assert_allclose(clients.node_matrix(child), np.eye(4), atol=1e-6, err_msg=child["name"])
        assert [a["name"] for a in clients.animations(scene)] == [result.action_name]
    assert arm.animation_data.action.name == result.action_name and arm.name == "Character"


def test_object_transformed_rig_round_trips_and_exports_without_transform_nodes(tmp_path):
    """A rig as Mixamo's FBX imports it (cm bones, object scale 0.01 and 90° about X) follows the
    source like the plain one, and the export moves that transform into the data."""
    from mathutils import Matrix
    arm = mixamo_rig()
    res = walk_results(gap=None)
    plain = retarget.retarget(res, arm, "auto")
    _, _, limbs_plain = None, None, check_round_trip(arm, res, plain)
    arm.data.transform(Matrix.Rotation(-np.pi / 2, 4, "X") @ Matrix.Scale(100, 4))
    arm.matrix_world = Matrix.Rotation(np.pi / 2, 4, "X") @ Matrix.Scale(0.01, 4)
    result = retarget.retarget(res, arm, "auto", capture_name="WHAM walk")
    assert abs(result.leg_scale - plain.leg_scale) < 1e-6
    assert abs(check_round_trip(arm, res, result) - limbs_plain) < 0.1
    target = retarget.rig_export(arm, result)
    for preset in ("unreal", "unity"):
        path = export.export_fbx(str(tmp_path / f"{preset}.fbx"), target, preset)
        scene = clients.assimp_read(path)
        for node, _, depth in clients.walk_nodes(scene["rootnode"]):
            np.testing.assert_allclose(clients.node_scales(node), 1.0, atol=1e-4, err_msg=node["name"])
            if depth == 1:
                np.testing.assert_allclose(clients.node_matrix(node), np.eye(4), atol=1e-6, err_msg=node["name"])
    glb = export.export_glb(str(tmp_path / "rig.glb"), target, "generic")
    clients.assert_glb_clean(glb)
    np.testing.assert_allclose(np.array(arm.matrix_world), np.array(Matrix.Rotation(np.pi / 2, 4, "X") @
                                                                    Matrix.Scale(0.01, 4)), atol=1e-6)


def test_cli_reads_fbx_and_glb_rigs(tmp_path):
    mixamo_rig()                     # the only object in the scene: both exporters write it
    bpy.ops.export_scene.fbx(filepath=str(tmp_path / "rig.fbx"), object_types={"ARMATURE"}, add_leaf_bones=False)
    bpy.ops.export_scene.gltf(filepath=str(tmp_path / "rig.glb"), export_format="GLB")
    res_path = walk_results(gap=None).save(tmp_path / "walk.npz")
    for rig in ("rig.fbx", "rig.glb"):
        out = tmp_path / f"out_{rig}.glb"
        done = subprocess.run([sys.executable, "-m", "wham_blender", "retarget", str(res_path), "--rig",
                               str(tmp_path / rig), "--glb", str(out), "--preset", "unity"],
                              cwd=conftest.REPO, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
        assert "(map mixamo, 24 bones" in done.stdout, done.stdout
        clients.assert_glb_clean(out)
        assert [a["name"] for a in clients.animations(clients.assimp_read(out))] == ["WHAM walk P1 retarget"]


def ue_rig():
    """A UE5-Mannequin-named rig: ``root`` on the ground above ``pelvis``, an IK helper, the
    Mixamo test rig's bones renamed (``spine_01/03/05``; ``spine_02/04`` absent)."""
    arm = mixamo_rig(name="SK_Mannequin")
    names = {"Hips": "pelvis", "Spine": "spine_01", "Spine1": "spine_03", "Spine2": "spine_05", "Neck": "neck_01",
             "Head": "head", "HeadTop_End": "head_end"}
    for side, s in (("Left", "l"), ("Right", "r")):
        names.update({f"{side}UpLeg": f"thigh_{s}", f"{side}Leg": f"calf_{s}", f"{side}Foot": f"foot_{s}",
                      f"{side}ToeBase": f"ball_{s}", f"{side}Shoulder": f"clavicle_{s}", f"{side}Arm": f"upperarm_{s}",
                      f"{side}ForeArm": f"lowerarm_{s}", f"{side}Hand": f"hand_{s}", f"{side}HandMiddle1": f"middle_01_{s}"})
    bpy.ops.object.mode_set(mode="EDIT")
    eb = arm.data.edit_bones
    for old, new in names.items():
        eb[f"mixamorig:{old}"].name = new
    root = eb.new("root")
    root.head, root.tail = Vector((0, 0, 0)), Vector((0, 0.25, 0))
    eb["pelvis"].parent = root
    ik = eb.new("ik_foot_root")
    ik.head, ik.tail, ik.parent = Vector((0, 0, 0)), Vector((0, 0, 0.1)), root
    bpy.ops.object.mode_set(mode="OBJECT")
    return arm


def test_ue5_named_rig_exports_its_travel_on_the_root_bone(tmp_path):
    arm = ue_rig()
    res = walk_results(gap=None)
    result = retarget.retarget(res, arm, "auto", capture_name="WHAM walk")
    assert result.bone_map.name == "unreal" and len(result.bone_map.bones) == 24
    check_round_trip(arm, res, result)
    bpy.context.scene.frame_set(30)
    np.testing.assert_allclose(np.array(arm.pose.bones["root"].matrix_basis), np.eye(4), atol=1e-9)  # unmapped
    frames = np.arange(result.frame_range[0], result.frame_range[1] + 1)
    names = ["pelvis", "foot_l", "hand_r", "head"]
    before = sample(arm, frames, names)[0]
    path = export.export_fbx(str(tmp_path / "ue.fbx"), retarget.rig_export(arm, result), "unreal")
    scene = clients.assimp_read(path)
    top = scene["rootnode"]["children"]
    assert [c["name"] for c in top] == ["Armature"]
    assert [c["name"] for c in top[0]["children"]] == ["root"]
    assert sorted(c["name"] for c in top[0]["children"][0]["children"]) == ["ik_foot_root", "pelvis"]
    anim = scene["animations"][0]
    root_keys = np.array([k[1] for ch in anim["channels"] if ch["name"] == "root" for k in ch["positionkeys"]])
    # The root follows the hips over the ground (smoothed, σ = 0.1 s, like the bake's root mode).
    under = np.linalg.norm(root_keys[:, :2] - 100 * before[:, 0, :2], axis=1)
    assert len(root_keys) == len(frames) and under.max() < 8.0      # measured 6.0 cm (at the clip's ends)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.fbx(filepath=path)
    back = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    after = sample(back, frames, names)[0]
    assert np.abs(after - before).max() < 1e-4                # the same pose in the world


def test_generated_rigify_rig_is_driven_through_its_fk_controls():
    """The metarig generated into a Rigify control rig (706 bones): keys go on the FK controls,
    the limbs' IK/FK switches go to FK, and the deform bones follow the source."""
    meta = metarig()
    bpy.ops.pose.rigify_generate()
    rig = next(o for o in bpy.data.objects if o.type == "ARMATURE" and o != meta)
    assert len(rig.data.bones) == 706
    res = walk_results(n_frames=24, gap=None)
    result = retarget.retarget(res, rig, "rigify_generated")
    assert len(result.bone_map.bones) == 22 and rig.pose.bones["thigh_parent.L"]["IK_FK"] == 1.0
    _, src = retarget.source_motion(res, result.person_id)
    frames = np.arange(result.frame_range[0], result.frame_range[1] + 1)
    pairs = {"DEF-thigh.L": (1, 4), "DEF-shin.L": (4, 7), "DEF-upper_arm.R": (17, 19), "DEF-forearm.R": (19, 21),
             "DEF-spine.003": (9, 12)}
    heads, tails = sample(rig, frames, list(pairs))
    for k, (a, b) in enumerate(pairs.values()):
        got, want = tails[:, k] - heads[:, k], src.joints[:, b] - src.joints[:, a]
        cos = np.sum(got * want, 1) / np.linalg.norm(got, axis=1) / np.linalg.norm(want, axis=1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < DIRECTION_TOL_DEG   # measured ≤ 2.8°


@pytest.mark.parametrize("build, builtin", [("mixamo_rig", "mixamo"), ("metarig", "rigify")])
def test_auto_map_by_topology_alone_on_anonymous_bone_names(build, builtin):
    """Bones renamed Bone.000 …: the skeleton's shape alone finds the same 22 body bones as the
    named map (hands excepted), on a T-pose and on the A-pose metarig with its face and fingers."""
    arm = globals()[build]()
    bpy.ops.object.mode_set(mode="EDIT")
    original = {}
    for i, bone in enumerate(list(arm.data.edit_bones)):
        original[f"Bone.{i:03d}"] = bone.name
        bone.name = f"Bone.{i:03d}"
    bpy.ops.object.mode_set(mode="OBJECT")
    bmap = retarget.auto_map(arm)
    assert bmap.name == "topology"
    named = retarget.load_map(builtin).bones
    got = {joint: original[bone] for joint, bone in bmap.bones.items()}
    assert {j: named[j] for j in got} == got and len(got) == 22
    result = retarget.retarget(walk_results(gap=None), arm, bmap)
    check_round_trip(arm, walk_results(gap=None), result)


def mixamo_rig_with_fingers():
    """The Mixamo-named rig with the five three-bone fingers of each hand (Mixamo's names)."""
    arm = mixamo_rig()
    data = arm.data
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    names = {"thumb": "Thumb", "index": "Index", "middle": "Middle", "ring": "Ring", "pinky": "Pinky"}
    for side, sx in (("Left", 1.0), ("Right", -1.0)):
        hand = data.edit_bones[f"mixamorig:{side}Hand"]
        data.edit_bones.remove(data.edit_bones[f"mixamorig:{side}HandMiddle1"])
        for f, (finger, short) in enumerate(names.items()):
            parent, start = hand, hand.tail + Vector((0, 0.02 * (f - 2), 0))
            for k in (1, 2, 3):
                b = data.edit_bones.new(f"mixamorig:{side}Hand{short}{k}")
                b.head, b.tail = start, start + Vector((sx * 0.025, 0, 0))
                b.parent, start = parent, b.tail
                b.use_connect = k > 1
                parent = b
    bpy.ops.object.mode_set(mode="OBJECT")
    return arm


def test_fingers_retarget_onto_a_mixamo_rig_with_finger_bones():
    """Issue 21: the capture's finger joints drive the rig's finger bones (the built-in Mixamo map
    carries them): a curled source index finger curls the target's, an open hand stays open."""
    from test_hands_bake import hand_results

    res = hand_results(curl_deg=60.0)
    arm = mixamo_rig_with_fingers()
    result = retarget.retarget(res, arm, bone_map="mixamo")
    assert result.bone_map.bones["left_index1"] == "mixamorig:LeftHandIndex1"
    assert len(result.bone_map.bones) == 22 + 30                # body without the two hand ends, + fingers
    assert "left_hand" not in result.bone_map.bones       # the middle finger is its own bone now
    first, last = result.frame_range
    heads, tails = sample(arm, [first, last], ["mixamorig:LeftHandIndex1", "mixamorig:LeftHandIndex3",
                                              "mixamorig:LeftHand", "mixamorig:LeftHandMiddle3"])
    def bend(frame, tip):  # angle between the hand bone and a finger's last segment
        a, b = tails[frame, 2] - heads[frame, 2], tails[frame, tip] - heads[frame, tip]
        return float(np.degrees(np.arccos(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b))))
    # the index's last segment turns with the source's 3 × 60° curl; the open middle finger keeps its
    # direction (its rest direction is the source's, a little off the hand bone's)
    assert bend(1, 1) - bend(0, 1) > 90.0
    assert abs(bend(1, 3) - bend(0, 3)) < 10.0
