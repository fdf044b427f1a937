"""The SMPL 24-joint topology and the project's own default skeleton.

Conventions (shared by the whole engine and the results contract):
- joint order and names are SMPL's (index 0 = pelvis ... 23 = right_hand);
- rest pose is a T-pose in metres, **y up, +x = the body's left, +z = the body's front**
  (SMPL's canonical frame), with every joint's rest frame aligned to the body frame, so a joint's
  local rotation is a rotation in that frame relative to its parent;
- "world" in results is y-up as well (WHAM's ``return_y_up``), camera frames are OpenCV
  (x right, y down, z forward).

The default skeleton is for users without the licensed SMPL model. Its proportions are the
segment-length fractions of body height H published by Drillis & Contini (1966), as tabulated in
D. A. Winter, *Biomechanics and Motor Control of Human Movement* (4th ed., 2009, Fig. 4.1):
floor-to-joint heights hip 0.530 H, knee 0.285 H, ankle 0.039 H, shoulder 0.818 H, chin 0.870 H;
upper arm 0.186 H, forearm 0.146 H, hand 0.108 H, foot length 0.152 H, shoulder breadth 0.259 H,
hip breadth 0.191 H. Where SMPL places a joint that the table does not give (spine joints,
collars, the hip-joint centres inside the pelvis), the value is interpolated and marked below.
"""
from __future__ import annotations

import numpy as np

JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hand", "right_hand",
)
NUM_JOINTS = 24
PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
# Left/right mirror permutation (used by flip tests and mirroring augmentation).
FLIP_PERMUTATION = (0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20, 23, 22)
# The 20 joints WHAM's motion-decoder initialisation reads (all but feet and hands).
MAIN_JOINTS = tuple(j for j in range(24) if j not in (10, 11, 22, 23))

COCO_NAMES = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
)
COCO_FLIP_PERMUTATION = (0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15)
# Contact channels follow WHAM's J_regressor_feet rows: left heel, left toe, right heel, right toe.
CONTACT_NAMES = ("left_heel", "left_toe", "right_heel", "right_toe")

DEFAULT_HEIGHT = 1.70  # metres; close to the mean adult stature of the CMU subjects

# Floor-referenced rest positions as fractions of H: (x lateral, y height, z forward).
_FRACTIONS = {
    "pelvis": (0.0, 0.545, 0.0),          # between hip centres and spine1 (interpolated)
    "left_hip": (0.050, 0.530, 0.0),      # hip-joint centres ~0.55 of hip breadth apart
    "right_hip": (-0.050, 0.530, 0.0),
    "spine1": (0.0, 0.600, -0.005),       # lumbar, interpolated
    "left_knee": (0.050, 0.285, 0.0),
    "right_knee": (-0.050, 0.285, 0.0),
    "spine2": (0.0, 0.665, -0.005),       # lower thorax, interpolated
    "left_ankle": (0.050, 0.039, -0.010),
    "right_ankle": (-0.050, 0.039, -0.010),
    "spine3": (0.0, 0.720, -0.005),       # chest (nipple height 0.720 H)
    "left_foot": (0.055, 0.012, 0.085),   # ball of the foot, ~0.65 foot length ahead of the heel
    "right_foot": (-0.055, 0.012, 0.085),
    "neck": (0.0, 0.835, -0.010),         # between shoulder (0.818 H) and chin (0.870 H)
    "left_collar": (0.040, 0.800, -0.005),
    "right_collar": (-0.040, 0.800, -0.005),
    "head": (0.0, 0.890, 0.005),          # base of the skull
    "left_shoulder": (0.105, 0.818, -0.010),  # joint centres inside the 0.259 H breadth
    "right_shoulder": (-0.105, 0.818, -0.010),
    "left_elbow": (0.291, 0.818, -0.010),     # + upper arm 0.186 H
    "right_elbow": (-0.291, 0.818, -0.010),
    "left_wrist": (0.437, 0.818, -0.010),     # + forearm 0.146 H
    "right_wrist": (-0.437, 0.818, -0.010),
    "left_hand": (0.491, 0.818, -0.010),      # half of the hand length 0.108 H
    "right_hand": (-0.491, 0.818, -0.010),
}
# Extra surface sites (floor-referenced fractions of H) used for contacts and footprints.
_SITE_FRACTIONS = {
    "left_heel": (0.050, 0.0, -0.040), "left_toe": (0.055, 0.0, 0.112),
    "right_heel": (-0.050, 0.0, -0.040), "right_toe": (-0.055, 0.0, 0.112),
}
SITE_PARENTS = {"left_heel": 7, "left_toe": 10, "right_heel": 8, "right_toe": 11}


