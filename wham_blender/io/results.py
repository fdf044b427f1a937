"""The results contract: the one file format between the engine and Blender.

A results file is an ``.npz`` (no pickles: it loads with ``allow_pickle=False``) holding a JSON
metadata entry and plain arrays:

``meta``                       0-d unicode array with a JSON object (see ``Results.meta_dict``)
``video.intrinsics``           (3, 3) float32  pinhole K in pixels of the upright frame
``video.cam_R``                (T, 3, 3) float32  world-to-camera rotation per video frame
``video.cam_angvel``           (T, 6) float32  WHAM's angular-velocity encoding (spec §3.5)
``video.cam_position``         (T, 3) float32  optional: camera centre in the world, metres
``video.timestamps``           (T,) float64  optional: presentation time of each frame, seconds
``person.<id>.frame_ids``      (F,) int64   video frame index of each row (strictly increasing)
``person.<id>.pose_cam``       (F, 24, 3, 3) float32  SMPL local joint rotations; joint 0 = root
                                              orientation in the camera frame
``person.<id>.pose_world``     (F, 24, 3, 3) float32  the same body pose, joint 0 = root
                                              orientation in the world frame
``person.<id>.betas``          (F, 10) float32  SMPL shape coefficients per frame
``person.<id>.trans_cam``      (F, 3) float32  pelvis-joint position in the camera frame, metres
``person.<id>.trans_world``    (F, 3) float32  pelvis-joint position in the world frame, metres
``person.<id>.contact``        (F, 4) float32  contact probability: left heel, left toe,
                                              right heel, right toe
optional per person: ``keypoints_2d`` (F, 17, 3) COCO pixels + score, ``bbox`` (F, 3) (cx, cy, s),
``rest_joints`` (24, 3) rest skeleton the rotations were solved on (pelvis at origin),
``joints_world`` (F, 24, 3) solved joint positions; since schema version 2: ``pose_hands``
(F, 30, 3, 3) local finger rotations, SMPL-H order and names (wham_blender/body/fingers.py: left
index1..3, middle, pinky, ring, thumb, then right), parents the wrists; ``hand_confidence`` (F, 2)
left, right in [0, 1] (1 = solved in this frame, fading to 0 while a lost hand is held, 0 = rest).

Frames: world is **y-up** (gravity along −y), metres; camera frames are OpenCV (x right,
y down, z forward); so a world point p maps to the camera as ``cam_R[t] @ (p - cam_position[t])``.
Joint rotations follow wham_blender/skeleton.py (SMPL canonical rest frame).
"""
from __future__ import annotations

import json
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from .atomic import write_npz
from .npzfile import read_npz

# Size bounds checked from the array headers before anything is loaded: a day of 240 fps video
# is 20.7 M frames; a results file that claims more, or more array data than this, is refused.
MAX_FRAMES = 25_000_000

SCHEMA = "wham_capture.results"
SCHEMA_VERSION = 2  # 2: optional pose_hands / hand_confidence per person (version 1 files still load)
CAMERA_SOURCES = ("static", "footage", "gyro", "colmap", "truth", "imported")

# field -> (shape with symbols, dtype kind). "F"/"T" are frame counts, checked for consistency.
_VIDEO_FIELDS = {
    "intrinsics": ((3, 3), np.float32, True),
    "cam_R": (("T", 3, 3), np.float32, True),
    "cam_angvel": (("T", 6), np.float32, True),
    "cam_position": (("T", 3), np.float32, False),
    "timestamps": (("T",), np.float64, False),
}
_PERSON_FIELDS = {
    "frame_ids": (("F",), np.int64, True),
    "pose_cam": (("F", 24, 3, 3), np.float32, True),
    "pose_world": (("F", 24, 3, 3), np.float32, True),
    "betas": (("F", 10), np.float32, True),
    "trans_cam": (("F", 3), np.float32, True),
    "trans_world": (("F", 3), np.float32, True),
    "contact": (("F", 4), np.float32, True),
    "keypoints_2d": (("F", 17, 3), np.float32, False),
    "bbox": (("F", 3), np.float32, False),
    "rest_joints": ((24, 3), np.float32, False),
    "joints_world": (("F", 24, 3), np.float32, False),
    "pose_hands": (("F", 30, 3, 3), np.float32, False),
    "hand_confidence": (("F", 2), np.float32, False),
}


@dataclass
class PersonResult:
    """Solved motion of one tracked person (arrays as in the module docstring)."""

    track_id: int
    frame_ids: np.ndarray
    pose_cam: np.ndarray
    pose_world: np.ndarray
    betas: np.ndarray
    trans_cam: np.ndarray
    trans_world: np.ndarray
    contact: np.ndarray
    model: str = "unknown"
    weights_sha256: str = ""
    keypoints_2d: np.ndarray | None = None
    bbox: np.ndarray | None = None
    rest_joints: np.ndarray | None = None
    joints_world: np.ndarray | None = None
    pose_hands: np.ndarray | None = None
    hand_confidence: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(len(self.frame_ids))


