"""Finger joints: the 30 MANO/SMPL-H hand joints and their rotations from 3D hand landmarks.

Conventions follow wham_blender/body/skeleton.py: rotations are local to the parent joint and
expressed in the body's canonical frame (y up, +x = the body's left, +z = the body's front),
every joint's rest frame aligned with that frame. In the rest (T-pose) the left hand points
along +x with the palm facing down (and a little forward), the right hand mirrors it.

Joint order and names are SMPL-H's: ``left_index1..3, left_middle1..3, left_pinky1..3,
left_ring1..3, left_thumb1..3``, then the same for ``right_``. Joint 1 of a finger is the
knuckle (MCP; the thumb's CMC), 2 the middle joint (PIP; thumb MCP), 3 the last (DIP; thumb IP).

The rest hand (:data:`LEFT_HAND_REST`) is the CC0 MakeHuman hm08 hand (anny 0.6.2 data), turned
into the T-pose by the same rest correction the rendered test body uses (bench/render_body.py);
``tests/test_hands_solve.py`` re-derives it from the asset. MediaPipe's 21 hand landmarks map
onto it: wrist, then thumb CMC/MCP/IP/tip, then MCP/PIP/DIP/tip of index, middle, ring, pinky.

The solve (:func:`solve_hand`): the palm (wrist and four knuckles) is fitted to the rest palm
(Kabsch), which gives the hand's orientation in the landmarks' frame; every finger segment is
then expressed in its parent's frame and turned into a flexion about the joint's hinge axis
(the axis at right angles to the rest segment and the palm normal, positive = curling towards
the palm) plus, at the knuckles, a sideways spread about the palm normal. Both are clamped to
anatomical limits (:data:`LIMITS_DEG`), smoothed over time, and frames whose confidence is low
hold the last good pose and fade to the rest pose.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FINGERS = ("index", "middle", "pinky", "ring", "thumb")  # SMPL-H order
SIDES = ("left", "right")
HAND_JOINT_NAMES = tuple(f"{side}_{finger}{k}" for side in SIDES for finger in FINGERS for k in (1, 2, 3))
NUM_HAND_JOINTS = 30
WRIST_OF_SIDE = {"left": 20, "right": 21}  # SMPL joint index of each side's wrist

# MediaPipe hand landmark indices of each finger's joints 1, 2, 3 and tip (SMPL-H finger order).
MP_CHAINS = {"index": (5, 6, 7, 8), "middle": (9, 10, 11, 12), "pinky": (17, 18, 19, 20),
             "ring": (13, 14, 15, 16), "thumb": (1, 2, 3, 4)}
PALM_LANDMARKS = (0, 5, 9, 13, 17)  # wrist and the four knuckles

# Left hand rest, metres from the wrist, MediaPipe landmark order 1..20 (the wrist is the origin).
LEFT_HAND_REST = np.array([
    [0.0333, -0.0049, 0.0254], [0.0510, -0.0064, 0.0449], [0.0793, -0.0133, 0.0659], [0.0982, -0.0188, 0.0783],
    [0.0969, 0.0096, 0.0227], [0.1216, 0.0088, 0.0274], [0.1432, 0.0036, 0.0319], [0.1650, -0.0025, 0.0367],
    [0.0964, 0.0000, 0.0000], [0.1280, -0.0025, -0.0029], [0.1523, -0.0085, -0.0022], [0.1762, -0.0147, -0.0022],
    [0.0900, -0.0050, -0.0183], [0.1171, -0.0085, -0.0253], [0.1396, -0.0154, -0.0278], [0.1626, -0.0229, -0.0317],
    [0.0812, -0.0129, -0.0347], [0.1011, -0.0194, -0.0398], [0.1137, -0.0254, -0.0424], [0.1296, -0.0336, -0.0459],
])
REST_HAND_LENGTH = 0.0964  # wrist to middle knuckle of LEFT_HAND_REST (the skeleton's wrist→hand)

# (flexion min, max, spread min, max) in degrees for joints 1, 2, 3 of a finger and of the thumb.
LIMITS_DEG = {
    "finger": ((-20.0, 95.0, -25.0, 25.0), (-5.0, 115.0, 0.0, 0.0), (-5.0, 90.0, 0.0, 0.0)),
    "thumb": ((-40.0, 60.0, -45.0, 45.0), (-15.0, 75.0, 0.0, 0.0), (-15.0, 90.0, 0.0, 0.0)),
}


def rest_hand(side: str, scale: float = 1.0) -> np.ndarray:
    """The 21 rest hand points (wrist first) of ``side`` in the body frame, wrist at the origin."""
    pts = np.concatenate([np.zeros((1, 3)), LEFT_HAND_REST]) * scale
    if side == "right":
        pts = pts * np.array([-1.0, 1.0, 1.0])
    elif side != "left":
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    return pts


def hand_parents() -> tuple[int, ...]:
    """Parent of each of the 30 hand joints: -1 = that side's wrist, else an index into the 30."""
    parents = []
    for s in range(2):
        for f in range(5):
            base = s * 15 + f * 3
            parents += [-1, base, base + 1]
    return tuple(parents)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def axis_angle(axis: np.ndarray, angle) -> np.ndarray:
    """Rotation matrices about unit ``axis`` (..., 3) by ``angle`` (...) radians (Rodrigues)."""
    axis = _unit(np.asarray(axis, dtype=np.float64))
    angle = np.asarray(angle, dtype=np.float64)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    c, s = np.cos(angle), np.sin(angle)
    C = 1 - c
    return np.stack([np.stack([c + x * x * C, x * y * C - z * s, x * z * C + y * s], -1),
                     np.stack([y * x * C + z * s, c + y * y * C, y * z * C - x * s], -1),
                     np.stack([z * x * C - y * s, z * y * C + x * s, c + z * z * C], -1)], -2)


