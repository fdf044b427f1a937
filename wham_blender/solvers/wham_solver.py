"""Run WHAM on one tracked person and convert its outputs to the results contract.

``solve_track_wham`` does what the official demo does per track (spec §3.4, §4.4):

1. builds the initial state from the first frame's camera-frame SMPL pose and betas:
   ``init_kp`` = hip-centred COCO joints of that body (51) ‖ the frame's 37-d keypoint vector,
   ``init_smpl`` = its 24 joints in 6D, ``init_root`` = its root orientation in 6D;
2. runs the network; with ``flip_test`` it also runs the mirrored inputs (in the same batch),
   un-mirrors that pose, averages rotations (SVD projection), betas and channel-swapped contact,
   and re-runs SMPL and the trajectory refinement on the merged values; camera, rough trajectory
   and pre-integration context stay those of the original pass;
3. converts: pose_cam = 24 local rotations with the root in the camera frame; pose_world = the
   same with the refined world root (y-up); trans_cam / trans_world = the **pelvis joint**
   (WHAM's translations are the hip centre; the posed body's joint-0 offset from it is added,
   rotated into the world for trans_world); contact clipped to [0, 1]; betas per frame.

Mirrored inputs: pass ``flipped_inputs`` = {'x', 'mask', 'init_pose', 'init_betas',
'img_features'} (any subset) from the mirrored crops. Missing entries are derived: keypoints by
swapping COCO left/right joints and negating u and the bbox-centre feature (exactly what
normalising x → W − x with cx → W − cx gives), the mask by the same swap, the init pose by
swapping SMPL joints and mirroring each rotation (S R S, S = diag(−1, 1, 1)), betas unchanged.
Image features cannot be mirrored after the fact: with features but no mirrored features the
flip test is skipped and ``info['flip_test']`` says so.

Angular velocity: the official demo reads ``cam_angvel[t]`` for track step t (misaligned for
tracks that start late or have gaps, spec §3.6). ``angvel_by_frame_id`` (default) reads
``cam_angvel[frame_ids[t]]`` instead; turn it off to reproduce the official demo exactly.
The network assumes 30 fps input (spec §4.6); frames are not resampled here.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .. import progress as progress_mod
from ..errors import InputError
from .network import exact_float32
from ..io.results import PersonResult
from ..body.rotations_torch import matrix_to_rotation_6d, mirror_rotation_x, project_to_rotation, rotation_6d_to_matrix
from ..body.skeleton import COCO_FLIP_PERMUTATION, FLIP_PERMUTATION

CONTACT_FLIP = (2, 3, 0, 1)  # left heel/toe <-> right heel/toe


@dataclass(frozen=True)
class WhamSettings:
    """flip_test: demo's mirrored second pass (on for the official checkpoints);
    angvel_by_frame_id: index cam_angvel by video frame (fix), False = official quirk;
    device: torch device for the network ("cpu", "cuda")."""

    flip_test: bool = True
    angvel_by_frame_id: bool = True
    device: str = "cpu"


def build_wham(checkpoint_path, body_model_folder, device: str = "cpu"):
    """Network with official weights and the user's body model, ready for :func:`solve_track_wham`.

    Returns (network, body_model, info) where info comes from
    :func:`wham_blender.checkpoint.load_checkpoint` (its ``sha256`` names the weights).
    """
    from ..body.lbs import load_body_model
    from ..io.checkpoint import load_checkpoint
    from .network import Network

    body_model = load_body_model(body_model_folder)
    network = Network().eval()
    info = load_checkpoint(checkpoint_path, network, body_model=body_model)
    return network.to(device), body_model.to(device), info


# --- inputs ----------------------------------------------------------------------------------


def _array(value, name: str, shape: tuple, dtype=np.float32) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != len(shape) or any(want is not None and want != got for want, got in zip(shape, arr.shape)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise InputError(f"{name} must have shape {want}, got {arr.shape}")
    arr = arr.astype(dtype)
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains NaN or infinite values")
    return arr


def mirror_keypoint_inputs(x: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised keypoints (F, 37) and mask (F, 17) of the horizontally mirrored image."""
    perm = list(COCO_FLIP_PERMUTATION)
    kp = x[:, :34].reshape(-1, 17, 2)[:, perm].copy()
    kp[..., 0] *= -1.0
    bbox = x[:, 34:].copy()
    bbox[:, 0] *= -1.0
    return np.concatenate((kp.reshape(-1, 34), bbox), axis=1), mask[:, perm].copy()


def mirror_pose(rotmats: torch.Tensor) -> torch.Tensor:
    """(..., 24, 3, 3) SMPL pose of the mirrored image: joints swapped, each rotation S R S."""
    return mirror_rotation_x(rotmats[..., list(FLIP_PERMUTATION), :, :])


