"""Baking a foreign results file end to end through ``bake_file`` (what ``python -m wham_blender bake`` runs)."""
from __future__ import annotations

import pytest

import clients
import conftest
from test_bake_data import walk_results, write_clip
from test_foreign_results import wham_layout

bpy = pytest.importorskip("bpy")
joblib = pytest.importorskip("joblib", reason="joblib writes the reference layout (pip install joblib)")
pkg = conftest.load_extension()
from wham_capture.core.capture import bake_file  # noqa: E402
from wham_capture.wham_blender import errors  # noqa: E402


pytestmark = pytest.mark.usefixtures("empty_scene")


def test_bake_file_bakes_a_wham_pkl_and_writes_every_output(tmp_path):
    truth = walk_results(two_people=True)
    clip = write_clip(tmp_path / "walk.mp4", truth)
    joblib.dump(wham_layout(truth), tmp_path / "wham_output.pkl")
    out = {k: tmp_path / f"capture.{k}" for k in ("blend", "fbx", "glb")}
    cap = bake_file.bake_file(str(tmp_path / "wham_output.pkl"), blend=str(out["blend"]), fbx=str(out["fbx"]),
                              glb=str(out["glb"]), preset="unity",
                              settings=bake_file.BakeSettings(clip_path=str(clip)))
    assert len(cap.armature_names) == 2 and cap.frame_range == (1, 48)
    assert all(p.stat().st_size > 1000 for p in out.values())
    clients.assert_glb_clean(out["glb"])
    top = clients.assimp_read(out["fbx"])["rootnode"]["children"]       # Unity: one root per character
    assert sorted(c["name"] for c in top) == sorted(f"{a} character" for a in cap.armature_names)
    cam = bpy.data.objects[cap.camera_name]
    assert cam.data.background_images[0].clip is not None
    bpy.ops.wm.open_mainfile(filepath=str(out["blend"]))
    assert cap.collection_name in bpy.data.collections
    assert sorted(cap.armature_names) == sorted(o.name for o in bpy.data.objects if o.type == "ARMATURE")


def test_bake_file_without_clip_facts_fails_before_writing(tmp_path):
    joblib.dump(wham_layout(walk_results()), tmp_path / "wham_output.pkl")
    with pytest.raises(errors.InputError, match="give the clip"):
        bake_file.bake_file(str(tmp_path / "wham_output.pkl"), blend=str(tmp_path / "x.blend"))
    assert not (tmp_path / "x.blend").exists() and len(bpy.data.objects) == 0
