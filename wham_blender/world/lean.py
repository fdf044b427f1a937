"""The baseline's body leans away from a camera that sees it from the side (issue 28).

MediaPipe's world landmarks, which the baseline solver's body follows, tilt a person seen from the
side away from the camera: on the nine held-out renders of bench/motion_quality.py (all side
views, the camera 0.7-18 degrees above the pelvis's line of sight) the solved trunk (pelvis -> neck)
leaned 3.9-14.0 degrees further away from the camera than the truth's, about 0.6 x the line of
sight's elevation + 3.5 degrees; seen from the front (two renders walking towards the camera, 4.8
and 12.2 degrees down) 2.1-2.8 degrees. The pixels cannot see it: the lean lies along the line of
sight. PA-MPJPE does not see it either (its alignment turns it away); MPJPE, the spine's direction,
the head's droop and W-MPJPE100 (aligned on two frames of a leaning body) do.

``upright_side_lean`` turns each frame's pelvis and trunk (the arms ride on it) about the pelvis,
about the level axis across the line of sight, by that amount times how side-on the view is (the
hip axis's squared cosine with the line of sight, ``hip_axis_along_view``). The legs keep
their world orientation: MediaPipe's shanks do not lean with the trunk (their lean error -12.8..+5
degrees; the ankles lie 3-15 cm further from the camera than the truth's), and a body turned whole,
feet and all, skated more after refinement (FS 5.9 -> 9.7 mm/frame on the steep turning render of
tests/test_world_footage.py; 8.1 with only the shanks kept). The neck keeps the head's orientation
in the world but for ``head_share`` of the turn: the head's own lean error (-7.5..+8.8 degrees,
from the face landmarks) follows the elevation but not the trunk's offset. The solver's world path
is then built again over the turned body's planted feet (``SideLean.path``), and the world stage
fits its floor again.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..body import ground, skeleton

UP = np.array([0.0, 1.0, 0.0])
# joints that keep their world orientation when the pelvis and trunk turn: both hips (and so the
# legs) and the neck (and so the head), this one but for SideLean.head_share of the turn
NECK = 12
KEEP = (NECK, 1, 2)


@dataclass(frozen=True)
class SideLean:
    """The lean removed, degrees: ``per_elevation`` x the line of sight's elevation (degrees) + ``offset_deg``."""

    per_elevation: float = 0.6
    offset_deg: float = 3.5
    # the share of the trunk's turn the head takes. Neck -> head error on the nine renders (median,
    # degrees): none 5.6-11.6 (pan15 past the 10 goal), all 3.8-10.2 (two past it), 3/4 4.0-9.4; the
    # head's droop within 2 degrees of the truth's on 2, 7 and 5 of them (3 before this correction)
    head_share: float = 0.75
    # the solver's world path is built again over the turned body's planted feet with these
    # (solvers.baseline.BaselineSettings: anchor_seconds, path_smoothing_s, velocity_reset,
    # reset_site_speed); None keeps the path
    path: object = None


def hip_axes(joints: np.ndarray) -> np.ndarray:
    """(F, 3) unit hip axes (right hip → left hip) of world joints (F, 24, 3)."""
    x = joints[:, 1] - joints[:, 2]
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-9)


