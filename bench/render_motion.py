"""Motions that drive the test body, and how they are fitted to it (numpy only).

Two sources, both in the wham_blender/skeleton.py convention (local rotations (F, 24, 3, 3),
pelvis path (F, 3), y-up, floor at y = 0):

- :func:`cmu_motion`: a CMU clip retargeted by ``wham_blender.cmu_retarget.load_cmu_motion``
  (the default skeleton's motion, used unchanged: the truth *is* that motion's rotations);
- :func:`walk_motion`: a procedural straight walk (sinusoidal hips, knees and arm swing) for
  fixtures that need people crossing on a chosen path.

:func:`fit_to_body` scales the pelvis path by the leg-length ratio (body / motion skeleton),
moves the body so its feet rest on the floor in contact frames, and returns the posed body.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from wham_blender.body import skeleton
from wham_blender.training.retarget import contact_labels, load_cmu_motion, sites_from_joints
from wham_blender.errors import InputError

from .render_body import BodyAsset, PosedBody, pose_body


@dataclass(frozen=True)
class Motion:
    """A skeleton motion: local_rot (F, 24, 3, 3), root_pos (F, 3), rest_joints (24, 3) pelvis-origin."""

    name: str
    fps: float
    local_rot: np.ndarray
    root_pos: np.ndarray
    rest_joints: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.local_rot.shape[0])


def leg_length(rest_joints: np.ndarray) -> float:
    """Mean hip→knee→ankle length of a rest skeleton (24, 3), metres."""
    legs = [np.linalg.norm(rest_joints[k] - rest_joints[h]) + np.linalg.norm(rest_joints[a] - rest_joints[k])
            for h, k, a in ((1, 4, 7), (2, 5, 8))]
    return float(np.mean(legs))


def cmu_motion(bvh_path: str | Path, start_s: float = 0.0, duration_s: float | None = None,
               fps: float = 30.0) -> Motion:
    """A window of a CMU clip on the default skeleton, its pelvis path re-centred on the origin."""
    motion = load_cmu_motion(bvh_path, fps=fps)
    first = int(round(start_s * fps))
    last = motion.n_frames if duration_s is None else first + int(round(duration_s * fps))
    if first < 0 or last > motion.n_frames or last - first < 2:
        raise InputError(f"{Path(bvh_path).name}: window {start_s:.2f}s + {duration_s}s lies outside the "
                         f"clip's {motion.n_frames / fps:.2f}s")
    root = motion.root_pos[first:last].copy()
    root[:, [0, 2]] -= root[:, [0, 2]].mean(0)  # a rigid shift of the world: truth follows it
    return Motion(name=motion.name, fps=fps, local_rot=motion.local_rot[first:last], root_pos=root,
                  rest_joints=motion.rest_joints)


def _rx(a: np.ndarray) -> np.ndarray:
    return Rotation.from_euler("x", np.asarray(a, float).reshape(-1, 1)).as_matrix()


def _ry(a: np.ndarray) -> np.ndarray:
    return Rotation.from_euler("y", np.asarray(a, float).reshape(-1, 1)).as_matrix()


def _rz(a: np.ndarray) -> np.ndarray:
    return Rotation.from_euler("z", np.asarray(a, float).reshape(-1, 1)).as_matrix()


def walk_motion(n_frames: int, fps: float, start_xz, heading: float, speed: float = 1.3,
                phase: float = 0.0, name: str = "walk", plant_feet: bool = False) -> Motion:
    """Procedural straight walk of the default skeleton.

    heading: yaw in radians (0 = walking towards +z, pi/2 = towards +x). The gait cycle length is
    matched to the stride the hip swing produces. With ``plant_feet`` the pelvis path is instead
    integrated so that the lowest heel/toe point never slides (the travel speed then follows
    from the gait, close to ``speed``); without it the pelvis moves at exactly ``speed`` and the
    feet slide a little (the committed two-people fixture was made that way).
    """
    rest = skeleton.default_rest_joints()
    t = np.arange(n_frames) / fps
    swing = np.radians(24.0)
    step = 2 * leg_length(rest) * np.sin(swing)           # one step = half a gait cycle
    phi = 2 * np.pi * t * speed / (2 * step) + phase
    local = np.tile(np.eye(3), (n_frames, 24, 1, 1))
    for side, hip, knee, ankle, sh, el, off in ((1, 1, 4, 7, 16, 18, 0.0), (-1, 2, 5, 8, 17, 19, np.pi)):
        p = phi + off
        flex = swing * np.sin(p)                          # > 0: thigh forward
        knee_flex = np.radians(5.0) + np.radians(50.0) * np.clip(np.cos(p), 0, None) ** 2
        local[:, hip] = _rx(-flex)
        local[:, knee] = _rx(knee_flex)
        local[:, ankle] = _rx(-0.3 * knee_flex + 0.25 * flex)
        arm_swing = np.radians(18.0) * np.sin(p + np.pi)  # arms swing against the same-side leg
        local[:, sh] = _rx(-arm_swing) @ _rz(np.full(n_frames, -side * np.radians(72.0)))
        local[:, el] = _ry(np.full(n_frames, -side * np.radians(18.0)) - side * 0.5 * np.clip(arm_swing, 0, None))
    local[:, 3] = _ry(np.radians(4.0) * np.sin(phi))     # counter-twist of the trunk
    local[:, 0] = _ry(np.full(n_frames, heading)) @ _ry(-np.radians(4.0) * np.sin(phi))
    direction = np.array([np.sin(heading), 0.0, np.cos(heading)])
    root = np.zeros((n_frames, 3))
    root[:, [0, 2]] = np.asarray(start_xz, float)[None] + (speed * t)[:, None] * direction[[0, 2]][None]
    root[:, 1] = rest[0, 1] - rest[[7, 8], 1].min() + 0.08  # placed on the floor by fit_to_body
    if plant_feet:
        root = _planted_root(local, rest, root)
    return Motion(name=name, fps=fps, local_rot=local, root_pos=root, rest_joints=rest)


def _planted_root(local: np.ndarray, rest: np.ndarray, root: np.ndarray) -> np.ndarray:
    """Pelvis path (F, 3) whose x/z steps cancel the horizontal motion of the lowest foot site."""
    still = root.copy()
    still[:, [0, 2]] = root[0, [0, 2]]
    glob, joints = skeleton.forward_kinematics(local, rest, still)
    sites = sites_from_joints(joints, glob, rest)                       # (F, 4, 3)
    stance = sites[..., 1].argmin(axis=1)
    idx = np.arange(1, len(sites))
    step = sites[idx, stance[1:]] - sites[idx - 1, stance[1:]]          # stance-site motion, (F-1, 3)
    out = still.copy()
    out[1:, [0, 2]] -= np.cumsum(step[:, [0, 2]], axis=0)
    return out


@dataclass(frozen=True)
class FittedMotion:
    """A motion on the rendered body: pelvis path (F, 3), contacts (F, 4), the posed body, notes."""

    motion: Motion
    root_pos: np.ndarray
    contacts: np.ndarray
    posed: PosedBody
    root_scale: float
    floor_shift: float


def fit_to_body(body: BodyAsset, motion: Motion, per_frame_floor: bool = False) -> FittedMotion:
    """Drive ``body`` with ``motion``'s rotations; the pelvis path is scaled to the body's legs.

    The floor offset is the median lowest heel/toe height over the frames (or, with
    ``per_frame_floor``, each frame's lowest point, for procedural walks without a real path).
    """
    scale = leg_length(body.rest_joints) / leg_length(motion.rest_joints)
    root = motion.root_pos * scale
    posed = pose_body(body, motion.local_rot, root)
    lowest = posed.sites[..., 1].min(axis=1)              # (F,)
    if per_frame_floor:
        shift = lowest
    else:
        shift = np.full(len(lowest), float(np.percentile(lowest, 10.0)))
    root = root - shift[:, None] * np.array([0.0, 1.0, 0.0])
    posed = pose_body(body, motion.local_rot, root)
    return FittedMotion(motion=motion, root_pos=root, contacts=contact_labels(posed.sites, motion.fps),
                        posed=posed, root_scale=scale, floor_shift=float(np.median(shift)))
