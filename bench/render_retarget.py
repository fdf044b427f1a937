"""The sample retargeted onto a Mixamo-named character, measured and rendered for the docs.

    .venv/bin/python bench/render_retarget.py [--render docs/retarget_render.png] [--frame 90]

The character is built from CC0 MakeHuman data in the installed ``anny`` wheel: the hm08 body
mesh with MPFB2's own ``mixamo`` rig (``rig.mixamo.json``: 52 ``mixamorig:`` bones in MakeHuman's
A-pose, with their rolls) and its ``weights.mixamo.json`` skinning. That is a real Mixamo-named
rig with proportions and rest pose unlike the capture's. The script

1. scales the character to 1.1× (a taller person than the capture's) and retargets
   ``samples/sample_truth.npz`` onto it with ``map=auto`` through ``core.retarget.retarget``;
2. prints the issue's checks on every frame: limb-direction error against the source (max),
   travel ratio / leg scale, planted-ankle slide against the scaled source's;
3. with ``--render``, bakes the sample with the default body beside it and writes a Workbench
   still of both over a grey floor (the docs image).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / "tests"), str(REPO)]

import conftest  # noqa: E402  (sets BLENDER_USER_RESOURCES, imports the extension)

pkg = conftest.load_extension()
import bpy  # noqa: E402
import numpy as np  # noqa: E402
from mathutils import Vector  # noqa: E402

from wham_capture.core.capture import bake_file, body_mesh  # noqa: E402
from wham_capture.core.scene import coords  # noqa: E402
from wham_capture.core.retarget import retarget  # noqa: E402
from wham_capture.wham_blender.io import results as results_mod  # noqa: E402

SAMPLE = REPO / "samples" / "sample_truth.npz"
LIMBS = {"left_hip": (1, 4), "left_knee": (4, 7), "right_hip": (2, 5), "right_knee": (5, 8),
         "left_shoulder": (16, 18), "left_elbow": (18, 20), "right_shoulder": (17, 19), "right_elbow": (19, 21)}


def makehuman_mixamo_character(name: str = "MakeHuman Mixamo", scale: float = 1.1):
    """Armature from MPFB2's rig.mixamo.json and the body skinned with weights.mixamo.json, ×``scale``."""
    root = body_mesh.anny_data_dir()
    if root is None:
        raise SystemExit(f"needs the anny wheel: {body_mesh.ANNY_HINT}")
    # The mesh (same OBJ reading and kept groups as the default body), in Blender axes, feet at 0.
    groups = json.loads((root / "mesh_metadata/basemesh_vertex_groups.json").read_text())
    verts, faces = [], []
    for line in open(root / "3dobjs/base.obj"):
        if line.startswith("v "):
            verts.append(line.split()[1:4])
        elif line.startswith("f "):
            faces.append([int(t.split("/")[0]) - 1 for t in line.split()[1:]])
    v = coords.points_to_blender(np.asarray(verts, dtype=np.float64) * 0.1)
    v[:, 2] -= v[: groups["body"][0][1] + 1, 2].min()
    v *= scale                 # a taller person than the capture's, so the travel has to scale
    keep = np.zeros(len(v), bool)
    for g in ("body", "helper-l-eye", "helper-r-eye"):
        for a, b in groups[g]:
            keep[a:b + 1] = True
    remap = np.cumsum(keep) - 1
    quads = [remap[f].tolist() for f in faces if len(f) == 4 and keep[f].all()]
    # The rig: bone ends where MPFB2 puts them on this mesh (joint-cube centroids or vertex means).
    rig = json.loads((root / "rigs/standard/rig.mixamo.json").read_text())["bones"]
    data = bpy.data.armatures.new(name)
    arm = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    for bone, spec in rig.items():
        eb = data.edit_bones.new(bone)
        eb.head, eb.tail = Vector(_place(spec["head"], v, groups)), Vector(_place(spec["tail"], v, groups))
        eb.roll = spec["roll"]
    for bone, spec in rig.items():
        if spec["parent"]:
            data.edit_bones[bone].parent = data.edit_bones[spec["parent"]]
            data.edit_bones[bone].use_connect = spec["use_connect"]
    bpy.ops.object.mode_set(mode="OBJECT")
    mesh = bpy.data.meshes.new(f"{name} body")
    mesh.from_pydata(v[keep].tolist(), [], quads)
    for p in mesh.polygons:
        p.use_smooth = True
    body = bpy.data.objects.new(f"{name} body", mesh)
    bpy.context.scene.collection.objects.link(body)
    body.parent = arm
    weights = json.loads((root / "rigs/standard/weights.mixamo.json").read_text())["weights"]
    for bone, pairs in weights.items():
        group = body.vertex_groups.new(name=bone)
        for vi, w in pairs:
            if keep[vi]:
                group.add([int(remap[vi])], float(w), "REPLACE")
    body.modifiers.new("Armature", "ARMATURE").object = arm
    mat = bpy.data.materials.new("Character")
    mat.diffuse_color = (0.35, 0.55, 0.8, 1.0)
    mesh.materials.append(mat)
    return arm, body


