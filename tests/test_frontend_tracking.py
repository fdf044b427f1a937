"""ByteTrack association on synthetic box streams, and the Tracks container (save/load, choose,
merge, split)."""
from __future__ import annotations

import numpy as np
import pytest

from wham_blender.errors import CaptureError, InputError
from wham_blender.people.keypoints import track_boxes
from wham_blender.people.tracking import ByteTracker, Track, Tracks, TrackingSettings, merge_tracks, split_track
from wham_blender.io.video import VideoInfo


def _box(cx, cy, w=60, h=160):
    return np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], np.float32)


def _run(tracker, frames):
    """frames: list of (boxes (N, 4), scores (N,)); returns per-frame id arrays."""
    out = []
    for boxes, scores in frames:
        tracker.predict()
        out.append(tracker.update(np.asarray(boxes).reshape(-1, 4), np.asarray(scores)))
    return out


def test_two_people_crossing_keep_their_ids():
    # A walks right, B walks left; their boxes overlap for several frames in the middle.
    frames = [([_box(100 + 8 * t, 200), _box(500 - 8 * t, 210)], [0.9, 0.9]) for t in range(50)]
    ids = _run(ByteTracker(TrackingSettings(), fps=30), frames)
    first_a, first_b = ids[0]
    assert first_a != first_b
    for t, frame_ids in enumerate(ids):
        assert list(frame_ids) == [first_a, first_b], f"identity switch at frame {t}"


def test_short_occlusion_keeps_the_id():
    frames = []
    for t in range(60):
        boxes = [] if 20 <= t < 32 else [_box(100 + 5 * t, 200)]  # hidden for 12 frames
        frames.append((boxes, [0.9] * len(boxes)))
    ids = _run(ByteTracker(TrackingSettings(), fps=30), frames)
    seen = {int(i) for frame_ids in ids for i in frame_ids}
    assert len(seen) == 1


def test_absence_longer_than_the_buffer_starts_a_new_track():
    settings = TrackingSettings(lost_seconds=0.5)
    frames = []
    for t in range(70):
        boxes = [] if 20 <= t < 50 else [_box(300, 200)]  # 30 frames away, buffer 15
        frames.append((boxes, [0.9] * len(boxes)))
    ids = _run(ByteTracker(settings, fps=30), frames)
    assert ids[19][0] != ids[50][0]


def test_weak_detections_extend_but_never_start_tracks():
    tracker = ByteTracker(TrackingSettings(), fps=30)
    frames = [([_box(200 + 3 * t, 200)], [0.9]) for t in range(5)]
    frames += [([_box(215 + 3 * t, 200), _box(500, 200)], [0.3, 0.3]) for t in range(5)]
    ids = _run(tracker, frames)
    assert ids[5][0] == ids[0][0]  # the weak detection continued the track
    assert all(frame_ids[1] == -1 for frame_ids in ids[5:])  # the weak stranger got no track


def test_a_one_frame_detection_does_not_become_a_track():
    tracker = ByteTracker(TrackingSettings(), fps=30)
    frames = [([_box(200, 200)], [0.9])] * 3 + [([_box(200, 200), _box(500, 200)], [0.9, 0.9])]
    frames += [([_box(200, 200)], [0.9])] * 3
    _run(tracker, frames)
    assert len(tracker.tracklets) == 1


# --------------------------------------------------------------------------------------------

def _video():
    return VideoInfo(path="/clips/x.mp4", fps=30.0, n_frames=200, width=640, height=360,
                     rotation=90, timestamps=np.arange(200) / 30.0, codec="h264")


def _track(tid, frames, scale=1.0, with_landmarks=True):
    frames = np.asarray(frames, np.int64)
    n = len(frames)
    rng = np.random.default_rng(tid)
    kp = np.zeros((n, 17, 3), np.float32)
    kp[..., 0] = 300 + scale * rng.uniform(-30, 30, (n, 17))
    kp[..., 1] = 180 + scale * rng.uniform(-80, 80, (n, 17))
    kp[..., 2] = 0.9
    world = rng.normal(size=(n, 33, 4)).astype(np.float32) if with_landmarks else None
    image = rng.normal(size=(n, 33, 3)).astype(np.float32) if with_landmarks else None
    return Track(tid, frames, kp, track_boxes(kp, 30.0), world, image)


@pytest.fixture
def tracks():
    return Tracks(_video(), {0: _track(0, range(0, 60)), 1: _track(1, range(40, 200), 1.5),
                             2: _track(2, range(100, 140), 0.5)}, TrackingSettings().to_dict())


