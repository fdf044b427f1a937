"""Every wham.* operator through bpy (background mode): success paths and main failure paths.

A failing operator must say why in one line and leave the scene, the scene settings and the
output files exactly as they were.
"""
from __future__ import annotations

import os

import numpy as np
import pytest

import test_ui_support as support

bpy = pytest.importorskip("bpy")


@pytest.fixture(autouse=True)
def prefs(tmp_path):
    return support.fresh_scene(tmp_path / "cache")


@pytest.fixture
def props():
    return bpy.context.scene.wham_capture


@pytest.fixture
def clip(tmp_path):
    return support.write_clip(tmp_path / "walk.mp4")


@pytest.fixture
def baked(tmp_path, clip, props):
    """A baked capture: a results file of one walking person next to the clip, baked."""
    path = tmp_path / "walk_results.npz"
    support.walk_results(str(clip)).save(path)
    props.clip_path, props.results_file = str(clip), str(path)
    props.with_mesh = False
    assert bpy.ops.wham.bake() == {'FINISHED'}
    return props


def _fails(op, match, **kwargs):
    """Run ``op`` expecting its one-line error; return the scene and settings before and after."""
    props = bpy.context.scene.wham_capture
    before = support.scene_state(), support.props_state(props)
    with pytest.raises(RuntimeError, match=match) as info:
        op(**kwargs)
    assert str(info.value).count("\n") <= 1
    assert (support.scene_state(), support.props_state(props)) == before
    return info


def test_import_clip_reads_fps_size_frames(clip, props):
    assert bpy.ops.wham.import_clip(filepath=str(clip)) == {'FINISHED'}
    assert (props.clip_width, props.clip_height, props.clip_frames) == (support.WIDTH, support.HEIGHT, support.N_FRAMES)
    assert props.clip_fps == pytest.approx(support.FPS) and props.clip_rotation == 0
    assert props.clip_path == str(clip) and props.key_clip
    assert "24 fps" in props.last_report


def test_import_clip_failures_change_nothing(tmp_path, clip, props):
    bpy.ops.wham.import_clip(filepath=str(clip))
    _fails(bpy.ops.wham.import_clip, "not found", filepath=str(tmp_path / "nope.mp4"))
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video at all" * 100)
    _fails(bpy.ops.wham.import_clip, "junk.mp4", filepath=str(junk))


def test_a_new_clip_clears_the_old_clips_people_and_results(tmp_path, clip, props):
    bpy.ops.wham.import_clip(filepath=str(clip))
    props.tracks.add().track_id = 3
    props.results_file, props.key_solve = "/somewhere/results.npz", "abc"
    other = support.write_clip(tmp_path / "other.mp4", n_frames=5)
    bpy.ops.wham.import_clip(filepath=str(other))
    assert len(props.tracks) == 0 and props.results_file == "" and props.key_solve == ""
    assert props.clip_frames == 5


def test_bake_creates_the_capture_and_marks_the_step_current(baked):
    from wham_capture.core.jobs.settings import step_keys, step_state
    from wham_capture.preferences import get_preferences

    arm = bpy.data.objects[baked.baked_armatures]
    assert arm.type == 'ARMATURE' and len(arm.data.bones) >= 24
    assert bpy.data.objects[baked.baked_camera].type == 'CAMERA'
    assert (baked.baked_frame_start, baked.baked_frame_end) == (1, support.N_FRAMES)
    assert step_state(baked, step_keys(baked, get_preferences()), "bake") == 'CURRENT'
    baked.scene_frame_start = 10
    assert bpy.ops.wham.bake() == {'FINISHED'}
    assert (baked.baked_frame_start, baked.baked_frame_end) == (10, 9 + support.N_FRAMES)
    baked.root_mode = 'root_bone'
    assert step_state(baked, step_keys(baked, get_preferences()), "bake") == 'STALE'


def test_bake_failures_change_nothing(tmp_path, props):
    _fails(bpy.ops.wham.bake, "run Solve Motion")
    bad = tmp_path / "bad.npz"
    np.savez(bad, meta=np.array("{}"))
    props.results_file = str(bad)
    _fails(bpy.ops.wham.bake, "schema")


def test_export_fbx_and_glb_write_files_that_import_back(tmp_path, baked):
    fbx, glb = tmp_path / "out.fbx", tmp_path / "out.glb"
    assert bpy.ops.wham.export_fbx(filepath=str(fbx), preset='unity') == {'FINISHED'}
    assert bpy.ops.wham.export_glb(filepath=str(glb)) == {'FINISHED'}
    assert sorted(p.name for p in tmp_path.iterdir() if "partial" in p.name) == []
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=str(glb))
    arms = [o for o in bpy.data.objects if o.type == 'ARMATURE']
    assert len(arms) == 1 and len(arms[0].data.bones) >= 24
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_scene.fbx(filepath=str(fbx), anim_offset=0)
    assert [len(o.data.bones) >= 24 for o in bpy.data.objects if o.type == 'ARMATURE'] == [True]


