"""CMU BVH clips → motion of the default SMPL-topology skeleton (training data for open WHAM).

Pipeline of :func:`load_cmu_motion`:

1. :func:`wham_blender.bvh.read_bvh` and its forward kinematics give every CMU joint's world
   position.  The iClone conversion's world (after the root's own rotation) is already y-up with
   the body's left along +x when it faces +z, i.e. SMPL's axes; only the floor height differs
   between files, so no axis change is needed (checked by :func:`_check_axes`).
2. The CMU joints named in :data:`CMU_JOINT_MAP` stand in for the 24 SMPL joints.
3. :func:`solve_global_rotations` turns joint positions (plus twist hints: the eye line, the
   knuckle line of each hand, the toe line of each foot) into global joint rotations of the
   default skeleton: every bone points exactly where the CMU bone points, the twist about it
   is the best fit to the hints (hinge planes of knees/elbows, hips/shoulder lines ...).
4. The CMU points are resampled to ``fps`` before the fit, the pelvis path is scaled by the ratio of
   leg lengths (default skeleton / CMU subject) so the feet keep their footing, FK of the default
   skeleton gives joints, COCO-17 points and heel/toe sites, and the floor is moved to y = 0.
5. Contact labels follow WHAM (spec §7): 1 / (1 + exp(α (v − v_t) / v_t)) on the heel and toe
   speed, v_t = 1 cm per 30 fps frame, α = 5.

Clips in :data:`HELD_OUT` are for evaluation only (see :func:`is_held_out`).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..body import skeleton
from ..io.bvh import BvhClip, forward_kinematics as bvh_forward_kinematics, read_bvh
from ..body.kinematics import (WHAM_FPS, coco_from_joints, contact_labels, head_points, local_from_global, sites_from_joints, solve_global_rotations)
from ..errors import InputError

# ------------------------------------------------------------------------------------------
# Evaluation split
# ------------------------------------------------------------------------------------------
# All of subject 007 (12 walks) plus one clip of each other motion family: a run, a dance, a
# dribble with turns, and a bend-and-lift.  These stems never enter training.
HELD_OUT: tuple[str, ...] = tuple(f"007_{i:02d}" for i in range(1, 13)) + (
    "002_03",  # run/jog
    "002_06",  # bend over, scoop up, rise, lift arm
    "005_07",  # dance: small jetes, attitude/arabesque, pirouette, turn
    "006_10",  # basketball: forward dribble, 90-degree left turns
)


# Issue 19's split: every clip trains except subject 007 (the 12 walks the benchmarks render).
HELD_OUT_SUBJECTS: tuple[str, ...] = ("007",)


def is_held_out_subject(path_or_stem: str | Path) -> bool:
    """True for clips of :data:`HELD_OUT_SUBJECTS` (stem ``<subject>_<clip>``)."""
    return Path(path_or_stem).stem.split("_")[0] in HELD_OUT_SUBJECTS


def is_held_out(path_or_stem: str | Path) -> bool:
    """True when a clip (path or stem such as ``"007_03"``) is reserved for evaluation."""
    return Path(path_or_stem).stem in HELD_OUT


def split_clips(paths, rule: str = "clips") -> tuple[list[Path], list[Path]]:
    """Split clip paths into (training, held-out) lists, each sorted.

    ``rule``: "clips" holds out :data:`HELD_OUT` (16 clips, the shipped run's split), "subject"
    only :data:`HELD_OUT_SUBJECTS` (12 clips; 49 of the 61 CMU clips train).
    """
    if rule not in ("clips", "subject"):
        raise InputError(f"held-out rule must be 'clips' or 'subject', got '{rule}'")
    test = is_held_out if rule == "clips" else is_held_out_subject
    paths = sorted(Path(p) for p in paths)
    return [p for p in paths if not test(p)], [p for p in paths if test(p)]


# ------------------------------------------------------------------------------------------
# Joint mapping (SMPL joint → CMU/iClone joint whose world position it takes)
# ------------------------------------------------------------------------------------------
CMU_JOINT_MAP: dict[str, str] = {
    "pelvis": "CC_Base_Pelvis",
    "left_hip": "CC_Base_L_Thigh", "right_hip": "CC_Base_R_Thigh",
    "spine1": "CC_Base_Waist",
    "left_knee": "CC_Base_L_Calf", "right_knee": "CC_Base_R_Calf",
    "spine2": "CC_Base_Spine01",
    "left_ankle": "CC_Base_L_Foot", "right_ankle": "CC_Base_R_Foot",
    "spine3": "CC_Base_Spine02",
    "left_foot": "CC_Base_L_ToeBase", "right_foot": "CC_Base_R_ToeBase",
    "neck": "CC_Base_NeckTwist01",
    "left_collar": "CC_Base_L_Clavicle", "right_collar": "CC_Base_R_Clavicle",
    "head": "CC_Base_Head",
    "left_shoulder": "CC_Base_L_Upperarm", "right_shoulder": "CC_Base_R_Upperarm",
    "left_elbow": "CC_Base_L_Forearm", "right_elbow": "CC_Base_R_Forearm",
    "left_wrist": "CC_Base_L_Hand", "right_wrist": "CC_Base_R_Hand",
    "left_hand": "CC_Base_L_Mid1", "right_hand": "CC_Base_R_Mid1",  # middle-finger knuckle
}
# CMU joints used only for twist: eyes (head yaw/roll), knuckles (forearm/hand twist), toes.
CMU_HINT_JOINTS = {
    "left_eye": "CC_Base_L_Eye", "right_eye": "CC_Base_R_Eye",
    "left_index": "CC_Base_L_Index1", "left_pinky": "CC_Base_L_Pinky1",
    "right_index": "CC_Base_R_Index1", "right_pinky": "CC_Base_R_Pinky1",
    "left_big_toe": "CC_Base_L_BigToe1", "left_little_toe": "CC_Base_L_PinkyToe1",
    "right_big_toe": "CC_Base_R_BigToe1", "right_little_toe": "CC_Base_R_PinkyToe1",
}

# ------------------------------------------------------------------------------------------
@dataclass
class SkeletonMotion:
    """Motion of the default skeleton (all positions metres, y-up world, floor at y = 0).

    Attributes:
        name: clip stem.
        fps: frames per second of every array.
        local_rot: (F, 24, 3, 3) local joint rotations (skeleton.py convention; joint 0 = root
            orientation in the world).
        root_pos: (F, 3) pelvis position.
        rest_joints: (24, 3) pelvis-origin rest joints the rotations were solved on.
        joints: (F, 24, 3) world joint positions (FK).
        coco: (F, 17, 3) COCO-17 world points derived from the skeleton.
        sites: (F, 4, 3) heel/toe world positions in skeleton.CONTACT_NAMES order.
        contacts: (F, 4) soft contact labels in [0, 1].
    """

    name: str
    fps: float
    local_rot: np.ndarray
    root_pos: np.ndarray
    rest_joints: np.ndarray
    joints: np.ndarray
    coco: np.ndarray
    sites: np.ndarray
    contacts: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.local_rot.shape[0])

    @property
    def global_rot(self) -> np.ndarray:
        """(F, 24, 3, 3) world rotation of every joint."""
        return skeleton.forward_kinematics(self.local_rot, self.rest_joints, self.root_pos)[0]

    @property
    def heading(self) -> np.ndarray:
        """(F,) yaw of the root in radians: angle of its +z (front) axis about world +y,
        0 when facing +z, positive towards +x."""
        front = self.local_rot[:, 0, :, 2]
        return np.arctan2(front[:, 0], front[:, 2])


# ------------------------------------------------------------------------------------------
# CMU clip → SkeletonMotion
# ------------------------------------------------------------------------------------------
def cmu_positions(clip: BvhClip) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """World positions of the mapped CMU joints.

    Returns:
        (joints (N, 24, 3) in SMPL order, hint points name → (N, 3)), metres, y-up.
    """
    body = [clip.index(CMU_JOINT_MAP[n]) for n in skeleton.JOINT_NAMES]
    extra = {k: clip.index(v) for k, v in CMU_HINT_JOINTS.items()}
    _, pos = bvh_forward_kinematics(clip, body + list(extra.values()))
    joints = pos[:, body]
    hints = {k: pos[:, j] for k, j in extra.items()}
    return joints, hints


def _check_axes(joints: np.ndarray, path) -> None:
    """Raise InputError unless the clip is y-up with +x = left when facing +z (SMPL axes)."""
    up = joints[:, 15] - joints[:, 0]
    left = joints[:, 1] - joints[:, 2]
    toe = joints[:, 10] - joints[:, 7] + joints[:, 11] - joints[:, 8]
    if np.median(up[:, 1] / np.maximum(np.linalg.norm(up, axis=1), 1e-9)) < 0.3:
        raise InputError(f"{path}: the head is not above the pelvis in most frames; "
                         "expected a y-up BVH like the CMU iClone conversion")
    front = np.cross(left, up)
    if np.median(np.sum(front * toe, axis=1)) < 0:
        raise InputError(f"{path}: the skeleton is mirrored (toes point backwards); "
                         "expected the body's left along +x when facing +z")


def cmu_hints(cmu_joints: np.ndarray, hint_points: dict[str, np.ndarray],
              height: float = skeleton.DEFAULT_HEIGHT) -> dict[int, list]:
    """Twist hints for :func:`solve_global_rotations` from CMU eyes, knuckles and toes.

    Args:
        cmu_joints: (N, 24, 3) mapped joint positions (for the head joint).
        hint_points: name → (N, 3) positions of :data:`CMU_HINT_JOINTS`.
    """
    heads = head_points(height)
    eye_line = hint_points["left_eye"] - hint_points["right_eye"]
    eye_mid = 0.5 * (hint_points["left_eye"] + hint_points["right_eye"]) - cmu_joints[:, 15]
    hints: dict[int, list] = {12: [(heads[1] - heads[2], eye_line, 0.5)],
                              15: [(heads[1] - heads[2], eye_line, 1.0),
                                   (0.5 * (heads[1] + heads[2]), eye_mid, 1.0)]}
    for side, elbow, wrist, knee, ankle, hip in (("left", 18, 20, 4, 7, 1), ("right", 19, 21, 5, 8, 2)):
        knuckles = hint_points[f"{side}_index"] - hint_points[f"{side}_pinky"]
        hints[elbow] = [((0.0, 0.0, 1.0), knuckles, 1.0)]
        hints[wrist] = [((0.0, 0.0, 1.0), knuckles, 1.0)]
        toes = hint_points[f"{side}_little_toe"] - hint_points[f"{side}_big_toe"]
        outward = (1.0, 0.0, 0.0) if side == "left" else (-1.0, 0.0, 0.0)
        hints[ankle] = [(outward, toes, 1.0)]
        hints[knee] = [(outward, toes, 0.3)]
        hints[hip] = [(outward, toes, 0.1)]
    return hints


def resample_rotations(rot: np.ndarray, src_fps: float, dst_fps: float) -> np.ndarray:
    """Slerp (N, J, 3, 3) rotations sampled at ``src_fps`` to ``dst_fps`` → (M, J, 3, 3)."""
    times = np.arange(rot.shape[0]) / src_fps
    out_times = _resample_times(rot.shape[0], src_fps, dst_fps)
    out = np.empty((len(out_times),) + rot.shape[1:])
    for j in range(rot.shape[1]):
        out[:, j] = Slerp(times, Rotation.from_matrix(rot[:, j]))(out_times).as_matrix()
    return out


def resample_linear(values: np.ndarray, src_fps: float, dst_fps: float) -> np.ndarray:
    """Linear resampling of (N, …) values from ``src_fps`` to ``dst_fps``."""
    times = np.arange(values.shape[0]) / src_fps
    out_times = _resample_times(values.shape[0], src_fps, dst_fps)
    flat = values.reshape(values.shape[0], -1)
    out = np.stack([np.interp(out_times, times, flat[:, k]) for k in range(flat.shape[1])], axis=1)
    return out.reshape((len(out_times),) + values.shape[1:])


def _resample_times(n: int, src_fps: float, dst_fps: float) -> np.ndarray:
    duration = (n - 1) / src_fps
    return np.arange(int(np.floor(duration * dst_fps + 1e-6)) + 1) / dst_fps


def _leg_length(joints: np.ndarray) -> float:
    """Median hip→knee→ankle length of both legs, (N, 24, 3) or (24, 3) joints."""
    joints = joints.reshape(-1, 24, 3)
    legs = [np.linalg.norm(joints[:, k] - joints[:, h], axis=-1) + np.linalg.norm(joints[:, a] - joints[:, k], axis=-1)
            for h, k, a in ((1, 4, 7), (2, 5, 8))]
    return float(np.median(np.concatenate(legs)))


def load_cmu_motion(bvh_path: str | Path, fps: float = WHAM_FPS,
                    height: float = skeleton.DEFAULT_HEIGHT, name_map: dict | None = None) -> SkeletonMotion:
    """Retarget one CMU BVH clip onto the default skeleton of ``height`` metres.

    ``name_map`` renames the file's joints before the fit ({joint name in the file: CMU/iClone
    name of :data:`CMU_JOINT_MAP` / :data:`CMU_HINT_JOINTS`}), so a library whose skeleton has the
    same joints under other names retargets the same way.

    Raises:
        MissingAssetError: the file does not exist.
        InputError: the file is malformed, lacks a mapped joint, has under 2 frames, or its axes
            are not the CMU conversion's.
    """
    if not fps > 0:
        raise InputError(f"fps must be positive, got {fps}")
    if not 0.5 < height < 2.5:
        raise InputError(f"height must be a human stature in metres (0.5–2.5), got {height}")
    clip = read_bvh(bvh_path)
    if name_map:
        clip = replace(clip, names=tuple(name_map.get(n, n) for n in clip.names))
    if clip.n_frames < 2:
        raise InputError(f"{bvh_path}: needs at least 2 frames, has {clip.n_frames}")
    cmu_joints, hint_points = cmu_positions(clip)
    _check_axes(cmu_joints, bvh_path)
    rest = skeleton.default_rest_joints(height)
    scale = _leg_length(rest) / _leg_length(cmu_joints)
    # Resample the CMU points (only their directions drive the fit, so linear interpolation
    # between neighbouring frames is harmless), then fit once per output frame.
    cmu_joints = resample_linear(cmu_joints, clip.fps, fps)
    hint_points = {k: resample_linear(v, clip.fps, fps) for k, v in hint_points.items()}
    hints = cmu_hints(cmu_joints, hint_points, height)
    local = local_from_global(solve_global_rotations(cmu_joints, rest, hints))
    return motion_from_rotations(Path(bvh_path).stem, fps, local, cmu_joints[:, 0] * scale, rest, height)


def motion_from_rotations(name: str, fps: float, local_rot: np.ndarray, root_pos: np.ndarray,
                          rest_joints: np.ndarray, height: float = skeleton.DEFAULT_HEIGHT,
                          ground: bool = True) -> SkeletonMotion:
    """FK, COCO points, sites and contacts of a motion; with ``ground`` the floor moves to y = 0
    (the 2nd percentile of each frame's lowest heel/toe point)."""
    glob, joints = skeleton.forward_kinematics(local_rot, rest_joints, root_pos)
    sites = sites_from_joints(joints, glob, rest_joints, height)
    root_pos = np.array(root_pos, dtype=np.float64)
    if ground:
        floor = float(np.percentile(sites[..., 1].min(axis=1), 2.0))
        shift = np.array([0.0, floor, 0.0])
        root_pos, joints, sites = root_pos - shift, joints - shift, sites - shift
    coco = coco_from_joints(joints, glob, height)
    return SkeletonMotion(name=name, fps=float(fps), local_rot=local_rot, root_pos=root_pos,
                          rest_joints=np.asarray(rest_joints, dtype=np.float64), joints=joints,
                          coco=coco, sites=sites, contacts=contact_labels(sites, fps))