@dataclass(frozen=True)
class JointFrame:
    """Rest axes of one finger joint: e1 along the rest segment, e2 towards the palm, e3 the hinge."""

    e1: np.ndarray
    e2: np.ndarray
    e3: np.ndarray


def palm_direction(side: str) -> np.ndarray:
    """Unit normal of the rest palm, pointing out of the palm (the side the fingers curl to)."""
    pts = rest_hand(side)
    n = _unit(np.cross(pts[5] - pts[0], pts[17] - pts[0]))
    return -n if side == "left" else n


def joint_frames(side: str) -> list[JointFrame]:
    """The 15 joints' rest axes of one hand, SMPL-H order."""
    pts = rest_hand(side)
    palm = palm_direction(side)
    across = _unit(pts[17] - pts[5])  # index knuckle towards pinky knuckle
    frames = []
    for finger in FINGERS:
        chain = MP_CHAINS[finger]
        towards = _unit(palm + across) if finger == "thumb" else palm  # the thumb curls across the palm
        for k in range(3):
            e1 = _unit(pts[chain[k + 1]] - pts[chain[k]])
            e2 = _unit(towards - np.dot(towards, e1) * e1)
            frames.append(JointFrame(e1, e2, np.cross(e1, e2)))
    return frames


def compose(side: str, flexion: np.ndarray, spread: np.ndarray) -> np.ndarray:
    """Local rotations (..., 15, 3, 3) of one hand from flexion and spread angles (..., 15) radians.

    R = Rot(e3, flexion) · Rot(e2, spread): the spread turns the segment sideways about the
    palm normal, then the flexion curls it towards the palm about the hinge axis."""
    frames = joint_frames(side)
    e2 = np.stack([f.e2 for f in frames])
    e3 = np.stack([f.e3 for f in frames])
    flexion, spread = np.asarray(flexion, float), np.asarray(spread, float)
    return axis_angle(np.broadcast_to(e3, flexion.shape + (3,)), flexion) @ \
        axis_angle(np.broadcast_to(e2, spread.shape + (3,)), spread)


def hand_fk(side: str, local: np.ndarray, hand_rot: np.ndarray | None = None, scale: float = 1.0) -> np.ndarray:
    """The 21 hand points (..., 21, 3), wrist at the origin, of local rotations (..., 15, 3, 3).

    ``hand_rot`` (..., 3, 3) is the hand's (wrist's) global rotation (identity: the rest frame)."""
    rest = rest_hand(side, scale)
    lead = local.shape[:-3]
    out = np.zeros(lead + (21, 3))
    G0 = np.broadcast_to(np.eye(3), lead + (3, 3)) if hand_rot is None else hand_rot
    for i in range(1, 21):
        out[..., i, :] = np.einsum("...ab,b->...a", G0, rest[i])
    for f, finger in enumerate(FINGERS):
        chain = MP_CHAINS[finger]
        G = G0
        for k in range(3):
            G = G @ local[..., f * 3 + k, :, :]
            seg = rest[chain[k + 1]] - rest[chain[k]]
            out[..., chain[k + 1], :] = out[..., chain[k], :] + np.einsum("...ab,b->...a", G, seg)
    return out


