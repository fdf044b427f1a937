"""track_people on the repo's rendered clip of two people walking past each other, checked
against the render's own truth (tests/data/two_people_cross.json: boxes, COCO keypoints, ids).

Person 0 walks nearer the camera towards image right; person 1, further away, towards image
left, and is hidden behind person 0 for a few frames (``occluded_frames``).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from test_frontend_clips import CROSSING_CLIP
from wham_blender.people.keypoints import network_inputs, track_boxes
from wham_blender.people.tracking import Tracks, track_people

pytest.importorskip("mediapipe")
pytestmark = pytest.mark.skipif(not CROSSING_CLIP.exists(), reason="rendered clip not in the repo")


@pytest.fixture(scope="module")
def truth():
    return json.loads(CROSSING_CLIP.with_suffix(".json").read_text())


@pytest.fixture(scope="module")
def tracks():
    return track_people(CROSSING_CLIP)


# (seed, sigma in grey levels) of the Gaussian noise added to every decoded frame: ±1–2 grey
# levels is what another CPU's decoder/resampler rounding or a re-encode does to the pixels, and
# it flipped the old tracker's hard cut-offs (far walker kept 40–50 of 90 frames, or split).
NOISE = [(0, 1.0), (1, 1.5), (2, 2.0), (3, 1.5)]


def noisy_copy(seed: int, sigma: float, folder) -> str:
    """The crossing clip with Gaussian noise on every frame, written losslessly (FFV1), so the
    tracker decodes exactly the noisy pixels through the real video path."""
    import cv2

    from wham_blender.io.video import iter_frames, probe_video

    info = probe_video(CROSSING_CLIP)
    path = str(folder / f"cross_noise_{seed}_{sigma}.mkv")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"FFV1"), info.fps,
                             (info.width, info.height))
    assert writer.isOpened(), "OpenCV's FFmpeg cannot write FFV1"
    rng = np.random.default_rng(seed)
    for _, rgb in iter_frames(CROSSING_CLIP):
        noisy = np.clip(rgb + rng.normal(0.0, sigma, rgb.shape), 0, 255).round().astype(np.uint8)
        writer.write(cv2.cvtColor(noisy, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


@pytest.fixture(scope="module", params=[None, *NOISE],
                ids=["clean", *(f"seed{s}-sigma{g}" for s, g in NOISE)])
def tracks_under_noise(request, tracks, tmp_path_factory):
    if request.param is None:
        return tracks
    seed, sigma = request.param
    return track_people(noisy_copy(seed, sigma, tmp_path_factory.mktemp("noise")))


def _truth_person(track, truth) -> np.ndarray:
    """Per track frame, the truth person whose box centre is nearest the keypoints' centre
    (−1 where neither is in view)."""
    labels = []
    for frame, kp in zip(track.frame_ids, track.keypoints):
        good = kp[:, 2] > 0.3
        centre = (kp[good, :2].min(axis=0) + kp[good, :2].max(axis=0)) / 2
        best, label = np.inf, -1
        for pid, person in truth["persons"].items():
            box = person["boxes"][int(frame)]
            if box is None:
                continue
            dist = np.linalg.norm(centre - (np.array(box[:2]) + np.array(box[2:])) / 2)
            if dist < best:
                best, label = dist, int(pid)
        labels.append(label)
    return np.array(labels)


def test_both_people_are_found_as_two_tracks(tracks, truth):
    assert tracks.video.n_frames == truth["n_frames"] == 90
    assert (tracks.video.width, tracks.video.height) == (truth["width"], truth["height"])
    assert len(tracks.tracks) == 2
    people = {int(np.bincount(_truth_person(t, truth) + 1).argmax()) - 1
              for t in tracks.tracks.values()}
    assert people == {0, 1}


def test_ids_stay_with_their_person_through_the_crossing(tracks, truth):
    occluded = set(truth["occluded_frames"])
    for track in tracks.tracks.values():
        labels = _truth_person(track, truth)
        person = np.bincount(labels + 1).argmax() - 1
        wrong = track.frame_ids[labels != person]
        # a frame or two may go to the other person only while they overlap on screen
        assert len(wrong) <= 3, f"track {track.track_id}: frames {wrong} belong to someone else"
        assert all(min(abs(int(f) - o) for o in occluded) <= 6 for f in wrong)


def test_each_person_is_tracked_most_of_the_time(tracks_under_noise, truth):
    # Measured (this tracker, 2-core x86 machine): near walker 90/90 and far walker 65–74/90 on
    # the clean clip and 12 noisy copies (seeds 0–5 at σ 1.5, 6–9 at σ 2, 10–11 at σ 1), always
    # two tracks and no frame given to the wrong person; the bounds keep a margin of 11 frames.
    tracks = tracks_under_noise
    assert len(tracks.tracks) == 2
    by_person = {int(np.bincount(_truth_person(t, truth) + 1).argmax()) - 1: t
                 for t in tracks.tracks.values()}
    assert len(by_person[0]) >= 0.9 * 90  # the near walker is never fully hidden
    assert len(by_person[1]) >= 0.6 * 90  # the far one is hidden, and seen from behind
    assert by_person[1].frame_ids[0] <= 5 and by_person[1].frame_ids[-1] >= 80  # before and after
    assert tracks.subject_id() == by_person[0].track_id  # longest and largest


def test_keypoints_lie_on_the_rendered_joints(tracks, truth):
    for track in tracks.tracks.values():
        person = int(np.bincount(_truth_person(track, truth) + 1).argmax()) - 1
        true_kp = np.array(truth["persons"][str(person)]["keypoints"], np.float64)[track.frame_ids]
        seen = (true_kp[..., 2] == 2) & (track.keypoints[..., 2] > 0.5)
        error = np.linalg.norm(track.keypoints[..., :2] - true_kp[..., :2], axis=-1)[seen]
        assert seen.sum() > 500
        assert np.median(error) < 8.0, f"track {track.track_id}: median error {np.median(error)}"


def test_upright_people_have_ankles_below_knees_below_hips(tracks):
    for track in tracks.tracks.values():
        kp = track.keypoints
        for hip, knee, ankle in ((11, 13, 15), (12, 14, 16)):
            seen = (kp[:, [hip, knee, ankle], 2] > 0.5).all(axis=1)
            ordered = (kp[:, hip, 1] < kp[:, knee, 1]) & (kp[:, knee, 1] < kp[:, ankle, 1])
            assert seen.sum() > 20 and ordered[seen].mean() > 0.95
        shoulders_up = kp[:, [5, 6], 1].mean(axis=1) < kp[:, [11, 12], 1].mean(axis=1)
        assert shoulders_up.all()


def test_tracks_follow_the_wham_rules(tracks):
    fps = tracks.video.fps
    for track in tracks.tracks.values():
        assert len(track) >= 30
        assert ((track.keypoints[..., 2] > 0.3).sum(axis=1) >= 6).all()
        assert np.all(np.diff(track.frame_ids) > 0)
        np.testing.assert_allclose(track.bbox, track_boxes(track.keypoints, fps), atol=1e-4)
        inputs = network_inputs(track, tracks.video.width, tracks.video.height)
        assert inputs["x"].shape == (len(track), 37) and np.isfinite(inputs["x"]).all()
        np.testing.assert_array_equal(inputs["mask"], track.keypoints[..., 2] < 0.3)


def test_world_landmarks_are_stored_hip_centred(tracks):
    for track in tracks.tracks.values():
        world = track.landmarks_world
        assert world.shape == (len(track), 33, 4)
        mid_hip = world[:, [23, 24], :3].mean(axis=1)
        assert np.abs(mid_hip).max() < 0.05  # metres; BlazePose's world origin is between the hips
        height = world[:, [27, 28], 1].mean(axis=1) - world[:, 0, 1]  # ankles minus nose, y down
        assert np.median(height) == pytest.approx(1.45, abs=0.35)
        assert track.landmarks_2d.shape == (len(track), 33, 3)


def test_saved_file_has_per_track_arrays_and_metadata(tmp_path, tracks):
    path = tmp_path / "tracks.npz"
    tracks.save(path)
    with np.load(path, allow_pickle=False) as raw:
        for tid, track in tracks.tracks.items():
            assert raw[f"track_{tid}/frame_ids"].dtype == np.int64
            assert raw[f"track_{tid}/keypoints"].shape == (len(track), 17, 3)
            assert raw[f"track_{tid}/bbox"].shape == (len(track), 3)
        meta = json.loads(str(raw["meta"]))  # one JSON entry: format, video, settings
        assert meta["format"] == "wham-capture-tracks/1" and meta["video"]["fps"] == pytest.approx(30.0)
    back = Tracks.load(path)
    assert back.subject_id() == tracks.subject_id()
