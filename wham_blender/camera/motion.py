"""The camera-motion type every camera source returns, and WHAM's angular-velocity encoding.

Conventions (shared with gyro.py, footage.py, colmap.py and the results contract):

- ``cam_R[t]`` (T, 3, 3) is the **world-to-camera** rotation of video frame t. The world is the
  camera frame of the first processed frame (OpenCV axes: x right, y down, z forward), so
  ``cam_R[0] = I``. A bearing ``b`` seen in frame 0 is seen as ``cam_R[t] @ b`` in frame t.
  An imported camera (source ``"imported"``, chan.py) keeps its own world instead (its y-up world
  in these y-down axes), with centres in metres.
- ``cam_angvel`` (T, 6) is WHAM's encoding (spec wham-network.md §3.5): the relative rotation
  ``cam_R[t] @ cam_R[t+1]ᵀ`` as its first two rows, minus the identity's [1, 0, 0, 0, 1, 0],
  times fps; the last row repeats row 0 (the official code's quirk).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..body.rotations import rotation_angles_deg
from ..errors import InputError
from ..io.atomic import write_npz
from ..io.npzfile import read_npz
from ..io.results import to_jsonable

METHODS = ("auto", "static", "footage", "colmap")
SOURCES = ("static", "footage", "gyro", "colmap", "imported")  # imported: a solved camera (chan.py)
_IDENTITY_6D = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
_FORMAT = "wham_capture.camera_motion"


# --------------------------------------------------------------------------------------------
# Result type and the WHAM encoding


@dataclass
class CameraMotion:
    """Per-frame camera rotation of a clip (see the module docstring for the frames)."""

    cam_R: np.ndarray                 # (T, 3, 3) world-to-camera, cam_R[0] = I
    cam_angvel: np.ndarray            # (T, 6) WHAM encoding, × fps
    source: str                       # 'static' | 'footage' | 'gyro' | 'colmap'
    intrinsics: np.ndarray            # (3, 3) pixels of the upright frame
    fps: float
    cam_position: np.ndarray | None = None   # (T, 3) camera centre in the world, metres (imported)
    # (T, 3) the camera's path up to one scale (the footage's background, a COLMAP reconstruction):
    # the capture fixes its metres from the people (world/travel.py) and fills cam_position
    path_shape: np.ndarray | None = None
    # (T, 3, 3) the rotations refined with that path and (3, 3) the intrinsics it was found with,
    # used with it; None where they are the turning camera's own (cam_R, intrinsics)
    path_cam_R: np.ndarray | None = None
    path_intrinsics: np.ndarray | None = None
    info: dict = field(default_factory=dict)  # diagnostics (JSON-serialisable)
    timestamps: np.ndarray | None = None      # (T,) seconds of each frame, when known
    # the footage's background tracks (translation.BackgroundTracks), in memory only: another
    # rotation source (a gyro log) can solve the travel along them (footage.with_travel)
    background: object = field(default=None, repr=False, compare=False)
    # (N, 5) float32 line segments of the footage (motion row, x0 y0 x1 y1 in clip pixels) from every
    # few frames: the world stage finds gravity's direction from the vertical ones (camera/vertical.py)
    line_segments: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return int(len(self.cam_R))

    def save(self, path: str | os.PathLike) -> Path:
        """Write an ``.npz`` (no pickles) atomically; an existing file is replaced only on success."""
        path = Path(path)
        arrays = {"meta": np.array(json.dumps({"format": _FORMAT, "version": 1, "source": self.source,
                                               "fps": float(self.fps), "info": to_jsonable(self.info)})),
                  "cam_R": np.asarray(self.cam_R, np.float64),
                  "cam_angvel": np.asarray(self.cam_angvel, np.float64),
                  "intrinsics": np.asarray(self.intrinsics, np.float64)}
        if self.cam_position is not None:
            arrays["cam_position"] = np.asarray(self.cam_position, np.float64)
        if self.path_shape is not None:
            arrays["path_shape"] = np.asarray(self.path_shape, np.float64)
        if self.path_cam_R is not None:
            arrays["path_cam_R"] = np.asarray(self.path_cam_R, np.float64)
        if self.path_intrinsics is not None:
            arrays["path_intrinsics"] = np.asarray(self.path_intrinsics, np.float64)
        if self.timestamps is not None:
            arrays["timestamps"] = np.asarray(self.timestamps, np.float64)
        if self.line_segments is not None:
            arrays["line_segments"] = np.asarray(self.line_segments, np.float32)
        write_npz(path, arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "CameraMotion":
        """Read a file written by :meth:`save`; a wrong file raises InputError."""
        def check(meta):
            if meta.get("format") != _FORMAT:
                raise InputError(f"{path}: 'meta.format' is {meta.get('format')!r}, expected '{_FORMAT}'")

        meta, data = read_npz(path, "camera motion file", check_meta=check)
        for key in ("cam_R", "cam_angvel", "intrinsics"):
            if key not in data:
                raise InputError(f"{path}: key '{key}' is missing")
        motion = cls(cam_R=data["cam_R"], cam_angvel=data["cam_angvel"], source=meta["source"],
                     intrinsics=data["intrinsics"], fps=float(meta["fps"]), info=meta.get("info", {}),
                     cam_position=data.get("cam_position"), timestamps=data.get("timestamps"),
                     path_shape=data.get("path_shape"), path_cam_R=data.get("path_cam_R"),
                     path_intrinsics=data.get("path_intrinsics"), line_segments=data.get("line_segments"))
        _check_motion(motion, path)
        return motion


def angvel_from_rotations(cam_R: np.ndarray, fps: float) -> np.ndarray:
    """WHAM's camera angular velocity (T, 6) from world-to-camera rotations ``cam_R`` (T, 3, 3).

    Row t is the 6D encoding (first two rows) of ``cam_R[t] @ cam_R[t+1]ᵀ`` minus the identity's,
    times ``fps``; the last row copies row 0, as the official demo does. A single frame gives zeros.
    """
    R = np.asarray(cam_R, dtype=np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3) or len(R) == 0:
        raise InputError(f"cam_R must have shape (T, 3, 3) with T ≥ 1, got {R.shape}")
    if len(R) == 1:
        return np.zeros((1, 6))
    rel = R[:-1] @ np.swapaxes(R[1:], 1, 2)
    enc = (rel[:, :2, :].reshape(-1, 6) - _IDENTITY_6D) * float(fps)
    return np.concatenate([enc, enc[:1]], axis=0)


def relative_angles_deg(cam_R: np.ndarray) -> np.ndarray:
    """Per-frame rotation angle in degrees between consecutive frames, (T-1,)."""
    R = np.asarray(cam_R, dtype=np.float64)
    return rotation_angles_deg(R[1:] @ np.swapaxes(R[:-1], 1, 2))


def static_motion(n_frames: int, fps: float, intrinsics: np.ndarray, info: dict | None = None,
                  timestamps=None) -> CameraMotion:
    """A camera that does not turn: identity rotations and zero angular velocity."""
    R = np.repeat(np.eye(3)[None], int(n_frames), axis=0)
    return CameraMotion(cam_R=R, cam_angvel=np.zeros((int(n_frames), 6)), source="static",
                        intrinsics=np.asarray(intrinsics, np.float64), fps=float(fps), info=dict(info or {}),
                        timestamps=None if timestamps is None else np.asarray(timestamps, np.float64))



@dataclass(frozen=True)
class ColmapSettings:
    """Choices of the full pycolmap reconstruction (method 'colmap')."""

    process_width: int = 640
    max_features: int = 2048
    overlap: int = 8                  # sequential matching: each frame against the next `overlap`
    stride: int = 1                   # reconstruct every n-th frame, interpolate the rest
    threads: int = 1                  # 1 makes the reconstruction repeatable (same input, same poses)
    max_mapping_s: float = 300.0      # give up the incremental mapping after this long



# --------------------------------------------------------------------------------------------
# Helpers


def _check_motion(motion: CameraMotion, where) -> None:
    T = len(motion.cam_R)
    if np.shape(motion.cam_R) != (T, 3, 3) or np.shape(motion.cam_angvel) != (T, 6):
        raise InputError(f"{where}: cam_R {np.shape(motion.cam_R)} and cam_angvel "
                                 f"{np.shape(motion.cam_angvel)} must be (T, 3, 3) and (T, 6)")
    if np.shape(motion.intrinsics) != (3, 3):
        raise InputError(f"{where}: intrinsics must be (3, 3), got {np.shape(motion.intrinsics)}")
    if motion.cam_position is not None and np.shape(motion.cam_position) != (T, 3):
        raise InputError(f"{where}: cam_position must be ({T}, 3), got {np.shape(motion.cam_position)}")
    if motion.path_shape is not None and np.shape(motion.path_shape) != (T, 3):
        raise InputError(f"{where}: path_shape must be ({T}, 3), got {np.shape(motion.path_shape)}")
    if motion.path_cam_R is not None and np.shape(motion.path_cam_R) != (T, 3, 3):
        raise InputError(f"{where}: path_cam_R must be ({T}, 3, 3), got {np.shape(motion.path_cam_R)}")
    if motion.line_segments is not None and (np.ndim(motion.line_segments) != 2 or np.shape(motion.line_segments)[1] != 5
                                             or not np.all(np.isfinite(motion.line_segments))):
        raise InputError(f"{where}: line_segments must be finite (N, 5), got {np.shape(motion.line_segments)}")
    if motion.source not in SOURCES:
        raise InputError(f"{where}: source {motion.source!r} is not one of {', '.join(SOURCES)}")
