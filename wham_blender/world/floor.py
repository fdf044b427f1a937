"""Gravity and the floor: one level floor plane at y = 0 for every person of a clip.

The solvers' world is the first camera frame turned y-up (WHAM's convention), so it is only as
level as the camera was in its first frame. This module finds the up direction and the floor
height from three kinds of evidence over the **whole clip** and turns the world so that gravity is
−y and the floor is y = 0:

1. **Planted feet** (every person together): the lowest heel/toe point of each frame where the
   one contact detector (body/ground.py) says it is planted; a plane through them, fitted robustly (iteratively reweighted, Geman–McClure
   with a 3 cm scale). A straight walk spreads these points along its path, which fixes the tilt
   about the sideways axis well and the roll about the path poorly.
2. **The camera's horizon**: people hold cameras and set tripods nearly level, so each frame's
   camera x axis is close to horizontal (``horizon_sigma_deg``). A panning camera's x axes span
   the horizontal plane, which fixes both tilts; a still camera's fixes the roll only.
3. **The bodies' own up**: the mean pelvis up axis over the clip, a weak prior (monocular poses
   stand upright in the *camera* frame, so they lean with a pitched camera).
4. **Gravity** from an accelerometer (``gravity_cam``: the unit "down" vector in the camera frame
   of each frame, from a gyro log that has one): a strong prior when present.

All four enter one linear least-squares problem around the current up estimate (re-linearised
three times). The result, :class:`Floor`, is a rigid transform of the world (rotation + height
offset) that :func:`apply_floor` applies to persons and cameras.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..body import ground, skeleton
from ..body.ground import person_kinematics

UP = ground.UP


@dataclass(frozen=True)
class FloorSettings:
    foot_sigma: float = 0.03           # m, robust scale of the plane residuals
    foot_points: float = 30.0          # the feet count as at most this many independent points (their
                                       # depth errors are correlated over the clip)
    horizon_sigma_deg: float = 1.0     # how far from level a camera's x axis is expected to be
    horizon_frames: float = 8.0        # ... as if this many independent frames (the roll is correlated)
    body_sigma_deg: float = 20.0       # clip-mean pelvis up axis about gravity (monocular poses lean with the camera)
    gravity_sigma_deg: float = 1.0     # accelerometer gravity
    lines_sigma_deg: float = 1.0       # gravity from the footage's vertical lines (camera/vertical.py)
    forward_sigma_deg: float = 20.0    # how far from level a camera's optical axis is expected to be (0 = no prior),
                                       # as if horizon_frames independent frames (≈ 7° per clip): only where the
                                       # feet do not fix the pitch (a still camera, a walk at one depth) and
                                       # nothing measures gravity (no accelerometer, too few vertical lines)
    iterations: int = 4


@dataclass
class Floor:
    """World correction: p_new = R @ p_old + t (t = (0, −height, 0) after turning)."""

    R: np.ndarray
    t: np.ndarray
    info: dict = field(default_factory=dict)

    def point(self, p: np.ndarray) -> np.ndarray:
        return np.asarray(p, np.float64) @ self.R.T + self.t


def person_height(rest_joints: np.ndarray) -> float:
    """Stature of a rest skeleton (pelvis at origin): head-to-ankle span over the default's fraction
    (:func:`wham_blender.body.skeleton.stature`)."""
    return skeleton.stature(rest_joints)


def person_contacts(person, fps: float, floor_at_zero: bool = False, sites: np.ndarray | None = None) -> np.ndarray:
    """(F, 4) the one contact detector (body/ground.py) on a PersonResult's world motion; the floor is
    y = 0 when ``floor_at_zero`` (after this stage), else the plane through the person's feet.
    ``sites``: the person's heel/toe points when the caller has them (person_kinematics)."""
    if sites is None:
        sites = person_kinematics(person)[2]
    return ground.detect_contacts(sites, fps, np.asarray(person.trans_world, np.float64),
                                  (UP, 0.0) if floor_at_zero else None)