def build_inits(body_model, init_pose: torch.Tensor, init_betas: torch.Tensor, x0: torch.Tensor):
    """init_pose (24, 3, 3), init_betas (10,), x0 (37,) → init_kp (1, 1, 88), init_smpl (1, 1, 24, 6),
    init_root (1, 1, 6), as dataset_custom.py builds them."""
    body = body_model(init_pose[None], init_betas[None], hip_centre=True, return_vertices=False)
    kp3d = body["wham_joints"][0, :17].reshape(-1)
    init_kp = torch.cat((kp3d, x0.to(kp3d.dtype)))[None, None]
    init_smpl = matrix_to_rotation_6d(init_pose)[None, None]
    return init_kp, init_smpl, init_smpl[:, :, 0]


def merge_flip(pose: torch.Tensor, betas: torch.Tensor, contact: torch.Tensor, pose_flipped: torch.Tensor,
               betas_flipped: torch.Tensor, contact_flipped: torch.Tensor):
    """Demo flip-test merge (spec §4.4). pose (F, 144) 6D, betas (F, 10), contact (F, 4) for the
    original and mirrored passes → merged (pose (F, 144), betas, contact)."""
    f = pose.shape[0]
    rot = rotation_6d_to_matrix(pose.reshape(f, 24, 6))
    rot_back = mirror_pose(rotation_6d_to_matrix(pose_flipped.reshape(f, 24, 6)))
    merged = project_to_rotation((rot + rot_back) / 2.0)
    return (matrix_to_rotation_6d(merged).reshape(f, 144), (betas + betas_flipped) / 2.0,
            (contact + contact_flipped[:, list(CONTACT_FLIP)]) / 2.0)


# --- solve -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackInputs:
    """One tracked person's inputs (shapes as in :func:`solve_track_wham`)."""

    x: np.ndarray
    mask: np.ndarray
    bbox: np.ndarray
    frame_ids: np.ndarray
    init_pose: np.ndarray
    init_betas: np.ndarray
    img_features: np.ndarray | None = None
    flipped_inputs: dict | None = None
    track_id: int = 0


@dataclass
class _Prepared:
    """Validated arrays of one track and the rows it contributes to the batch."""

    track: TrackInputs
    x: np.ndarray
    mask: np.ndarray
    bbox: np.ndarray
    frame_ids: np.ndarray
    angvel: np.ndarray
    passes: list  # [(x, mask, init_pose, init_betas, feats)], original first, then the mirror
    flip_note: str

    @property
    def n(self) -> int:
        return self.x.shape[0]


def _prepare(track: TrackInputs, cam_angvel: np.ndarray, settings: WhamSettings, d_feat: int) -> _Prepared:
    name = f"track {track.track_id}: "
    try:
        x = _array(track.x, "x", (None, 37))
        n = x.shape[0]
        if n < 1:
            raise InputError("the track has no frames")
        mask = _array(track.mask, "mask", (n, 17), bool)
        bbox = _array(track.bbox, "bbox", (n, 3))
        frame_ids = _array(track.frame_ids, "frame_ids", (n,), np.int64)
        if np.any(np.diff(frame_ids) <= 0) or frame_ids[0] < 0:
            raise InputError("frame_ids must be non-negative and strictly increasing")
        if np.any(bbox[:, 2] <= 0):
            raise InputError("bbox scales must be positive")
        if settings.angvel_by_frame_id:
            if frame_ids[-1] >= len(cam_angvel):
                raise InputError(f"cam_angvel has {len(cam_angvel)} frames, the track reaches frame {frame_ids[-1]}")
            angvel = cam_angvel[frame_ids]
        else:
            if len(cam_angvel) < n:
                raise InputError(f"cam_angvel has {len(cam_angvel)} frames, fewer than the track's {n}")
            angvel = cam_angvel[:n]
        init_pose = _array(track.init_pose, "init_pose", (24, 3, 3))
        init_betas = _array(track.init_betas, "init_betas", (10,))
        feats = None if track.img_features is None else _array(track.img_features, "img_features", (n, d_feat))
        passes = [(x, mask, init_pose, init_betas, feats)]
        flip_note = "off"
        if settings.flip_test:
            flipped, flip_note = _flipped_inputs(track.flipped_inputs, x, mask, init_pose, init_betas, feats, n, d_feat)
            if flipped is not None:
                passes.append(flipped)
    except InputError as exc:
        raise InputError(name + str(exc)) from None
    return _Prepared(track, x, mask, bbox, frame_ids, angvel, passes, flip_note)


