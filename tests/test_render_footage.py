"""Rendered footage (bench/render_footage.py): a real headless bpy render of a CMU clip on the CC0
MakeHuman body, decoded with OpenCV and checked with MediaPipe and against its own truth file.

One short render (held-out clip 007_01, 2 s, Workbench; the procedural walk when ../shared is
absent) is shared by this file and tests/test_e2e_footage.py through pytest's session temp dir
(nothing is cached outside it).
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import SHARED

bpy = pytest.importorskip("bpy")
cv2 = pytest.importorskip("cv2")

from bench import footage_metrics as fm  # noqa: E402
from bench import render_footage as rf  # noqa: E402
from bench.render_body import load_body  # noqa: E402
from bench.render_truth import project, projected_vertices, silhouette  # noqa: E402
from wham_blender.io import results as results_mod  # noqa: E402
from wham_blender.body import skeleton  # noqa: E402
from wham_blender.training.retarget import HELD_OUT  # noqa: E402
from wham_blender.errors import InputError  # noqa: E402

CLIP = ("007", "007_01.bvh")
WINDOW = (0.3, 2.0)  # start, duration in seconds: 60 frames


def footage_source():
    """The held-out CMU clip when ../shared is present, else None: the procedural walk (which no
    training set contains either), so the footage and end-to-end tests also run without ../shared."""
    path = SHARED.joinpath("data", "cmu", *CLIP)
    return path if path.is_file() else None


@pytest.fixture(scope="session")
def footage(tmp_path_factory):
    """(mp4, truth path, truth Results) of the shared held-out render."""
    bvh = footage_source()
    cache = tmp_path_factory.getbasetemp() / "footage"
    cache.mkdir(exist_ok=True)
    mp4, truth = rf.cached_render(cache, bvh, *WINDOW, variant="pan_tilt")
    return mp4, truth, results_mod.load(truth)


@pytest.fixture(scope="session")
def mediapipe_kp(footage):
    pytest.importorskip("mediapipe")
    return fm.mediapipe_keypoints(footage[0])


def _frames(path):
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode("latin-1")
    fps = cap.get(cv2.CAP_PROP_FPS)
    cap.release()
    return frames, fourcc, fps


def test_clip_is_held_out():
    assert CLIP[1][:-4] in HELD_OUT


def test_video_is_h264_640x360_30fps_with_every_frame(footage):
    mp4, _, truth = footage
    frames, fourcc, fps = _frames(mp4)
    assert fourcc.lower() in ("avc1", "h264")
    assert abs(fps - 30.0) < 1e-3
    assert len(frames) == truth.n_frames == int(round(WINDOW[1] * 30))
    assert frames[0].shape == (360, 640, 3)
    # textured, not blank: strong local contrast all over the frame
    grey = cv2.cvtColor(frames[0], cv2.COLOR_BGR2GRAY).astype(float)
    assert np.abs(np.diff(grey, axis=1)).mean() > 2.0


def test_truth_file_follows_the_contract_and_is_self_consistent(footage):
    _, truth_path, truth = footage
    assert truth.camera_source == "truth"
    person = truth.persons[0]
    rest = person.rest_joints.astype(np.float64)
    assert np.allclose(rest[0], 0.0)
    # joints_world is the FK of pose_world on rest_joints at trans_world
    _, joints = skeleton.forward_kinematics(person.pose_world, rest, person.trans_world)
    assert np.abs(joints - person.joints_world).max() < 1e-4
    # pose_cam's root is the world root seen from the camera; trans_cam likewise
    assert np.abs(truth.cam_R @ person.pose_world[:, 0] - person.pose_cam[:, 0]).max() < 1e-5
    tc = np.einsum("fab,fb->fa", truth.cam_R, person.trans_world - truth.cam_position)
    assert np.abs(tc - person.trans_cam).max() < 1e-4
    # the feet stand on the floor while in contact
    heel_toe = person.joints_world[:, [7, 8, 10, 11], 1]
    assert heel_toe.min() > -0.05
    assert 0.0 <= person.contact.min() and person.contact.max() <= 1.0
    assert (person.contact > 0.5).any(axis=1).mean() > 0.8  # walking: some foot is planted
    # rotations are proper
    R = person.pose_world.astype(np.float64)
    assert np.abs(np.linalg.det(R) - 1).max() < 1e-4


def test_truth_keypoints_are_the_projected_coco_points(footage):
    _, _, truth = footage
    person = truth.persons[0]
    # COCO body points are joint centres: project the truth joints with the truth camera
    uv, depth = project(person.joints_world.astype(np.float64)[:, [16, 17, 18, 19, 20, 21, 1, 2, 4, 5, 7, 8]],
                        truth.intrinsics.astype(np.float64), truth.cam_R.astype(np.float64),
                        truth.cam_position.astype(np.float64))
    assert (depth > 0).all()
    assert np.abs(uv - person.keypoints_2d[:, 5:, :2]).max() < 0.05
    # the person stays in view of the panning camera
    inside = (uv[..., 0] > 0) & (uv[..., 0] < truth.width) & (uv[..., 1] > 0) & (uv[..., 1] < truth.height)
    assert inside.mean() > 0.97


def test_mediapipe_detects_the_person_in_90_percent_of_frames(mediapipe_kp):
    assert fm.detection_rate(mediapipe_kp) >= 0.9


def test_mediapipe_landmarks_agree_with_projected_truth(footage, mediapipe_kp):
    _, _, truth = footage
    kp_true = truth.persons[0].keypoints_2d
    err = fm.keypoint_errors(mediapipe_kp, kp_true)
    height = truth.persons[0].bbox[:, 2] * 200.0  # s = box side / 200
    # limb joints (elbows, wrists, knees, ankles) within a small fraction of the body height
    limbs = [2, 3, 4, 5, 8, 9, 10, 11]  # indices into COCO_BODY
    median = np.nanmedian(err[:, limbs])
    assert median < 0.05 * np.median(height), f"median limb error {median:.1f} px"
    # the detector's left/right agree with the truth's (no mirrored labelling)
    swapped = fm.keypoint_errors(mediapipe_kp[:, list(skeleton.COCO_FLIP_PERMUTATION)], kp_true)
    assert np.nanmedian(err) < np.nanmedian(swapped)


def test_truth_silhouette_matches_the_rendered_body(tmp_path):
    """Re-build the scene, render stills with and without the body, compare with the truth mesh."""
    bvh = footage_source()
    clip = rf.prepare_clip(bvh, *WINDOW, variant="pan_tilt")
    scene = clip.scene
    scene.display.shading.show_shadows = False
    if hasattr(scene.render.image_settings, "media_type"):  # Blender 5.0
        scene.render.image_settings.media_type = "IMAGE"
    scene.render.image_settings.file_format = "PNG"
    mesh = bpy.data.objects["person0_mesh"]
    uv, _ = projected_vertices(clip.body, clip.fitted, clip.K, clip.cam_R, clip.cam_pos)
    out = tmp_path
    ious = []
    for frame in (0, clip.n_frames - 1):
        scene.frame_set(frame + 1)
        images = []
        for hidden in (False, True):
            mesh.hide_render = hidden
            scene.render.filepath = str(out / f"still_{frame}_{int(hidden)}.png")
            bpy.ops.render.render(write_still=True)
            images.append(cv2.imread(scene.render.filepath).astype(int))
        rendered = np.abs(images[0] - images[1]).sum(axis=2) > 30
        truth_mask = silhouette(uv[frame], clip.body.faces, clip.settings.width, clip.settings.height)
        ious.append((rendered & truth_mask).sum() / (rendered | truth_mask).sum())
    print("silhouette IoU", ious)
    assert min(ious) > 0.85, ious


def test_bad_inputs_raise_before_touching_scene_or_files(tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    marker = bpy.data.objects.new("marker", None)
    bpy.context.scene.collection.objects.link(marker)
    n_objects = len(bpy.data.objects)
    out = tmp_path / "clip.mp4"
    with pytest.raises(InputError, match="variant"):
        rf.render_clip(out, None, duration_s=1.0, variant="sideways")
    with pytest.raises(InputError, match=r"\.mp4"):
        rf.render_clip(tmp_path / "clip.avi", None, duration_s=1.0)
    with pytest.raises(InputError, match="not found"):
        rf.render_clip(out, tmp_path / "missing.bvh", duration_s=1.0)
    with pytest.raises(InputError, match="duration"):
        rf.render_clip(out, None, duration_s=0.0)
    with pytest.raises(InputError, match="stature"):
        rf.render_clip(out, None, duration_s=1.0, stature_m=3.0)
    bvh = footage_source()
    if bvh is not None:
        with pytest.raises(InputError, match="outside"):
            rf.render_clip(out, bvh, start_s=2.0, duration_s=30.0)
    assert len(bpy.data.objects) == n_objects and "marker" in bpy.data.objects
    assert list(tmp_path.iterdir()) == []


def test_body_rest_pose_is_the_skeleton_t_pose():
    """Zero local rotations show a T-pose: every segment points like the default skeleton's."""
    body = load_body()
    rest = body.rest_joints
    ref = skeleton.default_rest_joints(floor_origin=True)
    for j in range(1, 24):
        p = skeleton.PARENTS[j]
        if j in (13, 14):  # collars branch sideways from spine3 at the body's own offset
            continue
        a, b = rest[j] - rest[p], ref[j] - ref[p]
        if skeleton.PARENTS[p] >= 0 and p not in (0, 9):
            cos = a @ b / np.linalg.norm(a) / np.linalg.norm(b)
            assert cos > 0.999, skeleton.JOINT_NAMES[j]
    assert body.weights.shape == (len(body.vertices), 24)
    assert np.allclose(body.weights.sum(1), 1.0)
    assert 1.55 < body.vertices[body.keep, 1].max() < 1.8  # a human stature, floor at 0


