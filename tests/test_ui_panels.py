"""The sidebar's draw logic, run headless against a minimal layout stub.

bpy cannot draw panels in background mode, so each panel's real ``draw`` is called with a stub
``layout`` that records what would be drawn. The stub checks what Blender would check: every
drawn property exists on its data, every button names a registered operator, every list names a
registered UIList. The properties, operators and engine state are the real ones.
"""
from __future__ import annotations

import pytest

import test_ui_support as support

bpy = pytest.importorskip("bpy")


ICONS = set(bpy.types.UILayout.bl_rna.functions["label"].parameters["icon"].enum_items.keys())


class LayoutStub:
    """Records ``prop``/``operator``/``label``/``progress`` calls from a draw function."""

    def __init__(self, log=None):
        self.log = [] if log is None else log

    def _child(self, *args, **kwargs):
        return LayoutStub(self.log)

    row = column = box = split = _child

    def prop(self, data, name, **kwargs):
        assert name in data.bl_rna.properties, f"{type(data).__name__} has no property '{name}'"
        self.log.append(("prop", name))

    def operator(self, idname, **kwargs):
        assert kwargs.get("icon", 'NONE') in ICONS, kwargs["icon"]
        module, name = idname.split(".")
        assert name in dir(getattr(bpy.ops, module)), f"operator {idname} is not registered"
        self.log.append(("operator", idname))
        return type("OperatorProperties", (), {})()

    def label(self, text="", icon='NONE', icon_value=0):
        assert icon in ICONS, icon
        self.log.append(("label", text, icon))

    def progress(self, factor=0.0, type='BAR', text=""):
        assert 0.0 <= factor <= 1.0
        self.log.append(("progress", text, factor))

    def template_list(self, list_type, list_id, data, prop, active_data, active_prop, rows=5):
        assert hasattr(bpy.types, list_type), f"UIList {list_type} is not registered"
        assert prop in data.bl_rna.properties and active_prop in active_data.bl_rna.properties
        self.log.append(("list", list_type))

    def template_icon(self, icon_value=0, scale=1.0):
        assert icon_value > 0
        self.log.append(("icon", icon_value))

    def names(self, kind):
        return [entry[1] for entry in self.log if entry[0] == kind]


class PanelStub:
    """Stands in for the panel instance: a ``layout``; other attributes come from ``target``."""

    def __init__(self, target=None):
        self.layout = LayoutStub()
        self._target = target

    def __getattr__(self, name):
        return getattr(self._target, name)


@pytest.fixture(autouse=True)
def prefs(tmp_path):
    return support.fresh_scene(tmp_path / "cache")


def _draw(panel_name):
    panel = getattr(bpy.types, panel_name)
    stub = PanelStub()
    assert panel.poll(bpy.context)
    panel.draw(stub, bpy.context)
    return stub.layout


def test_panels_form_the_workflow_in_order_under_one_tab():
    from wham_capture import panels

    labels = [cls.bl_label for cls in panels.CLASSES if cls.__name__.startswith("VIEW3D_PT_")]
    assert labels == ["Capture from Video", "Clip", "People", "Camera", "Solve", "Bake", "Review", "Export", "Retarget"]
    subs = [cls for cls in panels.CLASSES if getattr(cls, "bl_parent_id", "")]
    assert {cls.bl_parent_id for cls in subs} == {"VIEW3D_PT_wham_capture"}


def test_every_panel_draws_real_properties_and_registered_operators():
    layouts = {name: _draw(f"VIEW3D_PT_wham_{name}") for name in
               ("capture", "clip", "people", "camera", "solve", "bake", "export", "retarget")}
    assert "wham.retarget" in layouts["retarget"].names("operator")
    assert {"target", "bone_map", "person", "feet"} <= set(layouts["retarget"].names("prop"))
    assert "wham.capture" in layouts["capture"].names("operator")
    assert "clip_path" in layouts["clip"].names("prop") and "wham.import_clip" in layouts["clip"].names("operator")
    assert layouts["people"].names("list") == ["WHAM_UL_tracks"] and "wham.track" in layouts["people"].names("operator")
    assert "camera_mode" in layouts["camera"].names("prop") and "wham.import_gyro" in layouts["camera"].names("operator")
    assert {"model", "device"} <= set(layouts["solve"].names("prop"))
    assert {"root_mode", "with_mesh", "with_contacts", "with_camera"} <= set(layouts["bake"].names("prop"))
    assert {"wham.export_fbx", "wham.export_glb"} <= set(layouts["export"].names("operator"))
    assert "export_preset" in layouts["export"].names("prop")


