"""Gravity and the floor: one level floor plane at y = 0 for every person of a clip.

The solvers' world is the first camera frame turned y-up (WHAM's convention), so it is only as
level as the camera was in its first frame. This module finds the up direction and the floor
height from three kinds of evidence over the **whole clip** and turns the world so that gravity is
−y and the floor is y = 0:

1. **Planted feet** (every person together): the lowest heel/toe point of each frame where it is
   nearly still; a plane through them, fitted robustly (iteratively reweighted, Geman–McClure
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

from ..body import skeleton
from ..body.kinematics import sites_from_joints

UP = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class FloorSettings:
    plant_speed: float = 0.02          # m per 30 fps frame: a lowest foot point slower than this is planted
    foot_sigma: float = 0.03           # m, robust scale of the plane residuals
    foot_points: float = 30.0          # the feet count as at most this many independent points (their
                                       # depth errors are correlated over the clip)
    horizon_sigma_deg: float = 1.0     # how far from level a camera's x axis is expected to be
    horizon_frames: float = 8.0        # ... as if this many independent frames (the roll is correlated)
    body_sigma_deg: float = 20.0       # clip-mean pelvis up axis about gravity (monocular poses lean with the camera)
    gravity_sigma_deg: float = 1.0     # accelerometer gravity
    lines_sigma_deg: float = 1.0       # gravity from the footage's vertical lines (camera/vertical.py)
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


def foot_sites(joints: np.ndarray, glob_rot: np.ndarray, rest_joints: np.ndarray) -> np.ndarray:
    """(F, 4, 3) heel/toe points (skeleton.CONTACT_NAMES) carried by the ankles and feet of any
    rest skeleton (the default skeleton's site offsets, scaled to the skeleton's stature)."""
    rest = np.asarray(rest_joints, np.float64)
    h = person_height(rest)
    scale = h / skeleton.DEFAULT_HEIGHT
    default = skeleton.default_rest_joints()
    fake_rest = rest.copy()
    # sites_from_joints places site k at joint j + R_j (site_rest(h) − rest_j): use offsets of the
    # default skeleton scaled to this stature, independent of small differences in joint layout.
    for name in skeleton.CONTACT_NAMES:
        j = skeleton.SITE_PARENTS[name]
        fake_rest[j] = default[j] * scale
    return sites_from_joints(joints, glob_rot, fake_rest, h)


def person_kinematics(person) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(global rotations (F, 24, 3, 3), joints (F, 24, 3), sites (F, 4, 3)) in the person's world."""
    rest = skeleton.default_rest_joints() if person.rest_joints is None else np.asarray(person.rest_joints, np.float64)
    glob, joints = skeleton.forward_kinematics(np.asarray(person.pose_world, np.float64), rest,
                                               np.asarray(person.trans_world, np.float64))
    return glob, joints, foot_sites(joints, glob, rest)


def planted_points(sites: np.ndarray, fps: float, plant_speed: float) -> np.ndarray:
    """Lowest heel/toe point of each frame where it is nearly still: (N, 3)."""
    low_idx = sites[..., 1].argmin(axis=1)
    low = sites[np.arange(len(sites)), low_idx]
    if len(sites) < 3:
        return low
    speed = np.linalg.norm(np.diff(sites, axis=0), axis=-1) * (fps / 30.0)
    speed = np.concatenate([speed[:1], speed]) if len(speed) else np.zeros(sites.shape[:2])
    speed = np.minimum(speed, np.concatenate([speed[1:], speed[-1:]]))  # either neighbour step
    still = speed[np.arange(len(sites)), low_idx] < plant_speed
    return low[still] if still.sum() >= 5 else low


def _basis(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(u, e1)


def fit_up(points: np.ndarray, horizon_axes: np.ndarray | None = None, body_up: np.ndarray | None = None,
           gravity_up: np.ndarray | None = None, settings: FloorSettings = FloorSettings()) -> tuple[np.ndarray, float, dict]:
    """Up unit vector and floor offset d (floor: n·p = d) from the evidence (see module docstring)."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    u = UP.copy()
    if gravity_up is not None:
        u = gravity_up / np.linalg.norm(gravity_up)
    elif body_up is not None:
        u = body_up / np.linalg.norm(body_up)
    w = np.ones(len(pts))
    d = float(np.median(pts @ u)) if len(pts) else 0.0
    for _ in range(settings.iterations):
        e1, e2 = _basis(u)
        rows, rhs, wts = [], [], []
        # feet: (u + a e1 + b e2)·p − d = 0  →  a e1·p + b e2·p − d = −u·p
        if len(pts):
            rows.append(np.column_stack([pts @ e1, pts @ e2, -np.ones(len(pts))]))
            rhs.append(-(pts @ u))
            wts.append(w / settings.foot_sigma ** 2 * min(1.0, settings.foot_points / len(pts)))
        if horizon_axes is not None and len(horizon_axes):
            x = np.asarray(horizon_axes, np.float64)
            s = np.radians(settings.horizon_sigma_deg) ** 2 * len(x) / settings.horizon_frames
            rows.append(np.column_stack([x @ e1, x @ e2, np.zeros(len(x))]))
            rhs.append(-(x @ u))
            wts.append(np.full(len(x), 1.0 / s))
        for prior, sigma in ((body_up, settings.body_sigma_deg), (gravity_up, settings.gravity_sigma_deg)):
            if prior is None:
                continue
            g = prior / np.linalg.norm(prior)
            rows.append(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
            rhs.append(np.array([g @ e1, g @ e2]))
            wts.append(np.full(2, 1.0 / np.radians(sigma) ** 2))
        A, b, W = np.concatenate(rows), np.concatenate(rhs), np.concatenate(wts)
        reg = np.diag([1e-6, 1e-6, 1e-9])
        sol = np.linalg.solve(A.T @ (A * W[:, None]) + reg, A.T @ (W * b))
        n = u + sol[0] * e1 + sol[1] * e2
        norm = np.linalg.norm(n)
        u, d = n / norm, float(sol[2] / norm)
        if len(pts):  # Geman–McClure weights for the next round
            r = (pts @ u - d) / settings.foot_sigma
            w = 1.0 / (1.0 + r ** 2) ** 2
    resid = pts @ u - d if len(pts) else np.zeros(0)
    return u, d, {"points": int(len(pts)), "residual_median_m": float(np.median(np.abs(resid))) if len(pts) else None}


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
        pts.append(planted_points(sites, fps, settings.plant_speed))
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
    up, d, fit = fit_up(pts, horizon, body_up, gravity_up, settings)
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
