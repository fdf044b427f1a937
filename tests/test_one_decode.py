"""The one-decode capture pass (pipeline._track_and_camera, issue 18): the hands found while the
clip is tracked, the adaptive people search, the threads' timings — on the bundled sample."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wham_blender import pipeline
from wham_blender.people.detection import DetectionSettings, FrameDetector
from wham_blender.people.hands import detect_hands
from wham_blender.settings import CaptureSettings
from wham_blender.solvers.hands import hand_settings

SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "sample.mp4"


@pytest.fixture(scope="module")
def one_pass():
    if not SAMPLE.is_file():
        pytest.skip("samples/sample.mp4 is not in this checkout")
    settings = CaptureSettings()
    video = pipeline.probe_clip(SAMPLE)
    tracks, camera = pipeline._track_and_camera(SAMPLE, settings, None, video, solve=True)
    return settings, tracks, camera


def test_hands_found_while_tracking_equal_a_second_pass_and_need_no_second_decode(one_pass):
    settings, tracks, _ = one_pass
    live = tracks.live["hands"]
    hs = hand_settings(settings)
    during = detect_hands(str(SAMPLE), tracks, hs, live=live)
    after = detect_hands(str(SAMPLE), tracks, hs)
    assert during.person_frames == live.person_frames > 150  # nothing was left for a second pass
    for tid, hand in after.hands.items():
        assert (hand.confidence > 0.5).any()
        assert np.array_equal(during.hands[tid].confidence, hand.confidence)
        assert np.allclose(during.hands[tid].image, hand.image, equal_nan=True)
        assert np.allclose(during.hands[tid].world, hand.world, equal_nan=True)


def test_rows_the_live_pass_skipped_are_found_afterwards(one_pass):
    settings, tracks, _ = one_pass
    live = tracks.live["hands"]
    hs = hand_settings(settings)
    after = detect_hands(str(SAMPLE), tracks, hs)
    kept = {key: value for key, value in live.found.items() if key[1] < 90}
    partial = type(live)(hs)
    partial.found, partial.person_frames = kept, len(kept)
    mixed = detect_hands(str(SAMPLE), tracks, hs, live=partial)
    late_rows = sum(int((h.frame_ids >= 90).sum()) for h in after.hands.values())
    assert mixed.person_frames == len(kept) + late_rows  # exactly the missing rows were processed again
    for tid, hand in after.hands.items():
        early = hand.frame_ids < 90
        assert np.array_equal(mixed.hands[tid].confidence[early], hand.confidence[early])
        # the late rows start from fresh hand trackers, so they need not equal the continuous pass;
        # a hand that pass found there is found again
        late_found = (mixed.hands[tid].confidence[~early] > 0.5).mean(0)
        found_before = (hand.confidence[~early] > 0.5).mean(0) > 0.2
        assert np.all(late_found[found_before] > 0.2)


def test_a_crowd_is_left_to_the_later_pass_and_idle_trackers_are_freed():
    from wham_blender.people.hands import LiveHands

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (360, 640, 3), np.uint8)
    marks = np.zeros((33, 3), np.float32)  # no visible hand: the pose gives no crop, nothing is searched
    people = [(tid, marks, np.array([10 * tid, 0, 10 * tid + 20, 40 + tid], np.float32)) for tid in range(5)]
    live = LiveHands(max_people=2, idle_frames=3)
    live.feed(0, rgb, people)            # five people: a crowd, nothing done here
    assert not live.found and live.person_frames == 0
    live.feed(1, rgb, people[:2])        # two: both
    assert sorted(live.found) == [(0, 1), (1, 1)] and sorted(live.people) == [0, 1]
    for index in range(2, 6):            # only tracklet 0 stays: 1's trackers are closed after 3 idle frames
        live.feed(index, rgb, people[:1])
    assert sorted(live.people) == [0] and live.person_frames == 6
    live.close()


def test_the_search_waits_longer_while_the_tracks_are_healthy():
    """The sample (one walker, always in view): searches every 10 frames at first, then up to every 30
    while the walker stays followed; the tracks come out the same as with the fixed interval."""
    from wham_blender.people import tracking

    if not SAMPLE.is_file():
        pytest.skip("samples/sample.mp4 is not in this checkout")
    counts, results = {}, {}
    original = FrameDetector._search
    for label, most in (("fixed", 10), ("adaptive", 30)):
        calls = []

        def counting(self, rgb, people, _calls=calls):
            _calls.append(self._count)
            return original(self, rgb, people)

        FrameDetector._search = counting
        try:
            results[label] = tracking.track_people(str(SAMPLE), tracking.TrackingSettings(
                detection=DetectionSettings(search_interval=10, search_interval_max=most)))
        finally:
            FrameDetector._search = original
        counts[label] = calls
    assert counts["fixed"] == list(range(0, 180, 10))
    assert len(counts["adaptive"]) <= 10 and max(np.diff(counts["adaptive"])) == 30
    a, b = results["fixed"], results["adaptive"]
    assert sorted(a.tracks) == sorted(b.tracks) == [0]
    assert np.array_equal(a.tracks[0].frame_ids, b.tracks[0].frame_ids)
    assert np.abs(a.tracks[0].keypoints[..., :2] - b.tracks[0].keypoints[..., :2]).max() < 1.0


def test_the_pass_reports_each_threads_working_time(one_pass):
    _, tracks, camera = one_pass
    busy = tracks.live["busy_seconds"]
    assert set(busy) == {"track", "camera", "hands"} and all(v > 0 for v in busy.values())
    assert len(camera.cam_R) == tracks.video.n_frames