def _device(name: str) -> torch.device:
    """``settings.device`` as a torch device, or an InputError when it is not usable here."""
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError) as exc:
        raise InputError(f"unknown torch device '{name}' (use 'cpu' or 'cuda')") from exc
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"device '{name}' was requested but this torch has no usable CUDA GPU; use 'cpu'")
    return device


def _pad(rows: list[np.ndarray], length: int) -> np.ndarray:
    """Stack (F_i, …) arrays into (R, length, …), repeating each one's last frame (the loops are
    causal, so frames after F_i never influence frames before it)."""
    out = []
    for row in rows:
        if len(row) < length:
            row = np.concatenate((row, np.repeat(row[-1:], length - len(row), axis=0)))
        out.append(row)
    return np.stack(out)


def solve_tracks_wham(network, body_model, tracks: list[TrackInputs], cam_angvel, intrinsics, res,
                      settings: WhamSettings = WhamSettings(), model_name: str = "wham",
                      weights_sha256: str = "", progress=None) -> list[PersonResult]:
    """WHAM for several tracks of one video in one batch → one PersonResult per track, in order.

    The per-frame loops stream the same recurrent weights for every row of the batch, so
    people (and their mirrored flip-test passes) cost little more than one: the loops are
    memory-bound. Results equal per-track :func:`solve_track_wham` calls up to float32 rounding
    (shorter tracks are padded at the end; the loops are causal). ``cam_angvel`` (T, 6) covers
    the whole video; intrinsics (3, 3) and res (W, H) are the video's.
    """
    prog = progress_mod.ensure(progress)
    if not tracks:
        return []
    cam_angvel = _array(cam_angvel, "cam_angvel", (None, 6))
    intrinsics = _array(intrinsics, "intrinsics", (3, 3))
    res = _array(res, "res", (2,))
    if np.any(res <= 0) or intrinsics[0, 0] <= 0:
        raise InputError("image size and focal length must be positive")
    prepared = [_prepare(track, cam_angvel, settings, network.d_feat) for track in tracks]
    device = _device(settings.device)
    network.to(device).eval()
    body_model.to(device)

    def t(a):
        return torch.as_tensor(a, device=device)

    rows = [(i, p) for i, prep in enumerate(prepared) for p in prep.passes]
    length = max(prep.n for prep in prepared)
    with torch.no_grad(), exact_float32():
        prog.update("wham", 0, 4, "motion encoder")
        inits = [build_inits(body_model, t(p[2]), t(p[3]), t(p[0][0])) for _, p in rows]
        xb = t(_pad([p[0] for _, p in rows], length))
        maskb = t(_pad([p[1] for _, p in rows], length))
        _, context = network.motion_encoder(network.mask_keypoints(xb, maskb), torch.cat([i[0] for i in inits]))
        prog.update("wham", 1, 4, "trajectory decoder")
        first = []  # batch row of each track's original pass
        for r, (i, _) in enumerate(rows):
            if len(first) == i:
                first.append(r)
        root_6d, vel = network.trajectory_decoder(context[first], torch.cat([inits[r][2] for r in first]),
                                                  t(_pad([prep.angvel for prep in prepared], length)))
        prog.update("wham", 2, 4, "motion decoder")
        context_in = context.clone()
        for r, (i, p) in enumerate(rows):
            if p[4] is not None:  # the integrator's residual test must see this row's own frames only
                n = prepared[i].n
                context_in[r, :n] = network.integrator(context[r:r + 1, :n], t(p[4])[None])[0]
        pose, betas, cam, contact = network.motion_decoder(context_in, torch.cat([i[1] for i in inits]))
        prog.update("wham", 3, 4, "trajectory refiner")
        results = []
        for i, prep in enumerate(prepared):
            n, r = prep.n, first[i]
            p_, b_, c_ = pose[r, :n], betas[r, :n], contact[r, :n]
            if len(prep.passes) == 2:
                p_, b_, c_ = merge_flip(p_, b_, c_, pose[r + 1, :n], betas[r + 1, :n], contact[r + 1, :n])
            out = network.outputs(p_[None], b_[None], cam[r:r + 1, :n], c_[None], root_6d[i:i + 1, :n + 1],
                                  vel[i:i + 1, :n], context[r:r + 1, :n], body_model, bbox=t(prep.bbox)[None],
                                  res=t(res)[None], cam_intrinsics=t(intrinsics)[None, None], return_y_up=True,
                                  refine_traj=True, return_vertices=False)
            person = _to_person(out, body_model, prep.frame_ids, prep.bbox, prep.track.track_id, model_name,
                                weights_sha256)
            person.info.update({"flip_test": prep.flip_note, "fps_assumed": 30, "batch_rows": len(rows),
                                "angvel_index": "frame_id" if settings.angvel_by_frame_id else "track_step (official)"})
            results.append(person)
    prog.update("wham", 4, 4, "done")
    return results