def test_save_and_load_round_trip(tmp_path, tracks):
    path = tmp_path / "deep" / "tracks.npz"
    tracks.save(path)
    back = Tracks.load(path)
    assert back.video == tracks.video
    np.testing.assert_array_equal(back.video.timestamps, tracks.video.timestamps)
    assert back.settings == tracks.settings
    assert TrackingSettings.from_dict(back.settings) == TrackingSettings()
    noted = dict(back.settings, keypoints="vitpose-h")  # later stages may add notes
    assert TrackingSettings.from_dict(noted) == TrackingSettings()
    assert sorted(back.tracks) == [0, 1, 2]
    for tid, track in tracks.tracks.items():
        for name in ("frame_ids", "keypoints", "bbox", "landmarks_world", "landmarks_2d"):
            got, want = getattr(back.tracks[tid], name), getattr(track, name)
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(got, want)
    with np.load(path, allow_pickle=False) as raw:  # readable without pickles, by plain names
        assert raw["track_1/keypoints"].shape == (160, 17, 3)
        assert raw["track_1/bbox"].shape == (160, 3)


def test_tracks_without_landmarks_round_trip(tmp_path):
    tracks = Tracks(_video(), {4: _track(4, range(30), with_landmarks=False)})
    tracks.save(tmp_path / "t.npz")
    back = Tracks.load(tmp_path / "t.npz")
    assert back.tracks[4].landmarks_world is None and len(back.tracks[4]) == 30


def test_loading_something_else_is_a_format_error(tmp_path):
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(InputError, match="not a WHAM Capture tracks file"):
        Tracks.load(other)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(InputError):
        Tracks.load(junk)


def test_subject_is_the_longest_largest_track(tracks):
    assert tracks.subject_id() == 1
    assert tracks.select([0, 2]).subject_id() == 0
    with pytest.raises(CaptureError):
        Tracks(_video(), {}).subject_id()


def test_select_by_id_list_or_all(tracks):
    assert list(tracks.select(2).tracks) == [2]
    assert sorted(tracks.select("all").tracks) == [0, 1, 2]
    with pytest.raises(InputError, match="no track with id"):
        tracks.select([0, 7])
    assert sorted(tracks.tracks) == [0, 1, 2]  # the original is untouched


def test_split_then_merge_restores_the_track(tracks):
    split = split_track(tracks, 1, 120)
    assert sorted(split.tracks) == [0, 1, 2, 3]
    assert split.tracks[1].frame_ids[-1] == 119 and split.tracks[3].frame_ids[0] == 120
    assert len(split.tracks[1]) + len(split.tracks[3]) == 160
    assert split.tracks[3].landmarks_world.shape == (80, 33, 4)
    merged = merge_tracks(split, 1, 3)
    assert sorted(merged.tracks) == [0, 1, 2]
    original = tracks.tracks[1]
    np.testing.assert_array_equal(merged.tracks[1].frame_ids, original.frame_ids)
    np.testing.assert_array_equal(merged.tracks[1].keypoints, original.keypoints)
    np.testing.assert_allclose(merged.tracks[1].bbox, original.bbox)
    np.testing.assert_array_equal(merged.tracks[1].landmarks_2d, original.landmarks_2d)


def test_merge_orders_frames_and_recomputes_the_bbox(tracks):
    gap = Tracks(tracks.video, {5: _track(5, range(150, 190)), 6: _track(6, range(0, 40))})
    merged = merge_tracks(gap, 5, 6)
    track = merged.tracks[5]
    assert list(merged.tracks) == [5]
    assert np.all(np.diff(track.frame_ids) > 0)
    np.testing.assert_allclose(track.bbox, track_boxes(track.keypoints, 30.0))


def test_bad_merges_and_splits_are_refused(tracks):
    with pytest.raises(InputError, match="share"):
        merge_tracks(tracks, 0, 1)
    with pytest.raises(InputError, match="itself"):
        merge_tracks(tracks, 2, 2)
    with pytest.raises(InputError, match="no track"):
        merge_tracks(tracks, 0, 9)
    with pytest.raises(InputError, match="not inside"):
        split_track(tracks, 2, 100)
    with pytest.raises(InputError, match="not inside"):
        split_track(tracks, 2, 500)
    assert sorted(tracks.tracks) == [0, 1, 2] and len(tracks.tracks[2]) == 40


# --------------------------------------------------------------------------------------------
# Relinking of tracklets (exits and re-entries)

def _tracklet(frames, colour, size=100.0):
    from wham_blender.people.tracking import _Collected

    kp = np.zeros((17, 3), np.float32)
    kp[:, 2] = 0.9
    kp[:, 1] = np.linspace(0, size, 17)
    part = _Collected(frames=list(frames), keypoints=[kp] * len(frames),
                      world=[np.zeros((33, 4), np.float32)] * len(frames),
                      image=[np.zeros((33, 3), np.float32)] * len(frames))
    part.colour, part.colour_count = np.asarray(colour, np.float32), 1
    return part


def _hist(peak):
    hist = np.full((16, 8), 0.1, np.float32)
    hist[peak] = 10.0
    return hist / hist.sum()


def _relinked(parts, **overrides):
    from wham_blender.people.tracking import _relink

    settings = TrackingSettings(**overrides)
    return sorted(tuple(c.frames) for c in _relink(dict(enumerate(parts)), settings, 30.0))


def test_relink_joins_a_re_entry_with_the_same_look():
    a, b = _tracklet(range(0, 40), _hist((3, 4))), _tracklet(range(70, 120), _hist((3, 4)))
    assert _relinked([a, b]) == [tuple(range(0, 40)) + tuple(range(70, 120))]


