"""The repository's sample clip (samples/sample.mp4: H.264, 640×360, a person walking, a camera
that pans and tilts with hand-held shake, rendered by Blender) against its truth camera."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from test_camera_synthetic import rotation_errors_deg
from wham_blender.io import results

from wham_blender.camera.footage import estimate_camera
from wham_blender.errors import CaptureError

SAMPLES = Path(__file__).resolve().parents[1] / "samples"


@pytest.fixture(scope="module")
def sample():
    clip, truth_file = SAMPLES / "sample.mp4", SAMPLES / "sample_truth.npz"
    if not clip.is_file() or not truth_file.is_file():
        pytest.skip("samples/sample.mp4 and its truth are not in this checkout")
    truth = results.load(truth_file)
    R = truth.cam_R.astype(np.float64)
    person = truth.persons[min(truth.persons)]
    # the contract's bbox is (cx, cy, s) with a box side of 200 s pixels
    boxes = {int(f): [(cx - 100 * s, cy - 100 * s, cx + 100 * s, cy + 100 * s)]
             for f, (cx, cy, s) in zip(person.frame_ids, person.bbox)}
    return str(clip), R @ R[0].T, truth.intrinsics.astype(np.float64), boxes


def test_sample_clip_rotation_accuracy(sample):
    clip, truth, K, boxes = sample
    motion = estimate_camera(clip, intrinsics=K, tracks=boxes)
    assert motion.source == "footage"
    rel, ab = rotation_errors_deg(motion.cam_R, truth)
    assert np.median(rel) <= 0.05
    assert ab.max() <= 0.5
    assert motion.info["lost_share"] == 0


def test_masking_everything_is_an_error_not_a_static_camera(sample):
    clip, _, K, _ = sample
    everything = {f: [(-10.0, -10.0, 700.0, 400.0)] for f in range(40)}
    with pytest.raises(CaptureError, match="could not be tracked"):
        estimate_camera(clip, intrinsics=K, tracks=everything, stop=40)


def test_sample_clip_focal_estimate(sample):
    """Without the focal length, WHAM's default (734 px) is used and the real one (533 px) is found."""
    clip, truth, K, boxes = sample
    from wham_blender.camera.footage import FootageSettings

    motion = estimate_camera(clip, tracks=boxes, settings=FootageSettings(estimate_focal=True))
    assert abs(motion.intrinsics[0, 0] / K[0, 0] - 1) < 0.02
    rel, ab = rotation_errors_deg(motion.cam_R, truth)
    assert np.median(rel) <= 0.05 and ab.max() <= 0.5


def test_one_decode_feeds_tracking_and_the_camera_together(sample, tmp_path):
    """A capture decodes the clip once: the camera runs beside the tracker on the frames it has
    just tracked, masking the boxes it found there. The tracks are the tracker's own, and the
    camera is as accurate as when it runs alone on the finished tracks (same thresholds)."""
    from wham_blender import pipeline
    from wham_blender.people.tracking import track_people
    from wham_blender.settings import CaptureSettings

    clip, truth, K, _ = sample
    settings = CaptureSettings(focal_px=float(K[0, 0]))
    video = pipeline.probe_clip(clip)
    assert pipeline._shares_decode(pipeline.STAGES, settings, {}, video)
    decoded = []
    alone = track_people(clip, video_info=video, on_frame=lambda i, *_: decoded.append(i))
    out = pipeline.run_stages(clip, settings, stages=pipeline.STAGES[:2])
    assert decoded == list(range(video.n_frames))
    assert sorted(out["tracks"].tracks) == sorted(alone.tracks)
    for tid, track in alone.tracks.items():
        assert np.array_equal(out["tracks"].tracks[tid].keypoints, track.keypoints)
    rel, ab = rotation_errors_deg(out["camera"].cam_R, truth)
    assert np.median(rel) <= 0.05 and ab.max() <= 0.5
    # a cached tracking result decodes nothing: the camera then runs alone, masking the cached tracks
    cached = CaptureSettings(focal_px=float(K[0, 0]), cache_dir=str(tmp_path))
    first = pipeline.run_stages(clip, cached, stages=pipeline.STAGES[:2])
    again = pipeline.run_stages(clip, cached, stages=pipeline.STAGES[:2])
    assert np.allclose(first["camera"].cam_R, out["camera"].cam_R)
    rel, ab = rotation_errors_deg(again["camera"].cam_R, truth)
    assert np.median(rel) <= 0.05 and ab.max() <= 0.5