@dataclass
class Results:
    """Everything one capture produced for one clip."""

    fps: float
    n_frames: int
    width: int
    height: int
    intrinsics: np.ndarray
    cam_R: np.ndarray
    cam_angvel: np.ndarray
    camera_source: str
    persons: dict[int, PersonResult] = field(default_factory=dict)
    cam_position: np.ndarray | None = None
    timestamps: np.ndarray | None = None
    video_path: str = ""
    start_frame: int = 0
    software: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def meta_dict(self) -> dict:
        return {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "fps": float(self.fps),
            "n_frames": int(self.n_frames),
            "width": int(self.width),
            "height": int(self.height),
            "camera_source": self.camera_source,
            "video_path": str(self.video_path),
            "start_frame": int(self.start_frame),
            "software": self.software or software_versions(),
            "info": self.info,
            "persons": {str(tid): {"model": p.model, "weights_sha256": p.weights_sha256,
                                   "info": p.info} for tid, p in self.persons.items()},
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Validate, then write atomically (an existing file is replaced only on success)."""
        validate(self)
        path = Path(path)
        arrays = {"meta": np.array(json.dumps(self.meta_dict()))}
        for name in _VIDEO_FIELDS:
            value = getattr(self, name)
            if value is not None:
                arrays[f"video.{name}"] = np.asarray(value, dtype=_VIDEO_FIELDS[name][1])
        for tid, person in self.persons.items():
            for name, (_, dtype, _) in _PERSON_FIELDS.items():
                value = getattr(person, name)
                if value is not None:
                    arrays[f"person.{tid}.{name}"] = np.asarray(value, dtype=dtype)
        write_npz(path, arrays)
        return path


def to_jsonable(value, max_array_size: int | None = None):
    """Plain JSON types for metadata: numpy scalars/arrays converted, other objects as str.

    Arrays larger than ``max_array_size`` are summarised as ``"array(shape)"``.
    """
    if isinstance(value, dict):
        return {str(k): to_jsonable(v, max_array_size) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v, max_array_size) for v in value]
    if isinstance(value, np.ndarray):
        if max_array_size is not None and value.size > max_array_size:
            return f"array{value.shape}"
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)


def software_versions() -> dict:
    """Versions of the software that produced a file (only modules already imported are asked)."""
    import sys

    from .. import __version__

    versions = {"wham_capture": __version__, "python": platform.python_version(),
                "numpy": np.__version__}
    for name in ("torch", "cv2", "pycolmap", "mediapipe", "bpy"):
        module = sys.modules.get(name)
        if module is not None:
            versions[name] = str(getattr(module, "__version__", getattr(getattr(module, "app", None), "version_string", "?")))
    return versions


def _check(key: str, value, spec, sizes: dict) -> np.ndarray:
    shape, dtype, _ = spec
    arr = np.asarray(value)
    if np.dtype(dtype).kind == "f" and arr.dtype.kind not in "f":
        raise InputError(f"results key '{key}': expected floating point data, got {arr.dtype}")
    if np.dtype(dtype).kind == "i" and arr.dtype.kind not in "iu":
        raise InputError(f"results key '{key}': expected integers, got {arr.dtype}")
    if arr.ndim != len(shape):
        raise InputError(f"results key '{key}': expected {len(shape)} dimensions "
                                 f"{_fmt(shape)}, got shape {arr.shape}")
    for axis, (want, got) in enumerate(zip(shape, arr.shape)):
        if isinstance(want, str):
            if sizes.setdefault(want, got) != got:
                raise InputError(f"results key '{key}': axis {axis} has {got} frames, "
                                         f"expected {sizes[want]} like the other '{want}' arrays")
        elif want != got:
            raise InputError(f"results key '{key}': expected shape {_fmt(shape)}, got {arr.shape}")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise InputError(f"results key '{key}': contains NaN or infinite values")
    return arr


def _fmt(shape) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ")"


def validate(results: Results) -> None:
    """Raise InputError naming the first key whose shape, dtype or value is wrong."""
    if results.camera_source not in CAMERA_SOURCES:
        raise InputError(f"results key 'meta.camera_source': '{results.camera_source}' "
                                 f"is not one of {', '.join(CAMERA_SOURCES)}")
    if not results.fps > 0:
        raise InputError(f"results key 'meta.fps': must be positive, got {results.fps}")
    sizes = {"T": int(results.n_frames)}
    for name, spec in _VIDEO_FIELDS.items():
        value = getattr(results, name)
        if value is None:
            if spec[2]:
                raise InputError(f"results key 'video.{name}' is missing")
            continue
        _check(f"video.{name}", value, spec, sizes)
    for tid, person in results.persons.items():
        psizes: dict = {}
        for name, spec in _PERSON_FIELDS.items():
            value = getattr(person, name)
            key = f"person.{tid}.{name}"
            if value is None:
                if spec[2]:
                    raise InputError(f"results key '{key}' is missing")
                continue
            _check(key, value, spec, psizes)
        ids = np.asarray(person.frame_ids)
        if len(ids) and (np.any(np.diff(ids) <= 0) or ids[0] < 0 or ids[-1] >= results.n_frames):
            raise InputError(f"results key 'person.{tid}.frame_ids': must increase strictly "
                                     f"and lie in 0..{results.n_frames - 1}")


def _meta_number(meta: dict, key: str, kind=float):
    value = meta.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (
            kind is int and float(value) != int(value)):
        raise InputError(f"results key 'meta.{key}': expected a{'n integer' if kind is int else ' number'}, "
                                 f"got {value!r}")
    if kind is float and not np.isfinite(value):
        raise InputError(f"results key 'meta.{key}': must be finite, got {value!r}")
    return kind(value)


def load(path: str | os.PathLike) -> Results:
    """Read and validate a results file; errors name the offending key.

    The array headers are checked first (io/npzfile.check_headers, then the frame counts here), so
    an oversized, forged or object-holding file is refused without loading its arrays.
    """
    def check_arrays(headers):
        for name, (shape, _, _, _) in headers.items():
            if shape and name.startswith(("video.", "person.")) and shape[0] > MAX_FRAMES:
                raise InputError(f"results key '{name}': {shape[0]} frames is more than the "
                                 f"{MAX_FRAMES} a results file may hold")

    def check_meta(meta):
        if meta.get("schema") != SCHEMA:
            raise InputError(f"results key 'meta.schema': expected '{SCHEMA}', got {meta.get('schema')!r}")
        if _meta_number({"schema_version": meta.get("schema_version", -1)}, "schema_version", int) > SCHEMA_VERSION:
            raise InputError(f"results key 'meta.schema_version': file has version "
                                     f"{meta.get('schema_version')}, this WHAM Capture reads up to {SCHEMA_VERSION}")
        for key in ("fps", "n_frames", "width", "height", "camera_source"):
            if key not in meta:
                raise InputError(f"results key 'meta.{key}' is missing")
        _meta_number(meta, "fps")
        _meta_number({"start_frame": meta.get("start_frame", 0)}, "start_frame", int)
        n_frames, width, height = (_meta_number(meta, k, int) for k in ("n_frames", "width", "height"))
        if not 0 <= n_frames <= MAX_FRAMES or width <= 0 or height <= 0:
            raise InputError(f"results key 'meta': n_frames {n_frames} must lie in 0..{MAX_FRAMES} "
                                     f"and width/height ({width}×{height}) be positive")
        if not isinstance(meta["camera_source"], str):
            raise InputError(f"results key 'meta.camera_source': expected text, got {meta['camera_source']!r}")
        for key, kind in (("persons", dict), ("info", dict), ("software", dict), ("video_path", str)):
            if key in meta and not isinstance(meta[key], kind):
                raise InputError(f"results key 'meta.{key}': expected a JSON "
                                         f"{'object' if kind is dict else 'string'}, got {type(meta[key]).__name__}")

    meta, data = read_npz(path, "results file", check_meta=check_meta, check_arrays=check_arrays)
    fps = _meta_number(meta, "fps")
    n_frames, width, height = (_meta_number(meta, k, int) for k in ("n_frames", "width", "height"))
    start_frame = _meta_number({"start_frame": meta.get("start_frame", 0)}, "start_frame", int)
    video = {name: data[f"video.{name}"] for name in _VIDEO_FIELDS if f"video.{name}" in data}
    for name, spec in _VIDEO_FIELDS.items():
        if spec[2] and name not in video:
            raise InputError(f"results key 'video.{name}' is missing")
    persons = {}
    person_meta = meta.get("persons", {})
    for tid_str in person_meta:
        if not (tid_str.isdigit() and len(tid_str) < 10):
            raise InputError(f"results key 'meta.persons': person id {tid_str!r} is not a "
                                     "non-negative integer")
        if not isinstance(person_meta[tid_str], dict):
            raise InputError(f"results key 'meta.persons.{tid_str}': expected a JSON object")
        fields = {}
        for name, spec in _PERSON_FIELDS.items():
            key = f"person.{tid_str}.{name}"
            if key in data:
                fields[name] = data[key]
            elif spec[2]:
                raise InputError(f"results key '{key}' is missing")
        pm = person_meta[tid_str]
        persons[int(tid_str)] = PersonResult(track_id=int(tid_str), model=pm.get("model", "unknown"),
                                             weights_sha256=pm.get("weights_sha256", ""),
                                             info=pm.get("info", {}), **fields)
    results = Results(fps=fps, n_frames=n_frames, width=width,
                      height=height, camera_source=meta["camera_source"],
                      video_path=meta.get("video_path", ""), start_frame=start_frame,
                      software=meta.get("software", {}), info=meta.get("info", {}),
                      persons=persons, **video)
    validate(results)
    return results
