"""Hands on a rendered clip with exact finger truth (bench.render_hands): real bpy render, real
BlazePose tracking, real MediaPipe Hands, the finger solve, and the capture pipeline's hook.

One clip per session: the CC0 body, front view, 854×480, 32 frames of the finger program (curl
cycle, spread cycle, fist, wave). Thresholds are the measured values plus a margin (see
docs/hands.md, "Tests")."""
from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from wham_blender.body import fingers as fg
from wham_blender.errors import MissingAssetError

pytest.importorskip("bpy")
pytestmark = pytest.mark.slow

FRAMES = 32


@pytest.fixture(scope="session")
def clip(tmp_path_factory):
    from bench.render_body import mpfb2_dir
    try:
        mpfb2_dir()
    except MissingAssetError as exc:
        pytest.skip(str(exc))
    out = tmp_path_factory.mktemp("hands") / "front.mp4"
    subprocess.run([sys.executable, "-m", "bench.render_hands", "--view", "front", "--width", "854", "--height", "480",
                    "--frames", str(FRAMES), "--out", str(out)], check=True, capture_output=True,
                   cwd=str(__import__("pathlib").Path(__file__).resolve().parents[1]))
    return out


@pytest.fixture(scope="session")
def tracked(clip):
    from wham_blender.people import tracking
    return tracking.track_people(str(clip), settings=tracking.TrackingSettings(min_track_frames=8))


@pytest.fixture(scope="session")
def measured(clip, tracked, tmp_path_factory):
    from wham_blender.people.hands import detect_hands
    cache = tmp_path_factory.mktemp("hand_cache")
    found = detect_hands(str(clip), tracked, cache_dir=str(cache))
    return found, cache


def _metrics(clip, tracked, found):
    truth = np.load(clip.with_name(clip.stem + "_hands.npz"))
    tid = max(tracked.tracks, key=lambda i: len(tracked.tracks[i]))
    h = found.hands[tid]
    pose_hands, _, _ = fg.solve_hands(h.world, h.confidence, float(truth["fps"]))
    true = truth["pose_hands"][h.frame_ids]
    pts = truth["points_2d"][h.frame_ids]
    extent = np.max(pts.max(2) - pts.min(2), axis=-1)
    eligible = extent >= 60
    err = fg.angle_errors_deg(pose_hands.reshape(-1, 2, 15, 3, 3), true.reshape(-1, 2, 15, 3, 3))
    return h, eligible, err, len(truth["visible"])


def test_the_person_is_tracked_through_the_clip(tracked):
    lengths = sorted(len(t) for t in tracked.tracks.values())
    assert lengths[-1] >= FRAMES - 2  # short extra tracks (min_track_frames=8 here) may appear


def test_hands_are_found_in_the_frames_where_they_are_big_enough(clip, tracked, measured):
    h, eligible, err, n = _metrics(clip, tracked, measured[0])
    assert eligible.sum(0).min() >= 0.7 * n  # both hands ≥ 60 px tall in most frames (measured: ~90 px)
    found = h.confidence >= 0.5
    rate = (found & eligible).sum(0) / eligible.sum(0)
    print("detection rate per hand", rate)
    # measured on this clip: 1.00 left, 0.96 right (BlazePose loses the raised left arm: the
    # shoulder-reach search finds the hand, then it is tracked from its own landmarks)
    assert rate.min() >= 0.85, rate


def test_finger_joint_angle_error_against_the_render_truth(clip, tracked, measured):
    h, eligible, err, _ = _metrics(clip, tracked, measured[0])
    per_hand = [err[eligible[:, s], s].mean() for s in range(2)]
    print("finger angle error per hand", per_hand)
    # measured on this clip: 14.3° left, 14.8° right (lite model)
    assert max(per_hand) <= 17.5, per_hand
    assert np.mean(per_hand) <= 16.5, per_hand


def test_cost_is_bounded_per_person_frame(measured):
    found, _ = measured
    assert found.person_frames >= FRAMES - 2
    print("hands cost per person-frame: wall", found.seconds / found.person_frames, "cpu",
          found.cpu_seconds / found.person_frames)
    # measured (lite model, 2 cores, load average ~9): 44 ms wall, 22 ms CPU per person-frame;
    # a palm search on every frame costs several times more
    assert found.cpu_seconds / found.person_frames < 0.045
    assert found.seconds / found.person_frames < 0.12


def test_second_run_comes_from_the_cache(clip, tracked, measured):
    from wham_blender.people.hands import detect_hands
    found, cache = measured
    assert len(list(cache.glob("hands-*.npz"))) == 1
    t0 = time.perf_counter()
    again = detect_hands(str(clip), tracked, cache_dir=str(cache))
    assert time.perf_counter() - t0 < 1.0
    for tid, h in found.hands.items():
        np.testing.assert_array_equal(np.nan_to_num(again.hands[tid].world), np.nan_to_num(h.world))
        np.testing.assert_array_equal(again.hands[tid].confidence, h.confidence)


def test_the_solve_stage_fills_the_contract_and_no_hands_leaves_it_out(clip, tracked, measured, tmp_path):
    from wham_blender import pipeline
    from wham_blender.io import results
    from wham_blender.settings import CaptureSettings
    settings = CaptureSettings(camera="static", cache_dir=str(measured[1]), min_track_frames=8)
    camera = pipeline.run_camera(str(clip), tracked, settings)
    res = pipeline.run_solve(str(clip), tracked, camera, settings)
    person = next(iter(res.persons.values()))
    assert person.pose_hands.shape == (person.n_frames, 30, 3, 3)
    assert person.hand_confidence.shape == (person.n_frames, 2)
    assert (person.hand_confidence >= 0.5).mean() > 0.8
    res.save(tmp_path / "r.npz")
    back = results.load(tmp_path / "r.npz").persons[person.track_id]
    np.testing.assert_allclose(back.pose_hands, person.pose_hands, atol=1e-6)
    off = pipeline.run_solve(str(clip), tracked, camera, CaptureSettings(camera="static", hands=False))
    assert next(iter(off.persons.values())).pose_hands is None


def test_bad_render_arguments_give_one_error_line(tmp_path):
    for args in (["--view", "top"], ["--frames", "2"]):
        run = subprocess.run([sys.executable, "-m", "bench.render_hands", *args, "--out", str(tmp_path / "x.mp4")],
                             capture_output=True, text=True, cwd=str(__import__("pathlib").Path(__file__).resolve().parents[1]))
        assert run.returncode != 0
        assert not (tmp_path / "x.mp4").exists()
    run = subprocess.run([sys.executable, "-m", "bench.render_hands", "--frames", "2", "--out", str(tmp_path / "x.mp4")],
                         capture_output=True, text=True, cwd=str(__import__("pathlib").Path(__file__).resolve().parents[1]))
    lines = [ln for ln in run.stderr.splitlines() if ln.startswith("error:")]
    assert run.returncode == 1 and len(lines) == 1 and "frames" in lines[0]


def test_missing_clip_is_a_missing_asset(tracked, tmp_path):
    from wham_blender.people.hands import detect_hands
    with pytest.raises(MissingAssetError):
        detect_hands(str(tmp_path / "nope.mp4"), tracked)


def test_unknown_track_ids_name_the_ids(clip, tracked):
    from wham_blender.errors import InputError
    from wham_blender.people.hands import detect_hands
    with pytest.raises(InputError, match="track id"):
        detect_hands(str(clip), tracked, track_ids=[99])