def person_planted_points(person, fps: float, floor_at_zero: bool = False,
                          sites: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) one point per footstep the detector finds (body/ground.footsteps)."""
    if sites is None:
        sites = person_kinematics(person)[2]
    return ground.footsteps(sites, person_contacts(person, fps, floor_at_zero, sites))


def fit_up(points: np.ndarray, horizon_axes: np.ndarray | None = None, body_up: np.ndarray | None = None,
           gravity_up: np.ndarray | None = None, settings: FloorSettings = FloorSettings(),
           forward_axes: np.ndarray | None = None) -> tuple[np.ndarray, float, dict]:
    """Up unit vector and floor offset d (floor: n·p = d) from the evidence (see module docstring),
    through the one floor fit (body/ground.py)."""
    return ground.fit_floor(points, [(body_up, settings.body_sigma_deg), (gravity_up, settings.gravity_sigma_deg)],
                            horizon_axes, settings.foot_sigma, settings.foot_points, settings.horizon_sigma_deg,
                            settings.horizon_frames, settings.iterations, forward_axes,
                            settings.forward_sigma_deg)


def rotation_onto(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector a onto unit vector b."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if c < -0.999999:
        return np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def estimate_floor(persons: dict, cam_R: np.ndarray, fps: float, gravity_cam: np.ndarray | None = None,
                   settings: FloorSettings = FloorSettings(), lines_down: np.ndarray | None = None) -> Floor:
    """One floor for all ``persons`` (PersonResult, y-up world) seen by cameras ``cam_R`` (T, 3, 3);
    ``gravity_cam``: an accelerometer's down per frame (camera axes); ``lines_down``: gravity's
    direction in this world from the footage's vertical lines (camera/vertical.py)."""
    pts, ups = [], []
    for person in persons.values():
        glob, _, sites = person_kinematics(person)
        pts.append(person_planted_points(person, fps, sites=sites))
        ups.append(glob[:, 0, :, 1])  # pelvis up axis per frame
    pts = np.concatenate(pts) if pts else np.zeros((0, 3))
    body_up = np.concatenate(ups).mean(0) if ups else None
    cam_R = np.asarray(cam_R, np.float64)
    horizon = cam_R[:, 0, :]   # camera x axis in the world, per frame
    gravity_up = None
    sources = ["planted feet", "camera horizon"] + (["body up"] if body_up is not None else [])
    if gravity_cam is not None:
        g = np.asarray(gravity_cam, np.float64).reshape(-1, 3)
        g = g / np.linalg.norm(g, axis=1, keepdims=True)
        down_world = np.einsum("tji,tj->ti", cam_R[:len(g)], g) if len(g) > 1 else (cam_R[0].T @ g[0])[None]
        gravity_up = -down_world.mean(0)
        sources.append("accelerometer")
    elif lines_down is not None:   # the same gravity prior, at the lines' own σ
        gravity_up = -np.asarray(lines_down, np.float64)
        settings = replace(settings, gravity_sigma_deg=settings.lines_sigma_deg)
        sources.append("vertical lines")
    # a fallback for the pitch: not where gravity is measured (accelerometer, the footage's vertical lines)
    forward = cam_R[:, 2, :] if settings.forward_sigma_deg > 0 and gravity_up is None else None
    up, d, fit = fit_up(pts, horizon, body_up, gravity_up, settings, forward)
    R = rotation_onto(up, UP)
    t = np.array([0.0, -d, 0.0])
    tilt = float(np.degrees(np.arccos(np.clip(up @ UP, -1, 1))))
    info = {"method": " + ".join(sources), "up_in_solver_world": up.round(6).tolist(),
            "correction_deg": round(tilt, 3), "floor_height_in_solver_world_m": round(d, 4),
            "plane": "y = 0 (gravity −y)", **fit}
    return Floor(R=R, t=t, info=info)


def apply_floor(person, floor: Floor):
    """The person's world motion in the corrected world (a new PersonResult; camera-frame data kept)."""
    from dataclasses import replace

    R = floor.R
    pose_world = np.array(person.pose_world, np.float64, copy=True)
    pose_world[:, 0] = np.einsum("ij,fjk->fik", R, pose_world[:, 0])
    trans_world = floor.point(person.trans_world)
    joints_world = None if person.joints_world is None else floor.point(person.joints_world)
    f32 = lambda a: None if a is None else np.asarray(a, np.float32)  # noqa: E731
    return replace(person, pose_world=f32(pose_world), trans_world=f32(trans_world), joints_world=f32(joints_world))


def apply_floor_camera(cam_R: np.ndarray, cam_position: np.ndarray | None, floor: Floor) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera rotations and camera centres in the corrected world."""
    cam_R = np.asarray(cam_R, np.float64) @ floor.R.T
    centres = np.zeros((len(cam_R), 3)) if cam_position is None else np.asarray(cam_position, np.float64)
    return cam_R, floor.point(centres)
