"""Foot lock from the (editable) footprints: IK and root correction, re-runnable after edits."""
from __future__ import annotations

import numpy as np
import pytest

import conftest
from test_bake_data import walk_results

bpy = pytest.importorskip("bpy")
pkg = conftest.load_extension()
from wham_capture.core.capture import bake_file  # noqa: E402
from wham_capture.core.scene import foot_lock  # noqa: E402


pytestmark = pytest.mark.usefixtures("empty_scene")


def planted_error(arm, single_support=False):
    """Per footprint frame: horizontal distance (m) of the ankle from its footprint's target.

    With ``single_support`` only frames where exactly one foot is planted are measured.
    """
    prints = foot_lock.footprints_of(arm)
    errors = []
    for p in prints:
        for f in range(p.frame_start, p.frame_end + 1):
            if single_support and sum(q.frame_start <= f <= q.frame_end for q in prints) != 1:
                continue
            bpy.context.scene.frame_set(f)
            ankle = np.array(arm.matrix_world @ arm.pose.bones[foot_lock.ANKLES[p.foot][0]].head)
            errors.append(np.linalg.norm((ankle - p.target)[:2]))
    return np.array(errors)


def ankle_track(arm):
    out = []
    for f in range(1, 49, 4):
        bpy.context.scene.frame_set(f)
        out.append([np.array(arm.pose.bones[n].head) for n in ("left_ankle", "right_ankle")])
    return np.array(out)


def bake(root_mode="pelvis"):
    cap = bake_file.bake_results(walk_results(gap=None), bake_file.BakeSettings(root_mode=root_mode, with_mesh=False))
    return bpy.data.objects[cap.armature_names[0]]


@pytest.mark.parametrize("root_mode", ["pelvis", "root_bone"])
def test_root_correction_reduces_sliding_and_is_repeatable(root_mode):
    arm = bake(root_mode)
    before, track = planted_error(arm), ankle_track(arm)
    foot_lock.apply_foot_lock(arm, "root")
    after = planted_error(arm)
    assert after.mean() < 0.7 * before.mean()
    single = planted_error(arm, single_support=True)
    assert single.size and single.max() < 1e-4                  # one planted foot: pinned exactly
    foot_lock.apply_foot_lock(arm, "root")                       # second run replaces the first
    np.testing.assert_allclose(planted_error(arm), after, atol=1e-5)
    foot_lock.remove_foot_lock(arm)
    np.testing.assert_allclose(ankle_track(arm), track, atol=1e-5)


def test_ik_pins_single_support_feet_and_follows_footprint_edits():
    arm = bake()
    before, track = planted_error(arm), ankle_track(arm)
    n = foot_lock.apply_foot_lock(arm, "ik", blend_frames=2)
    assert n == len(foot_lock.footprints_of(arm)) > 0
    assert [c.name for c in arm.pose.bones["left_knee"].constraints] == ["WHAM foot lock left"]
    after = planted_error(arm)
    assert np.median(after) < 1e-3 < np.median(before)
    # The user moves one footprint 10 cm and re-runs: the ankle follows it there.
    group = bpy.data.objects[arm["wham_footprints"]]
    fp = sorted((o for o in group.children if o.get("foot") == "left"), key=lambda o: o["frame_start"])[1]
    fp.location.x += 0.10
    foot_lock.apply_foot_lock(arm, "ik")
    bpy.context.view_layer.update()
    target = np.array([c for c in fp.children][0].matrix_world.translation)
    bpy.context.scene.frame_set(fp["frame_start"])
    ankle = np.array(arm.pose.bones["left_ankle"].head)
    assert np.linalg.norm(ankle - target) < 2e-3
    foot_lock.remove_foot_lock(arm)
    assert not arm.pose.bones["left_knee"].constraints
    np.testing.assert_allclose(ankle_track(arm), track, atol=1e-5)


def test_foot_lock_refuses_objects_that_are_not_captures():
    bpy.ops.object.armature_add()
    with pytest.raises(foot_lock.InputError):
        foot_lock.apply_foot_lock(bpy.context.object, "ik")
    arm = bake()
    with pytest.raises(foot_lock.InputError, match="mode"):
        foot_lock.apply_foot_lock(arm, "magic")
