"""Clip reading: metadata, per-frame timestamps and upright frames, streamed in bounded memory.

Decoding is OpenCV's (FFmpeg backend), the way WHAM's demo reads clips. OpenCV is asked to apply
the clip's rotation tag (``CAP_PROP_ORIENTATION_AUTO``), so every frame comes out **upright**:
``VideoInfo.width``/``height`` and all pixel coordinates downstream refer to the upright frame.
Per-frame presentation timestamps come from demuxing the packets with PyAV (no decoding), which
is also how variable frame rate is detected; without PyAV the timestamps are ``i / fps``.

Conventions:
- ``rotation`` is the clockwise angle (0/90/180/270) a player turns the stored picture by to show
  it upright, i.e. the classic ``rotate`` tag of phone clips (OpenCV's ``CAP_PROP_ORIENTATION_META``).
- frames are RGB ``uint8`` arrays of shape (H, W, 3); frame indices count decoded frames from 0.
- timestamps are seconds from the first frame, shape (n_frames,).
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from ..errors import InputError, MissingAssetError

# A clip counts as variable frame rate when frame intervals spread more than this fraction of
# the median interval (robust percentiles, so one dropped frame does not flip the verdict).
VFR_TOLERANCE = 0.10

# Frame sizes the engine accepts (upright or stored, either way round): the detectors, the
# optical flow and OpenCV's HOG assume windows of tens of pixels, and a clip outside these bounds
# used to crash native code (a 200×64 clip segfaulted HOG, 1×1 and 2×2 corrupted the heap).
MIN_FRAME_SIDE = 32
MAX_FRAME_SIDE = 8192
MAX_ASPECT = 8.0


class VideoWarning(UserWarning):
    """The clip is usable, but not all of it (e.g. truncated: fewer frames than its header)."""


@dataclass(frozen=True)
class VideoInfo:
    """What the pipeline needs to know about a clip.

    Attributes:
        path: absolute path of the clip.
        fps: frames per second (OpenCV's nominal rate; the mean rate for variable-rate clips).
        n_frames: number of video frames.
        width, height: size in pixels of the **upright** frame (after the rotation tag).
        rotation: clockwise rotation tag in degrees (0, 90, 180, 270).
        timestamps: (n_frames,) float64 seconds from the first frame.
        variable_frame_rate: True when frame intervals are not constant.
        codec: codec name (e.g. ``h264``, ``mpeg4``).
    """

    path: str
    fps: float
    n_frames: int
    width: int
    height: int
    rotation: int = 0
    timestamps: np.ndarray = field(default_factory=lambda: np.zeros(0), compare=False, repr=False)
    variable_frame_rate: bool = False
    codec: str = ""

    def to_dict(self) -> dict:
        """Plain-value dict (timestamps excluded) for metadata files and cache keys."""
        return {"path": self.path, "fps": self.fps, "n_frames": self.n_frames,
                "width": self.width, "height": self.height, "rotation": self.rotation,
                "variable_frame_rate": self.variable_frame_rate, "codec": self.codec}


def file_sha256(path) -> str:
    """Hex SHA-256 of a file's bytes (the content key of the result caches; see io/cache.py)."""
    from .cache import content_key

    return content_key(path)


def probe_video(path) -> VideoInfo:
    """Read a clip's metadata without decoding its frames.

    Raises:
        MissingAssetError: the file does not exist.
        InputError: the file is not a readable video, has no video stream or has no frames.
    """
    path = _existing_path(path)
    packet_times, codec = _packet_timestamps(path)
    cap = _open_capture(path)
    try:
        fps = float(cap.get(_cv2().CAP_PROP_FPS) or 0.0)
        rotation = int(round(cap.get(_cv2().CAP_PROP_ORIENTATION_META) or 0)) % 360
        ok, first = cap.read()
        if not ok or first is None:
            raise InputError(f"{path}: the clip contains no decodable video frames")
        height, width = first.shape[:2]
        check_frame_size(width, height, path)
        n_frames = int(cap.get(_cv2().CAP_PROP_FRAME_COUNT) or 0)
        if not codec:
            codec = _fourcc_name(cap.get(_cv2().CAP_PROP_FOURCC))
    finally:
        cap.release()
    if packet_times is not None and len(packet_times):
        if n_frames > len(packet_times) + 1:
            warnings.warn(VideoWarning(
                f"{path}: the clip is truncated or damaged: its header says {n_frames} frames, "
                f"only {len(packet_times)} are usable; using those {len(packet_times)}"),
                stacklevel=2)
        n_frames = len(packet_times)
    if n_frames <= 0:
        raise InputError(f"{path}: the clip reports no video frames")
    timestamps, vfr, fps = _timing(packet_times, n_frames, fps, path)
    return VideoInfo(path=path, fps=fps, n_frames=n_frames, width=int(width), height=int(height),
                     rotation=rotation, timestamps=timestamps, variable_frame_rate=vfr, codec=codec)


def check_frame_size(width: int, height: int, path: str = "the clip") -> None:
    """Raise InputError when a frame size is outside the bounds native code can take."""
    width, height = int(width), int(height)
    short, long = sorted((width, height))
    if short < MIN_FRAME_SIDE or long > MAX_FRAME_SIDE or long > MAX_ASPECT * short:
        raise InputError(f"{path}: frame size {width}×{height} is outside the supported bounds "
                         f"(each side {MIN_FRAME_SIDE}–{MAX_FRAME_SIDE} px, aspect ratio at most "
                         f"{MAX_ASPECT:g}:1)")


def iter_frames(path, start: int = 0, stop: int | None = None,
                stride: int = 1) -> Iterator[tuple[int, np.ndarray]]:
    """Yield ``(frame index, upright RGB uint8 (H, W, 3))`` for frames start, start+stride, … < stop.

    Only one decoded frame is held at a time, so memory does not grow with clip length. Frames
    between the wanted ones are only grabbed (never converted to RGB). The arguments are checked
    and the clip is opened when this is called, not at the first ``next()``.

    Raises:
        MissingAssetError: the file does not exist.
        InputError: bad range arguments, or the file is not a readable video.
    """
    start, stop, stride = _check_range(start, stop, stride)
    cap = _open_capture(_existing_path(path))
    return _frames_of(cap, start, stop, stride)


def _frames_of(cap, start: int, stop: int | None, stride: int) -> Iterator[tuple[int, np.ndarray]]:
    """Generator body of :func:`iter_frames`; releases the capture when done or closed."""
    cv2 = _cv2()
    index = 0
    header_frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    expected = header_frames if stop is None else min(stop, header_frames or stop)
    try:
        while stop is None or index < stop:
            if index >= start and (index - start) % stride == 0:
                ok, bgr = cap.read()
                if not ok or bgr is None:
                    _warn_early_end(index, expected)
                    return
                yield index, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            elif not cap.grab():
                _warn_early_end(index, expected)
                return
            index += 1
    finally:
        cap.release()


def _warn_early_end(index: int, stop: int | None) -> None:
    """Warn when decoding ends before the frame count the clip's header promised."""
    if stop and index < stop:
        warnings.warn(VideoWarning(f"decoding stopped at frame {index} of {stop} (the clip is "
                                   f"truncated or damaged); using the {index} usable frames"),
                      stacklevel=3)


def _check_range(start, stop, stride) -> tuple[int, int | None, int]:
    """Validate a frame range; return it as ints."""
    try:
        start, stride = int(start), int(stride)
        stop = None if stop is None else int(stop)
    except (TypeError, ValueError) as exc:
        raise InputError(f"frame range must be integers (start={start!r}, stop={stop!r}, "
                         f"stride={stride!r})") from exc
    if start < 0 or stride < 1 or (stop is not None and stop <= start):
        raise InputError(f"bad frame range start={start}, stop={stop}, stride={stride}: need "
                         "start >= 0, stride >= 1 and stop > start")
    return start, stop, stride


def _existing_path(path) -> str:
    """Absolute path of an existing regular file, else a named error."""
    path = os.path.abspath(os.fspath(path))
    if not os.path.exists(path):
        raise MissingAssetError(f"clip not found: {path}")
    if not os.path.isfile(path):
        raise InputError(f"{path} is not a file")
    return path


def _cv2():
    import cv2  # imported lazily: Blender's side imports this module without needing OpenCV
    return cv2


def _open_capture(path: str):
    """OpenCV capture with the rotation tag applied, or InputError."""
    cv2 = _cv2()
    if os.path.getsize(path) == 0:
        raise InputError(f"{path}: the file is empty")
    cap = cv2.VideoCapture(path, cv2.CAP_FFMPEG)
    if not cap.isOpened():
        cap.release()
        raise InputError(f"{path}: OpenCV/FFmpeg cannot open it as a video "
                         "(corrupt, truncated, audio-only or an unsupported format)")
    cap.set(cv2.CAP_PROP_ORIENTATION_AUTO, 1)
    return cap


def _fourcc_name(code: float) -> str:
    code = int(code or 0)
    return "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4)).strip("\x00 ").lower()


def _packet_timestamps(path: str) -> tuple[np.ndarray | None, str]:
    """Sorted presentation times (s, from the first frame) of the video packets, and the codec.

    Returns ``(None, "")`` when PyAV is not installed. Demuxing reads packets only (no decoding).

    Raises:
        InputError: PyAV opens the file but finds no video stream (e.g. an audio-only file).
    """
    try:
        import av
    except ImportError:
        return None, ""
    try:
        container = av.open(path)
    except (av.error.FFmpegError, OSError, ValueError):
        return None, ""  # OpenCV gets its turn and gives the error message
    with container:
        if not container.streams.video:
            kinds = ", ".join(sorted({s.type for s in container.streams})) or "none"
            raise InputError(f"{path}: no video stream (streams found: {kinds}); "
                             "an audio-only file cannot be tracked")
        stream = container.streams.video[0]
        codec = stream.codec_context.name or ""
        base = float(stream.time_base) if stream.time_base else 0.0
        pts = []
        try:
            for packet in container.demux(stream):
                if packet.size and packet.pts is not None:
                    pts.append(packet.pts)
        except av.error.FFmpegError as exc:
            raise InputError(f"{path}: the video stream is corrupt ({exc})") from exc
    if not pts or base <= 0:
        return np.zeros(0), codec
    times = np.sort(np.asarray(pts, np.float64)) * base
    return times - times[0], codec


def _timing(packet_times, n_frames: int, fps: float, path: str) -> tuple[np.ndarray, bool, float]:
    """Per-frame timestamps (n_frames,), the variable-frame-rate verdict and the frame rate."""
    if packet_times is not None and len(packet_times) >= 3:
        steps = np.diff(packet_times)
        median = float(np.median(steps))
        if median > 0:
            low, high = np.percentile(steps, [1, 99])
            vfr = bool((high - low) / median > VFR_TOLERANCE)
            if fps <= 0 or vfr:
                fps = (len(packet_times) - 1) / float(packet_times[-1])
            return packet_times, vfr, float(fps)
    if fps <= 0:
        raise InputError(f"{path}: the clip has no usable frame rate")
    return np.arange(n_frames, dtype=np.float64) / fps, False, float(fps)