def default_rest_joints(height: float = DEFAULT_HEIGHT, floor_origin: bool = False) -> np.ndarray:
    """Rest joint positions of the default skeleton, (24, 3) float64 metres.

    With ``floor_origin`` the floor is y = 0 under the feet; otherwise the pelvis is at the
    origin (SMPL's convention).
    """
    joints = np.array([_FRACTIONS[n] for n in JOINT_NAMES], dtype=np.float64) * height
    if not floor_origin:
        joints -= joints[0]
    return joints


def default_sites(height: float = DEFAULT_HEIGHT, floor_origin: bool = False) -> np.ndarray:
    """Heel and toe sites of the default skeleton in CONTACT_NAMES order, (4, 3) metres."""
    sites = np.array([_SITE_FRACTIONS[n] for n in CONTACT_NAMES], dtype=np.float64) * height
    if not floor_origin:
        sites -= np.array(_FRACTIONS["pelvis"]) * height
    return sites


def bone_offsets(rest_joints: np.ndarray) -> np.ndarray:
    """Offset of each joint from its parent, (24, 3); the root's offset is its position."""
    rest_joints = np.asarray(rest_joints)
    offsets = rest_joints.copy()
    for j in range(1, NUM_JOINTS):
        offsets[..., j, :] = rest_joints[..., j, :] - rest_joints[..., PARENTS[j], :]
    return offsets


