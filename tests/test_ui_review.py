"""Confidence you can see (issue 30, deliverable 1): the bake keys each person's per-frame confidence,
it falls where the rendered truth says the far walker is hidden behind the near one, the timeline
gets unsure/sure markers, the Review panel draws a strip per person, and Jump to Unsure moves the
playhead there. Real capture of the rendered crossing clip (both people), baked in bpy."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import conftest
import test_ui_support as support
from test_ui_panels import LayoutStub

bpy = pytest.importorskip("bpy")
CROSSING = conftest.REPO / "tests" / "data" / "two_people_cross.mp4"


@pytest.fixture(scope="module")
def crossing_results(tmp_path_factory):
    out = tmp_path_factory.mktemp("review") / "cross.npz"
    proc = subprocess.run([sys.executable, "-m", "wham_blender", "capture", str(CROSSING), "-o", str(out),
                           "--person", "all"], cwd=conftest.REPO, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out


@pytest.fixture
def baked(crossing_results, tmp_path):
    support.fresh_scene(tmp_path / "cache")
    props = bpy.context.scene.wham_capture
    props.results_file = str(crossing_results)
    props.with_contacts = True
    assert bpy.ops.wham.bake() == {'FINISHED'}
    return props


def test_confidence_is_keyed_for_every_person_and_frame_and_falls_behind_the_occluder(baked):
    from wham_capture.core.scene.review import confidence_series

    occluded = np.array(json.loads(CROSSING.with_suffix(".json").read_text())["occluded_frames"])
    arms = {bpy.data.objects[n]["wham_person"]: bpy.data.objects[n] for n in baked.baked_armatures.split(",")}
    assert sorted(arms) == [0, 1]
    for arm in arms.values():
        frames, values = confidence_series(arm)
        assert list(frames) == list(range(1, 91)) and np.all((values >= 0) & (values <= 1))
        for prop in ("wham_keypoint_score", "wham_visible_joints", "wham_reprojection"):
            assert prop in arm
    _, far = confidence_series(arms[1])          # person 1 walks behind person 0 in frames 39-52
    hidden, seen = far[occluded], np.delete(far, occluded)
    print("far walker: hidden", hidden.mean(), "seen", seen[seen > 0].mean())
    assert hidden.mean() < 0.1 and np.median(seen[seen > 0]) > 0.5
    _, near = confidence_series(arms[0])
    assert np.median(near[occluded]) > 0.5      # the near walker is never hidden
    names = [m.name for m in bpy.context.scene.timeline_markers]
    assert "P1 unsure" in names and "P1 sure" in names


def test_jump_to_unsure_and_the_review_strip(baked):
    scene = bpy.context.scene
    scene.frame_set(1)
    assert bpy.ops.wham.jump_unsure(direction='NEXT') == {'FINISHED'}
    assert 1 + 30 <= scene.frame_current <= 1 + 39, scene.frame_current   # where the far walker starts to vanish
    first = scene.frame_current
    # the far walker's occlusion (frames 39-52) is one unsure stretch: no later one to jump to (with
    # WHAM's default focal length, 734 px for the render's 533, its confidence flickered back above
    # the threshold for a frame and split it in two; the vanishing points now give 509 px)
    assert bpy.ops.wham.jump_unsure(direction='NEXT') == {'FINISHED'} and scene.frame_current == first
    scene.frame_set(scene.frame_end)
    assert bpy.ops.wham.jump_unsure(direction='PREVIOUS') == {'FINISHED'} and scene.frame_current == first
    from wham_capture.panels.review import draw_review
    stub = LayoutStub()
    draw_review(stub, bpy.context, baked)
    icons = [entry[2] for entry in stub.log if entry[0] == "label"]
    assert icons.count('COLLECTION_COLOR_01') >= 1 and icons.count('COLLECTION_COLOR_04') >= 1
    assert stub.names("operator") == ["wham.jump_unsure", "wham.jump_unsure", "wham.resolve_range",
                                      "wham.apply_contact_edits", "view3d.view_camera"]


def test_the_keypoints_ride_with_the_camera_onto_the_footage(baked, crossing_results):
    """Looking through the baked camera, each keypoint empty sits on its 2D keypoint (within half a pixel)."""
    from bpy_extras.object_utils import world_to_camera_view

    from wham_capture.wham_blender.body.skeleton import COCO_NAMES
    from wham_capture.wham_blender.io.results import load

    results = load(crossing_results)
    scene = bpy.context.scene
    cam = bpy.data.objects[baked.baked_camera]
    W, H = results.width, results.height
    worst = 0.0
    for tid, person in results.persons.items():
        parent = bpy.data.objects[f"{baked.baked_collection} P{tid} keypoints"]
        assert parent.parent == cam and len(parent.children) == 17
        for row in (0, len(person.frame_ids) // 2, len(person.frame_ids) - 1):
            frame = int(person.frame_ids[row])
            scene.frame_set(baked.baked_frame_start + frame)
            for j, joint in enumerate(COCO_NAMES):
                u, v, score = person.keypoints_2d[row, j]
                dot = bpy.data.objects[f"{parent.name} {joint}"]
                ndc = world_to_camera_view(scene, cam, dot.matrix_world.translation)
                px = np.array([ndc.x * W, (1.0 - ndc.y) * H])
                worst = max(worst, float(np.linalg.norm(px - [u, v])))
                assert (dot.empty_display_size > 0.001) == (score > 0.3)   # Blender's least size: 0.0001
    assert worst < 0.5, worst


def test_jump_to_unsure_skips_a_single_frame_dip(baked):
    """Jump to Unsure stops where the timeline's `P<id> unsure` markers are: at stretches of at least 3
    frames below the threshold (world/confidence.low_stretches). A one-frame dip (the near walker's
    at frame 43 as the far one passes behind it) is no stretch to jump to."""
    from wham_capture.core.scene.review import CONFIDENCE_PATH, jump_target
    from wham_capture.core.scene import bake as bake_mod

    arm = bpy.data.objects[baked.baked_armatures.split(",")[0]]
    curve = next(fc for fc in bake_mod.object_fcurves(arm) if fc.data_path == CONFIDENCE_PATH)
    n = len(curve.keyframe_points)
    values = np.full(n, 0.9)
    values[[9]] = 0.2            # scene frame 10: one frame
    values[19:23] = 0.2          # scene frames 20-23: a stretch
    co = np.zeros(2 * n, np.float32)
    curve.keyframe_points.foreach_get("co", co)
    co[1::2] = values
    curve.keyframe_points.foreach_set("co", co)
    curve.update()
    assert jump_target([arm], 1) == 20 and jump_target([arm], 20) is None
    assert jump_target([arm], 60, forward=False) == 20
