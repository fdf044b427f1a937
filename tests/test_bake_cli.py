"""``python -m wham_blender bake`` end to end in a subprocess, on the bundled sample."""
from __future__ import annotations

import subprocess
import sys

import pytest

import clients
import conftest

SAMPLE = conftest.REPO / "samples" / "sample_truth.npz"


def run_bake(*args):
    return subprocess.run([sys.executable, "-m", "wham_blender", "bake", *map(str, args)], cwd=conftest.REPO,
                          capture_output=True, text=True, timeout=600)


def test_cli_bakes_the_sample_to_every_format(tmp_path):
    pytest.importorskip("bpy")
    if not SAMPLE.is_file():
        pytest.skip("samples/sample_truth.npz is not in this checkout")
    out = {k: tmp_path / f"sample.{k}" for k in ("blend", "fbx", "glb")}
    proc = run_bake(SAMPLE, "--blend", out["blend"], "--fbx", out["fbx"], "--glb", out["glb"],
                    "--preset", "unreal", "--root-mode", "root_bone")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "baked 1 armature(s), frames 1–180" in proc.stdout
    assert all(p.stat().st_size > 10_000 for p in out.values())
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in out.values())
    clients.assert_glb_clean(out["glb"])
    for path in (out["fbx"], out["glb"]):      # Unreal: ground root bone, one take from t = 0
        scene = clients.assimp_read(path)
        assert clients.find_node(scene["rootnode"], "root")[0] is not None
        anims = clients.animations(scene)
        assert [a["name"] for a in anims] == ["WHAM sample P0 motion"]
        assert abs(anims[0]["start_s"]) < 1e-6 and abs(anims[0]["end_s"] - 179 / 30) < 2e-3


def test_cli_reports_a_bad_results_file_in_one_line(tmp_path):
    pytest.importorskip("bpy")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a results file")
    proc = run_bake(bad, "--blend", tmp_path / "x.blend")
    assert proc.returncode == 1
    assert proc.stderr.strip().startswith("error:") and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.blend").exists()


def test_baking_into_an_existing_blend_adds_the_capture_and_keeps_a_backup(tmp_path):
    """The user's scene survives (only an earlier capture of the same clip is replaced) and the
    previous file is kept as .blend1, as Blender does on save."""
    pytest.importorskip("bpy")
    if not SAMPLE.is_file():
        pytest.skip("samples/sample_truth.npz is not in this checkout")
    blend = tmp_path / "shot.blend"
    make_scene = (f"import bpy; bpy.ops.wm.read_factory_settings(use_empty=True); "
                  f"bpy.ops.mesh.primitive_cube_add(); bpy.context.object.name = 'UserProp'; "
                  f"bpy.ops.wm.save_as_mainfile(filepath={str(blend)!r})")
    subprocess.run([sys.executable, "-c", make_scene], check=True, capture_output=True, timeout=300)
    for _ in range(2):  # the second bake replaces the first capture of the same clip
        before = blend.read_bytes()
        proc = run_bake(SAMPLE, "--blend", blend, "--no-mesh")
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert (tmp_path / "shot.blend1").read_bytes() == before
    inspect = ("import bpy, json; bpy.ops.wm.open_mainfile(filepath=%r); "
               "print(json.dumps([sorted(o.name for o in bpy.data.objects if o.type == 'MESH'), "
               "sorted(c.name for c in bpy.data.collections if 'wham_capture' in c.keys()), "
               "[b.name for b in [*bpy.data.objects, *bpy.data.collections, *bpy.data.actions]]]))" % str(blend))
    out = subprocess.run([sys.executable, "-c", inspect], check=True, capture_output=True, text=True, timeout=300)
    import json

    meshes, captures, names = json.loads(out.stdout.strip().splitlines()[-1])
    assert "UserProp" in meshes
    assert captures == ["WHAM sample"]
    assert not [n for n in names if ".00" in n], names  # the re-bake took the replaced capture's names


def test_bake_does_not_open_a_file_that_is_not_a_blend(tmp_path):
    pytest.importorskip("bpy")
    if not SAMPLE.is_file():
        pytest.skip("samples/sample_truth.npz is not in this checkout")
    fake = tmp_path / "notes.blend"
    fake.write_text("my notes")
    proc = run_bake(SAMPLE, "--blend", fake)
    assert proc.returncode == 1 and proc.stderr.strip().startswith("error:")
    assert len(proc.stderr.strip().splitlines()) == 1 and fake.read_text() == "my notes"