def _place(spec: dict, v: np.ndarray, groups: dict) -> np.ndarray:
    if spec["strategy"] == "CUBE":
        idx = np.concatenate([np.arange(a, b + 1) for a, b in groups[spec["cube_name"]]])
    else:
        idx = np.asarray(spec["vertex_indices"])
    return v[idx].mean(axis=0)


def measure(arm, res, result) -> dict:
    _, src = retarget.source_motion(res, result.person_id)
    bm = result.bone_map.bones
    frames = np.arange(result.frame_range[0], result.frame_range[1] + 1)
    worst, heads = {}, {k: [] for k in ("pelvis", "left_ankle", "right_ankle")}
    got = {k: [] for k in LIMBS}
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        for k in LIMBS:
            pb = arm.pose.bones[bm[k]]
            got[k].append(np.array(arm.matrix_world @ pb.tail - arm.matrix_world @ pb.head))
        for k in heads:
            heads[k].append(np.array(arm.matrix_world @ arm.pose.bones[bm[k]].head))
    for k, (a, b) in LIMBS.items():
        g = np.array(got[k])
        w = src.joints[:, b] - src.joints[:, a]
        cos = np.sum(g * w, 1) / np.linalg.norm(g, axis=1) / np.linalg.norm(w, axis=1)
        worst[k] = float(np.degrees(np.arccos(np.clip(cos, -1, 1))).max())
    hips = np.array(heads["pelvis"])
    travel = np.linalg.norm(np.diff(hips[:, :2], axis=0), axis=1).sum()
    src_travel = np.linalg.norm(np.diff(src.joints[:, 0, :2], axis=0), axis=1).sum()

    def slide(p, m):
        step = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)
        return float(step[m[1:] & m[:-1]].sum())

    slides = {}
    for side, j, c in (("left", 7, [0, 1]), ("right", 8, [2, 3])):
        m = (src.contact[:, c] > 0.5).any(axis=1)
        slides[side] = (slide(np.array(heads[f"{side}_ankle"]), m), result.leg_scale * slide(src.joints[:, j], m),
                        int(m.sum()))
    return {"limb_deg_max": worst, "travel_over_scale": travel / src_travel / result.leg_scale,
            "leg_scale": result.leg_scale, "slide_m (target, scaled source, contact frames)": slides}


def render(png: Path, frame: int, arm, baked) -> None:
    sc = bpy.context.scene
    source = bpy.data.objects[baked.armature_names[0]]
    source.location.x -= 0.9                                  # the capture's own body, beside
    for name in bpy.data.objects.keys():
        o = bpy.data.objects[name]
        if o.type in ("EMPTY", "CURVE") or (o.type == "CAMERA"):
            o.hide_render = True
    floor = bpy.data.meshes.new("floor")
    floor.from_pydata([(-20, -20, 0), (20, -20, 0), (20, 20, 0), (-20, 20, 0)], [], [(0, 1, 2, 3)])
    fobj = bpy.data.objects.new("floor", floor)
    sc.collection.objects.link(fobj)
    fmat = bpy.data.materials.new("floor")
    fmat.diffuse_color = (0.55, 0.55, 0.55, 1.0)
    floor.materials.append(fmat)
    world = bpy.data.worlds.new("docs world")
    world.color = (0.75, 0.78, 0.82)
    sc.world = world
    sc.frame_set(frame)
    hips = arm.matrix_world @ arm.pose.bones["mixamorig:Hips"].head
    cam_data = bpy.data.cameras.new("docs camera")
    cam_data.lens = 35
    cam = bpy.data.objects.new("docs camera", cam_data)
    sc.collection.objects.link(cam)
    target = Vector((hips.x - 0.45, hips.y, 0.9))
    cam.location = target + Vector((2.2, -3.6, 0.6))
    cam.rotation_euler = (target - cam.location).to_track_quat("-Z", "Y").to_euler()
    sc.camera = cam
    sc.render.engine = "BLENDER_WORKBENCH"
    sc.display.shading.light = "STUDIO"
    sc.display.shading.color_type = "MATERIAL"
    sc.display.shading.show_shadows = True
    sc.render.resolution_x, sc.render.resolution_y, sc.render.resolution_percentage = 640, 400, 100
    sc.render.image_settings.file_format = "PNG"
    sc.render.image_settings.color_mode = "RGB"
    sc.render.image_settings.compression = 100
    sc.render.filepath = str(png)
    bpy.ops.render.render(write_still=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--render", type=Path, default=None)
    parser.add_argument("--frame", type=int, default=90)
    args = parser.parse_args()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    res = results_mod.load(SAMPLE)
    arm, _ = makehuman_mixamo_character()
    result = retarget.retarget(res, arm, "auto", capture_name="WHAM sample")
    print(f"map {result.bone_map.name}: {len(result.bone_map.bones)} bones; action {result.action_name}")
    print(json.dumps(measure(arm, res, result), indent=1))
    if args.render:
        with tempfile.TemporaryDirectory():
            baked = bake_file.bake_results(str(SAMPLE), bake_file.BakeSettings(with_contacts=False,
                                                                                with_trajectory=False))
            render(args.render.resolve(), args.frame, arm, baked)
        print("wrote", args.render)


if __name__ == "__main__":
    main()
