"""People seen only by their box, followed in full from the People panel (issue 26).

The rendered two-people fixture tracked with "Follow at Most" 1: the nearer walker is followed,
the other is only seen; "Follow in Full" adds them as a person of their own, ticked, and the
camera and solve steps take them in. Real decoding and MediaPipe throughout.
"""
from __future__ import annotations

import os

import pytest

import test_ui_support as support

bpy = pytest.importorskip("bpy")


@pytest.fixture
def one_followed(tmp_path):
    clip = support.people_clip(tmp_path / "people.mp4")
    support.fresh_scene(tmp_path / "cache")
    props = bpy.context.scene.wham_capture
    assert bpy.ops.wham.import_clip(filepath=str(clip)) == {'FINISHED'}
    props.max_people = 1
    assert bpy.ops.wham.track() == {'FINISHED'}
    return props


def test_the_person_beyond_the_limit_is_listed_as_seen_and_followed_in_full(one_followed):
    props = one_followed
    assert len(props.tracks) == 1 and len(props.seen) >= 1
    before = {t.track_id for t in props.tracks}
    assert bpy.ops.wham.follow_seen() == {'FINISHED'}
    assert len(props.tracks) == 2
    new = next(t for t in props.tracks if t.track_id not in before)
    assert new.use and new.n_frames >= 30 and props.person_mode == 'SELECTED'
    assert new.thumbnail and os.path.isfile(new.thumbnail)
    assert not os.path.exists(props.tracks_file + ".follow.npz")
    for item in props.tracks:
        item.use = True
    props.camera_mode = 'STATIC'
    assert bpy.ops.wham.estimate_camera() == {'FINISHED'}
    assert bpy.ops.wham.solve() == {'FINISHED'}
    from wham_capture.wham_blender.io.results import load

    assert sorted(load(props.results_file).persons) == sorted(t.track_id for t in props.tracks)


def test_a_failed_follow_leaves_the_tracks_and_the_list_as_they_were(one_followed):
    props = one_followed
    with open(props.tracks_file, "rb") as f:
        saved = f.read()
    state = support.props_state(props)
    with pytest.raises(RuntimeError, match="no person 999 was seen"):  # the operator's one-line error report
        bpy.ops.wham.follow_seen(seen_id=999)
    assert "999" in props.last_report and "\n" not in props.last_report
    with open(props.tracks_file, "rb") as f:
        assert f.read() == saved
    assert support.props_state(props) == state
