"""The WHAM network (Shin et al., CVPR 2024) as the official code runs it at inference.

``Network.state_dict()`` holds exactly the 83 official network tensors (spec §2.4), so the
``model`` entry of an official checkpoint (minus its ``smpl.*`` buffers) loads strictly; see
:mod:`wham_blender.checkpoint`. The body model is attached as ``network.smpl`` (or passed to
``forward``) and contributes no state-dict entries.

Forward pass (spec §2.3), batch B, F frames, all tensors float32:

1. masked joints of ``x`` (B, F, 37) are zeroed and get the learned ``mask_embedding``;
2. motion encoder → 3D keypoints (B, F, 17, 3) and motion context φ (B, F, 563);
3. trajectory decoder on φ → world root 6D (B, F+1, 6; init first) and ego velocity (B, F, 3);
4. integrator: φ̂ = MLP([φ ‖ image features]) (+ φ when the features hold no exact zero);
   skipped when ``img_features`` is None (keypoint-only mode);
5. motion decoder on φ̂ → pose (B, F, 144) 24×6D rows convention, betas, cam, contact;
6. SMPL in the camera frame, hip-centred; weak-perspective cam → ``trans_cam``;
7. roll-out of the rough trajectory, world feet, contact-based velocity reset (threshold 0.5);
8. trajectory refiner on the *pre-integration* φ, final roll-out, optional y-up flip.

World frame: WHAM's native world is **y-down** (gravity +y); with ``return_y_up`` the world
root and translation are left-multiplied by R_x(π) = diag(1, -1, -1). The ``feet`` output stays
y-down, as in the official code. Translations are hip-centre positions (not SMPL ``transl``).
"""
from __future__ import annotations

import contextlib

import torch
from torch import nn

from ..errors import InputError
from .network_modules import (Integrator, MotionDecoder, MotionEncoder, TrajectoryDecoder,
                              TrajectoryRefiner)
from ..body.rotations_torch import rotation_6d_to_matrix
from ..body.skeleton import MAIN_JOINTS

N_JOINTS = 17
CONTACT_THRESHOLD = 0.5
FOOT_VELOCITY_SCALE = 30.0  # the refiner's foot velocities are always scaled to 30 fps
CROP_RES = 224.0
Y_DOWN_TO_Y_UP = (1.0, -1.0, -1.0)  # diag of R_x(pi)


