"""Registration: names follow Blender's convention, and unregistering leaves nothing behind."""
from __future__ import annotations

from pathlib import Path

import pytest

import test_ui_support as support

bpy = pytest.importorskip("bpy")

OPERATORS = ("import_clip", "track", "select_tracks", "estimate_camera", "import_gyro", "solve", "bake",
             "export_fbx", "export_glb", "capture", "render_preview", "cancel", "check_setup", "train_library")


def _ours() -> list[str]:
    names = [n for n in dir(bpy.types) if n.startswith(("WHAM_", "VIEW3D_PT_wham", "WHAMCapture", "WHAMSetup"))]
    return sorted(names)


def test_operators_panels_and_properties_are_registered_under_their_conventional_names():
    pkg = support.extension()
    for name in OPERATORS:
        cls = getattr(bpy.types, f"WHAM_OT_{name}")
        assert cls.bl_idname == f"wham.{name}"
        assert cls.__doc__ and cls.__doc__.strip()        # the tooltip
        assert hasattr(bpy.ops.wham, name)
    panels = [getattr(bpy.types, n) for n in dir(bpy.types) if n.startswith("VIEW3D_PT_wham")]
    assert {p.bl_label for p in panels} >= {"Clip", "People", "Camera", "Solve", "Bake", "Export"}
    assert all(p.bl_category == "Capture from Video" and p.bl_space_type == 'VIEW_3D' for p in panels)
    assert hasattr(bpy.types, "WHAM_UL_tracks")
    assert isinstance(bpy.context.scene.wham_capture, bpy.types.PropertyGroup)
    assert pkg.preferences.WHAM_AddonPreferences.bl_idname == pkg.__name__
    assert pkg.preferences.get_preferences() is not None


def test_unregister_leaves_no_classes_properties_or_status_bar_hooks_and_registers_again():
    import addon_utils

    pkg = support.extension()
    header_draws = len(bpy.types.STATUSBAR_HT_header._dyn_ui_initialize())
    before = _ours()
    addon_utils.disable(pkg.__name__, default_set=True)
    try:
        assert _ours() == []
        assert not hasattr(bpy.types.Scene, "wham_capture")
        assert not hasattr(bpy.ops.wham, "capture") or "capture" not in dir(bpy.ops.wham)
        assert len(bpy.types.STATUSBAR_HT_header._dyn_ui_initialize()) == header_draws - 1
    finally:
        support.extension()
    assert _ours() == before
    assert len(bpy.types.STATUSBAR_HT_header._dyn_ui_initialize()) == header_draws


def test_installed_extension_runs_capture_headless_and_caches_under_its_user_folder(tmp_path):
    """Build and install the extension zip in a fresh process, then the documented one-liner."""
    import json
    import os
    import subprocess
    import sys
    import textwrap

    from conftest import REPO

    import importlib.util

    bpy_root = Path(importlib.util.find_spec("bpy").submodule_search_locations[0])
    tool = next(bpy_root.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"), None)
    if tool is None:
        pytest.skip("bpy's extension tool (bl_pkg/cli/blender_ext.py) was not found")
    dist = tmp_path / "dist"
    dist.mkdir()
    subprocess.run([sys.executable, str(tool), "build", "--source-dir", str(REPO), "--output-dir", str(dist)],
                   check=True, capture_output=True, timeout=300)
    (zip_path,) = dist.glob("wham_capture-*.zip")
    clip, cache = support.shared_people_run()
    out = tmp_path / "out"
    out.mkdir()
    code = textwrap.dedent(f"""
        import json, bpy
        bpy.ops.extensions.package_install_files(filepath={str(zip_path)!r}, repo="user_default", enable_on_install=True)
        from bl_ext.user_default.wham_capture.core.jobs.settings import default_cache_dir
        from bl_ext.user_default.wham_capture.preferences import get_preferences
        prefs = get_preferences()
        default = default_cache_dir()
        prefs.cache_dir = {str(cache)!r}          # reuse this session's tracking
        bpy.context.scene.wham_capture.camera_mode = 'STATIC'
        result = bpy.ops.wham.capture(filepath={str(clip)!r}, save_blend={str(out / "c.blend")!r},
                                      export_fbx={str(out / "c.fbx")!r}, export_glb={str(out / "c.glb")!r})
        print(json.dumps(dict(result=sorted(result), default=default)))
    """)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    state = json.loads(proc.stdout.strip().splitlines()[-1])
    assert state["result"] == ["FINISHED"]
    assert state["default"].startswith(str(tmp_path / "user")) and "wham_capture" in state["default"]
    assert sorted(p.name for p in out.iterdir()) == ["c.blend", "c.fbx", "c.glb"]
