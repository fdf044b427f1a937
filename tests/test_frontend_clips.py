"""Footage the front-end tests make themselves (no licensed data), plus checks of the makers.

The clips are written with PyAV (installed with supervision), which, unlike OpenCV's writer, can
tag a stream with a display rotation and give frames arbitrary timestamps. Other front-end test
files and ``bench/frontend.py`` import these builders.
"""
from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np
import pytest

av = pytest.importorskip("av")

DATA = Path(__file__).resolve().parent / "data"
CROSSING_CLIP = DATA / "two_people_cross.mp4"


def write_clip(path, frames, fps: float = 30.0, rotation: int = 0, times=None,
               codec: str = "mpeg4") -> Path:
    """Encode upright RGB frames (each (H, W, 3) uint8) to ``path``.

    ``rotation`` is the clockwise display tag a phone would write: the stored picture is the
    upright one turned counter-clockwise by that angle, so a correct reader turns it back.
    ``times`` (seconds per frame) makes a variable-frame-rate clip.
    """
    path = Path(path)
    frames = [np.ascontiguousarray(np.rot90(f, k=rotation // 90)) for f in frames]
    height, width = frames[0].shape[:2]
    with av.open(str(path), "w") as out:
        stream = out.add_stream(codec, rate=Fraction(fps).limit_denominator(1001))
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.bit_rate = 4_000_000
        if rotation:
            stream.set_display_rotation(-rotation)  # PyAV/FFmpeg angles are counter-clockwise
        if times is not None:
            stream.codec_context.time_base = Fraction(1, 1000)
        for i, image in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(image, format="rgb24")
            if times is not None:
                frame.pts, frame.time_base = int(round(times[i] * 1000)), Fraction(1, 1000)
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


def write_audio_only(path, seconds: float = 0.5) -> Path:
    """A file with one AAC audio stream and no video."""
    path = Path(path)
    rate = 16000
    with av.open(str(path), "w") as out:
        stream = out.add_stream("aac", rate=rate)
        samples = (0.2 * np.sin(np.linspace(0, 440 * 2 * np.pi * seconds, int(rate * seconds))))
        samples = samples.astype(np.float32)[None]
        for start in range(0, samples.shape[1], 1024):
            frame = av.AudioFrame.from_ndarray(samples[:, start:start + 1024], format="fltp",
                                               layout="mono")
            frame.sample_rate = rate
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


def write_zero_frame_clip(path) -> Path:
    """An MP4 container without a single frame (OpenCV's writer closed before any frame).

    (PyAV writes no file at all when no packet is muxed, so it cannot make this case.)
    """
    path = Path(path)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30, (64, 48))
    writer.release()
    assert path.is_file(), "OpenCV wrote no container"
    return path


def pattern_frames(n: int, width: int = 96, height: int = 64) -> list[np.ndarray]:
    """Frames whose orientation is unmistakable: red top-left block, blue bottom band, and a
    bright column that moves one step right per frame (encodes the frame index)."""
    frames = []
    for i in range(n):
        img = np.full((height, width, 3), 40, np.uint8)
        img[: height // 3, : width // 3] = (230, 30, 30)
        img[-height // 5:, :] = (30, 30, 230)
        col = 4 * (i % (width // 4))
        img[height // 3: -height // 5, col: col + 4] = 255
        frames.append(img)
    return frames


def portrait(height: int = 225) -> np.ndarray:
    """Matplotlib's bundled public-domain portrait of Grace Hopper (RGB), scaled to ``height``."""
    cv2 = pytest.importorskip("cv2")
    matplotlib = pytest.importorskip("matplotlib")
    image = cv2.imread(str(Path(matplotlib.get_data_path()) / "sample_data" / "grace_hopper.jpg"))
    width = int(round(image.shape[1] * height / image.shape[0]))
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)[:, :, ::-1].copy()


def textured_background(width: int = 640, height: int = 360, seed: int = 0) -> np.ndarray:
    """Smooth random texture (so the codec and detectors see a real-looking scene)."""
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(seed)
    noise = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
    return cv2.GaussianBlur(noise, (0, 0), 4)


def rendered_walker(n: int, width: int = 110, height: int = 170):
    """The near walker of the rendered crossing clip, cut out of its first ``n`` (≤ 30) frames
    (before the two people meet) as fixed-size patches centred on the truth box.

    Returns:
        patches: list of (height, width, 3) uint8;
        keypoints: (n, 17, 3) the render's COCO truth in patch pixels (flag 2 = visible).
    """
    import json

    from wham_blender.io.video import iter_frames

    if not CROSSING_CLIP.exists():
        pytest.skip("rendered clip not in the repo")
    person = json.loads(CROSSING_CLIP.with_suffix(".json").read_text())["persons"]["0"]
    patches, keypoints = [], []
    for index, frame in iter_frames(CROSSING_CLIP, stop=min(n, 30)):
        x0, y0, x1, y1 = person["boxes"][index]
        left, top = int((x0 + x1) / 2) - width // 2, int((y0 + y1) / 2) - height // 2
        patches.append(frame[top:top + height, left:left + width].copy())
        kp = np.array(person["keypoints"][index], np.float64)
        kp[:, :2] -= (left, top)
        keypoints.append(kp)
    return patches, np.stack(keypoints)


def paste_people(background: np.ndarray, people, positions) -> np.ndarray:
    """Copy each person image at its (x, y) top-left (clipped at the frame border)."""
    frame = background.copy()
    height, width = frame.shape[:2]
    for person, (x, y) in zip(people, positions):
        if x is None:
            continue
        ph, pw = person.shape[:2]
        x0, y0, x1, y1 = max(0, x), max(0, y), min(width, x + pw), min(height, y + ph)
        if x1 > x0 and y1 > y0:
            frame[y0:y1, x0:x1] = person[y0 - y:y1 - y, x0 - x:x1 - x]
    return frame


def test_rotation_tag_is_written(tmp_path):
    clip = write_clip(tmp_path / "tag.mp4", pattern_frames(3), rotation=90)
    with av.open(str(clip)) as container:
        frame = next(container.decode(video=0))
        assert frame.rotation % 360 == 270  # FFmpeg counts counter-clockwise
        assert (frame.width, frame.height) == (64, 96)  # stored sideways


def test_variable_rate_clip_keeps_its_timestamps(tmp_path):
    times = np.cumsum([0, 0.02, 0.05, 0.02, 0.05, 0.02])
    clip = write_clip(tmp_path / "vfr.mp4", pattern_frames(6), times=times)
    with av.open(str(clip)) as container:
        stream = container.streams.video[0]
        pts = sorted(p.pts * float(stream.time_base) for p in container.demux(stream) if p.size)
    np.testing.assert_allclose(np.asarray(pts) - pts[0], times, atol=1e-3)
