"""The open WHAM network: WHAM's modules at smaller widths, without SMPL and without image features.

It mirrors the faithful network's structure (spec ``wham-network.md`` §2): a motion encoder that
lifts normalised 2D keypoints to 3D joints, a trajectory decoder fed with the camera's angular
velocity, a motion decoder that predicts 24 local joint rotations (6D, first two rows), a
weak-perspective camera and 4 foot contacts, the contact-based velocity reset (§4.3) and the
learned trajectory refiner. Differences from the faithful network, all on purpose:

- widths and depths come from :class:`OpenWhamConfig` (default 128-wide embeddings, 2-layer LSTMs);
- there is no feature integrator (no image backbone), so the motion decoder reads the encoder's
  context directly;
- there is no body-shape head: kinematics run on the project's default skeleton
  (:func:`wham_blender.skeleton.default_rest_joints`) through a torch forward kinematics, and the
  heel/toe points are the skeleton's sites;
- the body centre is the pelvis joint (the results contract's ``trans_cam``), not the COCO hip
  midpoint;
- with ``root_from_camera`` (the shipped config) the trajectory decoder's root head predicts a
  correction of the world root the camera implies (camera-frame root turned into the world by
  the init camera carried forward by the angular velocity, :func:`camera_rotations`) instead of
  the world root itself.

Frames: the camera frame is OpenCV; the network's world frame is WHAM's **y-down** gravity frame
(multiply by ``Y_DOWN = diag(1, -1, -1)`` to get the y-up results world). Root velocities are per
frame in the body's ego frame of the previous frame (§4.2).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from ..body import skeleton
from ..body.rotations_torch import IDENTITY_6D, matrix_to_rotation_6d, rotation_6d_to_matrix

N_COCO = 17
IN_DIM = N_COCO * 2 + 3  # 37: normalised 2D keypoints + CLIFF-style bbox vector (spec §3.2)
POSE_DIM = 24 * 6
Y_DOWN = np.diag([1.0, -1.0, -1.0])
CONTACT_THRESHOLD = 0.5
FOOT_VELOCITY_SCALE = 30.0
# Body-frame orientation of a person facing the camera upright: body +y -> camera -y (up),
# body +z (front) -> camera -z (towards the camera), body +x (left) -> camera +x.
FACING_CAMERA = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class OpenWhamConfig:
    """Sizes of the open network (all widths are free; WHAM's are 512 / 3 layers)."""

    d_embed: int = 128
    n_layers: int = 2
    d_refiner: int = 128
    refiner_layers: int = 2
    embed_dropout: float = 0.1
    lstm_dropout: float = 0.1
    # False: the trajectory decoder predicts the world root absolutely (WHAM). True: it predicts
    # a correction of the world root the camera implies — the motion decoder's camera-frame root
    # turned into the world by the camera rotation, which is the init frame's (from init_root and
    # the init pose) carried forward by the fed angular velocity; the decoder then learns only
    # what geometry does not already give. The shipped config says which one the weights use.
    root_from_camera: bool = False
    # True: the contact-based velocity reset reads the feet and the root orientation without
    # gradient (the velocity loss then cannot move the pose to make the averaged "planted" feet
    # produce the target velocity; see docs/training.md, Diagnosis). Older configs: False.
    reset_detached: bool = False

    @property
    def d_context(self) -> int:
        return self.d_embed + N_COCO * 3

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "OpenWhamConfig":
        return cls(**{k: data[k] for k in cls.__dataclass_fields__ if k in data})


# ----------------------------------------------------------------------------------- rotations
# The engine's one 6D convention (first two rows, Gram–Schmidt), under the names this module uses.
matrix_to_6d = matrix_to_rotation_6d
rot6d_to_matrix = rotation_6d_to_matrix


def angvel_6d(R_prev: torch.Tensor, R_cur: torch.Tensor, scale: float = 30.0) -> torch.Tensor:
    """WHAM's camera angular-velocity encoding from world-to-camera rotations (..., 3, 3) → (..., 6).

    6D of R_prev · R_curᵀ minus the identity's 6D, times ``scale`` (30: per-frame at 30 fps).
    """
    rel = R_prev @ R_cur.transpose(-1, -2)
    return (matrix_to_6d(rel) - rel.new_tensor(IDENTITY_6D)) * scale


# ---------------------------------------------------------------------------------- kinematics
class Kinematics(nn.Module):
    """Torch forward kinematics of the 24-joint skeleton plus the 4 heel/toe sites."""

    def __init__(self, rest_joints: np.ndarray | None = None):
        super().__init__()
        rest = skeleton.default_rest_joints() if rest_joints is None else np.asarray(rest_joints)
        offsets = skeleton.bone_offsets(rest)
        offsets[0] = 0.0
        sites = skeleton.default_sites()
        parents = [skeleton.SITE_PARENTS[n] for n in skeleton.CONTACT_NAMES]
        site_offsets = sites - rest[parents]
        self.register_buffer("offsets", torch.as_tensor(offsets, dtype=torch.float32), persistent=False)
        self.register_buffer("site_offsets", torch.as_tensor(site_offsets, dtype=torch.float32), persistent=False)
        self.site_parents = parents

    def forward(self, local_rot: torch.Tensor, offsets: torch.Tensor | None = None):
        """Joint and site positions with the pelvis at the origin.

        Args:
            local_rot: (..., 24, 3, 3) local rotations (joint 0 = root orientation).
            offsets: optional (..., 24, 3) bone offsets (another skeleton); default: own.
        Returns:
            joints (..., 24, 3), sites (..., 4, 3), global rotations (..., 24, 3, 3).
        """
        off = self.offsets if offsets is None else offsets
        glob = [local_rot[..., 0, :, :]]
        pos = [torch.zeros_like(local_rot[..., 0, :, 0])]
        for j in range(1, skeleton.NUM_JOINTS):
            p = skeleton.PARENTS[j]
            glob.append(glob[p] @ local_rot[..., j, :, :])
            pos.append(pos[p] + (glob[p] @ off[..., j, :, None])[..., 0])
        sites = [pos[p] + (glob[p] @ self.site_offsets[i, :, None])[..., 0]
                 for i, p in enumerate(self.site_parents)]
        return torch.stack(pos, -2), torch.stack(sites, -2), torch.stack(glob, -3)


# ------------------------------------------------------------------------------------- modules
class NeuralInitialization(nn.Module):
    """MLP in → H → H·L → H·2·L giving an LSTM's (h0, c0), each (L, B, H) (spec §2.2)."""

    def __init__(self, in_dim: int, hidden: int, n_layers: int):
        super().__init__()
        self.hidden, self.n_layers = hidden, n_layers
        self.linear1 = nn.Linear(in_dim, hidden)
        self.linear2 = nn.Linear(hidden, hidden * n_layers)
        self.linear3 = nn.Linear(hidden * n_layers, hidden * 2 * n_layers)
        self.relu1, self.relu2 = nn.ReLU(), nn.ReLU()

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.linear3(self.relu2(self.linear2(self.relu1(self.linear1(x)))))
        out = out.view(x.shape[0], 2, self.n_layers, self.hidden).permute(1, 2, 0, 3).contiguous()
        return out[0], out[1]


class Regressor(nn.Module):
    """LSTM over [feature ‖ fed-back inputs] with one linear head per output (``declayer<i>``)."""

    def __init__(self, in_dim: int, out_dims: tuple[int, ...], hidden: int, n_layers: int, dropout: float):
        super().__init__()
        self.rnn = nn.LSTM(in_dim, hidden, n_layers, batch_first=True,
                           dropout=dropout if n_layers > 1 else 0.0)
        for i, out in enumerate(out_dims):
            layer = nn.Linear(hidden, out)
            nn.init.xavier_uniform_(layer.weight, gain=0.01)
            setattr(self, f"declayer{i}", layer)
        self.n_out = len(out_dims)

    def forward(self, x: torch.Tensor, state=None):
        """x (B, T, in) → ([head_i (B, T, out_i)], lstm output (B, T, hidden), state)."""
        out, state = self.rnn(x, state)
        return [getattr(self, f"declayer{i}")(out) for i in range(self.n_out)], out, state

    def initial_state(self, batch: int, like: torch.Tensor):
        zeros = like.new_zeros(self.rnn.num_layers, batch, self.rnn.hidden_size)
        return zeros, zeros

    def step(self, x: torch.Tensor, state):
        """One frame: x (B, in), state (h, c) each (L, B, H) → ([head_i (B, out_i)], output (B, H), state).

        Numerically the same as :meth:`forward` on a length-1 sequence (same parameters), but
        cheaper per call, which matters for the frame-by-frame autoregressive loops.
        """
        rnn = self.rnn
        h_in, c_in = state
        hs, cs, inp = [], [], x
        for k in range(rnn.num_layers):
            h, c = torch.lstm_cell(inp, (h_in[k], c_in[k]), getattr(rnn, f"weight_ih_l{k}"),
                                   getattr(rnn, f"weight_hh_l{k}"), getattr(rnn, f"bias_ih_l{k}"),
                                   getattr(rnn, f"bias_hh_l{k}"))
            hs.append(h)
            cs.append(c)
            inp = h
            if k < rnn.num_layers - 1 and rnn.dropout > 0 and self.training:
                inp = nn.functional.dropout(inp, rnn.dropout, True)
        heads = [getattr(self, f"declayer{i}")(inp) for i in range(self.n_out)]
        return heads, inp, (hs, cs)


class MotionEncoder(nn.Module):
    """2D keypoints (B, F, 37) → 3D joints (B, F, 51) and motion context (B, F, d_context)."""

    def __init__(self, cfg: OpenWhamConfig):
        super().__init__()
        self.embed_layer = nn.Linear(IN_DIM, cfg.d_embed)
        self.pos_drop = nn.Dropout(cfg.embed_dropout)
        self.neural_init = NeuralInitialization(N_COCO * 3 + IN_DIM, cfg.d_embed, cfg.n_layers)
        self.regressor = Regressor(cfg.d_embed + N_COCO * 3, (N_COCO * 3,), cfg.d_embed, cfg.n_layers,
                                   cfg.lstm_dropout)

    def forward(self, x: torch.Tensor, init_kp: torch.Tensor):
        emb = self.pos_drop(self.embed_layer(x))
        state = self.neural_init(init_kp)
        prev = init_kp[:, :N_COCO * 3]
        kp3d, ctx = [], []
        for t in range(x.shape[1]):
            (prev,), out, state = self.regressor.step(torch.cat((emb[:, t], prev), -1), state)
            kp3d.append(prev)
            ctx.append(torch.cat((out, prev), -1))
        return torch.stack(kp3d, 1), torch.stack(ctx, 1)


class TrajectoryDecoder(nn.Module):
    """Context + camera angular velocity → ego-frame root velocity (3) and world root 6D (6)."""

    def __init__(self, cfg: OpenWhamConfig):
        super().__init__()
        d = cfg.d_context
        self.regressor = Regressor(d + 12, (3, 6), d, cfg.n_layers, cfg.lstm_dropout)

    def forward(self, ctx: torch.Tensor, init_root: torch.Tensor, cam_angvel: torch.Tensor,
                base: torch.Tensor | None = None):
        """ctx (B, F, d), init_root (B, 6), cam_angvel (B, F, 6) → velocities (B, F, 3), roots (B, F, 6).

        ``base`` (B, F, 6): when given, each root is base_t + the decoder's output (the
        camera-implied root, see ``OpenWhamConfig.root_from_camera``).
        """
        prev, state = init_root, self.regressor.initial_state(ctx.shape[0], ctx)
        vels, roots = [], []
        for t in range(ctx.shape[1]):
            (vel, root), _, state = self.regressor.step(torch.cat((ctx[:, t], prev, cam_angvel[:, t]), -1), state)
            prev = root if base is None else base[:, t] + root
            vels.append(vel)
            roots.append(prev)
        return torch.stack(vels, 1), torch.stack(roots, 1)


class MotionDecoder(nn.Module):
    """Context → local pose (144, 6D), weak-perspective camera (3), foot contact (4)."""

    def __init__(self, cfg: OpenWhamConfig):
        super().__init__()
        d = cfg.d_context
        self.neural_init = NeuralInitialization(len(skeleton.MAIN_JOINTS) * 6, d, cfg.n_layers)
        self.regressor = Regressor(d + POSE_DIM, (POSE_DIM, 3, 4), d, cfg.n_layers, cfg.lstm_dropout)
        self.register_buffer("main_joints", torch.tensor(skeleton.MAIN_JOINTS), persistent=False)

    def forward(self, ctx: torch.Tensor, init_pose: torch.Tensor):
        """init_pose (B, 24, 6) → pose (B, F, 24, 6), cam (B, F, 3), contact (B, F, 4)."""
        B = ctx.shape[0]
        state = self.neural_init(init_pose[:, self.main_joints].reshape(B, -1))
        prev = init_pose.reshape(B, -1)
        poses, cams, contacts = [], [], []
        for t in range(ctx.shape[1]):
            (prev, cam, contact), _, state = self.regressor.step(torch.cat((ctx[:, t], prev), -1), state)
            poses.append(prev)
            cams.append(cam)
            contacts.append(contact)
        return torch.stack(poses, 1).view(B, -1, 24, 6), torch.stack(cams, 1), torch.stack(contacts, 1)


class TrajectoryRefiner(nn.Module):
    """Residuals to the world root (6D) and the reset velocity (3), one sequence-level LSTM call."""

    def __init__(self, cfg: OpenWhamConfig):
        super().__init__()
        self.refiner = Regressor(cfg.d_context + 12 + 6 + 3, (6, 3), cfg.d_refiner, cfg.refiner_layers,
                                 cfg.lstm_dropout)

    def forward(self, ctx, foot_vel, root6d, vel):
        (d_root, d_vel), _, _ = self.refiner(torch.cat((ctx, foot_vel, root6d, vel), -1))
        return root6d + d_root, vel + d_vel


# ----------------------------------------------------------------------------- trajectory math
def camera_rotations(init_world_to_cam: torch.Tensor, cam_angvel: torch.Tensor, scale: float = 30.0) -> torch.Tensor:
    """World-to-camera rotations (B, F, 3, 3) from the init frame's (B, 3, 3) and the angular
    velocity (B, F, 6) of :func:`angvel_6d` (entry t encodes R_{t−1} R_tᵀ, so R_t = relᵀ R_{t−1})."""
    rel = rot6d_to_matrix(cam_angvel / scale + cam_angvel.new_tensor(IDENTITY_6D))
    R, out = init_world_to_cam, []
    for t in range(cam_angvel.shape[1]):
        R = rel[:, t].transpose(-1, -2) @ R
        out.append(R)
    return torch.stack(out, 1) if out else init_world_to_cam[:, None][:, :0]


def roll_out(root_mats: torch.Tensor, init_root: torch.Tensor, vel: torch.Tensor) -> torch.Tensor:
    """trans_t = Σ_{i≤t} Γ_{i−1} v_i (spec §4.2); root_mats (B, F, 3, 3), init (B, 3, 3), vel (B, F, 3)."""
    prev = torch.cat((init_root[:, None], root_mats[:, :-1]), 1)
    return torch.cumsum((prev @ vel[..., None])[..., 0], dim=1)


def reset_velocity(root_mats, vel, feet_local, contact, threshold: float = CONTACT_THRESHOLD):
    """Contact-based velocity reset (spec §4.3).

    Args:
        root_mats: (B, F, 3, 3) rough world root orientation Γ0.
        vel: (B, F, 3) rough ego-frame velocity v0.
        feet_local: (B, F, 4, 3) pelvis-centred foot points with the world root orientation.
        contact: (B, F, 4) raw contact outputs.
    Returns:
        (B, F, 3) reset velocity ṽ.
    """
    w = (root_mats @ vel[..., None])[..., 0]
    foot_vel = feet_local[:, 1:] - feet_local[:, :-1] + w[:, 1:, None]
    foot_vel = torch.cat((torch.zeros_like(foot_vel[:, :1]), foot_vel), 1)
    on = (contact > threshold).float()[..., None]
    moving = foot_vel * on
    count = (moving != 0).float().sum(2) + 1e-4
    mean = moving.sum(2) / count
    reset = (root_mats.transpose(-1, -2) @ (w - mean)[..., None])[..., 0]
    any_on = on.sum(2) > 0
    return torch.where(any_on, reset, vel)


def weak_to_full_translation(cam: torch.Tensor, bbox: torch.Tensor, focal: torch.Tensor,
                             res: torch.Tensor) -> torch.Tensor:
    """CLIFF conversion (spec §4.1): cam (B, F, 3) s, tx, ty; bbox (B, F, 3) cx, cy, s_box (pixels, /200);
    focal (B,); res (B, 2) = (W, H) → body-centre translation in the camera frame (B, F, 3)."""
    s = cam[..., 0].clamp(min=0.05)
    b = bbox[..., 2] * 200.0
    sb = s * b
    tz = 2.0 * focal[:, None] / sb
    tx = cam[..., 1] + 2.0 * (bbox[..., 0] - res[:, None, 0] / 2.0) / sb
    ty = cam[..., 2] + 2.0 * (bbox[..., 1] - res[:, None, 1] / 2.0) / sb
    return torch.stack((tx, ty, tz), -1)


def full_to_weak_camera(trans_cam: torch.Tensor, bbox: torch.Tensor, focal: torch.Tensor,
                        res: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`weak_to_full_translation`: (B, F, 3) camera-frame centre → (s, tx, ty)."""
    b = bbox[..., 2] * 200.0
    tz = trans_cam[..., 2].clamp(min=1e-3)
    s = 2.0 * focal[:, None] / (b * tz)
    tx = trans_cam[..., 0] - (bbox[..., 0] - res[:, None, 0] / 2.0) * tz / focal[:, None]
    ty = trans_cam[..., 1] - (bbox[..., 1] - res[:, None, 1] / 2.0) * tz / focal[:, None]
    return torch.stack((s, tx, ty), -1)


# ---------------------------------------------------------------------------------------- model
class OpenWham(nn.Module):
    """The whole open network; see the module docstring."""

    def __init__(self, cfg: OpenWhamConfig = OpenWhamConfig()):
        super().__init__()
        self.cfg = cfg
        self.mask_embedding = nn.Parameter(torch.zeros(1, 1, N_COCO, 2))
        self.motion_encoder = MotionEncoder(cfg)
        self.trajectory_decoder = TrajectoryDecoder(cfg)
        self.motion_decoder = MotionDecoder(cfg)
        self.trajectory_refiner = TrajectoryRefiner(cfg)
        self.kinematics = Kinematics()

    def forward(self, x, mask, init_kp, init_pose, init_root, cam_angvel, bbox, focal, res, reset_contact=None):
        """Run the network on a batch.

        Args:
            x: (B, F, 37) normalised keypoints + bbox vector.
            mask: (B, F, 17) bool, True where a keypoint is missing.
            init_kp: (B, 88) [pelvis-centred camera-frame COCO 3D (51) ‖ x of the init frame (37)].
            init_pose: (B, 24, 6) local rotations of the init frame (joint 0 in the camera frame).
            init_root: (B, 6) world (y-down) root orientation of the init frame.
            cam_angvel: (B, F, 6) camera angular velocity (:func:`angvel_6d`, previous → current).
            bbox: (B, F, 3) (cx, cy, s) in pixels; focal: (B,) pixels; res: (B, 2) (W, H).
        Returns:
            reset_contact: optional (B, F, 4) contacts the velocity reset and the refiner's foot
                weights use instead of the predicted ones (training: teacher-forced contacts).
            dict of tensors (see keys in the code), world quantities y-down.
        """
        B, F, _ = x.shape
        kp = x[..., :N_COCO * 2].reshape(B, F, N_COCO, 2)
        kp = torch.where(mask[..., None], self.mask_embedding.expand(B, F, N_COCO, 2), kp)
        x = torch.cat((kp.reshape(B, F, -1), x[..., N_COCO * 2:]), -1)

        kp3d, ctx = self.motion_encoder(x, init_kp)
        pose6d, cam, contact = self.motion_decoder(ctx, init_pose)
        pose = rot6d_to_matrix(pose6d)                       # (B, F, 24, 3, 3)
        init_R = rot6d_to_matrix(init_root)
        base = None
        if self.cfg.root_from_camera:
            # y-down world → camera at the init frame: Γc Γwᵀ of the init frame, then carried on
            init_w2c = rot6d_to_matrix(init_pose[:, 0]) @ init_R.transpose(-1, -2)
            w2c = camera_rotations(init_w2c, cam_angvel)
            base = matrix_to_6d(w2c.transpose(-1, -2) @ pose[:, :, 0])
        vel0, root6d0 = self.trajectory_decoder(ctx, init_root, cam_angvel, base)

        joints_cam, sites_cam, _ = self.kinematics(pose)     # pelvis-centred, camera orientation
        trans_cam = weak_to_full_translation(cam, bbox, focal, res)

        root0 = rot6d_to_matrix(root6d0)
        cam_to_world = root0 @ pose[:, :, 0].transpose(-1, -2)      # Γw Γcᵀ
        feet_w_local = (cam_to_world[:, :, None] @ sites_cam[..., None])[..., 0]
        trans0 = roll_out(root0, init_R, vel0)
        feet_world = feet_w_local + trans0[:, :, None]

        # rows of reset_contact that are NaN use the prediction (a batch can mix both)
        c_reset = contact if reset_contact is None else torch.where(torch.isnan(reset_contact), contact, reset_contact)
        if self.cfg.reset_detached:
            vel_reset = reset_velocity(root0.detach(), vel0, feet_w_local.detach(), c_reset)
        else:
            vel_reset = reset_velocity(root0, vel0, feet_w_local, c_reset)
        foot_vel = torch.cat((torch.zeros_like(feet_world[:, :1]), feet_world[:, 1:] - feet_world[:, :-1]), 1)
        foot_vel = (foot_vel * FOOT_VELOCITY_SCALE * c_reset[..., None]).reshape(B, F, 12)
        root6d, vel = self.trajectory_refiner(ctx.detach(), foot_vel, root6d0, vel_reset)
        root = rot6d_to_matrix(root6d)
        trans = roll_out(root, init_R, vel)
        return {"kp3d": kp3d.view(B, F, N_COCO, 3), "pose6d": pose6d, "pose": pose, "cam": cam,
                "contact": contact, "trans_cam": trans_cam, "joints_cam": joints_cam, "sites_cam": sites_cam,
                "root_world0": root0, "vel0": vel0, "trans_world0": trans0, "vel_reset": vel_reset,
                "root_world": root, "vel": vel, "trans_world": trans}


def blind_init(batch: int, dtype=torch.float32, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """The initialisation used when nothing but keypoints is known (solver pass 1, and half of training).

    Returns (init_3d (B, 51) zeros, init_pose (B, 24, 6)): identity body pose, the root facing the
    camera upright.
    """
    pose = torch.eye(3, dtype=dtype, device=device).repeat(batch, 24, 1, 1)
    pose[:, 0] = torch.as_tensor(FACING_CAMERA, dtype=dtype, device=device)
    return torch.zeros(batch, N_COCO * 3, dtype=dtype, device=device), matrix_to_6d(pose)


def parameter_count(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters()))
