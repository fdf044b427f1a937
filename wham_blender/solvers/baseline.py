"""Per-frame baseline solver (no learning): BlazePose world landmarks → default skeleton motion.

What it does per track (per-frame steps on the tracked frames; temporal steps on every video
frame from the track's first to its last, so gaps in the track are gaps in time):

1. **Body pose in the camera frame.**  MediaPipe's world landmarks (metres, hip-centred, image
   axes: x right, y down, z away from the camera — the OpenCV camera axes) are taken as seen
   along the ray through the hips (``ray_correction``), turned into targets for the 24 SMPL
   joints (:func:`joint_targets_from_blazepose`) and fitted with
   :func:`wham_blender.body.kinematics.solve_global_rotations` (exact bone directions, twist from
   hinge planes, the eye, ear and knuckle lines, the heel).  Rotations are smoothed in time
   (Gaussian on hemisphere-aligned quaternions) with the root in the world frame.
2. **Root translation in the camera frame** from the 2D–3D correspondences: the default
   skeleton's COCO-17 points (pelvis-relative, camera orientation) against the detected COCO
   keypoints, solved per frame by linear least squares with the known intrinsics; frames with
   too few confident joints are interpolated; the camera → pelvis direction and distance are
   then smoothed separately (the distance, i.e. depth, more strongly).
3. **World motion.**  The root orientation goes to the world with the camera rotations
   (R_world = cam_Rᵀ · R_cam); the camera-consistent pelvis path is cam_Rᵀ · t (+ camera
   centre when given).  Contacts, the floor under them and the path come from
   :mod:`wham_blender.body.ground`, the same for every solver: planted feet (slower than the body
   and the other foot, and low above the plane through the feet), the paper's contact-based
   velocity reset (spec §4.3: the root moves so that planted feet do not) and one fusion of these
   velocities with the camera-consistent path (``anchor_seconds``) under an acceleration penalty
   (``path_smoothing_s``), so planted feet slide less, the path does not drift and the
   corrections add no jitter.

Output: a :class:`wham_blender.results.PersonResult` with ``model="baseline"``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import savgol_filter
from scipy.spatial.transform import Rotation, Slerp

from .. import progress as progress_mod
from ..body import ground, skeleton
from ..body.rotations import make_continuous
from ..body.kinematics import (HEAD_POINT_FRACTIONS, coco_from_joints, local_from_global,
                           rotation_between, sites_from_joints, solve_global_rotations)
from ..errors import InputError
from ..io.results import PersonResult

MODEL_NAME = "baseline"
KEYPOINT_THRESHOLD = 0.3       # WHAM's keypoint mask threshold (spec §7)

# BlazePose landmark indices (MediaPipe Pose, 33 landmarks).
BP = {
    "nose": 0, "left_eye": 2, "right_eye": 5, "left_ear": 7, "right_ear": 8, "mouth_left": 9, "mouth_right": 10,
    "left_shoulder": 11, "right_shoulder": 12, "left_elbow": 13, "right_elbow": 14,
    "left_wrist": 15, "right_wrist": 16, "left_pinky": 17, "right_pinky": 18,
    "left_index": 19, "right_index": 20, "left_hip": 23, "right_hip": 24,
    "left_knee": 25, "right_knee": 26, "left_ankle": 27, "right_ankle": 28,
    "left_heel": 29, "right_heel": 30, "left_foot_index": 31, "right_foot_index": 32,
}
NUM_BLAZEPOSE = 33


@dataclass(frozen=True)
class BaselineSettings:
    """Choices of the baseline solver (times in seconds so they hold at any frame rate).

    Attributes:
        height: the actor's stature, metres (sets the scale, hence the depth); None = estimated
            from the clip (:func:`estimate_proportions`; the default 1.70 m without ``proportions``).
        proportions: solve the person's bone lengths from the whole clip's world landmarks
            (:func:`estimate_proportions`); off = the default skeleton's fixed proportions.
        stature_prior_m, stature_prior_sigma, stature_landmark_sigma: the stature without
            ``height`` is a log-normal prior (1.70 m, σ 4 %) fused with the landmarks' own metric
            span (σ 7 %: MediaPipe cannot see scale; it measured the bench renders' 1.71 m body
            6 % short).
        proportion_prior_sigma, proportion_landmark_sigma: each segment's share of the stature is
            the landmarks' (σ 5 %) pulled towards the default skeleton's (σ 15 %).
        pose_smoothing_s: Gaussian σ of the joint-rotation smoothing (0 = off).
        trans_window_s: Savitzky–Golay window (quadratic) of the camera → pelvis direction,
            smoothed in the world frame (0 = off).
        depth_window_s: the same for the camera → pelvis distance (noisier than the direction).
        ray_correction: treat the landmarks as seen along the ray through the hips (crop-based
            estimators see the person centred); off = axes exactly the camera's.  (Issue 28: off,
            the bench renders' camera-frame MPJPE drops 0–11 mm and the spine direction 1–3°, but
            the world path suffers — static0 W-MPJPE100 86 → 316 mm — so it stays on.)
        min_keypoints: confident COCO joints needed to solve a frame's translation.
        limb_weight: weight of limb keypoints against torso/face ones in that solve.
        translation_from_raw_pose: place the unsmoothed pose (it matches each frame's
            keypoints) rather than the smoothed one.
        velocity_reset: apply the contact-based velocity correction (spec §4.3).
        reset_site_speed: a planted foot's heel/toe point takes part in it (and is a contact of
            the solver's output) only when slower than this, m per 30 fps frame: a rolling foot's
            heel or toe moves (issue 27: without it the turning renders' FS rose 6.5 → 8.9).
        anchor_seconds: time scale over which the world path follows the camera-consistent
            position (0 = pure integration of corrected velocities, like WHAM's roll-out).
        path_smoothing_s: time scale of the acceleration penalty in that fusion (0 = none);
            keeps the per-frame velocity corrections from adding jitter.
    """

    height: float | None = None
    proportions: bool = True
    stature_prior_m: float = skeleton.DEFAULT_HEIGHT
    stature_prior_sigma: float = 0.04
    stature_landmark_sigma: float = 0.07
    proportion_prior_sigma: float = 0.15
    proportion_landmark_sigma: float = 0.05
    pose_smoothing_s: float = 0.04
    trans_window_s: float = 0.3
    depth_window_s: float = 1.0
    ray_correction: bool = True
    min_keypoints: int = 4
    limb_weight: float = 1.0
    translation_from_raw_pose: bool = True
    velocity_reset: bool = True
    reset_site_speed: float = 0.02
    anchor_seconds: float = 0.3
    path_smoothing_s: float = 0.1

    def validated(self) -> "BaselineSettings":
        """Return self, or raise InputError naming the bad setting."""
        if self.height is not None and not 0.5 < self.height < 2.5:
            raise InputError(f"baseline height must be 0.5–2.5 m, got {self.height}")
        if not 0.5 < self.stature_prior_m < 2.5:
            raise InputError(f"baseline stature_prior_m must be 0.5–2.5 m, got {self.stature_prior_m}")
        for name in ("stature_prior_sigma", "stature_landmark_sigma", "proportion_prior_sigma",
                     "proportion_landmark_sigma"):
            if not getattr(self, name) > 0:
                raise InputError(f"baseline {name} must be positive, got {getattr(self, name)}")
        if not self.reset_site_speed > 0:
            raise InputError(f"baseline reset_site_speed must be positive, got {self.reset_site_speed}")
        for name in ("pose_smoothing_s", "trans_window_s", "depth_window_s",
                     "anchor_seconds", "path_smoothing_s", "limb_weight"):
            if not getattr(self, name) >= 0:
                raise InputError(f"baseline setting {name} must be ≥ 0, got {getattr(self, name)}")
        if not 2 <= self.min_keypoints <= 17:
            raise InputError(f"baseline min_keypoints must be 2–17, got {self.min_keypoints}")
        return self


# ------------------------------------------------------------------------------------------
# Input checks
# ------------------------------------------------------------------------------------------
def _array(track, name: str, shape: tuple, n: int | None = None) -> np.ndarray:
    value = getattr(track, name, None)
    if value is None:
        raise InputError(f"track has no '{name}' (needed by the baseline solver)")
    arr = np.asarray(value, dtype=np.float64)
    want = ((n,) if n is not None else (arr.shape[0] if arr.ndim else -1,)) + shape
    if arr.shape != want:
        raise InputError(f"track.{name}: expected shape ({', '.join(map(str, ('F',) + shape))}) "
                         f"with F = {n}, got {arr.shape}")
    return arr


def _check_inputs(track, cam_R, intrinsics, fps):
    frame_ids = np.asarray(getattr(track, "frame_ids", None))
    if frame_ids.ndim != 1 or frame_ids.size == 0 or frame_ids.dtype.kind not in "iu":
        raise InputError("track.frame_ids must be a non-empty 1-D integer array")
    if np.any(np.diff(frame_ids) <= 0) or frame_ids[0] < 0:
        raise InputError("track.frame_ids must be non-negative and strictly increasing")
    n = len(frame_ids)
    keypoints = _array(track, "keypoints", (17, 3), n)
    landmarks = _array(track, "landmarks_world", (NUM_BLAZEPOSE, 4), n)
    if not np.all(np.isfinite(keypoints)) or not np.all(np.isfinite(landmarks)):
        raise InputError("track keypoints/landmarks contain NaN or infinite values")
    cam_R = np.asarray(cam_R, dtype=np.float64)
    if cam_R.ndim != 3 or cam_R.shape[1:] != (3, 3):
        raise InputError(f"cam_R must be (T, 3, 3), got {cam_R.shape}")
    if frame_ids[-1] >= len(cam_R):
        raise InputError(f"track frame {int(frame_ids[-1])} is past the camera's {len(cam_R)} frames")
    if not np.all(np.isfinite(cam_R)) or np.max(np.abs(cam_R @ np.swapaxes(cam_R, 1, 2) - np.eye(3))) > 1e-3:
        raise InputError("cam_R must hold finite rotation matrices")
    K = np.asarray(intrinsics, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(f"intrinsics must be a (3, 3) pinhole matrix with positive focal lengths, got {K.tolist()}")
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be positive, got {fps}")
    return frame_ids.astype(np.int64), keypoints, landmarks, cam_R, K


# ------------------------------------------------------------------------------------------
# Landmarks → joint targets
# ------------------------------------------------------------------------------------------
def joint_targets_from_blazepose(landmarks: np.ndarray, rest_joints: np.ndarray,
                                 height: float = skeleton.DEFAULT_HEIGHT) -> tuple[np.ndarray, dict]:
    """Targets for the 24 SMPL joints and twist hints from BlazePose 3D landmarks.

    Limb joints are landmarks (hips, knees, ankles, shoulders, elbows, wrists; the foot joint
    is the foot-index landmark, the hand the middle of index and pinky).  The spine joints lie
    on the hip-centre → shoulder-centre line at the default skeleton's height fractions, the
    collars on the shoulder line, the head joint below the ear midpoint.

    Args:
        landmarks: (F, 33, 3) positions (any frame, metres).
        rest_joints: (24, 3) default rest skeleton (for the spine fractions).
    Returns:
        (joints (F, 24, 3), hints for :func:`solve_global_rotations`).
    """
    lm = np.asarray(landmarks, dtype=np.float64)[..., :3]
    p = {k: lm[:, i] for k, i in BP.items()}
    rest = np.asarray(rest_joints, dtype=np.float64)
    hip_mid = 0.5 * (p["left_hip"] + p["right_hip"])
    sh_mid = 0.5 * (p["left_shoulder"] + p["right_shoulder"])
    rest_hip_y = 0.5 * (rest[1, 1] + rest[2, 1])
    rest_sh_y = 0.5 * (rest[16, 1] + rest[17, 1])
    joints = np.empty((lm.shape[0], 24, 3))

    def on_spine(j):
        frac = (rest[j, 1] - rest_hip_y) / (rest_sh_y - rest_hip_y)
        return hip_mid + frac * (sh_mid - hip_mid)

    for j in (0, 3, 6, 9, 12):
        joints[:, j] = on_spine(j)
    torso_up = _unit(sh_mid - hip_mid)
    for side in ("left", "right"):
        for smpl, bp in (("hip", "hip"), ("knee", "knee"), ("ankle", "ankle"), ("foot", "foot_index"),
                         ("shoulder", "shoulder"), ("elbow", "elbow"), ("wrist", "wrist")):
            joints[:, skeleton.JOINT_NAMES.index(f"{side}_{smpl}")] = p[f"{side}_{bp}"]
        joints[:, skeleton.JOINT_NAMES.index(f"{side}_hand")] = 0.5 * (p[f"{side}_index"] + p[f"{side}_pinky"])
        collar = skeleton.JOINT_NAMES.index(f"{side}_collar")
        shoulder = skeleton.JOINT_NAMES.index(f"{side}_shoulder")
        # On the shoulder line, lowered like the rest collar sits below the shoulder.
        joints[:, collar] = (sh_mid + (rest[collar, 0] / rest[shoulder, 0]) * (p[f"{side}_shoulder"] - sh_mid)
                             + (rest[collar, 1] - rest[shoulder, 1]) * torso_up)
    heads = _face_layout(height)
    ear_mid = 0.5 * (p["left_ear"] + p["right_ear"])
    rest_ear_mid = 0.5 * (heads["left_ear"] + heads["right_ear"])
    eye_line = p["left_eye"] - p["right_eye"]
    ear_line = p["left_ear"] - p["right_ear"]
    # Head pitch, yaw and roll from every face point BlazePose gives: the eye and ear lines, and
    # the nose, eye midpoint and mouth midpoint as seen from the ear midpoint.
    face = [(heads["left_eye"] - heads["right_eye"], eye_line, 1.0),
            (heads["left_ear"] - heads["right_ear"], ear_line, 1.0),
            (heads["nose"] - rest_ear_mid, p["nose"] - ear_mid, 1.0),
            (0.5 * (heads["left_eye"] + heads["right_eye"]) - rest_ear_mid,
             0.5 * (p["left_eye"] + p["right_eye"]) - ear_mid, 1.0),
            (heads["mouth"] - rest_ear_mid, 0.5 * (lm[:, BP["mouth_left"]] + lm[:, BP["mouth_right"]]) - ear_mid, 1.0)]
    # Head joint: the ear midpoint lowered by the rest offset of the ears along the neck line (the
    # neck bone points from the shoulders' neck to the ears; placing it in the face's own frame
    # instead hung the head 4–9° further forward on the bench renders).
    up = _unit(ear_mid - joints[:, 12])
    joints[:, 15] = ear_mid - up * np.linalg.norm(rest_ear_mid)
    hints = {
        12: [(heads["left_eye"] - heads["right_eye"], eye_line, 0.5)],
        15: face,
    }
    for side, elbow, wrist in (("left", 18, 20), ("right", 19, 21)):
        knuckles = p[f"{side}_index"] - p[f"{side}_pinky"]
        hints[elbow] = [((0.0, 0.0, 1.0), knuckles, 0.5)]
        hints[wrist] = [((0.0, 0.0, 1.0), knuckles, 1.0)]
    # Foot roll: where the heel sits off the ankle → toe axis.
    rest_sites = skeleton.default_sites(height)
    for side, knee, ankle, heel in (("left", 4, 7, 0), ("right", 5, 8, 2)):
        heel_to_ankle = p[f"{side}_ankle"] - p[f"{side}_heel"]
        rest_vec = rest[ankle] - rest_sites[heel]
        hints[ankle] = [(rest_vec, heel_to_ankle, 1.0)]
        hints[knee] = [(rest_vec, heel_to_ankle, 0.3)]
    return joints, hints


# The head joint's distance from the shoulder centre per unit of the ear midpoint's, in the default
# skeleton's rest pose (the ears ride 0.036 H above and 0.004 H behind the head joint).
def _neck_head_per_ear_span() -> float:
    rest = skeleton.default_rest_joints(1.0)
    sh = 0.5 * (rest[16] + rest[17])
    ears = rest[15] + 0.5 * (np.asarray(HEAD_POINT_FRACTIONS["left_ear"]) + HEAD_POINT_FRACTIONS["right_ear"])
    return float(np.linalg.norm(rest[15] - sh) / np.linalg.norm(ears - sh))


def landmark_segment_lengths(landmarks: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Per-frame lengths of :data:`skeleton.SEGMENTS` measured on BlazePose world landmarks, and
    their weights (the product of the landmarks' visibilities).

    Hips, knees, ankles, shoulders, elbows and wrists are the landmarks themselves; the head joint
    has no landmark, so ``neck_head`` is the shoulder centre → ear midpoint distance times the
    default skeleton's ratio of the two.

    Args:
        landmarks: (F, 33, 4) world landmarks + visibility (or (F, 33, 3): all visible).
    Returns:
        ({segment: (F,) metres}, {segment: (F,) weights}).
    """
    lm = np.asarray(landmarks, dtype=np.float64)
    vis = lm[..., 3] if lm.shape[-1] > 3 else np.ones(lm.shape[:2])
    p = lm[..., :3]
    joint_of = {1: "left_hip", 2: "right_hip", 4: "left_knee", 5: "right_knee", 7: "left_ankle", 8: "right_ankle",
                16: "left_shoulder", 17: "right_shoulder", 18: "left_elbow", 19: "right_elbow",
                20: "left_wrist", 21: "right_wrist"}
    pos = np.zeros(p.shape[:1] + (24, 3))
    w = np.ones(p.shape[:1] + (24,))
    for j, name in joint_of.items():
        pos[:, j], w[:, j] = p[:, BP[name]], vis[:, BP[name]]
    ears = 0.5 * (p[:, BP["left_ear"]] + p[:, BP["right_ear"]])
    sh = 0.5 * (pos[:, 16] + pos[:, 17])
    pos[:, 15] = sh + (ears - sh) * _neck_head_per_ear_span()
    w[:, 15] = np.minimum(vis[:, BP["left_ear"]], vis[:, BP["right_ear"]])
    lengths = skeleton.segment_lengths(pos)
    weights = {}
    for name, pairs in skeleton.SEGMENTS.items():
        idx = [k for pair in pairs for ref in pair for k in (ref if isinstance(ref, tuple) else (ref,))]
        weights[name] = np.prod(np.clip(w[:, idx], 0.0, 1.0), axis=1)
    return lengths, weights


def _weighted_quantile(values: np.ndarray, weights: np.ndarray, q: float = 0.5) -> float:
    order = np.argsort(values)
    v, c = values[order], np.cumsum(weights[order])
    if c[-1] <= 0:
        return float(np.quantile(values, q))
    return float(v[min(np.searchsorted(c, q * c[-1]), len(v) - 1)])


# The torso (hip centre → shoulder centre) is no rigid bone: the spine's bend shortens it, so its
# rest length is read near the top of its range rather than at the median.
_SEGMENT_QUANTILE = {"torso": 0.9}


def estimate_proportions(landmarks: np.ndarray, settings: "BaselineSettings" = None,
                         height: float | None = None) -> tuple[np.ndarray, float, dict]:
    """The person's rest skeleton from a whole clip's world landmarks (issue 28).

    Each segment's length is the visibility-weighted median over the frames
    (:func:`landmark_segment_lengths`; the torso, which the spine's bend shortens, its 90th
    percentile).  MediaPipe's metric scale is a learned guess (a monocular
    crop does not show size), so the stature is a log-normal prior (``stature_prior_m``, σ
    ``stature_prior_sigma``) fused with the landmarks' span (σ ``stature_landmark_sigma``), or
    ``height`` when given; the segments keep the landmarks' proportions, each pulled in log space
    towards the default skeleton's share of that stature (σ ``proportion_landmark_sigma`` against
    ``proportion_prior_sigma``), and are rescaled so the skeleton's stature is the chosen one.

    Args:
        landmarks: (F, 33, 4) world landmarks of the frames that have them.
        height: the given stature (``--height``), or None.
    Returns:
        (rest joints (24, 3) pelvis at the origin, stature (m), info for ``person.info``).
    """
    s = settings or BaselineSettings()
    lengths, weights = landmark_segment_lengths(landmarks)
    observed = {k: _weighted_quantile(lengths[k], weights[k], _SEGMENT_QUANTILE.get(k, 0.5)) for k in lengths}
    spread = {k: float(np.subtract(*np.percentile(lengths[k], [75, 25])) / max(observed[k], 1e-6)) for k in lengths}
    landmark_stature = skeleton.stature_of_segments(observed)
    if height is None:
        wl = s.stature_prior_sigma ** 2 / (s.stature_prior_sigma ** 2 + s.stature_landmark_sigma ** 2)
        stature = float(np.exp(wl * np.log(landmark_stature) + (1 - wl) * np.log(s.stature_prior_m)))
    else:
        stature = float(height)
    prior = skeleton.default_segment_lengths(stature)
    wp = s.proportion_prior_sigma ** 2 / (s.proportion_prior_sigma ** 2 + s.proportion_landmark_sigma ** 2)
    solved = {k: float(np.exp(wp * np.log(observed[k] * stature / landmark_stature) + (1 - wp) * np.log(prior[k])))
              for k in observed}
    for _ in range(3):   # the pull towards the prior moves the stature a little: scale it back
        rest, got = skeleton.rest_joints_from_segments(solved)
        solved = {k: v * stature / got for k, v in solved.items()}
    rest, got = skeleton.rest_joints_from_segments(solved)
    info = {"source": "given" if height is not None else "estimated", "stature_m": round(got, 4),
            "landmark_stature_m": round(landmark_stature, 4),
            "segments_m": {k: round(v, 4) for k, v in solved.items()},
            "landmark_segments_m": {k: round(v, 4) for k, v in observed.items()},
            "landmark_spread": {k: round(v, 3) for k, v in spread.items()}}
    return rest, got, info


# BlazePose's face points sit higher on the head than the anthropometric layout of
# HEAD_POINT_FRACTIONS: against the bench renders' truth the head fitted to that layout was
# pitched up by a median 11° (three of four clips 11–18°), so the face points' rest directions
# from the ear midpoint are turned by FACE_PITCH_DEG about the ear line for the fit.
FACE_PITCH_DEG = -10.0


def _face_layout(height: float) -> dict[str, np.ndarray]:
    """Rest positions (head joint frame, metres) of the face points the head is fitted to."""
    heads = {k: np.asarray(v, dtype=np.float64) * height for k, v in HEAD_POINT_FRACTIONS.items()}
    heads["mouth"] = np.asarray(_MOUTH) * [0.0, 1.0, 1.0] * height
    ear_mid = 0.5 * (heads["left_ear"] + heads["right_ear"])
    a = np.radians(FACE_PITCH_DEG)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
    for k in ("nose", "left_eye", "right_eye", "mouth"):
        heads[k] = ear_mid + rx @ (heads[k] - ear_mid)
    return heads


# Points of the hand and face that BlazePose tracks but the skeleton has no joint for, as
# fractions of height in the rest frame of the left hand / head joint (right side: x mirrored).
_HAND_POINTS = {"index": (0.004, 0.0, 0.022), "pinky": (-0.004, 0.0, -0.020), "thumb": (-0.018, -0.008, 0.028)}
_MOUTH = (0.014, 0.010, 0.062)


def landmarks_from_skeleton(joints: np.ndarray, global_rot: np.ndarray, sites: np.ndarray,
                            height: float = skeleton.DEFAULT_HEIGHT) -> np.ndarray:
    """BlazePose-33 landmark positions of the default skeleton (the inverse of
    :func:`joint_targets_from_blazepose`, for synthetic tracks and tests).

    Args:
        joints: (F, 24, 3) joint positions; global_rot: (F, 24, 3, 3); sites: (F, 4, 3)
            heel/toe points (skeleton.CONTACT_NAMES order).
    Returns:
        (F, 33, 3) landmarks in the same frame as the inputs (not hip-centred).
    """
    joints = np.asarray(joints, dtype=np.float64)
    n = joints.shape[0]
    out = np.zeros((n, NUM_BLAZEPOSE, 3))
    coco = coco_from_joints(joints, global_rot, height)
    head_rot = global_rot[:, 15]
    for name, k in (("nose", 0), ("left_eye", 1), ("right_eye", 2), ("left_ear", 3), ("right_ear", 4)):
        out[:, BP[name]] = coco[:, k]
    out[:, 1], out[:, 3] = coco[:, 1], coco[:, 1]   # eye inner / outer
    out[:, 4], out[:, 6] = coco[:, 2], coco[:, 2]
    for i, sign in ((9, 1.0), (10, -1.0)):
        out[:, i] = joints[:, 15] + head_rot @ (np.array(_MOUTH) * [sign, 1, 1] * height)
    for side, sign, hand in (("left", 1.0, 22), ("right", -1.0, 23)):
        for smpl in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist"):
            out[:, BP[f"{side}_{smpl}"]] = joints[:, skeleton.JOINT_NAMES.index(f"{side}_{smpl}")]
        for name, offset in _HAND_POINTS.items():
            index = {"index": 19, "pinky": 17, "thumb": 21}[name] + (0 if side == "left" else 1)
            out[:, index] = joints[:, hand] + global_rot[:, hand] @ (np.array(offset) * [sign, 1, 1] * height)
        heel, toe = (0, 1) if side == "left" else (2, 3)
        out[:, BP[f"{side}_heel"]] = sites[:, heel]
        out[:, BP[f"{side}_foot_index"]] = sites[:, toe]
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-9)


# ------------------------------------------------------------------------------------------
# Stages
# ------------------------------------------------------------------------------------------
def ray_rotations(keypoints: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations taking the optical axis onto the ray through the COCO hip midpoint
    (falls back to the keypoints' mean, then the image centre, when hips are not confident)."""
    conf = keypoints[..., 2] > KEYPOINT_THRESHOLD
    hips_ok = conf[:, 11] & conf[:, 12]
    centre = 0.5 * (keypoints[:, 11, :2] + keypoints[:, 12, :2])
    any_ok = conf.any(axis=1)
    mean = np.where(any_ok[:, None], (keypoints[..., :2] * conf[..., None]).sum(1) / np.maximum(conf.sum(1), 1)[:, None],
                    K[:2, 2])
    pix = np.where(hips_ok[:, None], centre, mean)
    rays = np.linalg.solve(K, np.concatenate([pix, np.ones((len(pix), 1))], axis=1).T).T
    z = np.broadcast_to([0.0, 0.0, 1.0], rays.shape)
    return rotation_between(np.array(z), _unit(rays))


def fill_missing_rotations(rot: np.ndarray, rows: np.ndarray, n: int) -> np.ndarray:
    """Spread (M, J, 3, 3) rotations known at frame ``rows`` (M,) over all n frames: slerp
    between known neighbours, the nearest known value beyond the ends."""
    if len(rows) == n:
        return rot
    out = np.empty((n,) + rot.shape[1:])
    times = np.clip(np.arange(n), rows[0], rows[-1]).astype(np.float64)
    for j in range(rot.shape[1]):
        if len(rows) == 1:
            out[:, j] = rot[0, j]
        else:
            out[:, j] = Slerp(rows.astype(np.float64), Rotation.from_matrix(rot[:, j]))(times).as_matrix()
    return out


def smooth_rotations(rot: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing of (F, J, 3, 3) rotations along time (σ in frames; 0 = copy)."""
    if sigma <= 0 or rot.shape[0] < 2:
        return np.array(rot, copy=True)
    shape = rot.shape
    q = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat().reshape(shape[0], -1, 4)
    q = make_continuous(q)  # consecutive quaternions on the same hemisphere
    q = gaussian_filter1d(q, sigma, axis=0, mode="nearest")
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(shape)


_TORSO_COCO = (0, 1, 2, 3, 4, 5, 6, 11, 12)


def smooth_path(path: np.ndarray, window: float, polyorder: int = 2) -> np.ndarray:
    """Savitzky–Golay smoothing of an (F, 3) path along time (window in frames; keeps
    constant-acceleration motion, including at the ends).  Short windows leave it unchanged."""
    length = int(round(window)) | 1  # odd
    if length <= polyorder + 1 or len(path) <= polyorder + 1:
        return np.array(path, copy=True)
    length = min(length, len(path) if len(path) % 2 else len(path) - 1)
    if length <= polyorder:
        return np.array(path, copy=True)
    return savgol_filter(path, length, polyorder, axis=0, mode="interp")


def smooth_translation(offset: np.ndarray, centre: np.ndarray, window: float, depth_window: float) -> np.ndarray:
    """World pelvis path from per-frame camera → pelvis offsets (F, 3), world orientation.

    A monocular solve knows the direction of the pelvis from the camera far better than its
    distance, so the direction is smoothed over ``window`` frames and the distance over the
    longer ``depth_window`` (Savitzky–Golay, quadratic).  Returns centre + direction · distance.
    """
    distance = np.linalg.norm(offset, axis=1)
    direction = smooth_path(offset / distance[:, None], window)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    distance = smooth_path(distance[:, None], depth_window)[:, 0]
    return centre + direction * distance[:, None]


def solve_camera_translation(points: np.ndarray, keypoints: np.ndarray, K: np.ndarray,
                             min_keypoints: int = 4, limb_weight: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Pelvis position in the camera frame from 2D–3D correspondences.

    Solves, per frame, the linear least squares of the pinhole equations
    x̂ (P_z + t_z) = P_x + t_x and ŷ (P_z + t_z) = P_y + t_y, with x̂, ŷ the normalised image
    coordinates of the confident keypoints, weighted by their scores.

    Args:
        points: (F, 17, 3) COCO points relative to the pelvis, camera orientation.
        keypoints: (F, 17, 3) detected pixels + score.
        K: (3, 3) intrinsics.
        min_keypoints: confident joints a frame needs.
        limb_weight: weight of elbows, wrists, knees and ankles relative to the face,
            shoulders and hips (limb poses are less certain than the torso's).
    Returns:
        (translations (F, 3), solved (F,) bool); unsolved frames are interpolated from solved
        neighbours.
    Raises:
        InputError: no frame has ``min_keypoints`` confident joints.
    """
    n = len(points)
    w = np.where(keypoints[..., 2] > KEYPOINT_THRESHOLD, keypoints[..., 2], 0.0)
    w = w * np.where(np.isin(np.arange(17), _TORSO_COCO), 1.0, limb_weight)
    xn = (keypoints[..., 0] - K[0, 2]) / K[0, 0]
    yn = (keypoints[..., 1] - K[1, 2]) / K[1, 1]
    a = np.zeros((n, 17, 2, 3))
    a[..., 0, 0] = 1.0
    a[..., 0, 2] = -xn
    a[..., 1, 1] = 1.0
    a[..., 1, 2] = -yn
    b = np.stack([xn * points[..., 2] - points[..., 0], yn * points[..., 2] - points[..., 1]], axis=-1)
    ata = np.einsum("fk,fkri,fkrj->fij", w, a, a)
    atb = np.einsum("fk,fkri,fkr->fi", w, a, b)
    solved = (w > 0).sum(axis=1) >= min_keypoints
    if not solved.any():
        raise InputError(f"no frame of the track has {min_keypoints} keypoints scoring above "
                         f"{KEYPOINT_THRESHOLD}; cannot place the person")
    t = np.zeros((n, 3))
    t[solved] = np.linalg.solve(ata[solved] + 1e-9 * np.eye(3), atb[solved][..., None])[..., 0]
    bad = solved & (t[:, 2] <= 0.05)  # behind or at the camera: not a valid solution
    solved &= ~bad
    if not solved.any():
        raise InputError("the keypoints admit no placement in front of the camera")
    idx = np.arange(n)
    for c in range(3):
        t[:, c] = np.interp(idx, idx[solved], t[solved, c])
    return t, solved


# ------------------------------------------------------------------------------------------
# The solver
# ------------------------------------------------------------------------------------------
def _pose_cam(pose_world: np.ndarray, cam_R: np.ndarray) -> np.ndarray:
    """The same pose with the root turned into the camera frame: (F, 24, 3, 3)."""
    out = np.array(pose_world, copy=True)
    out[:, 0] = cam_R @ pose_world[:, 0]
    return out


def _check_cam_position(cam_position, n_video: int) -> np.ndarray:
    """(T, 3) camera centres; zeros (camera at the origin) when none are given."""
    if cam_position is None:
        return np.zeros((n_video, 3))
    arr = np.asarray(cam_position, dtype=np.float64)
    if arr.shape != (n_video, 3) or not np.all(np.isfinite(arr)):
        raise InputError(f"cam_position must be ({n_video}, 3) finite, got {np.shape(cam_position)}")
    return arr


def solve_baseline(track, cam_R, intrinsics, fps: float, settings: BaselineSettings = BaselineSettings(),
                   progress=None, cam_position=None, proportions_from=None) -> PersonResult:
    """Solve one track with the per-frame baseline.

    Args:
        track: a ``wham_blender.tracking.Track`` (``frame_ids (F,)``, ``keypoints (F, 17, 3)``
            COCO pixels + score, ``landmarks_world (F, 33, 4)`` BlazePose world landmarks +
            visibility; ``bbox (F, 3)`` is copied when present).
        cam_R: (T, 3, 3) world-to-camera rotations of the whole clip, y-up world.
        intrinsics: (3, 3) pinhole K.
        fps: rate of the processed frames (the video's rate divided by the processing stride;
            the stride itself is read from the frame ids).
        settings: :class:`BaselineSettings`.
        progress: optional Progress sink (stage ``"baseline"``).
        cam_position: optional (T, 3) camera centres in the world (default: at the origin).
        proportions_from: optional (M, 33, 4) world landmarks to solve the bone lengths from
            instead of the track's (a part of a track solved alone keeps the whole track's skeleton).
    Returns:
        PersonResult following wham_blender/results.py, ``model="baseline"``.
    Raises:
        InputError: malformed inputs (shapes, NaNs, frames past the camera, bad K or fps).
        CancelledError: the sink was cancelled.
    """
    settings = settings.validated()
    sink = progress_mod.ensure(progress)
    frame_ids, keypoints, landmarks, cam_R_all, K = _check_inputs(track, cam_R, intrinsics, fps)
    centre_all = _check_cam_position(cam_position, len(cam_R_all))
    n = len(frame_ids)
    # Temporal steps run on every processed frame from the first to the last tracked one, so
    # gaps in the track are gaps in time (filled by interpolation), not jumps between neighbours.
    # The grid step is the processing stride (the gcd of the frame-id steps); ``fps`` is the
    # rate of that grid.
    step = int(np.gcd.reduce(np.diff(frame_ids))) if n > 1 else 1
    rows = (frame_ids - frame_ids[0]) // step
    dense = np.arange(frame_ids[0], frame_ids[-1] + 1, step)
    centre_d = centre_all[dense]
    cam_R_t = cam_R_all[frame_ids]
    sink.update("baseline", 0, 4, "inverse kinematics")

    # 1. Body pose: IK in the camera frame; smoothing with the root in the world frame (so a
    #    turning camera is not smoothed away).
    lm = landmarks[..., :3]
    if settings.ray_correction:
        lm = np.einsum("fij,fkj->fki", ray_rotations(keypoints, K), lm)
    has_pose = np.any(landmarks[..., :3] != 0, axis=(1, 2))  # MediaPipe gave world landmarks
    if not has_pose.any():
        raise InputError("no frame of the track has BlazePose world landmarks; the baseline "
                         "needs them (track the clip with the MediaPipe front end)")
    # The person's skeleton: bone lengths from the whole clip (or the default proportions).
    if settings.proportions:
        source = landmarks[has_pose] if proportions_from is None else np.asarray(proportions_from, np.float64)
        source = source[np.any(source[..., :3] != 0, axis=(1, 2))]
        rest, height, skeleton_info = estimate_proportions(source, settings, settings.height)
    else:
        height = settings.stature_prior_m if settings.height is None else float(settings.height)
        rest = skeleton.default_rest_joints(height)
        skeleton_info = {"source": "default" if settings.height is None else "given", "stature_m": height}
    targets, hints = joint_targets_from_blazepose(lm[has_pose], rest, height)
    local = fill_missing_rotations(local_from_global(solve_global_rotations(targets, rest, hints)),
                                   np.flatnonzero(has_pose), n)
    world_rows = local.copy()
    world_rows[:, 0] = np.swapaxes(cam_R_t, 1, 2) @ local[:, 0]
    pose_world_d = smooth_rotations(fill_missing_rotations(world_rows, rows, len(dense)),
                                    settings.pose_smoothing_s * fps)
    sink.update("baseline", 1, 4, "camera translation")

    # 2. Root translation from the 2D–3D correspondences, smoothed as a world path.  The
    #    unsmoothed pose is the one that matches each frame's keypoints (smoothing shrinks the
    #    limbs' swing, which would bias the depth).
    pose_rows = local if settings.translation_from_raw_pose else _pose_cam(pose_world_d[rows], cam_R_t)
    glob_cam, joints_cam = skeleton.forward_kinematics(pose_rows, rest, np.zeros((n, 3)))
    coco_rel = coco_from_joints(joints_cam, glob_cam, height)
    trans_raw, solved = solve_camera_translation(coco_rel, keypoints, K, settings.min_keypoints,
                                                 settings.limb_weight)
    offset = np.einsum("fji,fj->fi", cam_R_t, trans_raw)  # camera → pelvis, world axes
    offset_d = np.stack([np.interp(np.arange(len(dense)), rows, offset[:, c]) for c in range(3)], axis=1)
    anchor_d = smooth_translation(offset_d, centre_d, settings.trans_window_s * fps,
                                  settings.depth_window_s * fps)
    sink.update("baseline", 2, 4, "world trajectory")

    # 3. World path: contacts, velocity reset, fusion with the camera-consistent path.
    glob_w, joints_w = skeleton.forward_kinematics(pose_world_d, rest, anchor_d)
    # heel/toe sites keep the default skeleton's offsets from the ankles and feet, at this stature
    sites_d = sites_from_joints(joints_w, glob_w, skeleton.default_rest_joints(height), height)
    # the floor: fitted to the feet (tilted world); only still heel/toe points of a planted foot
    contact_d = ground.detect_contacts(sites_d, fps, anchor_d,
                                       settings=ground.ContactSettings(site_speed=settings.reset_site_speed))
    root_vel = np.zeros_like(anchor_d)
    root_vel[1:] = np.diff(anchor_d, axis=0)
    trans_world_d = ground.world_path(anchor_d, root_vel, sites_d - anchor_d[:, None, :], contact_d, fps,
                                      settings.anchor_seconds, smoothing_seconds=settings.path_smoothing_s,
                                      foot_anchored=settings.velocity_reset)
    sink.update("baseline", 3, 4, "forward kinematics")
    pose_world, trans_world, contact = pose_world_d[rows], trans_world_d[rows], contact_d[rows]
    pose_cam = _pose_cam(pose_world, cam_R_t)
    trans_cam = np.einsum("fij,fj->fi", cam_R_t, anchor_d[rows] - centre_all[frame_ids])
    joints_world = skeleton.forward_kinematics(pose_world, rest, trans_world)[1]
    sink.update("baseline", 4, 4, "done")

    bbox = getattr(track, "bbox", None)
    bbox = None if bbox is None or np.shape(bbox) != (n, 3) else np.asarray(bbox, dtype=np.float32)
    f32 = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
    return PersonResult(
        track_id=int(getattr(track, "track_id", 0)), frame_ids=frame_ids,
        pose_cam=f32(pose_cam), pose_world=f32(pose_world), betas=np.zeros((n, 10), np.float32),
        trans_cam=f32(trans_cam), trans_world=f32(trans_world), contact=f32(contact),
        model=MODEL_NAME, weights_sha256="", keypoints_2d=f32(keypoints), bbox=bbox,
        rest_joints=f32(rest), joints_world=f32(joints_world),
        info={"skeleton": "solved" if settings.proportions else "default", "height": float(height),
              "height_source": skeleton_info["source"], "proportions": skeleton_info,
              "settings": asdict(settings), "translation_solved_frames": int(solved.sum()),
              "pose_solved_frames": int(has_pose.sum())},
    )


def first_frame_pose(track, cam_R, intrinsics, fps: float, settings: BaselineSettings = BaselineSettings(),
                     seconds: float = 1.0) -> np.ndarray:
    """The baseline's camera-frame pose (24, 3, 3) of the track's first frame, from its first second.

    The pose depends only on IK (on the skeleton solved from the whole track's landmarks) and a
    Gaussian smoothing of a few frames (σ = pose_smoothing_s), so the first second gives the same
    first frame as solving the whole track, at a fraction of the
    cost (WHAM's keypoint-only path uses it to seed the network's first frame)."""
    n = max(2, int(np.ceil(seconds * fps)))
    head = replace(track, frame_ids=track.frame_ids[:n], keypoints=track.keypoints[:n], bbox=track.bbox[:n],
                   landmarks_world=None if track.landmarks_world is None else track.landmarks_world[:n],
                   landmarks_2d=None if track.landmarks_2d is None else track.landmarks_2d[:n])
    whole = None if track.landmarks_world is None else np.asarray(track.landmarks_world)
    return solve_baseline(head, cam_R, intrinsics, fps, settings, proportions_from=whole).pose_cam[0]
