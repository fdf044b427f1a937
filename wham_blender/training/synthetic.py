"""Synthetic training and evaluation sequences from mocap, made on the fly (WHAM Sup. Mat. A).

A motion (the default skeleton's local rotations, pelvis path, COCO-17 joint positions and
heel/toe sites, y-up metres, see ``wham_blender.cmu_retarget``) is turned into what the network
sees and what it should predict:

1. **Window and speed**: 82 frames (1 initialisation frame + 81 network frames) sampled from the
   clip at a random play speed in [0.5, 1.5] (positions interpolated linearly, rotations linearly
   in 6D then re-orthonormalised, as WHAM's sequence augmentor does).
2. **Random yaw**: the whole motion is turned about the vertical axis by U[0, 2π).
3. **Virtual camera** with the official augmentor's distributions (constants below): a random
   yaw, pitch ~ N(0, π/8), roll ~ N(0, π/36); the subject placed at depth U[2, 12] m with lateral
   offsets N(0, 0.25·half-width); with probability 0.75 the camera moves: its final rotation is the
   first one times a rotation vector ~ N(0, (π/8, π/4, π/8)) and its final offset ~ N(0, 1 m) per
   axis, in-betweened by a jittered linear interpolation. Deviation, on purpose: the subject's
   pelvis is kept inside the image (our tracks exist only where a detector sees the person), where
   the official code only keeps it within a wider field of view.
4. **2D keypoints**: camera-frame COCO joints plus noise (per-clip bias, per-frame jitter and rare
   large peaks, all in metres before projection as the official augmentor does), projected with a
   pinhole of focal √(W²+H²) at a random image size (landscape, portrait, square). Keypoints are
   masked with probability 0.15 per joint and frame, propagated down the limb chains (a masked
   elbow hides its wrist), and whenever they fall outside the image. Masked keypoints get a score
   below 0.3.
5. **Inputs** exactly as the pipeline builds them (``wham_blender.keypoints``, spec §3.2): bbox
   from the confident keypoints (×1.2, median-filtered over time), keypoints normalised by the
   bbox, the CLIFF bbox vector; camera
   angular velocity from the virtual camera (previous → current frame, ×30).
6. **Targets**: camera-frame local pose, pelvis-centred 3D COCO joints, pelvis translation in the
   camera and its weak-perspective camera, y-down world root orientation, ego-frame root velocity,
   world trajectory, soft contact labels (spec §7).

Training windows can also be mirrored, played on another body (stature and bone lengths),
filmed with another focal length, lose the person for a few frames, and be balanced by speed
(``SyntheticSettings``' issue-19 fields; off by default).

The initialisation frame is either the truth with noise (the body pose rotated per joint by
N(0, 0.1 rad), the root by N(0, 0.15 rad), 3D joints ±2 cm) or, with probability ``blind_init``,
the "blind" initialisation the solver's first pass uses (see ``open_model.blind_init``). Either
way the world root of that frame is its camera-frame root turned into the world by the first
camera rotation, as the solver builds it.
"""
from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..body import skeleton
from ..body.kinematics import contact_labels
from ..errors import InputError

Y_DOWN = np.diag([1.0, -1.0, -1.0])
# Parent of each COCO keypoint for mask propagation (-1: masked only on its own).
COCO_MASK_PARENTS = (-1, 0, 0, 1, 2, -1, -1, 5, 6, 7, 8, -1, -1, 11, 12, 13, 14)
IMAGE_SIZES = ((1920, 1080), (1080, 1920), (1000, 1000))
NETWORK_FPS = 30.0
MIN_BOX_SCALE = 0.05  # bbox s = size / 200: 10 pixels


