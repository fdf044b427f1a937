"""From clip to exported FBX with the sidebar's buttons alone, and the one-call capture.

Real decoding, MediaPipe tracking, camera and solver on the first 40 frames of the rendered
two-people fixture; tracking runs once per session (the engine caches it by clip content).
"""
from __future__ import annotations

import os

import pytest

import test_ui_support as support

bpy = pytest.importorskip("bpy")


@pytest.fixture
def people(tmp_path):
    clip, cache = support.shared_people_run()
    support.fresh_scene(cache)
    return clip


def _states():
    from wham_capture.core.jobs.settings import STEPS, step_keys, step_state
    from wham_capture.preferences import get_preferences

    props = bpy.context.scene.wham_capture
    keys = step_keys(props, get_preferences())
    return {step: step_state(props, keys, step) for step in STEPS}


def test_clip_to_fbx_step_by_step_with_the_panel_buttons(tmp_path, people):
    props = bpy.context.scene.wham_capture
    assert bpy.ops.wham.import_clip(filepath=str(people)) == {'FINISHED'}
    assert props.clip_frames == 40
    assert bpy.ops.wham.track() == {'FINISHED'}
    assert len(props.tracks) >= 1 and sum(t.is_subject for t in props.tracks) == 1
    subject = next(t for t in props.tracks if t.is_subject)
    assert 0 <= subject.frame_first < subject.frame_last <= 39 and subject.n_frames >= 30
    assert subject.thumbnail and os.path.isfile(subject.thumbnail)
    props.camera_mode = 'STATIC'
    assert bpy.ops.wham.estimate_camera() == {'FINISHED'} and props.camera_source == "static"
    assert bpy.ops.wham.select_tracks(action='SUBJECT') == {'FINISHED'}
    assert props.person_mode == 'SELECTED'
    assert bpy.ops.wham.solve() == {'FINISHED'}
    assert bpy.ops.wham.bake() == {'FINISHED'}
    assert set(_states().values()) == {'CURRENT'}
    arm = bpy.data.objects[props.baked_armatures.split(",")[0]]
    assert arm.animation_data and arm.animation_data.action
    fbx = tmp_path / "walk.fbx"
    assert bpy.ops.wham.export_fbx(filepath=str(fbx), preset='unreal') == {'FINISHED'}
    assert fbx.stat().st_size > 10_000
    props.camera_mode = 'FOOTAGE'                      # a changed camera choice …
    states = _states()
    assert states["track"] == 'CURRENT' and states["camera"] == states["solve"] == states["bake"] == 'STALE'


def test_capture_in_one_call_with_the_documented_keywords(tmp_path, people):
    out = {k: tmp_path / f"out.{k}" for k in ("blend", "fbx", "glb")}
    bpy.context.scene.wham_capture.camera_mode = 'STATIC'
    result = bpy.ops.wham.capture(filepath=str(people), save_blend=str(out["blend"]),
                                  export_fbx=str(out["fbx"]), export_glb=str(out["glb"]))
    assert result == {'FINISHED'}
    assert all(p.stat().st_size > 10_000 for p in out.values())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.blend", "out.fbx", "out.glb"]
    props = bpy.context.scene.wham_capture
    assert props.clip_path == str(people) and props.baked_armatures and len(props.tracks) >= 1
    assert all(os.path.isfile(f) for f in (props.tracks_file, props.camera_file, props.results_file))
    assert set(_states().values()) == {'CURRENT'}          # every panel step is current after it
    props.with_contacts = not props.with_contacts           # … and a bake option makes only Bake stale
    assert [step for step, state in _states().items() if state == 'STALE'] == ["bake"]
    bpy.ops.wm.open_mainfile(filepath=str(out["blend"]))
    assert any(o.type == 'ARMATURE' for o in bpy.data.objects)


def test_a_failing_capture_writes_no_file_and_leaves_the_scene(tmp_path, people):
    props = bpy.context.scene.wham_capture
    props.camera_mode = 'STATIC'            # so the clip without people fails at the solve stage
    before = support.scene_state(), support.props_state(props)
    with pytest.raises(RuntimeError, match="does not exist"):
        bpy.ops.wham.capture(filepath=str(people), export_fbx=str(tmp_path / "no" / "x.fbx"))
    empty = support.write_clip(tmp_path / "empty.mp4", n_frames=4)
    with pytest.raises(RuntimeError, match="no person"):
        bpy.ops.wham.capture(filepath=str(empty), save_blend=str(tmp_path / "x.blend"),
                             export_glb=str(tmp_path / "x.glb"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.mp4"]
    assert (support.scene_state(), support.props_state(props)) == before


def test_the_same_steps_through_an_external_engine_python(tmp_path, people):
    """Preferences → External Python: the engine runs as ``python -m wham_blender`` subprocesses."""
    import sys

    from wham_capture.preferences import get_preferences

    prefs = get_preferences()
    prefs.engine_mode, prefs.python_path = 'EXTERNAL', sys.executable
    props = bpy.context.scene.wham_capture
    bpy.ops.wham.import_clip(filepath=str(people))
    props.camera_mode = 'STATIC'
    for op in (bpy.ops.wham.track, bpy.ops.wham.estimate_camera, bpy.ops.wham.solve, bpy.ops.wham.bake):
        assert op() == {'FINISHED'}, props.last_report
    assert len(props.tracks) >= 1 and props.camera_source == "static"
    assert os.path.isfile(props.results_file) and props.baked_armatures
    glb = tmp_path / "external.glb"
    assert bpy.ops.wham.capture(export_glb=str(glb)) == {'FINISHED'}, props.last_report   # three CLI runs
    assert glb.stat().st_size > 10_000 and set(_states().values()) == {'CURRENT'}
    prefs.python_path = str(tmp_path / "no_python")
    before = support.props_state(props)
    with pytest.raises(RuntimeError, match="External Python not found"):
        bpy.ops.wham.solve()
    assert support.props_state(props) == before