def forward_kinematics(local_rotations: np.ndarray, rest_joints: np.ndarray,
                       root_translation: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Global joint rotations and positions from local rotations.

    Args:
        local_rotations: (..., 24, 3, 3) rotation of each joint relative to its parent
            (joint 0 relative to the world).
        rest_joints: (24, 3) or (..., 24, 3) rest positions.
        root_translation: (..., 3) world position of the root joint; default: its rest position.

    Returns:
        (global_rotations (..., 24, 3, 3), positions (..., 24, 3)).
    """
    local_rotations = np.asarray(local_rotations, dtype=np.float64)
    offsets = bone_offsets(np.asarray(rest_joints, dtype=np.float64))
    batch = local_rotations.shape[:-3]
    offsets = np.broadcast_to(offsets, batch + (NUM_JOINTS, 3))
    rot = np.empty_like(local_rotations)
    pos = np.empty(batch + (NUM_JOINTS, 3))
    rot[..., 0, :, :] = local_rotations[..., 0, :, :]
    pos[..., 0, :] = offsets[..., 0, :] if root_translation is None else root_translation
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        rot[..., j, :, :] = rot[..., p, :, :] @ local_rotations[..., j, :, :]
        pos[..., j, :] = pos[..., p, :] + np.einsum("...ij,...j->...i", rot[..., p, :, :], offsets[..., j, :])
    return rot, pos


# Body segments whose lengths the solvers estimate and the benches score (issue 28): name →
# (from, to), each a joint index or a pair of joints whose midpoint is meant; left/right pairs
# share one length.
SEGMENTS = {
    "thigh": ((1, 4), (2, 5)),
    "shin": ((4, 7), (5, 8)),
    "upper_arm": ((16, 18), (17, 19)),
    "forearm": ((18, 20), (19, 21)),
    "hip_breadth": ((1, 2),),
    "shoulder_breadth": ((16, 17),),
    "torso": (((1, 2), (16, 17)),),        # hip centre → shoulder centre
    "neck_head": (((16, 17), 15),),        # shoulder centre → head joint
}


def _point(joints: np.ndarray, ref) -> np.ndarray:
    if isinstance(ref, tuple):
        return 0.5 * (joints[..., ref[0], :] + joints[..., ref[1], :])
    return joints[..., ref, :]


def segment_lengths(joints: np.ndarray) -> dict[str, np.ndarray]:
    """Lengths of :data:`SEGMENTS` (left and right averaged) of (..., 24, 3) joint positions."""
    joints = np.asarray(joints, dtype=np.float64)
    return {name: np.mean([np.linalg.norm(_point(joints, b) - _point(joints, a), axis=-1) for a, b in pairs], axis=0)
            for name, pairs in SEGMENTS.items()}


# Lengths of SEGMENTS in the default skeleton as fractions of its height; the vertical part of the
# stature (ankle → head joint) is shin + thigh + torso + the neck_head rise.
_ANKLE_HEIGHT, _HEAD_HEIGHT = 0.039, 0.890


def default_segment_lengths(height: float = DEFAULT_HEIGHT) -> dict[str, float]:
    """:func:`segment_lengths` of the default skeleton of ``height``."""
    return {k: float(v) for k, v in segment_lengths(default_rest_joints(height)).items()}


def stature(rest_joints: np.ndarray) -> float:
    """Stature (metres) of a rest skeleton (pelvis at the origin, y up): its head-joint-to-ankle span
    over the default skeleton's fraction of stature (0.890 − 0.039)."""
    rest = np.asarray(rest_joints, np.float64)
    span = rest[JOINT_NAMES.index("head"), 1] - 0.5 * (rest[JOINT_NAMES.index("left_ankle"), 1]
                                                      + rest[JOINT_NAMES.index("right_ankle"), 1])
    return float(span / (_HEAD_HEIGHT - _ANKLE_HEIGHT))


def stature_of_segments(lengths: dict[str, float]) -> float:
    """Stature (metres) of the skeleton :func:`rest_joints_from_segments` builds from ``lengths``:
    its head-joint-to-ankle span over the default's fraction (0.890 − 0.039), which is what
    ``world.floor.person_height`` reads back from the rest joints."""
    d = default_segment_lengths(1.0)
    rise = _FRACTIONS["head"][1] - _FRACTIONS["left_shoulder"][1]          # neck_head's vertical part
    shin_rise = _FRACTIONS["left_knee"][1] - _FRACTIONS["left_ankle"][1]
    torso_rise = _FRACTIONS["left_shoulder"][1] - _FRACTIONS["left_hip"][1]
    span = (lengths["shin"] * shin_rise / d["shin"] + lengths["thigh"] + lengths["torso"] * torso_rise / d["torso"]
            + lengths["neck_head"] * rise / d["neck_head"])
    return float(span / (_HEAD_HEIGHT - _ANKLE_HEIGHT))


def rest_joints_from_segments(lengths: dict[str, float]) -> tuple[np.ndarray, float]:
    """A rest skeleton (pelvis at the origin) with the given :data:`SEGMENTS` lengths (issue 28).

    Each segment of the default skeleton is stretched to its length along its own direction (the
    spine joints, collars and shoulders along the torso, the neck and head joint along the neck);
    what no segment covers (hands, feet, the ankle's height over the floor, the face points) keeps
    the default proportions of the skeleton's stature, :func:`stature_of_segments`.

    Returns:
        (rest joints (24, 3), stature in metres as ``world.floor.person_height`` measures it).
    """
    h = stature_of_segments(lengths)
    d = default_segment_lengths(h)
    r = {k: float(lengths[k]) / d[k] for k in d}
    P = default_rest_joints(h, floor_origin=True)
    out = P.copy()
    hip_y = 0.5 * (P[1, 1] + P[2, 1])
    sh = 0.5 * (P[16] + P[17])
    # torso: spine joints, collars and shoulders rise from the hip centre by the torso ratio
    for j in (0, 3, 6, 9, 13, 14, 16, 17):
        out[j, 1] = hip_y + (P[j, 1] - hip_y) * r["torso"]
        out[j, 2] = P[j, 2] * r["torso"]
    sh_new = 0.5 * (out[16] + out[17])
    for j in (12, 15):   # neck and head joint: stretched about the shoulder centre
        out[j] = sh_new + (P[j] - sh) * r["neck_head"]
    # breadths
    for j in (13, 14, 16, 17):
        out[j, 0] = P[j, 0] * r["shoulder_breadth"]
    for j in (1, 2):
        out[j, 0] = P[j, 0] * r["hip_breadth"]
    # arms: along x from the shoulders
    for s, e, w, hand in ((16, 18, 20, 22), (17, 19, 21, 23)):
        out[e] = out[s] + (P[e] - P[s]) * r["upper_arm"]
        out[w] = out[e] + (P[w] - P[e]) * r["forearm"]
        out[hand] = out[w] + (P[hand] - P[w])
    # legs: down from the hips
    for hip, knee, ankle, foot in ((1, 4, 7, 10), (2, 5, 8, 11)):
        out[knee] = out[hip] + (P[knee] - P[hip]) * r["thigh"]
        out[ankle] = out[knee] + (P[ankle] - P[knee]) * r["shin"]
        out[foot] = out[ankle] + (P[foot] - P[ankle])
    stature_m = stature(out)
    return out - out[0], stature_m