def rollout(root_6d: torch.Tensor, vel: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Integrate ego-frame velocities (spec §4.2).

    root_6d (B, F+1, 6) with the init orientation first, vel (B, F, 3) metres per frame
    → orientations (B, F, 3, 3) of frames 0..F-1 and positions (B, F, 3), where
    ``trans_t = Σ_{i≤t} Γ_{i-1} v_i`` (each velocity rotated by the previous orientation).
    """
    root = rotation_6d_to_matrix(root_6d)
    vel_world = (root[:, :-1] @ vel[..., None])[..., 0]
    return root[:, 1:], torch.cumsum(vel_world, dim=1)


def weak_perspective_to_translation(cam: torch.Tensor, bbox: torch.Tensor, res: torch.Tensor,
                                    focal: torch.Tensor) -> torch.Tensor:
    """Weak-perspective (s, tx, ty) → full-image camera translation (spec §4.1).

    cam (B, F, 3), bbox (B, F, 3) = (cx, cy, s_bbox) px, res (B, 2) = (W, H), focal (B, 1) px
    → (B, F, 3) hip-centre position in the camera frame.
    """
    s, tx, ty = cam[..., 0], cam[..., 1], cam[..., 2]
    size = bbox[..., 2] * 200.0
    width, height = res[:, :1], res[:, 1:2]
    r = size / CROP_RES
    tz = 2.0 * focal / (r * CROP_RES * s)
    cx = 2.0 * (bbox[..., 0] - width / 2.0) / (s * size)
    cy = 2.0 * (bbox[..., 1] - height / 2.0) / (s * size)
    return torch.stack((tx + cx, ty + cy, tz), dim=-1)


@contextlib.contextmanager
def exact_float32():
    """Full float32 matrix products for the block (no TF32 / reduced-precision shortcuts), as the
    official evaluation runs; the previous global settings are restored afterwards."""
    precision = torch.get_float32_matmul_precision()
    cudnn = torch.backends.cudnn
    flags = (cudnn.enabled, cudnn.benchmark, cudnn.deterministic, cudnn.allow_tf32)
    torch.set_float32_matmul_precision("highest")
    cudnn.allow_tf32 = False
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(precision)
        cudnn.enabled, cudnn.benchmark, cudnn.deterministic, cudnn.allow_tf32 = flags


def _sized(value: torch.Tensor, name: str, shape: tuple) -> torch.Tensor:
    """``value`` reshaped to ``shape`` (same element count) or an InputError naming it."""
    if value.numel() != int(torch.Size(shape).numel()):
        raise InputError(f"{name} must have shape {shape}, got {tuple(value.shape)}")
    return value.reshape(shape)


class Network(nn.Module):
    """WHAM with the official module and parameter names (83 state-dict tensors).

    ``body_model``: a :class:`wham_blender.body_model.BodyModel` with WHAM's regressors; it can
    also be given per call. Inference only (no dropout is applied); run under ``no_grad``.
    """

    def __init__(self, body_model: nn.Module | None = None, d_embed: int = 512, n_layers: int = 3,
                 d_feat: int = 1024, pose_dr: float = 0.15):
        super().__init__()
        in_dim = N_JOINTS * 2 + 3
        d_context = d_embed + N_JOINTS * 3
        self.d_feat = d_feat
        self.mask_embedding = nn.Parameter(torch.zeros(1, 1, N_JOINTS, 2))
        self.motion_encoder = MotionEncoder(in_dim, d_embed, pose_dr, n_layers, N_JOINTS)
        self.trajectory_decoder = TrajectoryDecoder(d_context, n_layers)
        self.integrator = Integrator(d_feat + d_context, d_context)
        self.motion_decoder = MotionDecoder(d_context, n_layers, MAIN_JOINTS)
        self.trajectory_refiner = TrajectoryRefiner(d_context, d_embed, 2)
        self.smpl = body_model

    # --- stages -------------------------------------------------------------------------------

    def mask_keypoints(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """x (B, F, 37), mask (B, F, 17) bool → x with masked joints = 0 + mask_embedding (new tensor)."""
        if mask is None:
            return x.clone()
        b, f = x.shape[:2]
        mask = mask.to(torch.bool)
        joint_mask = mask[..., None].expand(b, f, N_JOINTS, 2).reshape(b, f, -1)
        keypoints = x[..., :N_JOINTS * 2].masked_fill(joint_mask, 0.0)
        keypoints = keypoints + (mask[..., None] * self.mask_embedding).reshape(b, f, -1)
        return torch.cat((keypoints, x[..., N_JOINTS * 2:]), dim=-1)

    def decode_motion(self, context: torch.Tensor, init_smpl: torch.Tensor,
                      img_features: torch.Tensor | None):
        """Integrator (if features) + motion decoder → (context_in, pose, betas, cam, contact)."""
        if img_features is not None:
            context = self.integrator(context, img_features)
        return (context, *self.motion_decoder(context, init_smpl))

    def camera_body(self, pose: torch.Tensor, betas: torch.Tensor, body_model: nn.Module,
                    return_vertices: bool = True) -> dict:
        """SMPL in the camera frame, hip-centred. pose (B, F, 144), betas (B, F, 10) → dict of
        (B·F, …): rotmats (24, 3, 3), joints (24, 3), wham_joints (31, 3), feet (4, 3),
        offset (3,), and vertices (V, 3) with ``return_vertices``."""
        rotmats = rotation_6d_to_matrix(pose.reshape(-1, 24, 6))
        out = body_model(rotmats, betas.reshape(-1, betas.shape[-1]), hip_centre=True,
                         return_vertices=return_vertices)
        out["rotmats"] = rotmats
        return out

    @staticmethod
    def global_feet(feet_local: torch.Tensor, root_cam: torch.Tensor, root_6d: torch.Tensor,
                    vel: torch.Tensor) -> torch.Tensor:
        """World feet of the rough trajectory (y-down): ``Γw Γcᵀ feet_local + trans``.

        feet_local (B, F, 4, 3) hip-centred camera-frame, root_cam (B, F, 3, 3),
        root_6d (B, F+1, 6), vel (B, F, 3) → (B, F, 4, 3). Written in closed form: the official
        code reaches the same value through the camera translation, which in float32 adds
        rounding noise proportional to |trans_cam|.
        """
        root_world, trans = rollout(root_6d, vel)
        to_world = root_world @ root_cam.transpose(-1, -2)
        return (to_world[:, :, None] @ feet_local[..., None])[..., 0] + trans[:, :, None]

    def reset_velocity(self, root_6d: torch.Tensor, vel: torch.Tensor, contact: torch.Tensor,
                       rotmats: torch.Tensor, betas: torch.Tensor, body_model: nn.Module) -> torch.Tensor:
        """Contact-based velocity reset (spec §4.3). root_6d (B, F+1, 6), vel (B, F, 3),
        contact (B, F, 4), rotmats (B, F, 24, 3, 3) camera-frame pose, betas (B, F, 10) → (B, F, 3)."""
        b, f = vel.shape[:2]
        stationary = (contact > CONTACT_THRESHOLD).to(vel.dtype)[..., None]
        root = rotation_6d_to_matrix(root_6d[:, 1:])
        vel_world = (root @ vel[..., None])[..., 0]
        world_pose = torch.cat((root[:, :, None], rotmats[:, :, 1:]), dim=2)
        feet = body_model(world_pose.reshape(-1, 24, 3, 3), betas.reshape(b * f, -1), hip_centre=True,
                          return_vertices=False)["feet"].reshape(b, f, 4, 3)
        feet_vel = feet[:, 1:] - feet[:, :-1] + vel_world[:, 1:, None]
        feet_vel = torch.cat((torch.zeros_like(feet_vel[:, :1]), feet_vel), dim=1)
        stationary_vel = feet_vel * stationary
        del_vel = stationary_vel.sum(dim=2) / ((stationary_vel != 0).sum(dim=2) + 1e-4)
        return (root.transpose(-1, -2) @ (vel_world - del_vel)[..., None])[..., 0]

    def refine_trajectory(self, context: torch.Tensor, root_6d: torch.Tensor, vel_reset: torch.Tensor,
                          feet_world: torch.Tensor, contact: torch.Tensor, return_y_up: bool) -> dict:
        """Trajectory refiner + final roll-out. context (B, F, 563) pre-integration,
        root_6d (B, F+1, 6), vel_reset (B, F, 3), feet_world (B, F, 4, 3), contact (B, F, 4)."""
        b, f = vel_reset.shape[:2]
        feet_vel = torch.cat((torch.zeros_like(feet_world[:, :1]), feet_world[:, 1:] - feet_world[:, :-1]),
                             dim=1) * FOOT_VELOCITY_SCALE
        weighted = (feet_vel * contact[..., None]).reshape(b, f, -1)
        features = torch.cat((context, weighted), dim=-1)
        delta_root, delta_vel = self.trajectory_refiner(features, root_6d[:, 1:], vel_reset)
        root_refined = torch.cat((root_6d[:, :1], root_6d[:, 1:] + delta_root), dim=1)
        vel_refined = vel_reset + delta_vel
        root_world, trans_world = rollout(root_refined, vel_refined)
        if return_y_up:
            flip = root_world.new_tensor(Y_DOWN_TO_Y_UP)
            root_world = root_world * flip[:, None]
            trans_world = trans_world * flip
        return {"poses_root_r6d_refined": root_refined, "vel_root_refined": vel_refined,
                "poses_root_world": root_world, "trans_world": trans_world,
                "aux_refiner_in_feat": features}

    def outputs(self, pose, betas, cam, contact, root_6d, vel, context, body_model, *, bbox=None,
                res=None, cam_intrinsics=None, return_y_up=False, refine_traj=True,
                return_vertices=True) -> dict:
        """Camera-frame body, world feet, velocity reset and refinement from the decoded heads
        (official ``forward_smpl`` + ``refine_trajectory``). Shapes as in :meth:`forward`."""
        b, f = pose.shape[:2]
        body = self.camera_body(pose, betas, body_model, return_vertices)
        rotmats = body["rotmats"]
        feet_world = self.global_feet(body["feet"].reshape(b, f, 4, 3), rotmats[:, 0].reshape(b, f, 3, 3),
                                      root_6d, vel)
        out = {"feet": feet_world, "contact": contact, "pose": pose, "betas": betas, "cam": cam,
               "poses_root_cam": rotmats[:, :1], "poses_root_r6d": root_6d, "vel_root": vel,
               "pose_root": root_6d, "poses_body": rotmats[:, 1:],
               "aux_smpl_joints": body["wham_joints"], "aux_smpl_feet": body["feet"],
               "aux_smpl_offset": body["offset"], "aux_smpl_joints24": body["joints"]}
        if return_vertices:
            out["verts_cam"] = body["vertices"]
        if bbox is not None and res is not None and cam_intrinsics is not None:
            focal = cam_intrinsics.reshape(b, -1, 3, 3)[:, :1, 0, 0]
            out["trans_cam"] = weak_perspective_to_translation(cam, bbox, res, focal).reshape(b * f, 3)
        if refine_traj:
            vel_reset = self.reset_velocity(root_6d, vel, contact, rotmats.reshape(b, f, 24, 3, 3),
                                            betas, body_model)
            out["aux_vel_root_reset"] = vel_reset
            out.update(self.refine_trajectory(context, root_6d, vel_reset, feet_world, contact, return_y_up))
        return out

    # --- the official call ----------------------------------------------------------------------

    def _inputs(self, x, inits, img_features, mask, init_root, cam_angvel, bbox, res, cam_intrinsics):
        param = self.mask_embedding
        dev, dt = param.device, param.dtype

        def as_tensor(value, name, dtype=dt):
            if value is None:
                return None
            return torch.as_tensor(value).to(device=dev, dtype=dtype)

        x = as_tensor(x, "x")
        if x is None or x.ndim != 3 or x.shape[-1] != N_JOINTS * 2 + 3 or x.shape[1] < 1:
            raise InputError(f"x must be (B, F≥1, 37) normalised keypoints, got {None if x is None else tuple(x.shape)}")
        b, f = x.shape[:2]
        if not isinstance(inits, (tuple, list)) or len(inits) != 2:
            raise InputError("inits must be the pair (init_kp (B, 1, 88), init_smpl (B, 1, 24, 6))")
        init_kp = _sized(as_tensor(inits[0], "init_kp"), "init_kp", (b, 1, N_JOINTS * 5 + 3))
        init_smpl = _sized(as_tensor(inits[1], "init_smpl"), "init_smpl", (b, 1, 24, 6))
        if init_root is None:
            raise InputError("init_root (B, 1, 6) is required: the initial root orientation in 6D")
        init_root = _sized(as_tensor(init_root, "init_root"), "init_root", (b, 1, 6))
        mask = None if mask is None else torch.as_tensor(mask).to(device=dev, dtype=torch.bool)
        if mask is not None and tuple(mask.shape) != (b, f, N_JOINTS):
            raise InputError(f"mask must be (B, F, 17) = {(b, f, N_JOINTS)}, got {tuple(mask.shape)}")
        cam_angvel = x.new_zeros(b, f, 6) if cam_angvel is None else as_tensor(cam_angvel, "cam_angvel")
        if cam_angvel.ndim != 3 or cam_angvel.shape[0] != b or cam_angvel.shape[1] < f or cam_angvel.shape[2] != 6:
            raise InputError(f"cam_angvel must be (B, ≥F, 6) with F={f}, got {tuple(cam_angvel.shape)}")
        feats = as_tensor(img_features, "img_features")
        if feats is not None and tuple(feats.shape) != (b, f, self.d_feat):
            raise InputError(f"img_features must be (B, F, {self.d_feat}), got {tuple(feats.shape)}")
        bbox, res, cam_intrinsics = (as_tensor(bbox, "bbox"), as_tensor(res, "res"),
                                     as_tensor(cam_intrinsics, "cam_intrinsics"))
        if bbox is not None and tuple(bbox.shape) != (b, f, 3):
            raise InputError(f"bbox must be (B, F, 3) (cx, cy, s), got {tuple(bbox.shape)}")
        if res is not None:
            res = _sized(res, "res", (b, 2))
        if cam_intrinsics is not None:
            cam_intrinsics = _sized(cam_intrinsics, "cam_intrinsics", (b, 1, 3, 3))
        return x, init_kp, init_smpl, feats, mask, init_root, cam_angvel, bbox, res, cam_intrinsics

    def forward(self, x, inits, img_features=None, mask=None, init_root=None, cam_angvel=None,
                cam_intrinsics=None, bbox=None, res=None, return_y_up=False, refine_traj=True, *,
                body_model: nn.Module | None = None, return_vertices: bool = True,
                return_aux: bool = False) -> dict:
        """The official forward (spec §2.3). Inputs (batch B, F frames):

        x (B, F, 37); inits = (init_kp (B, 1, 88), init_smpl (B, 1, 24, 6)); img_features
        (B, F, 1024) or None (keypoint-only); mask (B, F, 17) bool; init_root (B, 1, 6);
        cam_angvel (B, ≥F, 6), step t reads entry t; cam_intrinsics (B, 1, 3, 3); bbox (B, F, 3);
        res (B, 2) = (W, H). ``x`` is not modified (the official code masks it in place).

        Returns the official keys: pose (B, F, 144), betas (B, F, 10), cam (B, F, 3),
        contact (B, F, 4) raw, poses_root_cam (B·F, 1, 3, 3), poses_body (B·F, 23, 3, 3),
        verts_cam (B·F, V, 3) hip-centred (only with ``return_vertices``), trans_cam (B·F, 3)
        (when bbox, res and intrinsics are given), poses_root_r6d / pose_root (B, F+1, 6),
        vel_root (B, F, 3), feet (B, F, 4, 3) y-down world, and with ``refine_traj``:
        poses_root_r6d_refined (B, F+1, 6), vel_root_refined (B, F, 3),
        poses_root_world (B, F, 3, 3), trans_world (B, F, 3). With ``return_aux`` the
        intermediates ``aux_*`` of the golden files are kept as well.
        """
        body_model = body_model if body_model is not None else self.smpl
        if body_model is None:
            raise InputError("the WHAM forward needs a body model: pass body_model= or set network.smpl")
        with torch.no_grad(), exact_float32():
            (x, init_kp, init_smpl, feats, mask, init_root, cam_angvel, bbox, res,
             cam_intrinsics) = self._inputs(x, inits, img_features, mask, init_root, cam_angvel, bbox,
                                            res, cam_intrinsics)
            x_masked = self.mask_keypoints(x, mask)
            kp3d, context = self.motion_encoder(x_masked, init_kp)
            root_6d, vel = self.trajectory_decoder(context, init_root, cam_angvel)
            context_in, pose, betas, cam, contact = self.decode_motion(context, init_smpl, feats)
            out = self.outputs(pose, betas, cam, contact, root_6d, vel, context, body_model, bbox=bbox,
                               res=res, cam_intrinsics=cam_intrinsics, return_y_up=return_y_up,
                               refine_traj=refine_traj, return_vertices=return_vertices)
            if return_aux:
                out.update({"aux_x_masked": x_masked, "aux_motion_context": context, "aux_kp3d": kp3d,
                            "aux_motion_context_decoder_in": context_in})
            else:
                out = {k: v for k, v in out.items() if not k.startswith("aux_")}
        return out

