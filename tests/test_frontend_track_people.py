"""track_people end to end on footage the tests make: the rendered CC0 walker of
tests/data/two_people_cross.mp4 cut out and moved over a texture (known truth keypoints), for
keypoint placement, exits/re-entries, rotation tags, frame ranges, the cache and cancelling."""
from __future__ import annotations

import numpy as np
import pytest

from test_frontend_clips import paste_people, rendered_walker, textured_background, write_clip
from wham_blender.people.detection import DetectionSettings
from wham_blender.errors import CancelledError, InputError, MissingAssetError
from wham_blender.people.keypoints import track_boxes
from wham_blender.progress import Progress
from wham_blender.people.tracking import Tracks, TrackingSettings, track_people


pytest.importorskip("mediapipe")


class Recorder(Progress):
    """Progress sink that remembers every update and can cancel after N frames."""

    def __init__(self, cancel_after=None):
        super().__init__()
        self.events, self.cancel_after = [], cancel_after

    def emit(self):
        self.events.append((self.stage, self.done, self.total, self.message))
        if self.cancel_after is not None and self.done >= self.cancel_after:
            self.cancel()


WALK_FRAMES = 36
WALK_STEP = 3  # px per frame


def _pose_index(t):
    """Walker frame shown at clip frame t: 0…29, then back (ping-pong), so 36 frames fit."""
    return t if t < 30 else 58 - t


def _walk_positions():
    return [(60 + WALK_STEP * t, 130) for t in range(WALK_FRAMES)]


@pytest.fixture(scope="module")
def walker():
    return rendered_walker(30)


@pytest.fixture(scope="module")
def walk_frames(walker):
    patches, _ = walker
    background = textured_background()
    return [paste_people(background, [patches[_pose_index(t)]], [p])
            for t, p in enumerate(_walk_positions())]


@pytest.fixture(scope="module")
def walk_clip(tmp_path_factory, walk_frames):
    return write_clip(tmp_path_factory.mktemp("walk") / "walk.mp4", walk_frames)


@pytest.fixture(scope="module")
def walk_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def walk_tracks(walk_clip, walk_cache):
    return track_people(walk_clip, cache_dir=walk_cache)


def test_one_person_gives_one_full_track(walk_tracks):
    assert list(walk_tracks.tracks) == [0]
    track = walk_tracks.tracks[0]
    assert track.frame_ids[0] == 0 and len(track) >= WALK_FRAMES - 2
    assert np.all(np.diff(track.frame_ids) > 0)
    n = len(track)
    assert track.keypoints.shape == (n, 17, 3) and track.keypoints.dtype == np.float32
    assert track.bbox.shape == (n, 3) and track.bbox.dtype == np.float32
    assert track.landmarks_world.shape == (n, 33, 4)
    assert track.landmarks_2d.shape == (n, 33, 3)
    np.testing.assert_allclose(track.bbox, track_boxes(track.keypoints, 30.0), atol=1e-4)
    assert walk_tracks.subject_id() == 0
    assert (walk_tracks.video.width, walk_tracks.video.height) == (640, 360)


def test_keypoints_match_the_pasted_walkers_truth(walk_tracks, walker):
    _, truth = walker
    track = walk_tracks.tracks[0]
    positions = np.array(_walk_positions(), np.float64)[track.frame_ids]
    expected = truth[[_pose_index(int(t)) for t in track.frame_ids]].copy()
    expected[..., :2] += positions[:, None, :]
    seen = (expected[..., 2] == 2) & (track.keypoints[..., 2] > 0.5)
    error = np.linalg.norm(track.keypoints[..., :2] - expected[..., :2], axis=-1)[seen]
    assert seen.sum() > 300 and np.median(error) < 8.0


def test_keypoints_are_plausibly_placed(walk_tracks):
    kp = walk_tracks.tracks[0].keypoints
    y = kp[..., 1]
    seen = (kp[..., 2] > 0.5)
    for upper, lower in ((0, 5), (5, 11), (11, 13), (13, 15), (6, 12), (12, 14), (14, 16)):
        both = seen[:, upper] & seen[:, lower]
        assert both.sum() > 10 and (y[both, upper] < y[both, lower]).mean() > 0.95
    # the body moves right with the pasted patch
    centre = kp[:, [5, 6, 11, 12], 0].mean(axis=1)
    slope = np.polyfit(walk_tracks.tracks[0].frame_ids, centre, 1)[0]
    assert slope == pytest.approx(WALK_STEP, abs=1.5)


def test_rotation_tagged_clip_gives_upright_keypoints(tmp_path, walk_frames, walk_tracks):
    clip = write_clip(tmp_path / "phone.mp4", walk_frames[:12], rotation=90)
    tagged = track_people(clip, TrackingSettings(min_track_frames=8))
    assert tagged.video.rotation == 90 and (tagged.video.width, tagged.video.height) == (640, 360)
    a = tagged.tracks[0]
    b = walk_tracks.tracks[0].keypoints[np.isin(walk_tracks.tracks[0].frame_ids, a.frame_ids)]
    confident = (a.keypoints[..., 2] > 0.5) & (b[..., 2] > 0.5)
    assert confident.sum() > 50
    assert np.median(np.abs(a.keypoints[..., :2] - b[..., :2])[confident]) < 3.0


