"""Heights from the Solve panel and the People list reach the solve (issue 28, deliverable 1)."""
from __future__ import annotations

import pytest

import test_ui_support as support

bpy = pytest.importorskip("bpy")


def test_the_solve_panel_and_a_persons_own_height(tmp_path):
    clip = support.people_clip(tmp_path / "people.mp4")
    support.fresh_scene(tmp_path / "cache")
    props = bpy.context.scene.wham_capture
    assert bpy.ops.wham.import_clip(filepath=str(clip)) == {'FINISHED'}
    assert bpy.ops.wham.track() == {'FINISHED'} and len(props.tracks) == 2
    props.person_mode = 'ALL'
    props.camera_mode = 'STATIC'
    assert bpy.ops.wham.estimate_camera() == {'FINISHED'}
    props.actor_height = 1.60
    props.tracks[1].height = 1.90
    assert bpy.ops.wham.solve() == {'FINISHED'}
    from wham_capture.wham_blender.io.results import load
    from wham_capture.wham_blender.world.floor import person_height

    persons = load(props.results_file).persons
    ids = [t.track_id for t in props.tracks]
    assert abs(person_height(persons[ids[0]].rest_joints) - 1.60) < 0.016
    assert abs(person_height(persons[ids[1]].rest_joints) - 1.90) < 0.019
    props.tracks[1].height = 1.80                       # a changed height makes the solve stale
    from wham_capture.core.jobs.settings import step_keys, step_state
    from wham_capture.preferences import get_preferences
    assert step_state(props, step_keys(props, get_preferences()), "solve") == 'STALE'
    assert bpy.ops.wham.track() == {'FINISHED'} and props.tracks[1].height == pytest.approx(1.80)