@dataclass(frozen=True)
class SyntheticSettings:
    """Every distribution of the generator (defaults: the paper's where it states them)."""

    window: int = 81                 # network frames; one more frame is the initialisation
    speed_min: float = 0.5
    speed_max: float = 1.5
    # camera (official CameraAugmentor constants)
    pitch_std: float = np.pi / 8
    roll_std: float = np.pi / 36
    depth_min: float = 2.0
    depth_span: float = 10.0
    lateral_std: float = 0.25
    motion_prob: float = 0.75
    move_rot_std: tuple = (np.pi / 8, np.pi / 4, np.pi / 8)
    move_trans_std: float = 1.0
    interp_noise: float = 0.2
    in_frame: float = 0.9            # pelvis kept within this fraction of the half-image
    # keypoint noise, metres in the camera frame before projection
    bias_std: float = 0.015
    jitter_std: float = 0.008
    peak_prob: float = 0.005
    peak_std: float = 0.08
    mask_prob: float = 0.15
    # initialisation frame
    blind_init: float = 0.5
    init_pose_std: float = 0.1
    init_root_std: float = 0.15
    init_kp_std: float = 0.02
    # windows whose mean horizontal pelvis speed is below 0.1 m/s are kept with this probability
    # (redrawn otherwise): 19 % of the 45 clips' windows are still (docs/training.md, Diagnosis)
    still_keep: float = 1.0
    # 0..1: windows are accepted so that the shares of the speed bins SPEED_BINS move from the
    # corpus's (0) to equal shares (1). The 45 clips' windows are 19 % still and have a median
    # pelvis speed of 0.21 m/s, the held-out walks 1.0 m/s (docs/training.md, Diagnosis).
    speed_balance: float = 0.0
    # --- augmentations of issue 19 (defaults off so the shipped run reproduces; the library
    # config wham_blender/models/open_wham_library.json turns them on) ---
    mirror_prob: float = 0.0         # window mirrored left ↔ right (x → −x, sides swapped)
    height_min: float = 1.70         # stature drawn uniformly in [height_min, height_max] metres
    height_max: float = 1.70
    bone_std: float = 0.0            # per-bone length factor N(1, bone_std), the same on both sides
    focal_min: float = 1.0           # focal = √(W²+H²) × log-uniform [focal_min, focal_max]
    focal_max: float = 1.0
    dropout_prob: float = 0.0        # per window: detector misses (every keypoint masked) ...
    dropout_max: int = 15            # ... in 1–3 runs of 1..dropout_max frames
    # --- MediaPipe's measured noise (bench/keypoint_noise.py; defaults off, as above) ---
    slow_std: float = 0.0            # temporally correlated error (m): white noise smoothed by a
    slow_sigma: float = 2.0          # ... Gaussian of this many frames, rescaled to slow_std
    leg_jitter: float = 1.0          # jitter multiplier on the knees and ankles (COCO 13–16)
    swap_prob: float = 0.0           # per frame: a run of left ↔ right knee + ankle swaps starts ...
    swap_max: int = 8                # ... lasting 1..swap_max frames
    # --- a camera operator who follows the subject (real footage's most common camera; off) ---
    follow_prob: float = 0.0         # per window: the camera pans and tilts to keep the pelvis where it began
    follow_smooth: float = 4.0       # ... aiming at the pelvis path smoothed over this many frames (σ)
    follow_error: float = 0.01       # ... with a slowly wandering aim error of this std (rad)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict) -> "SyntheticSettings":
        """The inverse of :meth:`to_dict` (a config's ``synthetic`` block; JSON lists back to tuples)."""
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


@dataclass(frozen=True)
class MotionArrays:
    """One clip as the generator needs it (y-up world, metres).

    local_rot (N, 24, 3, 3), root_pos (N, 3) pelvis, coco (N, 17, 3), sites (N, 4, 3),
    joints (N, 24, 3), rest_joints (24, 3), fps.
    """

    name: str
    fps: float
    local_rot: np.ndarray
    root_pos: np.ndarray
    coco: np.ndarray
    sites: np.ndarray
    joints: np.ndarray
    rest_joints: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(len(self.root_pos))

    @classmethod
    def from_motion(cls, motion) -> "MotionArrays":
        """From a ``cmu_retarget.SkeletonMotion`` (or anything with the same attributes)."""
        return cls(name=str(motion.name), fps=float(motion.fps),
                   local_rot=np.asarray(motion.local_rot, np.float64), root_pos=np.asarray(motion.root_pos, np.float64),
                   coco=np.asarray(motion.coco, np.float64), sites=np.asarray(motion.sites, np.float64),
                   joints=np.asarray(motion.joints, np.float64), rest_joints=np.asarray(motion.rest_joints, np.float64))


def corpus_hash(motions: list[MotionArrays]) -> str:
    """SHA-256 over the clips' names and arrays (rounded to 0.1 mm / 1e-6), order-independent."""
    digest = hashlib.sha256()
    for m in sorted(motions, key=lambda m: m.name):
        digest.update(m.name.encode())
        digest.update(np.round(m.local_rot, 6).astype(np.float32).tobytes())
        digest.update(np.round(m.root_pos, 4).astype(np.float32).tobytes())
    return digest.hexdigest()


# ------------------------------------------------------------------------------ helpers
def _rot6d(R: np.ndarray) -> np.ndarray:
    return R[..., :2, :].reshape(*R.shape[:-2], 6)


def _from_6d(d: np.ndarray) -> np.ndarray:
    a1, a2 = d[..., :3], d[..., 3:]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    a2 = a2 - np.sum(b1 * a2, -1, keepdims=True) * b1
    b2 = a2 / np.linalg.norm(a2, axis=-1, keepdims=True)
    return np.stack((b1, b2, np.cross(b1, b2)), -2)


def _angvel(R_prev: np.ndarray, R_cur: np.ndarray) -> np.ndarray:
    rel = R_prev @ np.swapaxes(R_cur, -1, -2)
    return (_rot6d(rel) - np.array([1.0, 0, 0, 0, 1.0, 0])) * NETWORK_FPS


def resample(m: MotionArrays, times: np.ndarray) -> dict:
    """Motion at fractional source-frame indices ``times`` (T,) (linear / 6D-linear)."""
    i0 = np.clip(np.floor(times).astype(int), 0, m.n_frames - 1)
    i1 = np.clip(i0 + 1, 0, m.n_frames - 1)
    a = (times - i0)[:, None]

    def lerp(x):
        shape = (-1,) + (1,) * (x.ndim - 1)
        return x[i0] * (1 - a.reshape(shape)) + x[i1] * a.reshape(shape)

    rot = _from_6d(lerp(_rot6d(m.local_rot)))
    return {"local_rot": rot, "root_pos": lerp(m.root_pos), "coco": lerp(m.coco),
            "sites": lerp(m.sites), "joints": lerp(m.joints)}


