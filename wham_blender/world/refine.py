"""Whole-track refinement of one person's world motion (torch, CPU).

After the floor stage the world is gravity-aligned with the floor at y = 0 and the cameras are
known (rotation per frame, centre). Every frame of the track is then optimised together
(Adam, ``iterations`` steps) over

- a correction of every joint's local rotation (axis-angle, right-multiplied),
- a correction of the root translation,
- one bone-length scale per person (log-parametrised, recorded in ``info['refine']['scale']``),

minimising (cf. WHAM's temporal SMPLify and SLAHMR/HuMoR's contact terms, spec
refinement-notes.md §2, §5):

- confidence-weighted robust 2D reprojection (Geman–McClure, scale ``reproj_sigma`` of the box
  side) of the COCO-17 keypoints and of MediaPipe's heels and foot-index points (the heel/toe
  sites), through each frame's camera;
- the direction heel → foot-index of MediaPipe's world landmarks (ankle and toe rotations);
- temporal smoothness (second differences of the world joints);
- planted heel/toe points (contacts with hysteresis from the solver's motion) that stay still and
  lie on the floor; no heel/toe point below the floor in any frame;
- priors holding the solver's own pose and path.

Contacts are re-estimated from the refined motion (speed and height, with hysteresis).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from ..body import skeleton
from ..body.kinematics import head_points
from .floor import person_height

# MediaPipe landmarks of the heel/toe sites (skeleton.CONTACT_NAMES order: L heel, L toe, R heel, R toe)
SITE_LANDMARKS = (29, 31, 30, 32)
COCO_BODY_JOINTS = (16, 17, 18, 19, 20, 21, 1, 2, 4, 5, 7, 8)   # COCO 5..16 → SMPL joints


@dataclass(frozen=True)
class RefineSettings:
    iterations: int = 100             # Adam steps, or L-BFGS function evaluations
    upper_body: bool = True           # refine the spine, arm and head too (off: they ride on the pelvis, ~15 % faster, jitterier)
    optimizer: str = "adam"           # "adam" or "lbfgs"
    lr: float = 0.025                 # Adam
    reproj_weight: float = 1.0
    reproj_sigma: float = 0.04        # of the person's box side
    face_weight: float = 1.0          # × for the five face keypoints (the default head's face is a guess)
    site_reproj_weight: float = 0.5   # MediaPipe heels / foot-index points
    foot_dir_weight: float = 0.02     # MediaPipe heel → foot-index direction
    smooth_weight: float = 3.0e3      # on joint accelerations (m / frame²)
    contact_still_weight: float = 3.0e3
    contact_floor_weight: float = 1.0e3
    penetration_weight: float = 3.0e3
    pose_prior_weight: float = 0.5    # on the rotation corrections (rad²)
    root_prior_factor: float = 1.0    # × pose_prior_weight for the root orientation
    trans_prior_weight: float = 2.0   # on the root correction (m²)
    scale_prior_weight: float = 2.0   # on log scale
    fix_scale: bool = False           # the actor's height is given (--height): the bone lengths stay as solved
    keypoint_threshold: float = 0.3
    contact_on_speed: float = 0.015   # m per 30 fps frame: a site slower than this ...
    contact_on_height: float = 0.05   # ... and lower than this is planted
    contact_off_speed: float = 0.03   # it lifts when faster than this
    contact_off_height: float = 0.08  # ... or higher than this
    contact_root_smoothing: float = 6.0  # ... and of the root path under them (0 = the feet's own path)
    contact_smoothing: float = 2.0    # initial contacts: Gaussian σ of the foot paths, frames at 30 fps
    contact_dilate: int = 1           # frames added to each end of an initial contact
    plant_body_share: float = 0.8     # initial contacts: a foot slower than this share of the body's speed
    threads: int = 1                  # one thread: two are 1.6× faster in wall time at the capture's tail
                                      # (4.3 against 6.9 ms/frame, 540 frames) but burn 2.5× the CPU, which
                                      # batch workers sharing the cores pay for (docs/benchmarks.md)


def hysteresis_contacts(sites: np.ndarray, fps: float, s: RefineSettings = RefineSettings()) -> np.ndarray:
    """(F, 4) 0/1 contacts of heel/toe points (y-up, floor y = 0) with hysteresis on speed and height."""
    from scipy.ndimage import gaussian_filter1d

    sites = np.asarray(sites, np.float64)
    n = len(sites)
    if n < 2:
        return np.ones(sites.shape[:2], np.float32)
    smooth = gaussian_filter1d(sites, 1.0, axis=0, mode="nearest")
    speed = np.zeros(sites.shape[:2])
    speed[1:] = np.linalg.norm(np.diff(smooth, axis=0), axis=-1) * (fps / 30.0)
    speed[0] = speed[1]
    height = smooth[..., 1]
    out = np.zeros(sites.shape[:2], np.float32)
    for k in range(sites.shape[1]):
        on = False
        for t in range(n):
            if on:
                on = not (speed[t, k] > s.contact_off_speed or height[t, k] > s.contact_off_height)
            else:
                on = speed[t, k] < s.contact_on_speed and height[t, k] < s.contact_on_height
            out[t, k] = on
    return out


def initial_contacts(sites: np.ndarray, fps: float, s: RefineSettings, root: np.ndarray | None = None) -> np.ndarray:
    """Planted heel/toe points to hold during refinement, read from the solver's motion alone (its
    contact outputs are not used: the open network's are view-dependent, docs/training.md D9):
    per foot, slower than the body and the other foot, and low; hysteresis on clips under 5 frames."""
    from scipy.ndimage import gaussian_filter1d

    sites = np.asarray(sites, np.float64)
    if len(sites) < 5:
        return hysteresis_contacts(sites, fps, s)
    # per foot: the mean of heel and toe, smoothed (the per-frame depth noise of a monocular
    # solve is larger than a planted foot's motion), against the body's own speed
    feet = sites.reshape(len(sites), 2, 2, 3).mean(2)
    if root is not None and s.contact_root_smoothing > 0:   # body-relative foot motion on a strongly smoothed root path
        root = np.asarray(root, np.float64)
        root_s = gaussian_filter1d(root, s.contact_root_smoothing * fps / 30.0, axis=0, mode="nearest")
        feet = feet - root[:, None] + root_s[:, None]
    feet = gaussian_filter1d(feet, s.contact_smoothing * fps / 30.0, axis=0, mode="nearest")
    speed = np.zeros(feet.shape[:2])
    speed[1:] = np.linalg.norm(np.diff(feet[..., [0, 2]], axis=0), axis=-1) * (fps / 30.0)
    speed[0] = speed[1]
    body = np.median(speed.mean(1))
    low = sites.reshape(len(sites), 2, 2, 3)[..., 1].min(2)
    slow = speed < np.maximum(s.contact_on_speed, s.plant_body_share * body)
    slower = speed <= speed[:, ::-1]           # the slower of the two feet
    planted = slow & (slower | (speed < s.contact_on_speed)) & (low < s.contact_off_height + 0.05)
    for _ in range(s.contact_dilate):   # a foot lands and lifts within a frame of what the speed shows
        planted[1:] |= planted[:-1] & (speed[1:] < 2 * s.contact_off_speed)
        planted[:-1] |= planted[1:] & (speed[:-1] < 2 * s.contact_off_speed)
    return np.repeat(planted, 2, axis=1).astype(np.float32)


class _Adam:
    """Adam (Kingma & Ba) with bias correction, as torch.optim.Adam computes it. Written out
    because creating a torch.optim optimiser imports torch._dynamo: ~3.6 s of start-up per
    capture process on this machine, more than the refinement itself."""

    def __init__(self, params, lr: float, betas=(0.9, 0.999), eps: float = 1e-8):
        import torch

        self.params, self.lr, self.b1, self.b2, self.eps, self.t = list(params), lr, betas[0], betas[1], eps, 0
        self.m = [torch.zeros_like(p) for p in self.params]
        self.v = [torch.zeros_like(p) for p in self.params]

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    def step(self, closure):
        import torch

        loss = closure()
        self.t += 1
        c1, c2 = 1 - self.b1 ** self.t, 1 - self.b2 ** self.t
        with torch.no_grad():
            for p, m, v in zip(self.params, self.m, self.v):
                if p.grad is None:
                    continue
                m.mul_(self.b1).add_(p.grad, alpha=1 - self.b1)
                v.mul_(self.b2).addcmul_(p.grad, p.grad, value=1 - self.b2)
                p.addcdiv_(m, (v / c2).sqrt_().add_(self.eps), value=-self.lr / c1)
        return loss


def _levels(parents) -> list:
    """[(joint ids, positions of their parents in the concatenation of earlier levels), ...] by tree depth."""
    depth = [0] * len(parents)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    order, out = [], []
    for d in range(max(depth) + 1):
        lv = np.array([j for j in range(len(parents)) if depth[j] == d])
        par = np.array([order.index(parents[j]) for j in lv]) if d else np.zeros(0, int)
        out.append((lv, par))
        order.extend(lv.tolist())
    return out


def _rodrigues(v):
    import torch

    theta = torch.sqrt((v * v).sum(-1, keepdim=True) + 1e-12)
    k = v / theta
    kx, ky, kz = k.unbind(-1)
    z = torch.zeros_like(kx)
    Kx = torch.stack([z, -kz, ky, kz, z, -kx, -ky, kx, z], -1).reshape(v.shape[:-1] + (3, 3))
    s, c = torch.sin(theta)[..., None], torch.cos(theta)[..., None]
    eye = torch.eye(3, dtype=v.dtype).expand(Kx.shape)
    return eye + s * Kx + (1 - c) * (Kx @ Kx)


def refine_person(person, track, cam_R, centres, K, fps: float, settings: RefineSettings = RefineSettings(),
                  progress=None):
    """The refined PersonResult (see the module docstring); ``info['refine']`` says what was done."""
    import torch

    from .. import progress as progress_mod
    from .floor import person_kinematics

    sink = progress_mod.ensure(progress)
    # timed after torch's import (a one-time cost of the process, ~3.5 s here, shared with the open solver)
    t_start, cpu_start = time.monotonic(), time.process_time()   # torch's threads count too
    s = settings
    threads = torch.get_num_threads()
    torch.set_num_threads(max(1, s.threads))
    try:
        F = person.n_frames
        ids = np.asarray(person.frame_ids)
        rest = skeleton.default_rest_joints() if person.rest_joints is None else np.asarray(person.rest_joints, np.float64)
        height = person_height(rest)
        _, _, sites0 = person_kinematics(person)
        contact = initial_contacts(sites0, fps, s, np.asarray(person.trans_world, np.float64))
        dt = torch.float32
        T = lambda a: torch.as_tensor(np.asarray(a, np.float64), dtype=dt)  # noqa: E731
        R0 = T(person.pose_world)                         # (F, 24, 3, 3) local, root in world
        x0 = T(person.trans_world)
        Rc, C, Km = T(np.asarray(cam_R)[ids]), T(np.asarray(centres)[ids]), T(K)
        offsets = T(skeleton.bone_offsets(rest))
        sk_scale = height / skeleton.DEFAULT_HEIGHT
        site_off = np.zeros((4, 3))
        default = skeleton.default_rest_joints()
        dsites = skeleton.default_sites()
        for k, name in enumerate(skeleton.CONTACT_NAMES):
            j = skeleton.SITE_PARENTS[name]
            site_off[k] = (dsites[k] - default[j]) * sk_scale
        site_off = T(site_off)
        head_off = T(head_points(height))
        # observations
        kp, kp_w, site_kp, site_w, foot_dir, foot_w, box = _observations(person, track, ids, s)
        kp, kp_w, site_kp, site_w, box = T(kp), T(kp_w), T(site_kp), T(site_w), T(box)
        foot_dir, foot_w = T(foot_dir), T(foot_w)
        c = T(contact)
        obs_uv = torch.cat([kp, site_kp], 1)
        joint_prior = torch.ones(24, dtype=dt)
        joint_prior[0] = s.root_prior_factor   # the solver's heading and lean are held harder
        size = (box * 200.0)[:, None, None]
        d_rot = torch.zeros(F, 24, 3, dtype=dt, requires_grad=True)
        d_x = torch.zeros(F, 3, dtype=dt, requires_grad=True)
        log_s = torch.zeros(1, dtype=dt, requires_grad=not s.fix_scale)
        params = [d_rot, d_x] + ([] if s.fix_scale else [log_s])
        opt = _Adam(params, lr=s.lr)
        parents = skeleton.PARENTS

        site_parents = [skeleton.SITE_PARENTS[n] for n in skeleton.CONTACT_NAMES]
        levels = _levels(parents)
        inverse = torch.as_tensor(np.argsort(np.concatenate([lv for lv, _ in levels])))

        def forward():
            local = R0 @ _rodrigues(d_rot)
            scale = torch.exp(log_s)
            off = offsets * scale
            G, P = [local[:, :1]], [(x0 + d_x)[:, None]]       # level 0: the root
            for lv, par in levels[1:]:                          # joints of one tree depth at once
                Gall, Pall = torch.cat(G, 1), torch.cat(P, 1)
                Gp = Gall[:, par]
                G.append(Gp @ local[:, lv])
                P.append(Pall[:, par] + (Gp @ off[lv][..., None])[..., 0])
            glob = torch.cat(G, 1)[:, inverse]
            pos = torch.cat(P, 1)[:, inverse]
            sites = pos[:, site_parents] + (glob[:, site_parents] @ (site_off * scale)[..., None])[..., 0]
            return local, glob, pos, sites, scale

        # Fast path (``upper_body`` off): only the root and the legs turn; the spine, arms and head
        # ride rigidly on the pelvis (their 2D points still steer the root), so each step runs
        # four levels of forward kinematics instead of nine.
        free = np.array([0, 1, 2, 4, 5, 7, 8, 10, 11])
        upper = np.array([j for j in range(24) if j not in free])
        G0, P0 = skeleton.forward_kinematics(np.asarray(person.pose_world, np.float64), rest,
                                             np.asarray(person.trans_world, np.float64))
        root0_t = np.swapaxes(G0[:, 0], 1, 2)
        rel_u = T(np.einsum("fij,fuj->fui", root0_t, P0[:, upper] - P0[:, :1]))
        q_u = T(root0_t[:, None] @ G0[:, upper])
        fast_levels = [(np.array([1, 2]), [0, 0]), (np.array([4, 5]), [1, 2]), (np.array([7, 8]), [3, 4]),
                       (np.array([10, 11]), [5, 6])]   # parents' positions in the running concatenation
        fast_order = np.concatenate([[0], *[lv for lv, _ in fast_levels], upper])
        fast_inverse = torch.as_tensor(np.argsort(fast_order))
        free_t, upper_t = torch.as_tensor(free), torch.as_tensor(upper)
        local_inverse = torch.as_tensor(np.argsort(np.concatenate([free, upper])))
        R0_free, R0_upper = R0[:, free_t], R0[:, upper_t]

        def forward_fast():
            # the upper body's corrections stay zero (their gradient is zero, Adam leaves them)
            local_free = R0_free @ _rodrigues(d_rot[:, free_t])    # root, hips, knees, ankles, feet
            local = torch.cat([local_free, R0_upper], 1)[:, local_inverse]
            scale = torch.exp(log_s)
            off = offsets * scale
            root_R, root_x = local_free[:, 0], x0 + d_x
            G, P = [root_R[:, None]], [root_x[:, None]]
            for k, (lv, par) in enumerate(fast_levels):
                Gall, Pall = torch.cat(G, 1), torch.cat(P, 1)
                Gp = Gall[:, par]
                G.append(Gp @ local_free[:, 1 + 2 * k:3 + 2 * k])
                P.append(Pall[:, par] + (Gp @ off[lv][..., None])[..., 0])
            G.append(root_R[:, None] @ q_u)
            P.append(root_x[:, None] + torch.einsum("fij,fuj->fui", root_R, rel_u * scale))
            glob = torch.cat(G, 1)[:, fast_inverse]
            pos = torch.cat(P, 1)[:, fast_inverse]
            sites = pos[:, site_parents] + (glob[:, site_parents] @ (site_off * scale)[..., None])[..., 0]
            return local, glob, pos, sites, scale

        if not s.upper_body:
            forward = forward_fast  # noqa: F811

        def project(p):  # (F, N, 3) world → (F, N, 2) pixels
            cam = torch.einsum("fij,fnj->fni", Rc, p - C[:, None])
            z = cam[..., 2:3].clamp(min=0.05)
            return (cam[..., :2] / z) * torch.stack([Km[0, 0], Km[1, 1]]) + torch.stack([Km[0, 2], Km[1, 2]]), cam

        def gmof(r2, sigma2):
            return r2 / (r2 + sigma2)

        losses = {}

        def loss_fn():
            local, glob, pos, sites, scale = forward()
            face = pos[:, 15:16] + torch.einsum("fij,nj->fni", glob[:, 15], head_off * scale)
            coco = torch.cat([face, pos[:, list(COCO_BODY_JOINTS)]], 1)
            uv, _ = project(torch.cat([coco, sites], 1))
            r = gmof((((uv - obs_uv) / size) ** 2).sum(-1), s.reproj_sigma ** 2)
            l_rep = (kp_w * r[:, :17]).sum() / kp_w.sum().clamp(min=1)
            l_site = (site_w * r[:, 17:]).sum() / site_w.sum().clamp(min=1)
            # foot direction heel → toe in the camera frame vs MediaPipe's
            v = torch.einsum("fij,fnj->fni", Rc, sites[:, 1::2] - sites[:, 0::2])
            fd = v / v.norm(dim=-1, keepdim=True).clamp(min=1e-6)
            l_dir = (foot_w * (1 - (fd * foot_dir).sum(-1))).sum() / foot_w.sum().clamp(min=1)
            acc = pos[2:] - 2 * pos[1:-1] + pos[:-2] if F > 2 else pos[:0]
            l_smooth = (acc ** 2).sum(-1).mean() if F > 2 else pos.sum() * 0
            vel = sites[1:] - sites[:-1]
            both = c[1:] * c[:-1]
            l_still = (both * (vel ** 2).sum(-1)).sum() / both.sum().clamp(min=1)
            l_floor = (c * sites[..., 1] ** 2).sum() / c.sum().clamp(min=1)
            l_pen = (torch.relu(-sites[..., 1]) ** 2).mean()
            l_pose = ((d_rot ** 2).sum(-1) * joint_prior).mean()
            l_trans = (d_x ** 2).sum(-1).mean()
            l_scale = (log_s ** 2).sum()
            total = (s.reproj_weight * l_rep + s.site_reproj_weight * l_site + s.foot_dir_weight * l_dir
                     + s.smooth_weight * l_smooth + s.contact_still_weight * l_still
                     + s.contact_floor_weight * l_floor + s.penetration_weight * l_pen
                     + s.pose_prior_weight * l_pose + s.trans_prior_weight * l_trans + s.scale_prior_weight * l_scale)
            losses.update(reproj=l_rep, sites=l_site, foot_dir=l_dir, smooth=l_smooth, still=l_still,
                          floor=l_floor, penetration=l_pen)
            return total

        first = None
        evals = [0]

        def closure():
            nonlocal first
            opt.zero_grad()
            loss = loss_fn()
            if first is None:
                first = {k: float(v.detach()) for k, v in losses.items()}
            loss.backward()
            evals[0] += 1
            if evals[0] % 20 == 0:
                sink.update("refine", min(evals[0], s.iterations), s.iterations, f"person {person.track_id}")
            return loss

        if s.optimizer == "lbfgs":
            opt = torch.optim.LBFGS(params, lr=1.0, max_iter=s.iterations, max_eval=s.iterations,
                                    history_size=20, line_search_fn="strong_wolfe", tolerance_grad=1e-9,
                                    tolerance_change=1e-12)
            opt.step(closure)
        else:
            for _ in range(s.iterations):
                opt.step(closure)
        with torch.no_grad():
            loss_fn()
            local, glob, pos, sites, scale = forward()
        last = {k: float(v) for k, v in losses.items()}
        pose_world = local.numpy().astype(np.float64)
        trans_world = pos[:, 0].numpy().astype(np.float64)
        joints_world = pos.numpy().astype(np.float64)
        sites_np = sites.numpy().astype(np.float64)
        scale = float(scale)
    finally:
        torch.set_num_threads(threads)
    cam_R_rows = np.asarray(cam_R, np.float64)[ids]
    pose_cam = pose_world.copy()
    pose_cam[:, 0] = cam_R_rows @ pose_world[:, 0]
    trans_cam = np.einsum("fij,fj->fi", cam_R_rows, trans_world - np.asarray(centres, np.float64)[ids])
    new_contact = hysteresis_contacts(sites_np, fps, s)
    elapsed, cpu = time.monotonic() - t_start, time.process_time() - cpu_start
    info = dict(person.info)
    info["refine"] = {"scale": round(scale, 4), "height_m": round(height * scale, 3), "iterations": evals[0], "optimizer": s.optimizer,
                      "loss_start": {k: round(v, 6) for k, v in first.items()},
                      "loss_end": {k: round(v, 6) for k, v in last.items()},
                      "contact_share": round(float(new_contact.mean()), 3),
                      "ms_per_frame": round(1000.0 * elapsed / max(F, 1), 2),
                      "cpu_ms_per_frame": round(1000.0 * cpu / max(F, 1), 2)}
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    return replace(person, pose_world=f32(pose_world), pose_cam=f32(pose_cam), trans_world=f32(trans_world),
                   trans_cam=f32(trans_cam), joints_world=f32(joints_world), rest_joints=f32(rest * scale),
                   contact=f32(new_contact), info=info)


def _observations(person, track, ids, s: RefineSettings):
    """Keypoints, weights, heel/toe pixels + weights, foot directions + weights, box sizes per row."""
    F = len(ids)
    kp = np.zeros((F, 17, 2))
    kp_w = np.zeros((F, 17))
    site_kp = np.zeros((F, 4, 2))
    site_w = np.zeros((F, 4))
    foot_dir = np.zeros((F, 2, 3))
    foot_dir[..., 2] = 1.0
    foot_w = np.zeros((F, 2))
    box = np.ones(F)
    rows = None
    if track is not None:
        tids = np.asarray(track.frame_ids)
        pos = np.searchsorted(tids, ids)
        pos = np.clip(pos, 0, len(tids) - 1)
        ok = tids[pos] == ids
        rows = (pos, ok)
    source_kp = None
    if rows is not None:
        pos, ok = rows
        source_kp = np.zeros((F, 17, 3))
        source_kp[ok] = np.asarray(track.keypoints, np.float64)[pos[ok]]
        if getattr(track, "bbox", None) is not None:
            box[ok] = np.asarray(track.bbox, np.float64)[pos[ok], 2]
        lm2 = getattr(track, "landmarks_2d", None)
        if lm2 is not None:
            lm2 = np.asarray(lm2, np.float64)[pos[ok]]
            site_kp[ok] = lm2[:, SITE_LANDMARKS, :2]
            site_w[ok] = np.where(lm2[:, SITE_LANDMARKS, 2] > s.keypoint_threshold, lm2[:, SITE_LANDMARKS, 2], 0.0)
        lmw = getattr(track, "landmarks_world", None)
        if lmw is not None:
            lmw = np.asarray(lmw, np.float64)[pos[ok]]
            for i, (heel, toe) in enumerate(((29, 31), (30, 32))):
                v = lmw[:, toe, :3] - lmw[:, heel, :3]
                norm = np.linalg.norm(v, axis=-1, keepdims=True)
                good = (norm[:, 0] > 1e-4) & (np.minimum(lmw[:, toe, 3], lmw[:, heel, 3]) > s.keypoint_threshold)
                idx = np.flatnonzero(ok)
                foot_dir[idx[good], i] = (v / np.maximum(norm, 1e-9))[good]
                foot_w[idx[good], i] = 1.0
    elif person.keypoints_2d is not None:
        source_kp = np.asarray(person.keypoints_2d, np.float64)
        if person.bbox is not None:
            box = np.asarray(person.bbox, np.float64)[:, 2]
    if source_kp is not None:
        kp = source_kp[..., :2]
        kp_w = np.where(source_kp[..., 2] > s.keypoint_threshold, source_kp[..., 2], 0.0)
        kp_w[:, :5] *= s.face_weight
    box = np.where(box > 1e-3, box, 1.0)
    return kp, kp_w, site_kp, site_w, foot_dir, foot_w, box
