"""Edited contacts drive the foot lock and the world path (issue 30, deliverable 4, the contacts part):
Review → Apply Contact Edits pins the feet to the footprints as the animator left them — a deleted
footprint frees its foot and leaves the path as baked, an added one holds the ankle there within 2 mm
over its whole contact, the pelvis path corrected over those frames so that the leg reaches without
stretching, and every key outside them stays bit for bit. A synthetic walk baked with contacts."""
from __future__ import annotations

import numpy as np
import pytest

import test_ui_support as support
from test_bake_data import walk_results

bpy = pytest.importorskip("bpy")


def bake_walk(tmp_path, contacts: bool):
    """The synthetic walk baked from the sidebar in a fresh scene; returns its armature."""
    support.fresh_scene(tmp_path / "cache")
    path = tmp_path / "walk.npz"
    walk_results(gap=None).save(path)
    props = bpy.context.scene.wham_capture
    props.results_file, props.with_contacts, props.with_mesh = str(path), contacts, False
    assert bpy.ops.wham.bake() == {'FINISHED'}
    return bpy.data.objects[props.baked_armatures.split(",")[0]]


@pytest.fixture
def baked(tmp_path):
    return bake_walk(tmp_path, contacts=True)


def left_prints(arm):
    group = bpy.data.objects[arm["wham_footprints"]]
    return sorted((o for o in group.children if o.get("foot") == "left"), key=lambda o: o["frame_start"])


def influence(arm, frame):
    bpy.context.scene.frame_set(frame)
    return arm.pose.bones["left_knee"].constraints["WHAM foot lock left"].influence


def body_keys(arm) -> dict:
    """The bone keys (constraint influences left out) {(path, index): (N, 2) co}."""
    from wham_capture.core.scene.bake import object_fcurves

    out = {}
    for fc in object_fcurves(arm):
        if fc.data_path.startswith("pose.bones") and "constraints" not in fc.data_path:
            co = np.zeros(2 * len(fc.keyframe_points), np.float32)
            fc.keyframe_points.foreach_get("co", co)
            out[fc.data_path, fc.array_index] = co.reshape(-1, 2)
    return out


def test_a_deleted_footprint_frees_its_foot_and_an_added_one_holds_it(baked):
    arm = baked
    baked_keys = body_keys(arm)
    assert bpy.ops.wham.apply_contact_edits() == {'FINISHED'}
    unedited = body_keys(arm)
    assert all(np.array_equal(baked_keys[k], unedited[k]) for k in baked_keys)   # no edit: the path as baked
    prints = left_prints(arm)
    gone = prints[1]
    mid = (gone["frame_start"] + gone["frame_end"]) // 2
    assert influence(arm, mid) == pytest.approx(1.0)
    for child in list(gone.children):
        bpy.data.objects.remove(child)
    bpy.data.objects.remove(gone)                                # the animator deletes a false contact
    assert bpy.ops.wham.apply_contact_edits() == {'FINISHED'}
    assert influence(arm, mid) == pytest.approx(0.0)
    freed = body_keys(arm)
    assert all(np.array_equal(baked_keys[k], freed[k]) for k in baked_keys)        # the foot free, the path as baked
    # ... and adds a shorter one inside the freed stretch: a copy of another footprint, its ankle target
    # put where the ankle is at the new contact's first frame
    source = left_prints(arm)[0]
    start = mid - 2
    scene = bpy.context.scene
    scene.frame_set(start)
    here = np.array(arm.matrix_world @ arm.pose.bones["left_ankle"].head)
    added = source.copy()
    added["frame_start"], added["frame_end"] = start, start + 3
    source.users_collection[0].objects.link(added)
    ankle_target = [c for c in source.children if c.name.endswith("ankle")][0].copy()
    source.users_collection[0].objects.link(ankle_target)
    ankle_target.parent = added
    ankle_target.name = f"{added.name} ankle"                   # footprints_of finds the target by its name
    ankle_target.matrix_world.translation = here
    bpy.context.view_layer.update()
    target = np.array(ankle_target.matrix_world.translation)
    def errors(mode):
        assert bpy.ops.wham.apply_contact_edits(mode=mode) == {'FINISHED'}
        out = []
        for frame in range(start, start + 4):
            scene.frame_set(frame)
            out.append(float(np.linalg.norm(np.array(arm.matrix_world @ arm.pose.bones["left_ankle"].head) - target)))
        return out

    ik = errors("ik")
    print("added contact, ankle from its footprint (m):", ik)
    # without the path correction the baked pelvis moved on and the stretched leg fell 11-35 mm short two
    # frames on; with it the leg IK holds the ankle over the whole contact
    assert max(ik) < 2e-3, ik
    after = body_keys(arm)
    from wham_capture.core.scene.foot_lock import PATH_FALLOFF
    near = lambda f: (f >= start - PATH_FALLOFF) & (f <= start + 3 + PATH_FALLOFF)  # noqa: E731
    moved = set()
    for key, co in baked_keys.items():
        outside = ~near(co[:, 0])
        assert np.array_equal(co[outside], after[key][outside]), key              # the rest of the bake as it was
        if not np.array_equal(co, after[key]):
            moved.add(key[0])
    assert moved == {'pose.bones["pelvis"].location'}, moved                      # only the path changed
    # the path correction lets the leg reach without stretching: the hip within the leg's length of the
    # footprint on every frame of the contact
    leg = arm.data.bones["left_hip"].length + arm.data.bones["left_knee"].length
    reach = []
    for frame in range(start, start + 4):
        scene.frame_set(frame)
        reach.append(float(np.linalg.norm(np.array(arm.matrix_world @ arm.pose.bones["left_hip"].head) - target)))
    print(f"hip to footprint {np.round(reach, 4).tolist()} m, leg {leg:.4f} m")
    assert max(reach) <= leg + 1e-5, (reach, leg)


def test_without_footprints_it_is_one_line(tmp_path):
    bake_walk(tmp_path, contacts=False)
    with pytest.raises(RuntimeError, match="no footprints"):
        bpy.ops.wham.apply_contact_edits()