def solve_track_wham(network, body_model, x, mask, bbox, frame_ids, cam_angvel, intrinsics, res,
                     init_pose, init_betas, img_features=None, flipped_inputs=None,
                     settings: WhamSettings = WhamSettings(), model_name: str = "wham",
                     weights_sha256: str = "", track_id: int = 0, progress=None) -> PersonResult:
    """WHAM for one track → :class:`wham_blender.results.PersonResult` (module docstring).

    x (F, 37) normalised keypoints (unmasked), mask (F, 17) bool (True = low confidence),
    bbox (F, 3) (cx, cy, s), frame_ids (F,) video frames, cam_angvel (T, 6) whole video,
    intrinsics (3, 3), res (W, H), init_pose (24, 3, 3) camera-frame SMPL pose of the first
    frame, init_betas (10,), img_features (F, 1024) or None. ``network`` and ``body_model`` are
    moved to ``settings.device``. Several tracks of one video: :func:`solve_tracks_wham`.
    """
    track = TrackInputs(x=x, mask=mask, bbox=bbox, frame_ids=frame_ids, init_pose=init_pose,
                        init_betas=init_betas, img_features=img_features, flipped_inputs=flipped_inputs,
                        track_id=track_id)
    return solve_tracks_wham(network, body_model, [track], cam_angvel, intrinsics, res, settings=settings,
                             model_name=model_name, weights_sha256=weights_sha256, progress=progress)[0]


def _flipped_inputs(given, x, mask, init_pose, init_betas, feats, n, d_feat):
    """The mirrored pass's (x, mask, init_pose, init_betas, feats), or (None, reason)."""
    given = dict(given or {})
    unknown = set(given) - {"x", "mask", "init_pose", "init_betas", "img_features"}
    if unknown:
        raise InputError(f"flipped_inputs has unknown entries {sorted(unknown)}")
    if feats is not None and given.get("img_features") is None:
        return None, "skipped: image features given without mirrored features"
    x_m, mask_m = mirror_keypoint_inputs(x, mask)
    x_f = _array(given["x"], "flipped x", (n, 37)) if "x" in given else x_m
    mask_f = _array(given["mask"], "flipped mask", (n, 17), bool) if "mask" in given else mask_m
    if "init_pose" in given:
        pose_f = _array(given["init_pose"], "flipped init_pose", (24, 3, 3))
    else:
        pose_f = mirror_pose(torch.from_numpy(init_pose)).numpy()
    betas_f = _array(given["init_betas"], "flipped init_betas", (10,)) if "init_betas" in given else init_betas
    feats_f = None if feats is None else _array(given["img_features"], "flipped img_features", (n, d_feat))
    derived = sorted({"x", "mask", "init_pose", "init_betas"} - set(given))
    note = "on" + (f" (derived: {', '.join(derived)})" if derived else "")
    return (x_f, mask_f, pose_f, betas_f, feats_f), note


def _to_person(out: dict, body_model, frame_ids, bbox, track_id, model_name, weights_sha256) -> PersonResult:
    """Network outputs (batch 1) → PersonResult with pelvis-joint translations (module docstring)."""
    root_cam = out["poses_root_cam"][:, 0]                       # (F, 3, 3)
    body = out["poses_body"]                                      # (F, 23, 3, 3)
    root_world = out["poses_root_world"][0]                       # (F, 3, 3) y-up
    joints = out["aux_smpl_joints24"]                             # (F, 24, 3) hip-centred, camera axes
    to_world = root_world @ root_cam.transpose(-1, -2)            # camera-axes body → world body
    pelvis_cam = joints[:, 0]
    trans_cam = out["trans_cam"] + pelvis_cam
    hip_world = out["trans_world"][0]
    joints_world = hip_world[:, None] + (to_world[:, None] @ joints[..., None])[..., 0]
    betas = out["betas"][0]
    mean_betas = betas.mean(0)
    rest = body_model.J_template + torch.einsum("jcb,b->jc", body_model.J_shapedirs, mean_betas)

    def np32(v):
        return v.detach().to("cpu", torch.float32).numpy()

    return PersonResult(
        track_id=int(track_id), frame_ids=np.asarray(frame_ids, dtype=np.int64),
        pose_cam=np32(torch.cat((root_cam[:, None], body), dim=1)),
        pose_world=np32(torch.cat((root_world[:, None], body), dim=1)),
        betas=np32(betas), trans_cam=np32(trans_cam), trans_world=np32(joints_world[:, 0]),
        contact=np32(out["contact"][0].clamp(0.0, 1.0)), model=model_name, weights_sha256=weights_sha256,
        bbox=np.asarray(bbox, dtype=np.float32), rest_joints=np32(rest - rest[0]),
        joints_world=np32(joints_world), info={})