def test_gyro_options_show_for_a_gyro_camera_and_the_checkpoint_warning_for_the_wham_model():
    props = bpy.context.scene.wham_capture
    props.camera_mode = 'STATIC'
    assert "gyro_offset" not in _draw("VIEW3D_PT_wham_camera").names("prop")
    props.camera_mode = 'GYRO'
    assert {"gyro_path", "gyro_auto_offset", "gyro_offset", "gyro_orientation"} <= set(_draw("VIEW3D_PT_wham_camera").names("prop"))
    props.model = 'CHECKPOINT'
    solve = _draw("VIEW3D_PT_wham_solve")
    assert "flip_test" in solve.names("prop")
    assert any("Preferences" in text for text in solve.names("label"))


def test_each_step_says_whether_its_result_is_current_or_stale(tmp_path):
    props = bpy.context.scene.wham_capture
    clip = support.write_clip(tmp_path / "clip.mp4")
    assert any("not run" in t for t in _draw("VIEW3D_PT_wham_people").names("label"))
    bpy.ops.wham.import_clip(filepath=str(clip))
    assert "Result: current" in _draw("VIEW3D_PT_wham_clip").names("label")
    assert any("160×120" in t for t in _draw("VIEW3D_PT_wham_clip").names("label"))
    from wham_capture.core.jobs.settings import mark_done, step_keys
    from wham_capture.preferences import get_preferences

    (tmp_path / "tracks.npz").write_bytes(b"x")
    props.tracks_file = str(tmp_path / "tracks.npz")
    mark_done(props, step_keys(props, get_preferences()), "track")
    assert "Result: current" in _draw("VIEW3D_PT_wham_people").names("label")
    props.stride = 2
    assert "Result: stale: settings changed" in _draw("VIEW3D_PT_wham_people").names("label")


def test_a_running_job_shows_stage_progress_time_left_and_cancel():
    from wham_capture.panels import status

    props = bpy.context.scene.wham_capture
    props.job_running, props.job_label, props.job_stage = True, "Track", "track people"
    props.job_progress, props.job_eta = 0.4, 75.0
    main = _draw("VIEW3D_PT_wham_capture")
    (text, factor), = [(e[1], e[2]) for e in main.log if e[0] == "progress"]
    assert text == "Track – track people (1 min 15 s left)" and factor == pytest.approx(0.4)
    assert "wham.cancel" in main.names("operator")
    bar = PanelStub()
    status.draw_status(bar, bpy.context)                 # the status bar's header hook
    assert bar.layout.names("progress") == [text]
    props.job_running, props.last_report = False, "Tracked 2 person(s)"
    idle = _draw("VIEW3D_PT_wham_capture")
    assert idle.names("progress") == [] and "Tracked 2 person(s)" in idle.names("label")


def test_track_list_rows_and_thumbnail(tmp_path):
    import cv2
    import numpy as np

    props = bpy.context.scene.wham_capture
    thumb = tmp_path / "person_3.png"
    cv2.imwrite(str(thumb), np.full((16, 16, 3), 200, np.uint8))
    item = props.tracks.add()
    item.track_id, item.frame_first, item.frame_last, item.n_frames = 3, 5, 80, 70
    item.is_subject, item.thumbnail = True, str(thumb)
    row = LayoutStub()
    bpy.types.WHAM_UL_tracks.draw_item(None, bpy.context, row, props, item, 0, props, "tracks_index")
    assert row.names("prop") == ["use"] and "5–80 (70)" in row.names("label")
    _draw("VIEW3D_PT_wham_people")
    from wham_capture.panels import thumbnails

    # The crop is loaded into the UI preview collection; headless Blender makes no icon from it.
    assert tuple(thumbnails._previews[str(thumb)].image_size) == (16, 16)


def test_preferences_draw_and_list_the_setup_check(prefs):
    bpy.ops.wham.check_setup()
    stub = PanelStub(prefs)
    type(prefs).draw(stub, bpy.context)
    assert {"smpl_dir", "checkpoint", "device", "engine_mode", "python_path", "cache_dir"} <= set(stub.layout.names("prop"))
    assert "wham.check_setup" in stub.layout.names("operator")
    assert any(text.startswith("engine:") for text in stub.layout.names("label"))
    # no engine environment in this user folder: the box offers Install Engine and the wheel folder
    assert "wham.install_engine" in stub.layout.names("operator") and "engine_wheels_dir" in stub.layout.names("prop")
    assert any(text.startswith("Engine not installed") for text in stub.layout.names("label"))