def test_relink_keeps_apart_other_looks_sizes_overlaps_long_gaps_or_when_off():
    same = _hist((3, 4))
    first = _tracklet(range(0, 40), same)
    assert len(_relinked([first, _tracklet(range(70, 120), _hist((12, 1)))])) == 2  # colours
    assert len(_relinked([first, _tracklet(range(70, 120), same, size=300)])) == 2  # size
    assert len(_relinked([first, _tracklet(range(30, 90), same)])) == 2  # overlap in time
    assert len(_relinked([first, _tracklet(range(400, 450), same)])) == 2  # > 10 s apart
    assert len(_relinked([first, _tracklet(range(70, 120), same)], relink_distance=-1)) == 2


def test_relink_joins_each_end_once_in_order_of_similarity():
    a = _tracklet(range(0, 30), _hist((3, 4)))
    b = _tracklet(range(50, 80), _hist((3, 4)))       # the same person as a
    c = _tracklet(range(50, 80), _hist((3, 5)))       # similar, but less so
    joined = _relinked([a, b, c], relink_distance=0.9)
    assert tuple(range(0, 30)) + tuple(range(50, 80)) in joined and len(joined) == 2


def test_a_tracks_file_with_a_missing_array_is_a_format_error(tmp_path, tracks):
    path = tmp_path / "t.npz"
    tracks.save(path)
    with np.load(path, allow_pickle=False) as raw:
        arrays = {k: raw[k] for k in raw.files if k != "track_2/bbox"}
    np.savez(tmp_path / "broken.npz", **arrays)
    with pytest.raises(InputError, match="track 2 lacks bbox"):
        Tracks.load(tmp_path / "broken.npz")


@pytest.mark.parametrize("bad", [dict(stride=0), dict(start=-1), dict(start=10, stop=5),
                                 dict(min_track_frames=0), dict(lost_seconds=0)])
def test_bad_settings_are_refused(bad):
    with pytest.raises(InputError):
        TrackingSettings(**bad)


def _torso_keypoints(centres, torso=100.0, conf=0.9):
    """(F, 17, 3) COCO keypoints with only the shoulders and hips placed: a torso ``torso`` px long
    around each centre (F, 2)."""
    kp = np.zeros((len(centres), 17, 3), np.float32)
    for k, (dx, dy) in zip((5, 6, 11, 12), ((-20, -torso / 2), (20, -torso / 2), (-15, torso / 2), (15, torso / 2))):
        kp[:, k, 0] = centres[:, 0] + dx
        kp[:, k, 1] = centres[:, 1] + dy
        kp[:, k, 2] = conf
    return kp


def test_a_pose_that_visits_a_neighbour_and_comes_back_is_an_excursion():
    """What the street clip's subject did for 4 frames (its pose slid onto the woman beside her): the
    torso 40 px (0.4 torso lengths) aside and back, on a walker crossing at 10 px a frame."""
    from wham_blender.people.tracking import pose_excursions

    t = np.arange(60, dtype=np.float64)
    centres = np.stack([100 + 10 * t, 300 + 0 * t], 1)
    centres[30:34, 0] += 40
    frames = np.arange(60) + 7
    away = pose_excursions(frames, _torso_keypoints(centres), fps=30.0)
    assert np.flatnonzero(away).tolist() == [30, 31, 32, 33]
    # one frame of the excursion nearer its person still belongs to it
    centres[31, 0] -= 25
    assert np.flatnonzero(pose_excursions(frames, _torso_keypoints(centres), fps=30.0)).tolist() == [30, 31, 32, 33]
    # off, and frames whose torso is not confidently seen, are never flagged
    assert not pose_excursions(frames, _torso_keypoints(centres), fps=30.0, seconds=0).any()
    unsure = _torso_keypoints(centres)
    unsure[30:34, :, 2] = 0.1
    assert not pose_excursions(frames, unsure, fps=30.0).any()


def test_fast_motion_and_a_move_that_stays_are_not_excursions():
    from wham_blender.people.tracking import pose_excursions

    t = np.arange(90, dtype=np.float64)
    running = np.stack([50 + 25 * t, 300 + 40 * np.sin(t / 3)], 1)    # a quarter torso a frame, bobbing
    assert not pose_excursions(np.arange(90), _torso_keypoints(running), fps=30.0).any()
    stays = np.stack([100 + 0 * t, 300 + 0 * t], 1)
    stays[45:, 0] += 80                                                # a jump that stays (a new person)
    assert not pose_excursions(np.arange(90), _torso_keypoints(stays), fps=30.0).any()
    gaps = np.flatnonzero(t % 3 != 1)                                   # every third frame missing
    centres = stays.copy()
    centres[20:23, 1] -= 50
    kept = np.isin(np.arange(90), gaps)
    away = pose_excursions(np.arange(90)[kept], _torso_keypoints(centres[kept]), fps=30.0)
    assert set(np.arange(90)[kept][away]) == {20, 21, 22} & set(np.arange(90)[kept])
