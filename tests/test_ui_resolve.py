"""Re-solve a range inside Blender (issue 30, deliverable 3): the preview range solved again with the
panels' settings goes into the bake; every key outside it — a hand edit included — stays as it was,
the keys inside change, and the Solve panel then points at the new results file. The bundled sample
captured with the open WHAM, re-solved with the default (baseline) solver."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import conftest
import test_ui_support as support

bpy = pytest.importorskip("bpy")
SAMPLE = conftest.REPO / "samples" / "sample.mp4"




def test_the_preview_range_is_solved_again_and_every_key_outside_it_is_kept(tmp_path):
    results = tmp_path / "open.npz"
    proc = subprocess.run([sys.executable, "-m", "wham_blender", "capture", str(SAMPLE), "-o", str(results),
                           "--solver", "open_wham"], cwd=conftest.REPO, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    support.fresh_scene(tmp_path / "cache")
    scene, props = bpy.context.scene, bpy.context.scene.wham_capture
    props.results_file = str(results)
    props.clip_path = str(SAMPLE)
    assert bpy.ops.wham.bake() == {'FINISHED'}
    arm = bpy.data.objects[props.baked_armatures.split(",")[0]]
    from wham_capture.core.scene.bake import object_fcurves
    fc = next(f for f in object_fcurves(arm) if f.data_path == 'pose.bones["left_elbow"].rotation_quaternion'
              and f.array_index == 1)
    fc.keyframe_points[20].co.y += 0.25               # an animator's edit outside the range
    before = support.fcurve_keys(arm)
    scene.use_preview_range = True
    scene.frame_preview_start, scene.frame_preview_end = 61, 121   # video frames 60-120
    assert bpy.ops.wham.resolve_range() == {'FINISHED'}
    after = support.fcurve_keys(arm)
    assert props.results_file.endswith("-resolved-60-120.npz")
    changed_inside = 0
    for key, co in before.items():
        if not key[0].startswith("pose.bones"):
            continue
        frames = co[:, 0]
        outside = (frames < 61) | (frames > 121)
        assert np.array_equal(co[outside], after[key][outside]), key
        changed_inside += int(np.any(co[~outside, 1] != after[key][~outside, 1]))
    assert changed_inside > 50                           # the body's channels were re-keyed in the range
    assert abs(after[fc.data_path, 1][20, 1] - before[fc.data_path, 1][20, 1]) == 0   # the edit stays


def test_without_a_range_it_says_how_to_choose_one(tmp_path):
    support.fresh_scene(tmp_path / "cache")
    props = bpy.context.scene.wham_capture
    props.results_file = str(conftest.REPO / "samples" / "sample_truth.npz")
    assert bpy.ops.wham.bake() == {'FINISHED'}
    bpy.context.scene.use_preview_range = False
    with pytest.raises(RuntimeError, match="preview range"):
        bpy.ops.wham.resolve_range()