def palm_rotation(side: str, landmarks: np.ndarray) -> np.ndarray:
    """Rotation (..., 3, 3) taking the rest palm onto the landmarks' palm (Kabsch, no scale)."""
    rest = rest_hand(side)[list(PALM_LANDMARKS)]
    obs = np.asarray(landmarks, float)[..., list(PALM_LANDMARKS), :]
    a = rest - rest.mean(0)
    b = obs - obs.mean(-2, keepdims=True)
    H = np.einsum("ni,...nj->...ij", a, b)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.zeros(H.shape)
    D[..., 0, 0] = D[..., 1, 1] = 1.0
    D[..., 2, 2] = d
    return np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)


def _limits(finger: str, k: int) -> np.ndarray:
    return np.radians(np.asarray(LIMITS_DEG["thumb" if finger == "thumb" else "finger"][k]))


def solve_frame_angles(side: str, landmarks: np.ndarray, view: np.ndarray | None = (0.0, 0.0, 1.0),
                       flip_below_deg: float = -5.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flexion and spread (N, 15) radians, clamped, and the hand rotation (N, 3, 3) of landmarks (N, 21, 3).

    ``view``: the camera's viewing direction in the landmarks' frame (MediaPipe: +z), or None.
    Landmarks from one view cannot tell a finger segment bending towards the camera from one
    bending away by the same angle (the depth of the segment's tip has two solutions); where the
    measured flexion is a hyperextension below ``flip_below_deg`` and the segment mirrored in depth
    flexes more, the mirrored segment is taken (fingers curl, they rarely bend backwards)."""
    lm = np.asarray(landmarks, float)
    R = palm_rotation(side, lm)
    P = np.einsum("nba,nkb->nka", R, lm - lm[:, :1])  # landmarks in the rest hand frame
    vw = None if view is None else np.einsum("nba,b->na", R, _unit(np.asarray(view, float)))
    flip_below = np.radians(flip_below_deg)
    frames = joint_frames(side)
    n = len(lm)
    flex, spread = np.zeros((n, 15)), np.zeros((n, 15))
    for f, finger in enumerate(FINGERS):
        chain = MP_CHAINS[finger]
        G = np.broadcast_to(np.eye(3), (n, 3, 3))
        for k in range(3):
            j = f * 3 + k
            fr = frames[j]
            d = _unit(P[:, chain[k + 1]] - P[:, chain[k]])
            v = np.einsum("nba,nb->na", G, d)  # in the parent frame
            if vw is not None:
                d2 = d - 2 * np.sum(d * vw, axis=1, keepdims=True) * vw
                v2 = np.einsum("nba,nb->na", G, d2)
                t1, t2 = np.arctan2(v @ fr.e2, v @ fr.e1), np.arctan2(v2 @ fr.e2, v2 @ fr.e1)
                v = np.where(((t1 < flip_below) & (t2 > t1))[:, None], v2, v)
            lo, hi, slo, shi = _limits(finger, k)
            if shi > slo:
                s = np.clip(-np.arcsin(np.clip(v @ fr.e3, -1, 1)), slo, shi)
            else:
                s = np.zeros(n)
            t = np.clip(np.arctan2(v @ fr.e2, v @ fr.e1), lo, hi)
            flex[:, j], spread[:, j] = t, s
            G = G @ compose_one(fr, t, s)
    return flex, spread, R


def compose_one(fr: JointFrame, flexion: np.ndarray, spread: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations Rot(e3, flexion) · Rot(e2, spread) of one joint."""
    n = len(flexion)
    return axis_angle(np.tile(fr.e3, (n, 1)), flexion) @ axis_angle(np.tile(fr.e2, (n, 1)), spread)


def _smooth(values: np.ndarray, good: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing over time (axis 0) using only the ``good`` frames (zero-phase)."""
    if sigma <= 0 or good.sum() < 2:
        return values
    t = np.arange(len(values))
    radius = int(np.ceil(3 * sigma))
    out = values.copy()
    gi = np.nonzero(good)[0]
    for i in gi:
        near = gi[(gi >= i - radius) & (gi <= i + radius)]
        w = np.exp(-0.5 * ((t[near] - i) / sigma) ** 2)
        out[i] = np.tensordot(w / w.sum(), values[near], axes=1)
    return out


@dataclass(frozen=True)
class HandSolveSettings:
    """Confidence gate, smoothing and fade of the finger solve."""

    min_confidence: float = 0.5
    smooth_s: float = 0.03     # Gaussian sigma of the angle smoothing, seconds
    fade_s: float = 0.5        # low-confidence frames fade from the last good pose to rest over this


def solve_hand(side: str, landmarks: np.ndarray, confidence: np.ndarray, fps: float,
               settings: HandSolveSettings = HandSolveSettings()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Finger rotations of one hand over a track.

    landmarks (F, 21, 3) 3D hand landmarks (metres, any rotation of the hand; NaN rows allowed
    where the hand was not found), confidence (F,). Returns (local (F, 15, 3, 3), hand rotation
    (F, 3, 3) in the landmarks' frame, weight (F,) in [0, 1]: 1 = solved this frame, fading to
    0 when held, 0 = rest)."""
    lm = np.asarray(landmarks, float)
    conf = np.asarray(confidence, float)
    F = len(lm)
    good = (conf >= settings.min_confidence) & np.all(np.isfinite(lm), axis=(1, 2))
    flex, spread = np.zeros((F, 15)), np.zeros((F, 15))
    hand_R = np.tile(np.eye(3), (F, 1, 1))
    if good.any():
        f_, s_, R_ = solve_frame_angles(side, lm[good])
        flex[good], spread[good], hand_R[good] = f_, s_, R_
    sigma = settings.smooth_s * fps
    flex, spread = _smooth(flex, good, sigma), _smooth(spread, good, sigma)
    weight = good.astype(float)
    fade = max(1, int(round(settings.fade_s * fps)))
    last = -1
    for i in range(F):  # hold the last good pose, fading to rest
        if good[i]:
            last = i
        elif last >= 0:
            w = max(0.0, 1.0 - (i - last) / fade)
            weight[i] = w
            flex[i], spread[i], hand_R[i] = flex[last] * w, spread[last] * w, hand_R[last]
    local = compose(side, flex, spread)
    return local, hand_R, weight


def solve_hands(landmarks: np.ndarray, confidence: np.ndarray, fps: float,
                settings: HandSolveSettings = HandSolveSettings()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Both hands: landmarks (F, 2, 21, 3) left then right, confidence (F, 2).

    Returns (pose_hands (F, 30, 3, 3) SMPL-H order, hand rotations (F, 2, 3, 3), weight (F, 2))."""
    lm = np.asarray(landmarks, float)
    out, rots, weights = [], [], []
    for s, side in enumerate(SIDES):
        local, R, w = solve_hand(side, lm[:, s], confidence[:, s], fps, settings)
        out.append(local)
        rots.append(R)
        weights.append(w)
    return np.concatenate(out, axis=1), np.stack(rots, axis=1), np.stack(weights, axis=1)


def angle_errors_deg(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Geodesic angle (degrees) between rotation matrices (..., 3, 3)."""
    rel = np.swapaxes(estimate, -1, -2) @ truth
    cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)
    return np.degrees(np.arccos(cos))


def refine_wrists(pose: np.ndarray, hand_rot_cam: np.ndarray, weight: np.ndarray, root_cam: np.ndarray | None = None,
                  max_change_deg: float = 180.0, limit_deg: float = 90.0) -> np.ndarray:
    """Body pose (F, 24, 3, 3) with the wrists turned towards the hands' orientation.

    ``pose`` is the pose_cam chain (joint 0 = root in the camera frame); ``hand_rot_cam``
    (F, 2, 3, 3) the hands' global rotations in the camera frame (rest hand → camera); ``weight``
    (F, 2) how much to trust them. A wrist moves to the hand only where the change is below
    ``max_change_deg`` (larger ones are a mis-detection or a left/right swap), its local
    rotation is kept within ``limit_deg`` of the rest, and the change is blended by the weight."""
    from .skeleton import PARENTS

    pose = np.array(pose, dtype=np.float64)
    F = len(pose)
    glob = np.zeros_like(pose)
    for j in range(24):
        glob[:, j] = pose[:, j] if PARENTS[j] < 0 else glob[:, PARENTS[j]] @ pose[:, j]
    for s, side in enumerate(SIDES):
        wj = WRIST_OF_SIDE[side]
        elbow = glob[:, PARENTS[wj]]
        target = np.swapaxes(elbow, -1, -2) @ hand_rot_cam[:, s]
        for i in range(F):
            w = float(weight[i, s])
            if w <= 0:
                continue
            change = np.swapaxes(pose[i, wj], -1, -2) @ target[i]
            ang = angle_errors_deg(pose[i, wj], target[i])
            if ang > max_change_deg or angle_errors_deg(np.eye(3), target[i]) > limit_deg:
                continue
            pose[i, wj] = pose[i, wj] @ _power(change, w)
    return pose


def _power(R: np.ndarray, t: float) -> np.ndarray:
    """R^t for a rotation matrix (the slerp from identity)."""
    cos = np.clip((np.trace(R) - 1) / 2, -1, 1)
    ang = np.arccos(cos)
    if ang < 1e-9:
        return np.eye(3)
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * np.sin(ang))
    return axis_angle(axis, ang * t)
