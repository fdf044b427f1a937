"""The README's main job on the bundled sample clip: capture → results file → .blend/FBX/GLB,
with an armature that moves (real decoding, detection, camera estimation, solver and bake)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from conftest import REPO

SAMPLE = REPO / "samples" / "sample.mp4"
pytest.importorskip("bpy")


def _run(args, tmp_path, timeout=1500):
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    proc = subprocess.run([sys.executable, *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    if not SAMPLE.is_file():
        pytest.fail(f"the bundled sample clip {SAMPLE} is missing")
    tmp = tmp_path_factory.mktemp("e2e")
    results = tmp / "sample.npz"
    _run(["-m", "wham_blender", "capture", str(SAMPLE), "-o", str(results), "--cache", str(tmp / "cache")], tmp)
    _run(["-m", "wham_blender", "bake", str(results), "--blend", str(tmp / "sample.blend"),
          "--fbx", str(tmp / "sample.fbx"), "--glb", str(tmp / "sample.glb")], tmp)
    return tmp


def test_capture_writes_a_valid_results_file(baked):
    from wham_blender.io.results import load

    results = load(baked / "sample.npz")
    assert results.persons, "nobody was captured in the sample clip"
    person = next(iter(results.persons.values()))
    assert person.n_frames >= 0.8 * results.n_frames
    assert results.info["solver"] in person.model


def test_outputs_exist_and_the_armature_moves(baked):
    for name in ("sample.blend", "sample.fbx", "sample.glb"):
        assert (baked / name).stat().st_size > 10_000, name
    code = textwrap.dedent(f"""
        import json, bpy
        bpy.ops.wm.open_mainfile(filepath={str(baked / 'sample.blend')!r})
        scene = bpy.context.scene
        arm = next(o for o in scene.objects if o.type == 'ARMATURE')
        def pose(frame):
            scene.frame_set(frame)
            return [list(arm.matrix_world @ b.head) for b in arm.pose.bones]
        a, b = pose(scene.frame_start + 5), pose(scene.frame_end - 5)
        moved = max(abs(x - y) for pa, pb in zip(a, b) for x, y in zip(pa, pb))
        print(json.dumps(dict(moved=moved, bones=len(arm.pose.bones), fps=scene.render.fps,
                              start=scene.frame_start, end=scene.frame_end)))
    """)
    proc = _run(["-c", code], baked)
    state = json.loads(proc.stdout.strip().splitlines()[-1])
    assert state["bones"] >= 24
    assert state["moved"] > 0.2  # a walk travels and swings its limbs
    assert state["end"] - state["start"] > 100


def test_blender_batch_form_through_the_bpy_module(baked, tmp_path):
    """The README's `blender -b --python-expr` recipe, with the PyPI bpy module standing in for
    Blender: install the extension zip, then one bpy.ops.wham.capture call on the sample clip."""
    import importlib.util
    from pathlib import Path

    dist = tmp_path / "dist"
    dist.mkdir()
    root = Path(importlib.util.find_spec("bpy").submodule_search_locations[0])
    tool = next(root.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    _run([str(tool), "build", "--source-dir", str(REPO), "--output-dir", str(dist)], tmp_path)
    (zip_path,) = dist.glob("wham_capture-*.zip")
    out = tmp_path / "out"
    out.mkdir()
    code = textwrap.dedent(f"""
        import bpy
        bpy.ops.extensions.package_install_files(filepath={str(zip_path)!r}, repo="user_default", enable_on_install=True)
        result = bpy.ops.wham.capture(filepath={str(SAMPLE)!r}, save_blend={str(out / 'sample.blend')!r},
                                      export_fbx={str(out / 'sample.fbx')!r}, export_glb={str(out / 'sample.glb')!r})
        assert result == {{'FINISHED'}}, result
    """)
    _run(["-c", code], tmp_path)
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == ["sample.blend", "sample.fbx", "sample.glb"]


def test_default_model_bakes_a_walk_like_the_true_one(baked):
    """The sample is a CMU walk rendered with its exact truth (samples/sample_truth.npz): the
    default model's capture must travel about as far, stay upright, alternate its feet and keep
    the body close to the truth (metrics after the paper's alignments)."""
    import numpy as np

    from bench.footage_metrics import motion_errors
    from wham_blender.io.results import load

    truth_file = REPO / "samples" / "sample_truth.npz"
    if not truth_file.is_file():
        pytest.skip("samples/sample_truth.npz is not in this checkout")
    solved, truth = load(baked / "sample.npz"), load(truth_file)
    person = max(solved.persons.values(), key=lambda p: p.n_frames)
    true = truth.persons[0]
    ids = person.frame_ids
    true_travel = np.linalg.norm(true.trans_world[ids[-1]] - true.trans_world[ids[0]])
    travel = np.linalg.norm(person.trans_world[-1] - person.trans_world[0])
    assert true_travel > 3.0 and 0.7 * true_travel < travel < 1.4 * true_travel
    assert np.mean(person.pose_world[:, 0, 1, 1]) > 0.9            # pelvis up-axis stays vertical
    left, right = person.contact[:, :2].max(1) > 0.5, person.contact[:, 2:].max(1) > 0.5
    assert 0.2 < left.mean() < 0.95 and 0.2 < right.mean() < 0.95  # each foot both plants and swings
    assert (left != right).mean() > 0.2                            # ... and they alternate
    errors = motion_errors(person, true)
    assert errors["PA-MPJPE"] < 120.0 and errors["RTE"] < 20.0 and errors["WA-MPJPE100"] < 250.0