def test_exit_and_reentry_keep_the_id(tmp_path):
    """A rendered walker crosses the frame, leaves on the right, is gone for 18 frames (longer
    than the lost-track buffer) and comes back from the left."""
    patches, _ = rendered_walker(30)
    background = textured_background(seed=1)
    out_walk = [(500 + 8 * t, 120) for t in range(16)]
    back_walk = [(-50 + 8 * t, 120) for t in range(16)]
    positions = out_walk + [(None, None)] * 18 + back_walk
    frames = [paste_people(background, [patches[i % 30]], [p]) for i, p in enumerate(positions)]
    clip = write_clip(tmp_path / "exit.mp4", frames)
    # each visit alone is shorter than min_track_frames: only the relinked track survives
    settings = TrackingSettings(lost_seconds=0.4, min_track_frames=14,
                                detection=DetectionSettings(search_interval=4))
    relinked = track_people(clip, settings)
    assert list(relinked.tracks) == [0]
    frame_ids = relinked.tracks[0].frame_ids
    assert frame_ids.min() < 5 and frame_ids.max() > 40  # both visits
    assert not np.isin(np.arange(18, 34), frame_ids).any()  # nobody while the frame is empty


def test_frame_range_and_stride(walk_clip):
    tracks = track_people(walk_clip, TrackingSettings(start=3, stop=22, stride=2,
                                                      min_track_frames=6))
    frame_ids = tracks.tracks[0].frame_ids
    assert set(frame_ids) <= set(range(3, 22, 2)) and len(frame_ids) >= 8
    assert tracks.fps == pytest.approx(15.0)
    assert tracks.settings["stride"] == 2


def test_short_tracks_are_dropped(walk_clip):
    assert track_people(walk_clip, TrackingSettings(stop=9)).tracks == {}


def test_second_run_comes_from_the_cache(walk_clip, walk_cache, walk_tracks):
    assert len(list(walk_cache.glob("tracks-*.npz"))) == 1
    recorder = Recorder()
    second = track_people(walk_clip, progress=recorder, cache_dir=walk_cache)
    assert recorder.events == [("track people", 1.0, 1.0, "loaded from cache")]
    np.testing.assert_array_equal(second.tracks[0].keypoints, walk_tracks.tracks[0].keypoints)
    np.testing.assert_array_equal(second.tracks[0].landmarks_world,
                                  walk_tracks.tracks[0].landmarks_world)
    assert second.video.path == walk_tracks.video.path


def test_other_settings_or_content_miss_the_cache(tmp_path, walk_clip, walk_cache):
    copy = tmp_path / "renamed.mp4"
    copy.write_bytes(walk_clip.read_bytes())
    recorder = Recorder()
    track_people(copy, progress=recorder, cache_dir=walk_cache)  # same content, other name
    assert recorder.events[-1][3] == "loaded from cache"
    changed = TrackingSettings(stop=9)
    recorder = Recorder()
    track_people(walk_clip, changed, progress=recorder, cache_dir=walk_cache)
    assert all(message != "loaded from cache" for *_, message in recorder.events)
    assert len(list(walk_cache.glob("tracks-*.npz"))) == 2


def test_saved_tracks_reload(tmp_path, walk_tracks):
    walk_tracks.save(tmp_path / "tracks.npz")
    back = Tracks.load(tmp_path / "tracks.npz")
    np.testing.assert_array_equal(back.tracks[0].bbox, walk_tracks.tracks[0].bbox)
    assert back.video.path == walk_tracks.video.path


def test_cancel_stops_and_caches_nothing(tmp_path, walk_clip):
    cache = tmp_path / "cache"
    recorder = Recorder(cancel_after=5)
    with pytest.raises(CancelledError):
        track_people(walk_clip, progress=recorder, cache_dir=cache)
    assert max(done for _, done, _, _ in recorder.events) == 5
    assert not cache.exists() or not any(cache.iterdir())


def test_missing_clip_is_a_clear_error_and_writes_nothing(tmp_path):
    cache = tmp_path / "cache"
    with pytest.raises(MissingAssetError, match="not found"):
        track_people(tmp_path / "missing.mp4", cache_dir=cache)
    assert not cache.exists()


def test_variable_frame_rate_is_reported(tmp_path, walk_frames):
    times = np.cumsum([0] + [1 / 30, 1 / 15] * 5)[:10]
    clip = write_clip(tmp_path / "vfr.mp4", walk_frames[:10], times=times)
    recorder = Recorder()
    tracks = track_people(clip, TrackingSettings(min_track_frames=5), progress=recorder)
    assert tracks.video.variable_frame_rate
    assert "variable frame rate" in recorder.events[0][3]


def test_a_range_past_the_end_is_a_clear_error(walk_clip):
    with pytest.raises(InputError, match="frame range"):
        track_people(walk_clip, TrackingSettings(start=1000))
