"""Nuke-style ``.chan`` camera files in and out (issue 27: cameras in, cameras out).

A ``.chan`` file is plain text, one line per frame: ``frame tx ty tz rx ry rz [vfov]`` (Nuke,
Houdini and Blender's "Nuke (.chan)" add-on read and write it). Here:

- the world is **y-up**, in **metres** (the results file's world, conventions.md);
- ``tx ty tz``: the camera centre;
- ``rx ry rz``: the camera-to-world rotation in **degrees**, Euler order **ZXY** (Nuke's default:
  the camera turns about z first, then x, then y; R = R_y · R_x · R_z), of a camera that looks down
  its −z axis with y up (Nuke's, OpenGL's and Blender's camera axes);
- ``vfov`` (optional): the vertical field of view in degrees; the focal length in pixels is
  ``(height / 2) / tan(vfov / 2)`` (square pixels, principal point at the image centre).

:func:`write_chan` writes the solved camera of a results file; :func:`read_chan` makes a
:class:`CameraMotion` of a camera solved elsewhere (source ``"imported"``), which a capture uses
instead of estimating one (``--camera import --camera-path FILE.chan``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError, MissingAssetError
from .motion import CameraMotion, angvel_from_rotations

# OpenCV camera axes (x right, y down, z forward) ↔ the .chan camera's (x right, y up, z back)
CV_TO_GL = np.diag([1.0, -1.0, -1.0])
# the engine's native world (y down, camera_motion.py) ↔ the y-up world of results and .chan files
FLIP_YZ = np.diag([1.0, -1.0, -1.0])
EULER = "YXZ"  # scipy's intrinsic order for R = R_y · R_x · R_z (Nuke's rotation order ZXY)


def chan_rows(cam_R: np.ndarray, centres: np.ndarray, intrinsics: np.ndarray | None = None,
              height: int | None = None, first_frame: int = 1) -> np.ndarray:
    """(T, 7 or 8) rows ``frame tx ty tz rx ry rz [vfov]`` of a camera in the y-up world.

    Args:
        cam_R: (T, 3, 3) world-to-camera rotations, OpenCV camera axes, y-up world.
        centres: (T, 3) camera centres, metres.
        intrinsics, height: the pinhole K and the image height (for the vertical field of view).
        first_frame: the frame number of the first row.
    """
    from scipy.spatial.transform import Rotation

    cam_R = np.asarray(cam_R, np.float64)
    to_world = np.swapaxes(cam_R, 1, 2) @ CV_TO_GL  # the .chan camera's axes in the world
    angles = Rotation.from_matrix(to_world).as_euler(EULER, degrees=True)  # (ry, rx, rz)
    frames = first_frame + np.arange(len(cam_R), dtype=np.float64)
    cols = [frames[:, None], np.asarray(centres, np.float64), angles[:, [1, 0, 2]]]
    if intrinsics is not None and height:
        fy = float(np.asarray(intrinsics)[1, 1])
        cols.append(np.full((len(cam_R), 1), np.degrees(2.0 * np.arctan(height / 2.0 / fy))))
    return np.concatenate(cols, axis=1)


def write_chan(path, cam_R: np.ndarray, centres: np.ndarray, intrinsics: np.ndarray | None = None,
               height: int | None = None, first_frame: int = 1) -> Path:
    """Write a ``.chan`` file (see the module docstring); replaced only when complete."""
    from ..io.atomic import atomic_path

    rows = chan_rows(cam_R, centres, intrinsics, height, first_frame)
    lines = [" ".join([str(int(r[0]))] + [f"{v:.9g}" for v in r[1:]]) for r in rows]
    path = Path(path)
    with atomic_path(path) as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n")
    return path


def parse_chan(path) -> np.ndarray:
    """The rows of a ``.chan`` file: (T, 7) or (T, 8) float64, frames increasing by one.

    Raises:
        MissingAssetError: no such file. InputError: not a ``.chan`` file (one line names the fault).
    """
    path = Path(path)
    if not path.is_file():
        raise MissingAssetError(f"camera file not found: {path}")
    rows = []
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read camera file {path}: {exc}") from None
    for number, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            values = [float(v) for v in line.split()]
        except ValueError:
            raise InputError(f"{path} line {number} is not numbers: {line[:60]!r} (a .chan line is "
                             f"'frame tx ty tz rx ry rz [vfov]')") from None
        if len(values) not in (7, 8) or not np.all(np.isfinite(values)):
            raise InputError(f"{path} line {number} has {len(values)} finite columns; a .chan line has 7 "
                             f"(frame tx ty tz rx ry rz) or 8 (… vfov)")
        rows.append(values)
    if not rows:
        raise InputError(f"{path} holds no camera rows")
    widths = {len(r) for r in rows}
    if len(widths) > 1:
        raise InputError(f"{path} mixes lines of 7 and 8 columns")
    rows = np.array(rows, np.float64)
    if np.any(np.diff(rows[:, 0]) != 1):
        raise InputError(f"{path}: the frame numbers must count up by one (found {rows[:3, 0].tolist()}…)")
    return rows


def read_chan(path, n_frames: int, fps: float, width: int, height: int,
              intrinsics: np.ndarray | None = None, prefer_given: bool = False) -> CameraMotion:
    """A camera solved elsewhere as the capture's camera (source ``"imported"``).

    The file's first row is video frame 0 (its frame number is kept in ``info``); it must have a
    row for every video frame. The world stays the file's (y-up, metres), held
    in the engine's native y-down axes (``FLIP_YZ``), and gravity is its −y.

    Args:
        intrinsics: K to use when the file has no field of view (else K comes from ``vfov``).
        prefer_given: use ``intrinsics`` even when the file has a field of view (a focal the user gave).
    """
    rows = parse_chan(path)
    if len(rows) < n_frames:
        raise InputError(f"{path} has {len(rows)} frames; the clip has {n_frames}: a camera needs a row per frame")
    rows = rows[:n_frames]
    from scipy.spatial.transform import Rotation

    to_world = Rotation.from_euler(EULER, rows[:, [5, 4, 6]], degrees=True).as_matrix()  # (ry, rx, rz)
    cam_R_yup = np.swapaxes(to_world @ CV_TO_GL, 1, 2)             # world-to-camera, OpenCV axes
    cam_R = cam_R_yup @ FLIP_YZ                                     # native world (y down)
    centres = rows[:, 1:4] @ FLIP_YZ.T
    if rows.shape[1] == 8 and not (prefer_given and intrinsics is not None):
        vfov = np.radians(float(np.median(rows[:, 7])))
        focal = height / 2.0 / np.tan(vfov / 2.0)
        K = np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])
        focal_source = "imported"
    elif intrinsics is not None:
        K, focal_source = np.asarray(intrinsics, np.float64), None
    else:
        raise InputError(f"{path} has no field of view column and no focal length was given (--focal)")
    down = cam_R_yup[0] @ np.array([0.0, -1.0, 0.0])  # gravity (the file's −y) in the first camera's frame
    info = {"imported_from": str(Path(path).resolve()), "first_frame_number": int(rows[0, 0]),
            "translation": {"source": "imported"}, "gravity_cam": down.tolist(), "travel_m": round(float(
                np.linalg.norm(np.diff(centres, axis=0), axis=1).sum()), 4)}
    if focal_source:
        info["focal_source"] = focal_source
    return CameraMotion(cam_R=cam_R, cam_angvel=angvel_from_rotations(cam_R, fps), source="imported",
                        intrinsics=K, fps=float(fps), cam_position=centres, info=info)


def results_camera(results, world: str = "results") -> tuple[np.ndarray, np.ndarray]:
    """(cam_R (T, 3, 3), centres (T, 3)) of a results file's camera in its y-up world, or with
    ``world="camera"`` in the world of the camera it was captured with (for an imported camera: the
    file it came from), through the world stage's recorded transform ``info.world.from_camera_world``."""
    if world not in ("results", "camera"):
        raise InputError(f"world must be 'results' or 'camera', got {world!r}")
    cam_R = np.asarray(results.cam_R, np.float64)
    centres = np.zeros((len(cam_R), 3)) if results.cam_position is None else np.asarray(results.cam_position, np.float64)
    if world == "camera":
        move = (results.info.get("world") or {}).get("from_camera_world")
        if not move:
            raise InputError("this results file does not record its camera's world (captured before it was "
                             "recorded, or made elsewhere): export with --world results")
        R, t = np.asarray(move["R"], np.float64), np.asarray(move["t"], np.float64)
        cam_R, centres = cam_R @ R, (centres - t) @ R
    return cam_R, centres


def export_results_camera(results, path, world: str = "results") -> Path:
    """Write the solved camera of ``results`` as a ``.chan`` file (frame numbers as imported, else
    from 1 + the results' first video frame)."""
    cam_R, centres = results_camera(results, world)
    first = (results.info.get("camera") or {}).get("first_frame_number")
    first = int(first) if first is not None else 1 + int(results.start_frame)
    return write_chan(path, cam_R, centres, results.intrinsics, results.height, first)
