"""Clip reading: metadata, upright frames of rotation-tagged clips, ranges, VFR and bad files."""
from __future__ import annotations

import os
import tracemalloc

import numpy as np
import pytest

from test_frontend_clips import (pattern_frames, write_audio_only, write_clip,
                                 write_zero_frame_clip)
from wham_blender.errors import InputError, MissingAssetError
from wham_blender.io.video import file_sha256, iter_frames, probe_video


@pytest.fixture(scope="module")
def upright():
    return pattern_frames(12)


@pytest.fixture(scope="module")
def plain_clip(tmp_path_factory, upright):
    return write_clip(tmp_path_factory.mktemp("video") / "plain.mp4", upright, fps=30)


def _mean_abs(a, b):
    return float(np.abs(a.astype(np.int16) - b.astype(np.int16)).mean())


def test_probe_reports_size_fps_frames_and_constant_rate(plain_clip):
    info = probe_video(plain_clip)
    assert (info.width, info.height, info.n_frames) == (96, 64, 12)
    assert info.fps == pytest.approx(30.0)
    assert info.rotation == 0 and not info.variable_frame_rate
    assert info.codec == "mpeg4"
    np.testing.assert_allclose(info.timestamps, np.arange(12) / 30.0, atol=1e-6)


def test_frames_are_rgb_and_match_what_was_written(plain_clip, upright):
    frames = list(iter_frames(plain_clip))
    assert [i for i, _ in frames] == list(range(12))
    for (_, got), want in zip(frames, upright):
        assert got.dtype == np.uint8 and got.shape == want.shape
        assert _mean_abs(got, want) < 6.0
    top_left = frames[0][1][5, 5]
    assert top_left[0] > 180 and top_left[2] < 80  # red stays red: RGB, not BGR


@pytest.mark.parametrize("rotation", [90, 180, 270])
def test_rotation_tagged_clip_comes_out_upright(tmp_path, upright, rotation):
    clip = write_clip(tmp_path / f"rot{rotation}.mp4", upright, rotation=rotation)
    info = probe_video(clip)
    assert info.rotation == rotation
    assert (info.width, info.height) == (96, 64)
    frames = list(iter_frames(clip, stop=4))
    for (index, got) in frames:
        assert got.shape == (64, 96, 3)
        assert _mean_abs(got, upright[index]) < 6.0
        # and it is not merely some other orientation that happens to be close
        assert _mean_abs(got, np.ascontiguousarray(np.flipud(upright[index]))) > 20.0


def test_range_and_stride_pick_the_right_frames(plain_clip, upright):
    picked = list(iter_frames(plain_clip, start=2, stop=11, stride=3))
    assert [i for i, _ in picked] == [2, 5, 8]
    for index, got in picked:
        assert _mean_abs(got, upright[index]) < 6.0
    assert [i for i, _ in iter_frames(plain_clip, start=10, stop=100)] == [10, 11]


@pytest.mark.parametrize("kwargs", [dict(start=-1), dict(stride=0), dict(start=5, stop=5),
                                    dict(start="a")])
def test_bad_frame_ranges_are_refused(plain_clip, kwargs):
    with pytest.raises(InputError, match="frame range"):
        iter_frames(plain_clip, **kwargs)


def test_variable_frame_rate_is_detected(tmp_path):
    times = np.cumsum([0] + [1 / 30, 1 / 15] * 10)[:20]
    clip = write_clip(tmp_path / "vfr.mp4", pattern_frames(20), fps=30, times=times)
    info = probe_video(clip)
    assert info.variable_frame_rate
    np.testing.assert_allclose(info.timestamps, times, atol=2e-3)
    assert info.fps == pytest.approx((len(times) - 1) / times[-1], rel=1e-3)


def test_missing_file(tmp_path):
    missing = tmp_path / "nope.mp4"
    with pytest.raises(MissingAssetError, match="not found"):
        probe_video(missing)
    with pytest.raises(MissingAssetError):
        iter_frames(missing)
    with pytest.raises(MissingAssetError):
        file_sha256(missing)


def test_directory_and_empty_file(tmp_path):
    with pytest.raises(InputError, match="not a file"):
        probe_video(tmp_path)
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        probe_video(empty)


def test_corrupt_file(tmp_path):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(np.random.default_rng(0).integers(0, 256, 20000, dtype=np.uint8).tobytes())
    with pytest.raises(InputError, match="cannot open"):
        probe_video(junk)
    with pytest.raises(InputError, match="cannot open"):
        iter_frames(junk)


def test_truncated_file(tmp_path, plain_clip):
    data = plain_clip.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) // 2])  # PyAV writes the index (moov) last: it is gone
    with pytest.raises(InputError):
        probe_video(cut)


def test_audio_only_file(tmp_path):
    audio = write_audio_only(tmp_path / "voice.m4a")
    with pytest.raises(InputError, match="no video stream"):
        probe_video(audio)


def test_zero_frame_file(tmp_path):
    clip = write_zero_frame_clip(tmp_path / "none.mp4")
    with pytest.raises(InputError):
        probe_video(clip)


def test_sha256_depends_on_content_only(tmp_path, plain_clip):
    copy = tmp_path / "copy.mp4"
    copy.write_bytes(plain_clip.read_bytes())
    assert file_sha256(copy) == file_sha256(plain_clip)
    copy.write_bytes(plain_clip.read_bytes() + b"\0")
    assert file_sha256(copy) != file_sha256(plain_clip)


def test_streaming_memory_does_not_grow_with_length(tmp_path):
    frames = pattern_frames(150, width=320, height=240)
    clip = write_clip(tmp_path / "long.mp4", frames)
    tracemalloc.start()
    count = 0
    for _, frame in iter_frames(clip):
        count += 1
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert count == 150
    # one 320x240 RGB frame is 230 kB; holding all 150 would be 35 MB
    assert peak < 10 * frames[0].nbytes, f"peak traced memory {peak} bytes"
    assert os.path.getsize(clip) > 0
