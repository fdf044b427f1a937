"""The repo root is a valid Blender extension: it builds, validates, installs and registers.

Each Blender session runs in a fresh subprocess (bpy keeps add-on state per process), with
BLENDER_USER_RESOURCES pointing at a temporary folder.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from conftest import REPO

pytest.importorskip("bpy")

OPERATORS = ("import_clip", "track", "estimate_camera", "import_gyro", "solve", "bake",
             "export_fbx", "export_glb", "capture", "render_preview", "cancel")


def _blender_ext() -> Path:
    import importlib.util

    root = Path(importlib.util.find_spec("bpy").submodule_search_locations[0])
    matches = sorted(root.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not matches:
        pytest.skip("bpy's extension tool (bl_pkg/cli/blender_ext.py) was not found")
    return matches[-1]


def _run_python(code: str, tmp_path: Path) -> dict:
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    proc = subprocess.run([sys.executable, "-c", _PRELUDE + textwrap.dedent(code)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def extension_zip(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    tool = _blender_ext()
    build = subprocess.run([sys.executable, str(tool), "build", "--source-dir", str(REPO), "--output-dir", str(out)],
                           capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    zips = list(out.glob("wham_capture-*.zip"))
    assert len(zips) == 1, build.stdout
    return zips[0]


def test_zip_validates_and_holds_only_the_extension(extension_zip):
    proc = subprocess.run([sys.executable, str(_blender_ext()), "validate", str(extension_zip)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    names = zipfile.ZipFile(extension_zip).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert any(n.startswith("wham_blender/") for n in names)
    assert not any(n.startswith(("tests/", ".git", ".venv", "bench/", "samples/")) for n in names)


_PRELUDE = """
import json, sys
import bpy


def state():
    return dict(ops=sorted(dir(bpy.ops.wham)), has_prop=hasattr(bpy.types.Scene, "wham_capture"),
                types=sorted(n for n in dir(bpy.types) if n.startswith(("WHAM_", "VIEW3D_PT_wham"))))
"""


def test_package_install_files_registers_operators(extension_zip, tmp_path):
    state = _run_python(f"""
        result = bpy.ops.extensions.package_install_files(filepath={str(extension_zip)!r}, repo="user_default",
                                                          enable_on_install=True)
        before = dict(state(), result=sorted(result))
        from bl_ext.user_default.wham_capture.core.jobs import job
        before["hint"], before["training"] = job.engine_setup_hint(), job.training_available()
        try:
            bpy.ops.wham.train_library()
            before["train"] = "ran"
        except RuntimeError as exc:
            before["train"] = str(exc)
        bpy.ops.preferences.addon_disable(module="bl_ext.user_default.wham_capture")
        print(json.dumps(dict(before=before, after=state())))
    """, tmp_path)
    assert state["before"]["result"] == ["FINISHED"]
    assert set(OPERATORS) <= set(state["before"]["ops"]), state["before"]["ops"]
    assert state["before"]["has_prop"]
    assert state["before"]["types"], "no WHAM_* classes were registered"
    # what the installed extension tells a user is true of the installed extension (issue 29):
    # no pointer to the scripts/ the zip lacks, and no training it cannot run
    assert "scripts" not in state["before"]["hint"] and "Install Engine" in state["before"]["hint"]
    assert state["before"]["training"] is False
    assert "no trainer" in state["before"]["train"] and "\n" not in state["before"]["train"].strip()
    # Disabling unregisters everything: no classes and no Scene property stay behind.
    assert state["after"]["types"] == []
    assert not state["after"]["has_prop"]


def test_enable_from_sys_path_and_unregister_cleanly(tmp_path):
    link_dir = tmp_path / "addons"
    link_dir.mkdir()
    (link_dir / "wham_capture").symlink_to(REPO, target_is_directory=True)
    state = _run_python(f"""
        sys.path.insert(0, {str(link_dir)!r})
        import wham_capture
        wham_capture.register()
        before = state()
        wham_capture.unregister()
        after = state()
        wham_capture.register(); wham_capture.unregister()   # a second cycle must work too
        print(json.dumps(dict(before=before, after=after)))
    """, tmp_path)
    assert set(OPERATORS) <= set(state["before"]["ops"])
    assert state["before"]["has_prop"]
    assert state["after"]["types"] == [] and not state["after"]["has_prop"]
