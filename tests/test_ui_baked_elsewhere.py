"""A capture baked anywhere is known in the .blend (issue 30, deliverable 0).

``python -m wham_blender bake`` and ``batch`` bake headless; the file they write is opened in a
Blender (the bpy module) with the extension enabled, and Export FBX, Export GLB, Render Preview and
Retarget find the capture through the record on its collection — no step of the sidebar was run.
"""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

import conftest
import test_ui_support as support

bpy = pytest.importorskip("bpy")
TRUTH = conftest.REPO / "samples" / "sample_truth.npz"


def cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "wham_blender", *map(str, args)], cwd=conftest.REPO,
                          capture_output=True, text=True, timeout=900)


def open_blend(path, cache):
    support.fresh_scene(cache)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy.context.scene.wham_capture


@pytest.fixture(scope="module")
def cli_blend(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli_bake")
    proc = cli("bake", TRUTH, "--blend", folder / "walk.blend")
    assert proc.returncode == 0, proc.stderr[-2000:]
    return folder / "walk.blend"


def test_a_cli_baked_file_exports_and_previews_from_the_sidebar(cli_blend, tmp_path):
    props = open_blend(cli_blend, tmp_path / "cache")
    assert props.baked_armatures and all(n in bpy.data.objects for n in props.baked_armatures.split(","))
    assert props.baked_camera in bpy.data.objects
    assert (props.baked_frame_start, props.baked_frame_end) == (1, 180)
    assert props.results_file == str(TRUTH.resolve())
    record = json.loads(bpy.data.collections[props.baked_collection]["wham_record"])
    assert record["persons"] == [0] and record["frame_range"] == [1, 180] and record["fps"] == 30.0
    fbx, glb = tmp_path / "walk.fbx", tmp_path / "walk.glb"
    assert bpy.ops.wham.export_fbx(filepath=str(fbx), preset='unity') == {'FINISHED'}
    assert bpy.ops.wham.export_glb(filepath=str(glb)) == {'FINISHED'}
    assert fbx.stat().st_size > 10_000 and glb.stat().st_size > 10_000
    assert bpy.ops.wham.render_preview(directory=str(tmp_path / "preview"), max_frames=2, resolution_percent=10,
                                       write_mp4=False) == {'FINISHED'}
    assert len(list((tmp_path / "preview").glob("frame_*.png"))) == 2


def test_the_record_follows_a_rebake_in_the_file(cli_blend, tmp_path):
    """Re-baked by the CLI into the same file: the newest capture's objects are the ones found."""
    blend = tmp_path / "again.blend"
    blend.write_bytes(cli_blend.read_bytes())
    proc = cli("bake", TRUTH, "--blend", blend, "--root-mode", "root_bone")
    assert proc.returncode == 0, proc.stderr[-2000:]
    props = open_blend(blend, tmp_path / "cache")
    arm = bpy.data.objects[props.baked_armatures.split(",")[0]]
    assert arm.get("wham_root_mode") == "root_bone"
    assert bpy.ops.wham.export_fbx(filepath=str(tmp_path / "again.fbx")) == {'FINISHED'}


def test_a_file_without_a_capture_still_says_bake_first(tmp_path):
    support.fresh_scene(tmp_path / "cache")
    with pytest.raises(RuntimeError, match="nothing baked yet"):
        bpy.ops.wham.export_fbx(filepath=str(tmp_path / "none.fbx"))
    assert not (tmp_path / "none.fbx").exists()


@pytest.mark.slow
def test_a_batch_baked_file_is_known_too(tmp_path):
    from test_batch import cut

    clips, out = tmp_path / "clips", tmp_path / "out"
    clips.mkdir()
    cut(clips / "walk.mp4", 0.0, 2.0)
    proc = cli("batch", clips, "-o", out)
    assert proc.returncode == 0, proc.stderr[-2000:]
    props = open_blend(out / "walk.blend", tmp_path / "cache")
    assert props.baked_armatures and props.results_file.endswith("walk.npz")
    assert bpy.ops.wham.export_glb(filepath=str(tmp_path / "walk.glb")) == {'FINISHED'}