def test_export_failures_write_nothing(tmp_path, props):
    target = tmp_path / "out.fbx"
    _fails(bpy.ops.wham.export_fbx, "nothing baked", filepath=str(target))
    assert not target.exists()
    props.baked_armatures = "Gone"
    _fails(bpy.ops.wham.export_glb, "no longer in the scene", filepath=str(tmp_path / "out.glb"))
    assert list(tmp_path.glob("out*")) == []


def test_export_to_a_missing_folder_fails_cleanly(tmp_path, baked):
    _fails(bpy.ops.wham.export_fbx, "does not exist", filepath=str(tmp_path / "no" / "out.fbx"))


def test_render_preview_writes_png_frames_and_an_mp4_over_the_footage(tmp_path, baked):
    import cv2

    scene = bpy.context.scene
    render_before = (scene.render.engine, scene.render.resolution_x, scene.render.film_transparent,
                     scene.render.filepath, scene.camera.name, scene.frame_current)
    state = support.scene_state()
    out = tmp_path / "preview"
    assert bpy.ops.wham.render_preview(directory=str(out), resolution_percent=50, max_frames=3) == {'FINISHED'}
    pngs = sorted(out.glob("frame_*.png"))
    assert len(pngs) == 3
    first = cv2.imread(str(pngs[0]))
    assert first.shape[:2] == (support.HEIGHT // 2, support.WIDTH // 2)
    cap = cv2.VideoCapture(str(out / "preview.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 3
    cap.release()
    footage = cv2.VideoCapture(str(baked.clip_path)).read()[1]
    footage = cv2.resize(footage, (first.shape[1], first.shape[0]))
    diff = np.abs(first.astype(int) - footage.astype(int)).max(axis=2)
    assert 0.01 < (diff > 40).mean() < 0.5          # mostly the footage, with the body drawn over it
    assert (scene.render.engine, scene.render.resolution_x, scene.render.film_transparent, scene.render.filepath,
            scene.camera.name, scene.frame_current) == render_before
    assert support.scene_state() == state          # no composite scene, no Render Result left


def test_render_preview_needs_a_bake(tmp_path):
    _fails(bpy.ops.wham.render_preview, "nothing baked", directory=str(tmp_path / "p"))
    assert not (tmp_path / "p").exists()


def test_import_gyro_sets_the_camera_to_the_log(tmp_path, props):
    log = tmp_path / "phone.csv"
    log.write_text("\n".join(["t,gx,gy,gz"] + [f"{i * 0.01:.3f},0.1,0.2,0.3" for i in range(200)]))
    assert bpy.ops.wham.import_gyro(filepath=str(log)) == {'FINISHED'}
    assert props.camera_mode == 'GYRO' and props.gyro_path == str(log)
    assert "200 samples" in props.last_report
    bad = tmp_path / "bad.csv"
    bad.write_text("t,gx,gy,gz\n0,1,2,3\n")
    _fails(bpy.ops.wham.import_gyro, "bad.csv|sample", filepath=str(bad))


def test_check_setup_lists_what_is_found_and_missing(tmp_path, prefs, props):
    assert bpy.ops.wham.check_setup() == {'FINISHED'}
    names = {c.name: c.ok for c in props.setup_checks}
    assert names["engine"] and names["cache folder"] and names["torch"]
    prefs.smpl_dir = str(tmp_path / "no_smpl")
    os.makedirs(prefs.smpl_dir)
    bpy.ops.wham.check_setup()
    smpl = next(c for c in props.setup_checks if c.name == "SMPL model")
    assert not smpl.ok and smpl.fix and props.last_report.startswith("Missing: SMPL model")


def test_solve_needs_tracks_and_camera_first(clip, props):
    bpy.ops.wham.import_clip(filepath=str(clip))
    _fails(bpy.ops.wham.solve, "Track People")


def test_engine_steps_need_a_clip():
    _fails(bpy.ops.wham.track, "no clip chosen")
    _fails(bpy.ops.wham.capture, "no clip given")


def test_external_engine_without_a_python_is_reported(clip, prefs, props):
    bpy.ops.wham.import_clip(filepath=str(clip))
    prefs.engine_mode = 'EXTERNAL'
    _fails(bpy.ops.wham.track, "Install Engine")


def test_cancel_with_nothing_running():
    assert bpy.ops.wham.cancel() == {'CANCELLED'}


def test_check_setup_asks_the_external_python_when_that_runs_the_engine(tmp_path, prefs, props):
    import sys

    prefs.engine_mode, prefs.python_path = 'EXTERNAL', sys.executable
    assert bpy.ops.wham.check_setup() == {'FINISHED'}
    checks = {c.name: c for c in props.setup_checks}
    assert "external Python" in checks["engine"].detail and checks["torch"].ok and checks["mediapipe"].ok
    prefs.python_path = str(tmp_path / "missing" / "python")
    bpy.ops.wham.check_setup()
    engine = next(c for c in props.setup_checks if c.name == "engine")
    assert not engine.ok and "not found" in engine.detail and engine.fix
