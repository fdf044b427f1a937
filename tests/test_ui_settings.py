"""settings_from_props: panel choices become the engine's and the bake's frozen settings; staleness."""
from __future__ import annotations

import dataclasses

import pytest

import test_ui_support as support

bpy = pytest.importorskip("bpy")


@pytest.fixture(autouse=True)
def prefs(tmp_path):
    return support.fresh_scene(tmp_path / "cache")


def _settings():
    from wham_capture.core.jobs.settings import settings_from_props
    from wham_capture.preferences import get_preferences

    return settings_from_props(bpy.context.scene.wham_capture, get_preferences())


def test_panel_choices_map_onto_capture_and_bake_settings(tmp_path, prefs):
    props = bpy.context.scene.wham_capture
    props.clip_path = str(tmp_path / "clip.mp4")
    props.camera_mode, props.gyro_path = 'GYRO', str(tmp_path / "log.gcsv")
    props.gyro_auto_offset, props.gyro_offset, props.gyro_orientation = False, 0.25, " YxZ "
    props.frame_start, props.frame_stop, props.stride = 5, 0, 2
    props.root_mode, props.with_mesh, props.with_contacts = 'root_bone', False, True
    props.with_trajectory, props.interpolate_gaps, props.scene_frame_start = False, True, 101
    s = _settings()
    c, b = s.capture, s.bake
    assert (c.camera, c.gyro_offset, c.gyro_orientation) == ("gyro", 0.25, "YxZ")
    assert (c.frame_start, c.frame_stop, c.stride) == (5, None, 2)
    assert (c.person, c.checkpoint, c.flip_test, c.focal_mm, c.device) == ("subject", "", None, None, "cpu")
    assert c.cache_dir == prefs.cache_dir and s.engine.cache_dir == prefs.cache_dir
    assert (b.root_mode, b.with_mesh, b.with_contacts, b.person_ids) == ("root_bone", False, True, None)
    assert (b.with_trajectory, b.interpolate_gaps, b.frame_start) == (False, True, 101)
    assert b.clip_path == s.clip_path == props.clip_path
    assert dataclasses.is_dataclass(c) and c.__dataclass_params__.frozen
    props.gyro_auto_offset, props.focal_mm = True, 28.0
    c = _settings().capture
    assert c.gyro_offset is None and (c.focal_mm, c.sensor_mm) == (28.0, 36.0)


def test_selected_people_and_the_checkpoint_model(tmp_path, prefs):
    from wham_capture.wham_blender.errors import InputError

    props = bpy.context.scene.wham_capture
    for tid, use in ((1, False), (4, True), (7, True)):
        item = props.tracks.add()
        item.track_id, item.use = tid, use
    props.person_mode = 'SELECTED'
    s = _settings()
    assert s.capture.person == "4,7" and s.bake.person_ids == (4, 7)
    for item in props.tracks:
        item.use = False
    with pytest.raises(InputError, match="no person is ticked"):
        _settings()
    props.person_mode, props.model = 'ALL', 'CHECKPOINT'
    with pytest.raises(InputError, match="WHAM Checkpoint"):
        _settings()
    ckpt = tmp_path / "wham.pth.tar"
    ckpt.write_bytes(b"x")
    prefs.checkpoint, props.flip_test = str(ckpt), False
    s = _settings()
    assert (s.capture.person, s.capture.checkpoint, s.capture.flip_test) == ("all", str(ckpt), False)


def test_a_changed_setting_makes_its_step_and_the_later_ones_stale(tmp_path, prefs):
    from wham_capture.core.jobs.settings import STEPS, mark_done, step_keys, step_state

    props = bpy.context.scene.wham_capture
    props.clip_path = str(support.write_clip(tmp_path / "clip.mp4"))

    def states():
        keys = step_keys(props, prefs)
        return {step: step_state(props, keys, step) for step in STEPS}

    assert set(states().values()) == {'NONE'}
    keys = step_keys(props, prefs)
    for step in STEPS:
        mark_done(props, keys, step)
    assert states() == {"clip": 'CURRENT', "track": 'NONE', "camera": 'NONE', "solve": 'NONE', "bake": 'NONE'}
    for name in ("tracks_file", "camera_file", "results_file"):   # the results are there …
        setattr(props, name, str(tmp_path / f"{name}.npz"))
        (tmp_path / f"{name}.npz").write_bytes(b"x")
    arm = bpy.data.objects.new("WHAM test P1", bpy.data.armatures.new("WHAM test P1"))
    props.baked_armatures = arm.name
    assert set(states().values()) == {'CURRENT'}
    props.camera_mode = 'STATIC'
    assert states() == {"clip": 'CURRENT', "track": 'CURRENT', "camera": 'STALE', "solve": 'STALE', "bake": 'STALE'}
    props.camera_mode = 'AUTO'
    assert set(states().values()) == {'CURRENT'}
    props.camera_travel = False                      # issue 27: the camera's travel is a camera choice
    assert _settings().capture.camera_travel is False
    assert states() == {"clip": 'CURRENT', "track": 'CURRENT', "camera": 'STALE', "solve": 'STALE', "bake": 'STALE'}
    props.camera_travel = True
    assert _settings().capture.camera_travel is True and set(states().values()) == {'CURRENT'}
    props.with_mesh = False
    assert [s for s, v in states().items() if v == 'STALE'] == ["bake"]
    props.with_mesh = True
    support.write_clip(props.clip_path, n_frames=support.N_FRAMES + 3)   # the file itself changed
    assert set(states().values()) == {'STALE'}
    bpy.data.objects.remove(arm)                                           # … or a result is gone
    (tmp_path / "camera_file.npz").unlink()
    assert states()["bake"] == states()["camera"] == 'NONE' and states()["solve"] == 'STALE'


def test_cli_options_give_the_same_settings_through_the_engine_cli(tmp_path):
    from wham_capture.core.jobs.job import engine_argv
    from wham_capture.wham_blender import cli
    from wham_capture.wham_blender.settings import CaptureSettings, settings_from_args

    log = tmp_path / "log.gcsv"
    log.write_text("x")
    settings = CaptureSettings(camera="gyro", gyro_path=str(log), gyro_offset=-0.5, gyro_orientation="yXz",
                               person="2,3", device="cpu", flip_test=False, focal_mm=24.0, sensor_mm=36.0,
                               frame_start=3, frame_stop=40, stride=2, cache_dir=str(tmp_path), camera_travel=False)
    argv = engine_argv("python", "capture", "clip.mp4", {}, "out.npz", settings)
    args = cli.build_parser().parse_args(argv[3:])
    assert settings_from_args(args) == settings
    assert args.progress == "json"


def test_the_trained_open_model_preference_reaches_the_solve(tmp_path, prefs):
    """Preferences → Trained Open Model is the solve's --model (Open Default only) and part of its key."""
    from wham_capture.core.jobs.settings import step_keys
    from wham_capture.wham_blender.settings import to_argv

    props = bpy.context.scene.wham_capture
    props.clip_path = str(tmp_path / "clip.mp4")
    before = step_keys(props, prefs)["solve"]
    prefs.open_model = str(tmp_path / "studio.pt")
    c = _settings().capture
    assert c.open_model == str(tmp_path / "studio.pt")
    assert to_argv(c, ["solve"])[-2:] == ["--model", str(tmp_path / "studio.pt")]
    assert step_keys(props, prefs)["solve"] != before
    props.model = 'CHECKPOINT'
    prefs.checkpoint = str(tmp_path / "wham.pth.tar")
    assert _settings().capture.open_model == ""
    prefs.open_model, prefs.checkpoint = "", ""
