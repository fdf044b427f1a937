"""The Retarget sub-panel's operator: pick an armature in the scene, press Retarget."""
from __future__ import annotations

import numpy as np
import pytest

import test_ui_support as support
from test_bake_data import walk_results

bpy = pytest.importorskip("bpy")


def test_retarget_operator_bakes_onto_the_picked_armature_and_reports_errors_in_one_line(tmp_path):
    support.fresh_scene(tmp_path / "cache")
    from test_retarget_rigs import mixamo_rig

    props, rprops = bpy.context.scene.wham_capture, bpy.context.scene.wham_retarget
    arm = mixamo_rig()
    # Errors are one report line (an exception from bpy.ops in background mode); nothing changes.
    with pytest.raises(RuntimeError, match="pick an armature"):
        bpy.ops.wham.retarget()
    assert props.last_report == "pick an armature to retarget onto"
    rprops.target = arm
    with pytest.raises(RuntimeError, match="Solve"):
        bpy.ops.wham.retarget()
    props.results_file = str(walk_results(gap=None).save(tmp_path / "walk.npz"))
    rprops.bone_map = 'rigify'
    with pytest.raises(RuntimeError, match="bone map 'rigify' finds only"):
        bpy.ops.wham.retarget()
    assert len(props.last_report.splitlines()) == 1
    assert arm.animation_data is None
    rprops.bone_map, rprops.feet = 'auto', 'pin'
    assert bpy.ops.wham.retarget(save_map=str(tmp_path / "map.json")) == {'FINISHED'}, props.last_report
    assert arm.animation_data.action.name == "WHAM walk P1 retarget"
    assert "mixamo map, 24 bones" in props.last_report and (tmp_path / "map.json").is_file()
    bpy.context.scene.frame_set(10)
    assert not np.allclose(np.array(arm.pose.bones["mixamorig:LeftUpLeg"].matrix_basis), np.eye(4))