def test_cli_reports_bad_input_without_writing(tmp_path, capsys):
    assert rf.main(["--out", str(tmp_path / "clip.avi")]) == 2
    assert ".mp4" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_two_people_fixture_matches_its_annotations():
    """The committed tracking fixture: video and JSON agree, the walkers cross with an occlusion."""
    import json
    from pathlib import Path
    data = Path(__file__).parent / "data"
    mp4, ann = data / "two_people_cross.mp4", json.loads((data / "two_people_cross.json").read_text())
    assert mp4.stat().st_size <= 1 << 20
    frames, fourcc, fps = _frames(mp4)
    assert len(frames) == ann["n_frames"] == 90 and abs(fps - 30) < 1e-3 and fourcc.lower() in ("avc1", "h264")
    assert frames[0].shape == (ann["height"], ann["width"], 3) == (360, 640, 3)
    near, far = ann["persons"]["0"], ann["persons"]["1"]
    cx = lambda p, f: (p["boxes"][f][0] + p["boxes"][f][2]) / 2  # noqa: E731
    assert cx(near, 0) < cx(far, 0) and cx(near, 89) > cx(far, 89)  # they pass each other
    assert min(far["visible_fraction"]) < 0.6 and min(near["visible_fraction"]) == 1.0
    assert 3 <= len(ann["occluded_frames"]) <= 30  # brief
    for person in (near, far):
        for f in range(ann["n_frames"]):
            x0, y0, x1, y1 = person["boxes"][f]
            kp = np.asarray(person["keypoints"][f])
            assert kp.shape == (17, 3)
            inside = kp[:, 2] > 0
            assert ((kp[inside, 0] >= x0 - 2) & (kp[inside, 0] <= x1 + 2)).all()
            assert ((kp[inside, 1] >= y0 - 2) & (kp[inside, 1] <= y1 + 2)).all()
    # the boxes cover what was drawn: outside both boxes the frame shows only the scene,
    # inside the near walker's box in a frame without overlap there is a person-sized change
    f = 10
    x0, y0, x1, y1 = (int(round(v)) for v in near["boxes"][f])
    still = cv2.absdiff(frames[f], frames[f + 20]).sum(axis=2) > 40  # the walkers moved, the camera did not
    box_mask = np.zeros(still.shape, bool)
    for person in (near, far):
        for g in (f, f + 20):
            a0, b0, a1, b1 = (int(round(v)) for v in person["boxes"][g])
            box_mask[max(b0 - 2, 0):b1 + 2, max(a0 - 2, 0):a1 + 2] = True
    assert still[~box_mask].mean() < 0.002
    assert still[y0:y1, x0:x1].mean() > 0.1