def hip_axis_along_view(joints: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(F,) squared cosine between the hip axis of world joints (F, 24, 3) and the line of sight
    from camera centres (F, 3) to the pelvis: 1 where the hips point at the camera (a side view:
    sideways offsets and leans lie in depth), 0 where they lie across it (the pixels see them)."""
    ray = joints[:, 0] - centres
    cos = (hip_axes(joints) * ray).sum(1) / np.maximum(np.linalg.norm(ray, axis=1), 1e-9)
    return cos ** 2


def side_lean_angles(person, centres: np.ndarray, lean: SideLean, up: np.ndarray = UP) -> tuple[np.ndarray, np.ndarray]:
    """(angles (F,) radians, axes (F, 3) unit): per frame, the turn that undoes the lean (right-hand
    rule about the axis; it tilts the body's top towards the camera); ``up``: gravity's up in the
    person's world, ``centres`` (T, 3) the camera centres there."""
    joints = ground.person_kinematics(person)[1]
    centres = np.asarray(centres, np.float64)[np.asarray(person.frame_ids)]
    ray = joints[:, 0] - centres
    ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-9)
    elevation = np.degrees(np.arcsin(np.clip(-(ray @ up), -1.0, 1.0)))   # > 0: the camera looks down
    level = ray - (ray @ up)[:, None] * up
    level /= np.maximum(np.linalg.norm(level, axis=1, keepdims=True), 1e-9)
    angles = np.radians(lean.per_elevation * elevation + lean.offset_deg) * hip_axis_along_view(joints, centres)
    return angles, np.cross(level, up)


def upright_side_lean(person, cam_R: np.ndarray, centres: np.ndarray | None, lean: SideLean = SideLean(),
                      fps: float = 30.0, level=None):
    """The person with the lean undone (world and camera-frame poses, and the world path when
    ``lean.path``; ``info['side_lean']`` says how much). ``level``: the floor fit (floor.Floor) that
    levels this world, when it is not level yet (the lean is measured from gravity's up)."""
    from scipy.spatial.transform import Rotation

    centres = np.zeros((len(cam_R), 3)) if centres is None else np.asarray(centres, np.float64)
    up = UP if level is None else np.asarray(level.R, np.float64).T @ UP
    angles, axes = side_lean_angles(person, centres, lean, up)
    turn = Rotation.from_rotvec(axes * angles[:, None]).as_matrix()                  # (F, 3, 3)
    head_back = Rotation.from_rotvec(axes * ((1 - lean.head_share) * angles)[:, None]).as_matrix()
    pose_world = np.array(person.pose_world, np.float64, copy=True)
    glob, _ = skeleton.forward_kinematics(pose_world, np.zeros((24, 3)))
    # the root turns (the body about the pelvis); the neck and the hips, whose parents turn with it,
    # turn back (local' = Gᵀ Tᵀ G local, G the parent's world rotation): the head and legs keep theirs
    for joint in KEEP:
        G = glob[:, skeleton.PARENTS[joint]]
        back = head_back if joint == NECK else turn
        pose_world[:, joint] = np.einsum("fji,fkj,fkl->fil", G, back, G) @ pose_world[:, joint]
    pose_world[:, 0] = turn @ pose_world[:, 0]
    pose_cam = np.array(person.pose_cam, np.float64, copy=True)
    pose_cam[:, 1:] = pose_world[:, 1:]   # the local rotations below the root are the same in both frames
    ids = np.asarray(person.frame_ids)
    Rcam = np.asarray(cam_R, np.float64)[ids]
    pose_cam[:, 0] = Rcam @ turn @ np.swapaxes(Rcam, 1, 2) @ pose_cam[:, 0]
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    trans_world = np.asarray(person.trans_world, np.float64)
    if lean.path is not None:
        trans_world = _path_over_planted_feet(person, pose_world, Rcam, centres[ids], fps, lean.path)
    info = {**dict(person.info or {}), "side_lean": {"median_deg": round(float(np.degrees(np.median(angles))), 2),
                                                      "max_deg": round(float(np.degrees(np.max(np.abs(angles)))), 2)}}
    out = replace(person, pose_world=f32(pose_world), pose_cam=f32(pose_cam), trans_world=f32(trans_world), info=info)
    if person.joints_world is not None:   # the baseline's are its skeleton's: forward kinematics again
        out = replace(out, joints_world=f32(ground.person_kinematics(out)[1]))
    return out


def _path_over_planted_feet(person, pose_world, Rcam, centres, fps, path) -> np.ndarray:
    """The pelvis path of the turned body: its camera-frame position (unchanged by a turn about the
    pelvis) fused with velocities that keep its planted feet still (body/ground.world_path), as the
    baseline solver builds it."""
    rest = ground.person_rest(person)
    anchor = np.einsum("fji,fj->fi", Rcam, np.asarray(person.trans_cam, np.float64)) + centres
    glob, joints = skeleton.forward_kinematics(pose_world, rest, anchor)
    sites = ground.foot_sites(joints, glob, rest)
    contact = ground.detect_contacts(sites, fps, anchor, settings=ground.ContactSettings(site_speed=path.reset_site_speed))
    vel = np.zeros_like(anchor)
    vel[1:] = np.diff(anchor, axis=0)
    return ground.world_path(anchor, vel, sites - anchor[:, None, :], contact, fps, path.anchor_seconds,
                             smoothing_seconds=path.path_smoothing_s, foot_anchored=path.velocity_reset)
