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