def test_sample_clip_ships_with_truth_and_licence():
    from pathlib import Path

    from wham_blender.training.retarget import is_held_out
    samples = Path(__file__).resolve().parents[1] / "samples"
    mp4 = samples / "sample.mp4"
    assert mp4.stat().st_size <= 5 * 1024 * 1024
    frames, fourcc, fps = _frames(mp4)
    truth = results_mod.load(samples / "sample_truth.npz")
    assert len(frames) == truth.n_frames and 5.0 <= len(frames) / fps <= 10.0
    assert frames[0].shape[:2] == (truth.height, truth.width) and truth.width >= 640 and truth.height >= 360
    assert truth.camera_source == "truth" and not is_held_out(truth.info["bvh"])
    assert "CC0" in (samples / "LICENSE-MakeHuman-CC0.md").read_text()
    assert "CMU" in (samples / "README.md").read_text()


def test_cancel_during_render_leaves_no_files(tmp_path):
    from bench.render_scene import RenderSettings
    from wham_blender.errors import CancelledError
    from wham_blender.progress import Progress

    class CancelAfterFirstFrame(Progress):
        def emit(self):
            if self.stage == "render" and self.done >= 1:
                self.cancel()

    sink = CancelAfterFirstFrame()
    with pytest.raises(CancelledError):
        rf.render_clip(tmp_path / "clip.mp4", None, duration_s=0.1,
                       settings=RenderSettings(width=160, height=96), progress=sink)
    assert sink.done >= 1  # it was rendering when cancelled
    assert list(tmp_path.iterdir()) == []
