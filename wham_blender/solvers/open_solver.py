"""Solve one track with the open WHAM network → a results-contract ``PersonResult``.

How a track is solved (:func:`solve_track_open`):

1. Inputs exactly as the official demo builds them: the track's COCO keypoints and smoothed bbox
   → the 37-d vectors and the keypoint mask (:func:`wham_blender.keypoints.network_inputs`).
2. Camera angular velocity per track frame, previous → current frame, as the network was trained
   (``open_model.angvel_6d``), from the world-to-camera rotations ``cam_R`` of the frames the
   track covers (indexed by ``frame_ids``, not by position: a deliberate fix of the demo's
   alignment quirk, spec §3.6). Per-frame rotations are used at the clip's own frame rate, as
   WHAM's demo does (the network was trained at 30 fps with speeds 0.5–1.5×).
3. **Initialisation from the keypoints alone** (no HMR2, no SMPL): pass 1 runs the network with
   the blind initialisation (``open_model.blind_init``: zero 3D joints, identity body pose, root
   facing the camera — half of all training windows start this way); its first-frame outputs
   (3D COCO joints and the 24 local rotations, the root in the camera frame) become the
   initialisation of pass 2. The world root of the initialisation frame is that camera-frame
   root turned into the gravity-aligned world with ``cam_R`` of the first frame.
4. Pass 2's outputs are the result: local rotations (joint 0 = camera-frame root → ``pose_cam``;
   the refined world root → ``pose_world``), ``trans_cam`` from the weak-perspective camera
   (spec §4.1) and ``trans_world`` from the refined root roll-out (§4.2), started at the
   camera-consistent pelvis position of the first frame (camera at the origin, or at
   ``cam_position`` when given) like the baseline solver, and the contact outputs clipped to
   [0, 1].

World axes: the network works in WHAM's y-down gravity frame; results are y-up (§4.2).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from .. import progress as progress_mod
from ..body import skeleton
from ..errors import InputError, MissingAssetError
from ..people.keypoints import network_inputs
from .open_model import (FACING_CAMERA, Y_DOWN, OpenWham, OpenWhamConfig, angvel_6d, blind_init,
                         camera_rotations, matrix_to_6d)
from ..io.results import PersonResult
from ..io.video import file_sha256

MODEL_NAME = "open_wham"
MODELS_DIR = Path(__file__).resolve().parents[1] / "models"
DEFAULT_WEIGHTS = MODELS_DIR / "open_wham.pt"
MIN_FRAMES = 2


@dataclass(frozen=True)
class OpenSolverSettings:
    """Choices of the open solver."""

    device: str = "cpu"
    use_angvel: bool = True   # False: the camera is taken as static (angular velocity 0)
    threads: int = 1


_CACHE: dict = {}


def load_open_model(weights: str | Path | None = None, device: str = "cpu") -> tuple[OpenWham, dict, str]:
    """Load (and cache) the network, its metadata and the weights' SHA-256.

    ``weights`` defaults to the shipped ``wham_blender/models/open_wham.pt``; its config is the
    ``.json`` file next to it.
    """
    path = Path(weights) if weights is not None else DEFAULT_WEIGHTS
    meta_path = path.with_suffix(".json")
    if not path.is_file():
        raise MissingAssetError(f"open WHAM weights not found: {path} (train them with "
                               f"`python -m wham_blender train --bvh DIR -o MODEL.pt` and pass --model "
                               f"MODEL.pt, or copy open_wham.pt and .json into wham_blender/models/)")
    if not meta_path.is_file():
        raise MissingAssetError(f"open WHAM config not found: {meta_path} (it is written next to the weights)")
    key = (str(path.resolve()), path.stat().st_mtime_ns, device)
    if key in _CACHE:
        return _CACHE[key]
    try:
        meta = json.loads(meta_path.read_text())
        state = torch.load(path, map_location=device, weights_only=True)
    except (ValueError, RuntimeError, OSError) as exc:
        raise MissingAssetError(f"cannot read open WHAM weights {path}: {exc}") from exc
    model = OpenWham(OpenWhamConfig.from_dict(meta.get("network", {})))
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise MissingAssetError(f"{path} does not match its config {meta_path.name}: {exc}") from exc
    model.to(device).eval()
    _CACHE.clear()
    _CACHE[key] = (model, meta, file_sha256(path))
    return _CACHE[key]


# ------------------------------------------------------------------------------------ inputs
def track_rotations(cam_R, frame_ids: np.ndarray, cam_angvel=None, fps: float = 30.0) -> np.ndarray:
    """World-to-camera rotations (F, 3, 3) of the track's frames.

    From ``cam_R`` (T, 3, 3) when given; otherwise integrated from the contract's ``cam_angvel``
    (T, 6), whose entry t encodes R_t · R_{t+1}ᵀ scaled by fps (spec §3.5), starting at identity;
    otherwise identity (a static camera).
    """
    frame_ids = np.asarray(frame_ids, dtype=np.int64)
    if cam_R is not None:
        cam_R = np.asarray(cam_R, dtype=np.float64)
        if cam_R.ndim != 3 or cam_R.shape[1:] != (3, 3):
            raise InputError(f"cam_R must be (T, 3, 3), got {cam_R.shape}")
        if frame_ids.max() >= len(cam_R):
            raise InputError(f"track frame {int(frame_ids.max())} is past the camera's {len(cam_R)} frames")
        return cam_R[frame_ids]
    if cam_angvel is not None:
        av = np.asarray(cam_angvel, dtype=np.float64)
        if av.ndim != 2 or av.shape[1] != 6 or frame_ids.max() >= len(av):
            raise InputError(f"cam_angvel must be (T >= {int(frame_ids.max()) + 1}, 6), got {av.shape}")
        # entry t encodes R_t R_{t+1}ᵀ, i.e. the network's "previous → current" entry of frame t+1
        later = camera_rotations(torch.eye(3, dtype=torch.float64)[None], torch.from_numpy(av[None, :-1]), fps)
        return np.concatenate((np.eye(3)[None], later[0].numpy()))[frame_ids]
    return np.repeat(np.eye(3)[None], len(frame_ids), 0)


def _check_track(track) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    frame_ids = np.asarray(getattr(track, "frame_ids", None))
    keypoints = np.asarray(getattr(track, "keypoints", None), dtype=np.float32)
    bbox = np.asarray(getattr(track, "bbox", None), dtype=np.float32)
    if frame_ids.ndim != 1 or len(frame_ids) < MIN_FRAMES:
        raise InputError(f"the open solver needs a track of at least {MIN_FRAMES} frames, got {frame_ids.shape}")
    if np.any(np.diff(frame_ids) <= 0) or frame_ids[0] < 0:
        raise InputError("track frame_ids must be non-negative and strictly increasing")
    n = len(frame_ids)
    if keypoints.shape != (n, 17, 3) or bbox.shape != (n, 3):
        raise InputError(f"track keypoints must be ({n}, 17, 3) and bbox ({n}, 3), got {keypoints.shape} and {bbox.shape}")
    if not (np.all(np.isfinite(keypoints)) and np.all(np.isfinite(bbox))) or np.any(bbox[:, 2] <= 0):
        raise InputError("track keypoints/bbox contain NaN, infinite or non-positive box sizes")
    return frame_ids.astype(np.int64), keypoints, bbox


# ------------------------------------------------------------------------------------- solve
@torch.no_grad()
def run_network(model: OpenWham, x: np.ndarray, mask: np.ndarray, bbox: np.ndarray, R_track: np.ndarray,
                K: np.ndarray, width: int, height: int, use_angvel: bool = True,
                init_R_true: np.ndarray | None = None) -> dict:
    """The two-pass inference on one sequence (numpy in, numpy out, world y-down).

    Args:
        x (F, 37), mask (F, 17), bbox (F, 3): network inputs; R_track (F, 3, 3) y-up world-to-camera.
        init_R_true: optional (3, 3) y-up world-to-camera rotation of the initialisation frame
            (default: the first frame's).
    Returns:
        dict of the network outputs of pass 2 (batch axis removed) plus ``init_root`` (3, 3).
    """
    F = len(x)
    dev = next(model.parameters()).device
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=dev)[None]  # noqa: E731
    R = torch.as_tensor(R_track, dtype=torch.float32)
    if use_angvel:
        # entry t: frame t−1 → t; frame 0 is its own initialisation frame, so its entry is the
        # identity (0), which also starts the camera-implied world root at the init root exactly
        av = angvel_6d(torch.cat((R[:1], R[:-1])), R)
    else:
        av = torch.zeros(F, 6)
    av = av.to(dev)[None]
    focal = torch.tensor([float(K[0, 0])], device=dev)
    res = torch.tensor([[float(width), float(height)]], device=dev)
    xt, mt, bt = t(x), torch.as_tensor(mask, device=dev)[None], t(bbox)
    kp0, pose0 = blind_init(1, device=dev)
    R0 = R_track[0] if init_R_true is None else init_R_true
    root_guess = Y_DOWN @ R0.T @ FACING_CAMERA
    first = model(xt, mt, torch.cat((kp0, xt[:, 0]), -1), pose0, t(matrix_to_6d(torch.as_tensor(root_guess))),
                  av, bt, focal, res)
    init_kp = torch.cat((first["kp3d"][:, 0].reshape(1, -1), xt[:, 0]), -1)
    init_pose = first["pose6d"][:, 0]
    root_cam0 = first["pose"][0, 0, 0].cpu().numpy().astype(np.float64)
    init_root = Y_DOWN @ R0.T @ root_cam0
    out = model(xt, mt, init_kp, init_pose, t(matrix_to_6d(torch.as_tensor(init_root))), av, bt, focal, res)
    result = {k: v[0].cpu().numpy().astype(np.float64) for k, v in out.items()}
    result["init_root"] = init_root
    return result


def solve_track_open(track, cam_R, intrinsics, fps: float, cam_angvel=None, width: int | None = None,
                     height: int | None = None, weights: str | Path | None = None,
                     settings: OpenSolverSettings = OpenSolverSettings(), progress=None,
                     cam_position=None) -> PersonResult:
    """Solve one track with the open WHAM network.

    Args:
        track: ``tracking.Track``-like (``track_id``, ``frame_ids (F,)``, ``keypoints (F, 17, 3)``
            COCO pixels + score, ``bbox (F, 3)`` smoothed (cx, cy, s)).
        cam_R: (T, 3, 3) y-up world-to-camera rotations of the clip, or None.
        intrinsics: (3, 3) pinhole K of the upright frame.
        fps: clip frame rate (> 0).
        cam_angvel: (T, 6) contract angular velocity, used only when ``cam_R`` is None.
        width, height: frame size; default 2·cx, 2·cy of ``intrinsics``.
        weights: weights file (default: the shipped ``models/open_wham.pt``).
        cam_position: optional (T, 3) camera centres in the world.
    Returns:
        PersonResult (results contract; ``model="open_wham"``, default skeleton).
    Raises:
        InputError: malformed track, camera or intrinsics. MissingAssetError: missing weights.
    """
    sink = progress_mod.ensure(progress)
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be positive, got {fps}")
    K = np.asarray(intrinsics, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0:
        raise InputError(f"intrinsics must be a finite (3, 3) pinhole matrix, got {K.shape}")
    frame_ids, keypoints, bbox = _check_track(track)
    width = int(round(2 * K[0, 2])) if width is None else int(width)
    height = int(round(2 * K[1, 2])) if height is None else int(height)
    R_track = track_rotations(cam_R, frame_ids, cam_angvel, fps)
    model, meta, sha = load_open_model(weights, settings.device)
    torch.set_num_threads(max(1, settings.threads))
    sink.update("open_wham", 0, 2, "network")
    inputs = network_inputs(track, width, height)
    out = run_network(model, inputs["x"], inputs["mask"], inputs["bbox"], R_track, K, width, height,
                      settings.use_angvel)
    sink.update("open_wham", 1, 2, "kinematics")
    return _person_result(track, frame_ids, keypoints, bbox, out, R_track, cam_position, sha, meta, settings)


def scaled_to_height(person: PersonResult, height: float) -> PersonResult:
    """``person`` (the open solver's default 1.70 m skeleton) as an actor ``height`` m tall.

    A monocular view fixes size and depth only together: the same pixels show a body ``k`` times
    larger ``k`` times further away. So the skeleton, the camera-frame position and the network's
    world path are scaled by ``k = height / stature``, the path about the world's origin (where the
    capture solves it from: the first frame as the camera there sees it). Reprojection through a
    still camera is unchanged."""
    rest = np.asarray(person.rest_joints, np.float64)
    k = float(height) / skeleton.stature(rest)
    trans_world = k * np.asarray(person.trans_world, np.float64)
    rest = rest * k
    joints_world = skeleton.forward_kinematics(np.asarray(person.pose_world, np.float64), rest, trans_world)[1]
    f32 = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
    return replace(person, rest_joints=f32(rest), trans_cam=f32(k * np.asarray(person.trans_cam, np.float64)),
                   trans_world=f32(trans_world), joints_world=f32(joints_world),
                   info={**person.info, "height_source": "given", "height": float(height), "scale": round(k, 5)})


def _person_result(track, frame_ids, keypoints, bbox, out, R_track, cam_position, sha, meta, settings):
    n = len(frame_ids)
    pose_cam = out["pose"]
    root_up = Y_DOWN @ out["root_world"]                       # (F, 3, 3)
    pose_world = pose_cam.copy()
    pose_world[:, 0] = root_up
    trans_cam = out["trans_cam"]
    centre = np.zeros(3) if cam_position is None else np.asarray(cam_position, np.float64)[frame_ids[0]]
    start = R_track[0].T @ trans_cam[0] + centre
    path = out["trans_world"] @ Y_DOWN.T
    trans_world = path - path[0] + start
    rest = skeleton.default_rest_joints()
    joints_world = skeleton.forward_kinematics(pose_world, rest, trans_world)[1]
    f32 = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
    return PersonResult(
        track_id=int(getattr(track, "track_id", 0)), frame_ids=frame_ids,
        pose_cam=f32(pose_cam), pose_world=f32(pose_world), betas=np.zeros((n, 10), np.float32),
        trans_cam=f32(trans_cam), trans_world=f32(trans_world), contact=f32(np.clip(out["contact"], 0, 1)),
        model=MODEL_NAME, weights_sha256=sha, keypoints_2d=f32(keypoints), bbox=f32(bbox),
        rest_joints=f32(rest), joints_world=f32(joints_world),
        info={"skeleton": "default", "use_angvel": bool(settings.use_angvel),
              "network": meta.get("network", {}), "data_hash": meta.get("data_hash", ""),
              "init": "two-pass: blind initialisation, then pass-1 frame-0 outputs"},
    )