def _noisy_interpolation(rng, start: np.ndarray, end: np.ndarray, n: int, noise: float) -> np.ndarray:
    """Values from ``start`` to ``end`` over n frames on a jittered linear schedule, (n, D)."""
    lin = np.linspace(0.0, 1.0, n)
    if n > 2:
        step = lin[1] - lin[0]
        jitter = rng.uniform(-noise * step, noise * step, size=(n - 2, start.size))
        sched = np.repeat(lin[:, None], start.size, axis=1)
        sched[1:-1] += jitter
    else:
        sched = np.repeat(lin[:, None], start.size, axis=1)
    return start[None] + sched * (end - start)[None]


# ------------------------------------------------------------------------------ camera
def virtual_camera(rng: np.random.Generator, pelvis_up: np.ndarray, width: int, height: int,
                   settings: SyntheticSettings = SyntheticSettings(),
                   focal: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A virtual camera following the official augmentor's distributions.

    Args:
        pelvis_up: (T, 3) y-up world pelvis path.
    Returns:
        R (T, 3, 3) y-up-world-to-camera rotations, t (T, 3): x_cam = R x + t.
    """
    T = len(pelvis_up)
    focal = float(np.hypot(width, height)) if focal is None else float(focal)
    yaw = rng.uniform(0, 2 * np.pi)
    pitch = rng.normal(scale=settings.pitch_std)
    roll = rng.normal(scale=settings.roll_std)
    R0_down = (Rotation.from_rotvec([0, 0, roll]) * Rotation.from_rotvec([pitch, 0, 0])
               * Rotation.from_rotvec([0, yaw, 0])).as_matrix()
    depth = rng.uniform() * settings.depth_span + settings.depth_min
    half = width * depth / focal / 2.0
    place = np.array([rng.normal(scale=settings.lateral_std) * half,
                      rng.normal(scale=settings.lateral_std) * half, depth])
    pel_down = pelvis_up @ Y_DOWN.T
    t0 = place - R0_down @ pel_down[0]
    R_down = np.repeat(R0_down[None], T, 0)
    t = np.repeat(t0[None], T, 0)
    if settings.follow_prob > 0 and rng.uniform() < settings.follow_prob:
        centre = -R0_down.T @ t0
        R_down = _follow(rng, R0_down, centre, pel_down, settings)
        t = -np.einsum("tij,j->ti", R_down, centre)
        for _ in range(4):                     # step back along the first view; the centre stays one point
            pushed = _keep_in_frame(R_down, t, pel_down, width, height, focal, settings)
            if np.array_equal(pushed, t):
                break
            centre = centre - R0_down.T @ (pushed[0] - t[0]) * 1.5
            R_down = _follow(rng, R0_down, centre, pel_down, settings)
            t = -np.einsum("tij,j->ti", R_down, centre)
        return R_down @ Y_DOWN, t
    if rng.uniform() < settings.motion_prob:
        Rf = R0_down @ Rotation.from_rotvec(rng.normal(scale=settings.move_rot_std)).as_matrix()
        R_down = _from_6d(_noisy_interpolation(rng, _rot6d(R0_down), _rot6d(Rf), T, settings.interp_noise))
        end = rng.normal(scale=settings.move_trans_std, size=3)
        t = t + _noisy_interpolation(rng, np.zeros(3), end, T, settings.interp_noise)
    t = _keep_in_frame(R_down, t, pel_down, width, height, focal, settings)
    return R_down @ Y_DOWN, t


def _follow(rng, R0: np.ndarray, centre: np.ndarray, pel_down: np.ndarray, settings: SyntheticSettings) -> np.ndarray:
    """(T, 3, 3) y-down rotations of a camera standing at ``centre`` that pans (about the vertical)
    and tilts to keep the smoothed pelvis where it was in the first frame, with a slow aim error."""
    from scipy.ndimage import gaussian_filter1d

    T = len(pel_down)
    aim = pel_down
    if T > 1 and settings.follow_smooth > 0:   # odd extension at the ends: a straight walk is aimed at without lag
        pad = min(T - 1, int(3 * settings.follow_smooth) + 1)
        ext = np.concatenate((2 * pel_down[0] - pel_down[pad:0:-1], pel_down, 2 * pel_down[-1] - pel_down[-2:-pad - 2:-1]))
        aim = gaussian_filter1d(ext, settings.follow_smooth, axis=0, mode="nearest")[pad:pad + T]
    w = aim - centre
    azimuth = np.arctan2(w[:, 0], w[:, 2])
    elevation = np.arctan2(-w[:, 1], np.linalg.norm(w[:, [0, 2]], axis=-1))
    pan = -(np.unwrap(azimuth) - azimuth[0])
    tilt = elevation[0] - elevation
    if settings.follow_error > 0:
        err = slow_noise(rng, T, settings.follow_error, 10.0)[:, 0, :2]
        pan, tilt = pan + err[:, 0], tilt + err[:, 1]
    horizontal = np.array([w[0, 2], 0.0, -w[0, 0]]) / max(float(np.linalg.norm(w[0, [0, 2]])), 1e-9)
    turn = Rotation.from_rotvec(np.stack((np.zeros(T), pan, np.zeros(T)), -1))
    lift = Rotation.from_rotvec(horizontal[None] * tilt[:, None])
    return R0 @ (lift * turn).as_matrix()


def _keep_in_frame(R, t, pel_down, width, height, focal, settings):
    """Push the camera back so the pelvis stays ≥ 1 m away and inside the image."""
    cam = np.einsum("tij,tj->ti", R, pel_down) + t
    if cam[:, 2].min() < 0.5:
        t = t + np.array([0, 0, 1.0 - cam[:, 2].min()])
        cam = np.einsum("tij,tj->ti", R, pel_down) + t
    limit = np.array([width, height]) / 2.0 / focal * settings.in_frame
    ratio = np.abs(cam[:, :2] / cam[:, 2:3]) / limit
    if ratio.max() > 1.0:
        i, axis = np.unravel_index(np.argmax(ratio), ratio.shape)
        need = abs(cam[i, axis]) / limit[axis]
        t = t + np.array([0, 0, need - cam[i, 2]])
    return t


# ---------------------------------------------------------------------------- keypoints
LEG_POINTS = np.array([13, 14, 15, 16])   # COCO-17 knees and ankles (left, right, left, right)


def keypoint_noise(rng, coco_cam: np.ndarray, settings: SyntheticSettings = SyntheticSettings()) -> np.ndarray:
    """Bias + jitter + rare peaks added to camera-frame keypoints (T, 17, 3), metres.

    With the measured-noise fields on, also a temporally correlated error, stronger jitter on the
    knees and ankles and runs of left/right leg swaps (MediaPipe's failure when the legs cross);
    with them off no extra random numbers are drawn, so older runs reproduce bit for bit.
    """
    T = len(coco_cam)
    bias = rng.normal(scale=settings.bias_std, size=(1, 17, 3))
    jit = rng.normal(scale=settings.jitter_std, size=(T, 17, 3))
    if settings.leg_jitter != 1.0:
        jit[:, LEG_POINTS] *= settings.leg_jitter
    peaks = (rng.uniform(size=(T, 17, 1)) < settings.peak_prob) * rng.normal(scale=settings.peak_std, size=(T, 17, 3))
    noisy = coco_cam + bias + jit + peaks
    if settings.slow_std > 0:
        noisy = noisy + slow_noise(rng, T, settings.slow_std, settings.slow_sigma)
    if settings.swap_prob > 0:
        swapped = leg_swaps(rng, T, settings.swap_prob, settings.swap_max)
        noisy[np.ix_(swapped, LEG_POINTS)] = noisy[np.ix_(swapped, LEG_POINTS[[1, 0, 3, 2]])]
    return noisy


def slow_noise(rng, T: int, std: float, sigma: float) -> np.ndarray:
    """(T, 17, 3) correlated error: white noise smoothed over ``sigma`` frames, std ``std``."""
    from scipy.ndimage import gaussian_filter1d

    white = rng.normal(size=(T, 17, 3))
    smooth = gaussian_filter1d(white, sigma, axis=0, mode="reflect")
    return smooth * (std / float(np.sqrt(np.sum(_gauss_kernel(sigma) ** 2))))


def _gauss_kernel(sigma: float) -> np.ndarray:
    """The weights scipy's gaussian_filter1d uses (truncate 4), whose L2 norm is the std a smoothing
    of unit white noise leaves. Written out rather than read off a filtered impulse, which differs in
    the last bit and would change the recorded runs' windows."""
    r = int(4.0 * sigma + 0.5)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    return k / k.sum()


def leg_swaps(rng, T: int, p: float, longest: int) -> np.ndarray:
    """(T,) bool: frames whose left and right knees and ankles are swapped (runs of 1..longest)."""
    out = np.zeros(T, bool)
    for start in np.flatnonzero(rng.uniform(size=T) < p):
        out[start:start + int(rng.integers(1, longest + 1))] = True
    return out


def keypoint_mask(rng, T: int, p: float) -> np.ndarray:
    """(T, 17) bool, True = missing: Bernoulli(p) per joint and frame, propagated to children."""
    mask = rng.uniform(size=(T, 17)) < p
    for child, parent in enumerate(COCO_MASK_PARENTS):
        if parent >= 0:
            mask[:, child] |= mask[:, parent]
    return mask


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pinhole projection (..., 3) → (..., 2) pixels."""
    z = np.maximum(points_cam[..., 2:3], 1e-3)
    uv = points_cam[..., :2] / z
    return uv * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])


def bbox_from_keypoints(kp: np.ndarray, fps: float = NETWORK_FPS) -> np.ndarray:
    """The demo's track bbox (T, 3) = (cx, cy, size/200) from keypoints (T, 17, 3).

    ``keypoints.keypoint_boxes`` (confident joints × 1.2) then the pipeline's zero-padded median
    filter (``keypoints.smooth_boxes``); a frame without any confident
    joint uses all its joints; boxes are at least ``MIN_BOX_SCALE`` (10 px).
    """
    from ..people.keypoints import CONF_THRESHOLD, keypoint_boxes, smooth_boxes

    kp = np.array(kp, dtype=np.float32)
    sparse = (kp[..., 2] > CONF_THRESHOLD).sum(-1) < 2
    if sparse.any():
        kp[sparse, :, 2] = 1.0
    boxes = keypoint_boxes(kp).astype(np.float64)
    boxes[:, 2] = np.maximum(boxes[:, 2], MIN_BOX_SCALE)
    return smooth_boxes(boxes, fps)


def normalise_keypoints(kp: np.ndarray, bbox: np.ndarray, width: int, height: int) -> np.ndarray:
    """The 37-d network input per frame (spec §3.2), via ``keypoints.normalise_keypoints``."""
    from ..people.keypoints import normalise_keypoints as normalise

    return normalise(np.asarray(kp, np.float32), bbox, width, height)[0].astype(np.float64)


# ------------------------------------------------------------------------------ sequence
def synthesize(motion: dict, rng: np.random.Generator, settings: SyntheticSettings = SyntheticSettings(),
               image_size: tuple[int, int] | None = None, rest_joints: np.ndarray | None = None,
               yaw: float | None = None, augment: bool = False) -> dict:
    """One synthetic sequence from resampled motion arrays (T = init frame + network frames).

    Args:
        motion: dict from :func:`resample` (y-up world, 30 fps).
        rng: the random generator (its state decides everything).
        augment: also draw the focal spread and detector dropouts of ``settings`` (training
            windows; the benchmark's sequences keep f = √(W²+H²) and no dropouts).
    Returns:
        dict of numpy arrays; per-frame entries cover the T−1 network frames, ``init_*`` the first.
    """
    T = len(motion["root_pos"])
    if T < 2:
        raise InputError("a synthetic sequence needs at least 2 frames")
    W, H = image_size if image_size is not None else IMAGE_SIZES[rng.integers(len(IMAGE_SIZES))]
    f = float(np.hypot(W, H))
    if augment and settings.focal_max > settings.focal_min:
        f *= float(np.exp(rng.uniform(np.log(settings.focal_min), np.log(settings.focal_max))))
    K = np.array([[f, 0, W / 2.0], [0, f, H / 2.0], [0, 0, 1.0]])

    theta = rng.uniform(0, 2 * np.pi) if yaw is None else yaw
    Ry = Rotation.from_rotvec([0, theta, 0]).as_matrix()
    rot = motion["local_rot"].copy()
    rot[:, 0] = Ry @ rot[:, 0]
    turn = lambda p: p @ Ry.T  # noqa: E731
    pelvis, coco, sites, joints = (turn(motion[k]) for k in ("root_pos", "coco", "sites", "joints"))

    R, tvec = virtual_camera(rng, pelvis, W, H, settings, focal=f)
    to_cam = lambda p: np.einsum("tij,t...j->t...i", R, p) + tvec.reshape(T, *([1] * (p.ndim - 2)), 3)  # noqa: E731
    coco_cam, pel_cam, joints_cam = to_cam(coco), to_cam(pelvis), to_cam(joints)

    noisy = keypoint_noise(rng, coco_cam, settings)
    uv = project(noisy, K)
    mask = keypoint_mask(rng, T, settings.mask_prob)
    outside = (uv[..., 0] < 0) | (uv[..., 0] >= W) | (uv[..., 1] < 0) | (uv[..., 1] >= H) | (noisy[..., 2] < 0.1)
    mask |= outside
    if augment:
        mask |= detector_dropouts(rng, T, settings)[:, None]
    score = np.where(mask, rng.uniform(0.0, 0.25, size=mask.shape), rng.uniform(0.5, 1.0, size=mask.shape))
    kp2d = np.concatenate((uv, score[..., None]), -1)
    bbox = bbox_from_keypoints(kp2d).astype(np.float64)
    x = normalise_keypoints(kp2d, bbox, W, H)

    root_world_up = rot[:, 0]
    root_cam = R @ root_world_up
    pose_cam = rot.copy()
    pose_cam[:, 0] = root_cam
    root_down = Y_DOWN @ root_world_up
    vel = np.einsum("tji,tj->ti", root_world_up[:-1], pelvis[1:] - pelvis[:-1])
    trans_world = (pelvis[1:] - pelvis[0]) @ Y_DOWN.T
    kp3d = coco_cam - pel_cam[:, None]

    init_pose, init_kp3d, blind = _init_frame(rng, pose_cam[0], kp3d[0], settings)
    # The world root of the initialisation frame as the solver builds it: the camera-frame init
    # root (noisy truth, or the blind guess facing the camera) turned into the world by the first
    # camera rotation, so Γc Γwᵀ of the init frame is that camera rotation in both cases.
    init_root = Y_DOWN @ R[0].T @ init_pose[0]
    rest = motion.get("rest_joints") if rest_joints is None else rest_joints
    out = {
        "x": x[1:], "mask": mask[1:], "kp2d": kp2d[1:], "bbox": bbox[1:],
        "init_kp": np.concatenate((init_kp3d.reshape(-1), x[0])), "init_pose": _rot6d(init_pose),
        "init_root": _rot6d(init_root), "init_root_true": _rot6d(root_down[0]), "blind": np.array(blind),
        "cam_angvel": _angvel(R[:-1], R[1:]), "focal": np.array(f), "res": np.array([W, H], float),
        "K": K, "cam_R": R[1:], "cam_t": tvec[1:], "cam_R_init": R[0],
        "pose_cam": pose_cam[1:], "kp3d": kp3d[1:], "joints_cam": joints_cam[1:] - pel_cam[1:, None],
        "trans_cam": pel_cam[1:], "root_world": root_down[1:], "vel": vel, "trans_world": trans_world,
        "contact": contact_labels(sites, NETWORK_FPS)[1:],
        "world_joints": joints[1:], "world_sites": sites[1:], "world_pelvis": pelvis[1:],
        "world_root_up": root_world_up[1:], "world_coco": coco[1:],
    }
    if rest is not None:
        out["offsets"] = skeleton.bone_offsets(np.asarray(rest))
    return out


def _init_frame(rng, pose0: np.ndarray, kp0: np.ndarray, settings: SyntheticSettings):
    """Initialisation pose (24, 3, 3) and 3D keypoints (17, 3): noisy truth or blind."""
    if rng.uniform() < settings.blind_init:
        pose = np.repeat(np.eye(3)[None], 24, 0)
        pose[0] = np.diag([1.0, -1.0, -1.0])
        return pose, np.zeros((17, 3)), True
    std = np.full((24, 1), settings.init_pose_std)
    std[0] = settings.init_root_std
    noise = Rotation.from_rotvec(rng.normal(size=(24, 3)) * std).as_matrix()
    return pose0 @ noise, kp0 + rng.normal(scale=settings.init_kp_std, size=kp0.shape), False


# ------------------------------------------------------------------------------ augmentation
# SMPL joint ↔ its mirror partner; COCO-17 and heel/toe sites the same.
SMPL_MIRROR = (0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20, 23, 22)
COCO_MIRROR = (0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15)
SITE_MIRROR = (2, 3, 0, 1)
MIRROR_X = np.diag([-1.0, 1.0, 1.0])


def mirror_motion(motion: dict) -> dict:
    """The left ↔ right mirror image of a resampled motion (y-up world, +x = the body's left).

    Positions: x → −x with the sides swapped; local rotations R → M R_partner M (M = diag(−1, 1, 1)),
    which is the exact mirror for a left-right symmetric skeleton (the default one is).
    """
    rot = MIRROR_X @ motion["local_rot"][:, list(SMPL_MIRROR)] @ MIRROR_X
    flip = lambda p: p * np.array([-1.0, 1.0, 1.0])  # noqa: E731
    out = dict(motion)
    out.update(local_rot=rot, root_pos=flip(motion["root_pos"]), coco=flip(motion["coco"][:, list(COCO_MIRROR)]),
               sites=flip(motion["sites"][:, list(SITE_MIRROR)]), joints=flip(motion["joints"][:, list(SMPL_MIRROR)]))
    return out


def varied_rest_joints(rng, settings: SyntheticSettings) -> tuple[np.ndarray, float]:
    """A body of another stature and proportions: (rest joints (24, 3), height)."""
    h = float(rng.uniform(settings.height_min, settings.height_max))
    rest = skeleton.default_rest_joints(h)
    if settings.bone_std <= 0:
        return rest, h
    factor = np.ones(skeleton.NUM_JOINTS)
    for j in range(1, skeleton.NUM_JOINTS):
        if SMPL_MIRROR[j] >= j:  # one draw per left/right pair (and per centre bone)
            factor[j] = factor[SMPL_MIRROR[j]] = np.clip(1.0 + rng.normal(scale=settings.bone_std), 0.7, 1.3)
    offsets = skeleton.bone_offsets(rest) * factor[:, None]
    out = np.zeros_like(rest)
    for j in range(1, skeleton.NUM_JOINTS):
        out[j] = out[skeleton.PARENTS[j]] + offsets[j]
    return out, h


def _leg(rest: np.ndarray) -> float:
    return float(sum(np.linalg.norm(rest[a] - rest[b]) for a, b in ((1, 4), (4, 7))))


def rebuild_body(motion: dict, rest: np.ndarray, height: float, source_rest: np.ndarray) -> dict:
    """The motion's joint rotations on another body: the pelvis path scaled by the leg-length ratio
    (strides match the new legs), joints, heel/toe sites and COCO points from FK."""
    from ..body.kinematics import coco_from_joints, sites_from_joints

    scale = _leg(rest) / _leg(source_rest)
    root = motion["root_pos"] * scale
    glob, joints = skeleton.forward_kinematics(motion["local_rot"], rest, root)
    sites = sites_from_joints(joints, glob, skeleton.default_rest_joints(height), height)
    floor = float(np.percentile(motion["sites"][..., 1].min(axis=1), 2.0)) * scale
    new_floor = float(np.percentile(sites[..., 1].min(axis=1), 2.0))
    shift = np.array([0.0, new_floor - floor, 0.0])  # keep the floor where the source had it
    joints, sites, root = joints - shift, sites - shift, root - shift
    out = dict(motion)
    out.update(root_pos=root, joints=joints, sites=sites, coco=coco_from_joints(joints, glob, height))
    return out


def detector_dropouts(rng, T: int, settings: SyntheticSettings) -> np.ndarray:
    """(T,) bool: frames where the detector lost the person (every keypoint masked)."""
    out = np.zeros(T, bool)
    if settings.dropout_prob <= 0 or rng.uniform() >= settings.dropout_prob:
        return out
    for _ in range(int(rng.integers(1, 4))):
        n = int(rng.integers(1, settings.dropout_max + 1))
        start = int(rng.integers(1, max(T - n, 2)))  # never the initialisation frame
        out[start:start + n] = True
    return out


# ---------------------------------------------------------------------------- training windows
STILL_SPEED = 0.1  # m/s: a window whose pelvis moves slower than this on average is "still"


def _window_speed(motion: dict) -> float:
    """Mean horizontal pelvis speed (m/s) of a resampled 30 fps window."""
    d = np.diff(motion["root_pos"][:, [0, 2]], axis=0)
    return float(np.linalg.norm(d, axis=-1).mean() * NETWORK_FPS)


SPEED_BINS = (0.1, 0.5, 1.0)  # m/s edges: still, slow, walking, fast


def speed_bin(speed: float) -> int:
    return int(np.searchsorted(SPEED_BINS, speed, side="right"))


class WindowSampler:
    """Draws random training windows from a list of clips (speed, yaw, camera, noise per window)."""

    def __init__(self, motions: list[MotionArrays], settings: SyntheticSettings = SyntheticSettings()):
        if not motions:
            raise InputError("the training corpus is empty")
        self.motions = motions
        self.settings = settings
        span = (settings.window + 1) * settings.speed_max
        usable = np.array([max(m.n_frames * NETWORK_FPS / m.fps - span, 1.0) for m in motions])
        self.weights = usable / usable.sum()
        self.accept = np.ones(len(SPEED_BINS) + 1)
        if settings.speed_balance > 0:
            self.accept = self._acceptance(settings.speed_balance)

    def _acceptance(self, lam: float) -> np.ndarray:
        """Acceptance probability per speed bin, from the bins' shares over 2000 draws (own seed)."""
        rng = np.random.default_rng(12345)
        counts = np.zeros(len(SPEED_BINS) + 1)
        for _ in range(2000):
            counts[speed_bin(_window_speed(self._draw(rng)[1]))] += 1
        share = np.maximum(counts / counts.sum(), 1e-3)
        target = (1 - lam) * share + lam / len(share)
        ratio = target / share
        return ratio / ratio.max()

    def window(self, rng: np.random.Generator) -> dict:
        s = self.settings
        for _ in range(50):
            m, motion = self._draw(rng)
            speed = _window_speed(motion)
            if s.speed_balance > 0 and rng.uniform() >= self.accept[speed_bin(speed)]:
                continue
            if s.still_keep >= 1.0 or speed >= STILL_SPEED or rng.uniform() < s.still_keep:
                break
        rest = m.rest_joints
        if s.mirror_prob > 0 and rng.uniform() < s.mirror_prob:
            motion = mirror_motion(motion)
        if s.height_max > s.height_min or s.bone_std > 0:
            rest, height = varied_rest_joints(rng, s)
            motion = rebuild_body(motion, rest, height, m.rest_joints)
        return synthesize(motion, rng, s, rest_joints=rest, augment=True)

    def _draw(self, rng: np.random.Generator):
        s = self.settings
        m = self.motions[rng.choice(len(self.motions), p=self.weights)]
        n_out = s.window + 1
        speed = rng.uniform(s.speed_min, s.speed_max)
        step = speed * m.fps / NETWORK_FPS
        max_step = (m.n_frames - 1) / (n_out - 1)
        step = min(step, max_step)
        start = rng.uniform(0, max(m.n_frames - 1 - step * (n_out - 1), 0))
        return m, resample(m, start + step * np.arange(n_out))

    def batch(self, rng: np.random.Generator, size: int) -> dict:
        """Stack ``size`` windows: arrays (B, ...) as float32 (masks bool)."""
        items = [self.window(rng) for _ in range(size)]
        return {k: np.stack([it[k] for it in items]) for k in items[0]}


# ------------------------------------------------------------------------------ benchmark
BENCH_IMAGE = (1920, 1080)
# BlazePose world-landmark noise of the synthetic benchmark (metres, per landmark): a per-clip
# bias, a slowly varying error (Gaussian-smoothed white noise, σ_t = 5 frames, rescaled to the
# given std) and per-frame jitter; depth (camera z) three times worse than x/y, as monocular
# lifting is. Together ≈ 6–7 cm mean error per landmark, the order MediaPipe's world landmarks show.
LANDMARK_BIAS_STD = 0.03
LANDMARK_SLOW_STD = (0.02, 0.02, 0.06)
LANDMARK_JITTER_STD = (0.01, 0.01, 0.03)
LANDMARK_SLOW_FRAMES = 5.0
# "Estimated" camera rotation of the benchmark: per-frame relative rotations with a constant
# gyro-like bias and white noise (radians per frame).
CAMERA_BIAS_STD = np.radians(0.01)   # ≈ 0.3°/s at 30 fps
CAMERA_NOISE_STD = np.radians(0.05)


@dataclass
class SyntheticTrack:
    """A ``tracking.Track`` look-alike built from a synthetic sequence."""

    track_id: int
    frame_ids: np.ndarray
    keypoints: np.ndarray
    bbox: np.ndarray
    landmarks_world: np.ndarray
    landmarks_2d: np.ndarray | None = None


def benchmark_sequence(motion, seed: int, settings: SyntheticSettings = SyntheticSettings()) -> dict:
    """The fixed-seed synthetic version of a whole clip (30 fps, speed 1, 1920×1080).

    The clip's first frame is the initialisation frame, so the sequence has F = n_frames − 1
    frames. Adds ``track`` (a :class:`SyntheticTrack` with BlazePose-style world landmarks),
    ``cam_R_true`` / ``cam_R_est`` (F, 3, 3) and ``name``.
    """
    m = motion if isinstance(motion, MotionArrays) else MotionArrays.from_motion(motion)
    if abs(m.fps - NETWORK_FPS) > 1e-6:
        raise InputError(f"benchmark clips must be at {NETWORK_FPS:g} fps, {m.name} is at {m.fps:g}")
    rng = np.random.default_rng([seed, int(hashlib.sha256(m.name.encode()).hexdigest()[:8], 16)])
    seq = synthesize(resample(m, np.arange(m.n_frames, dtype=float)), rng, settings, image_size=BENCH_IMAGE,
                     rest_joints=m.rest_joints)
    n = len(seq["x"])
    bbox = seq["bbox"]  # the pipeline's rule (keypoints.keypoint_boxes + smooth_boxes)
    seq["track"] = SyntheticTrack(track_id=0, frame_ids=np.arange(n, dtype=np.int64),
                                  keypoints=seq["kp2d"].astype(np.float32), bbox=np.asarray(bbox, np.float32),
                                  landmarks_world=blazepose_world_landmarks(seq, m.rest_joints, rng))
    seq["cam_R_true"] = seq["cam_R"]
    seq["cam_R_est"] = estimated_rotations(np.concatenate((seq["cam_R_init"][None], seq["cam_R"])), rng)[1:]
    seq["name"] = m.name
    return seq


def blazepose_world_landmarks(seq: dict, rest_joints: np.ndarray, rng) -> np.ndarray:
    """BlazePose-33 world landmarks (F, 33, 4) synthesised from the truth.

    Camera-oriented, hip-centred metres (MediaPipe's world-landmark convention), with the noise
    of :data:`LANDMARK_BIAS_STD`, :data:`LANDMARK_SLOW_STD` and :data:`LANDMARK_JITTER_STD`; visibility 0.9, or 0.2 where the
    matching COCO keypoint is masked.
    """
    from ..solvers.baseline import landmarks_from_skeleton
    from ..body.kinematics import sites_from_joints
    from ..people.keypoints import BLAZEPOSE_TO_COCO

    glob, joints = skeleton.forward_kinematics(seq["pose_cam"], rest_joints)
    sites = sites_from_joints(joints, glob, rest_joints)
    lm = landmarks_from_skeleton(joints, glob, sites)
    lm = lm - (lm[:, 23:24] + lm[:, 24:25]) / 2.0
    from scipy.ndimage import gaussian_filter1d

    lm = lm + rng.normal(scale=LANDMARK_BIAS_STD, size=(1, 33, 3))
    slow = gaussian_filter1d(rng.normal(size=lm.shape), LANDMARK_SLOW_FRAMES, axis=0, mode="nearest")
    slow /= max(float(slow.std()), 1e-9)
    lm = lm + slow * np.asarray(LANDMARK_SLOW_STD) + rng.normal(size=lm.shape) * np.asarray(LANDMARK_JITTER_STD)
    vis = np.full(lm.shape[:2], 0.9)
    vis[:, list(BLAZEPOSE_TO_COCO)] = np.where(seq["mask"], 0.2, 0.9)
    return np.concatenate((lm, vis[..., None]), -1).astype(np.float32)


def estimated_rotations(R_true: np.ndarray, rng, bias_std: float = CAMERA_BIAS_STD,
                        noise_std: float = CAMERA_NOISE_STD) -> np.ndarray:
    """A drifting estimate of world-to-camera rotations (T, 3, 3), exact at frame 0.

    Each relative rotation R_{t-1}ᵀ-style step is perturbed by a constant bias plus white noise
    (a rotation vector per frame, in the camera frame), then re-integrated.
    """
    T = len(R_true)
    bias = rng.normal(scale=bias_std, size=3)
    out = np.empty_like(R_true)
    out[0] = R_true[0]
    for t in range(1, T):
        step = R_true[t] @ R_true[t - 1].T          # camera-frame increment
        err = Rotation.from_rotvec(bias + rng.normal(scale=noise_std, size=3)).as_matrix()
        out[t] = err @ step @ out[t - 1]
    return out
