"""Foot lock: planted heel/toe points held exactly still by leg IK (the world stage's last step).

The refinement holds planted feet with a weighted term, against the pixels, the smoothness and the
priors, so a held foot still creeps a few mm a frame (3–6 mm/frame on the bench renders); an
animator would clean that up by hand. As GVHMR's post-processing does (spec refinement-notes.md §4,
``process_ik``: each contact's target held from the frame before, then IK on the legs), each
person's legs are bent after the refinement so that every heel/toe point the one contact detector
finds planted (``person.contact`` > 0.5, body/ground.py) stays on one footprint over its stretch:

1. per heel/toe point and stretch of consecutive planted frames, the footprint is the point's
   median position over the stretch, on the floor (y = 0) where the point is within
   ``floor_snap_m`` of it;
2. per foot and frame, the foot (ankle, foot joint and both points, rigidly) turns about the ankle
   so that heel → toe points along the two footprints where both are planted, then moves by the
   weighted mean of its points' offsets to their footprints: each point's offset (and the turn) is
   held at its stretch's end value and faded out over ``blend_frames`` around it (smoothstep), so
   neither a point joining or leaving the plant nor the swing pops;
3. an analytic two-bone IK moves the ankle there: the hip stays, the knee stays in the leg's bend
   plane, the thigh and shin turn by their smallest rotations and the ankle's local rotation
   takes the difference, so the foot's world orientation is kept (a toe that rolls still rolls);
   past ``soft_reach`` × the leg's length the ankle eases towards the footprint (never past
   ``reach``), so a footprint beyond the leg does not snap the knee straight.

A stretch whose point travels more than ``max_travel_share`` of the pelvis's travel over it, or
strays more than ``max_spread_m`` from its footprint, is not a footprint but the detector's mistake
(a frontal walk, docs/motion-quality.md) and is left alone.
The pelvis, its path, the spine, the arms, the head and the contacts are untouched: only the legs
below the hips move (a median 7–11 mm on the bench renders, at most 5–8 cm).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..body import skeleton
from ..body.ground import frame_runs, person_kinematics, person_rest
from ..body.kinematics import rotation_between, two_bone_ik
from .pins import smoothstep

LEGS = ((1, 4, 7, 10, (0, 1)), (2, 5, 8, 11, (2, 3)))   # hip, knee, ankle, foot joint, heel/toe points


@dataclass(frozen=True)
class FootLockSettings:
    blend_frames: int = 3        # the offset fades in before / out after a planted stretch over this many frames
    floor_snap_m: float = 0.03   # a footprint this close to the floor is put on it
    reach: float = 0.999         # of thigh + shin: the furthest the ankle may be from the hip
    min_frames: int = 2          # shorter planted stretches are not locked
    # a stretch whose point travels more than this share of the pelvis's travel over it (counted as at
    # least 0.1 m) is the contact detector's mistake, not a footprint: the foot walks with the body.
    # Measured: 0.05-0.39 on the bench renders; 0.51-1.14 on the real street clip's frontal walk, where
    # the detector plants all four points for 1.8 s while the pelvis moves 0.5 m
    max_travel_share: float = 0.5
    # ... and so is one whose point strays further than this from its footprint (the bench renders'
    # stretches: at most 0.17 m; the street clip's one that walks on less than half the pelvis's way: 0.26 m)
    max_spread_m: float = 0.2
    # past this share of thigh + shin the ankle eases towards a far footprint instead of snapping the knee
    # straight (the refined stance leg is often too short in stride to reach its footprint): on the bench
    # renders the knee's largest angular acceleration stays 5-13 deg/frame² (5-13 unlocked; 9-34 with
    # 1.0, a knee straightening 144 -> 175 deg in a frame), PA-MPJPE -0.2..-0.6 mm and FS +0.1..+0.5
    # mm/frame against 1.0
    soft_reach: float = 0.94


def foot_moves(sites: np.ndarray, ankles: np.ndarray, contact: np.ndarray, frame_ids: np.ndarray, pelvis: np.ndarray,
               s: FootLockSettings = FootLockSettings()) -> tuple[np.ndarray, np.ndarray]:
    """(offsets (F, 2, 3), turns (F, 2, 3) rotation vectors): per frame, how each foot (left, right)
    must turn about its ankle and then move for its planted points to stand on their footprints —
    turned only where both its heel and toe are planted (heel -> toe onto the footprints' heel -> toe)
    — each point's part faded in and out around its own stretches (module docstring)."""
    from scipy.spatial.transform import Rotation

    F = len(sites)
    offsets, turns = np.zeros((F, 2, 3)), np.zeros((F, 2, 3))
    for leg, (_, _, _, _, points) in enumerate(LEGS):
        target = np.full((F, 2, 3), np.nan)
        for n, p in enumerate(points):
            for a, b in frame_runs(contact[:, p] > 0.5, frame_ids):
                if b - a < s.min_frames:
                    continue
                travel = np.linalg.norm(sites[b - 1, p, [0, 2]] - sites[a, p, [0, 2]])
                if travel > s.max_travel_share * max(np.linalg.norm(pelvis[b - 1, [0, 2]] - pelvis[a, [0, 2]]), 0.1):
                    continue
                t = np.median(sites[a:b, p], axis=0)
                if np.linalg.norm(sites[a:b, p] - t, axis=-1).max() > s.max_spread_m:
                    continue
                if abs(t[1]) < s.floor_snap_m:
                    t[1] = 0.0
                target[a:b, n] = t
        has = ~np.isnan(target[..., 0])
        both = has.all(axis=1)
        pts = sites[:, list(points)]
        turn = np.zeros((F, 3))
        if both.any():
            R = rotation_between(_unit(pts[both, 1] - pts[both, 0]), _unit(target[both, 1] - target[both, 0]))
            turn[both] = Rotation.from_matrix(R).as_rotvec()
        w_turn, turn = _faded(both, turn, frame_ids, s.blend_frames)
        turn = turn * w_turn[:, None]
        turned = ankles[:, leg, None] + np.einsum("fij,fnj->fni", Rotation.from_rotvec(turn).as_matrix(),
                                                  pts - ankles[:, leg, None])
        # each point's offset to its footprint, held at its stretch's end value and faded out around
        # it; the foot moves by their weighted mean, so a point joining or leaving shifts it smoothly
        total, weight = np.zeros((F, 3)), np.zeros(F)
        for n in range(2):
            w, off = _faded(has[:, n], np.nan_to_num(target[:, n] - turned[:, n]), frame_ids, s.blend_frames)
            total += w[:, None] * off
            weight += w
        offsets[:, leg] = total / np.maximum(weight, 1.0)[:, None]
        turns[:, leg] = turn
    return offsets, turns


def _faded(held: np.ndarray, values: np.ndarray, frame_ids: np.ndarray, blend: int) -> tuple[np.ndarray, np.ndarray]:
    """(weight (F,), values (F, 3)): 1 and the values on the held rows; on the ``blend`` rows before and
    after each held stretch a smoothstep weight falling to 0 and the stretch's edge value (where two
    stretches' fades meet, the heavier one's)."""
    weight = held.astype(np.float64)
    out = np.where(held[:, None], values, 0.0)
    for a, b in frame_runs(held, frame_ids):
        for k in range(1, blend + 1):
            w = float(smoothstep(1.0 - k / (blend + 1)))
            for row, edge in ((a - k, a), (b - 1 + k, b - 1)):
                if 0 <= row < len(held) and not held[row] and abs(int(frame_ids[row]) - int(frame_ids[edge])) == k \
                        and w > weight[row]:
                    weight[row], out[row] = w, values[edge]
    return weight, out


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def leg_ik(local: np.ndarray, glob: np.ndarray, joints: np.ndarray, leg: int, target: np.ndarray,
           reach: float = 0.999, turn: np.ndarray | None = None, soft: float = 1.0) -> None:
    """Bend one leg (``LEGS[leg]``) of the (F, 24, 3, 3) local rotations in place so that its ankle
    reaches ``target`` (F, 3); the foot's world orientation is kept, or turned by ``turn`` (F, 3, 3)."""
    hip, knee, ankle, _, _ = LEGS[leg]
    H, K, A = joints[:, hip], joints[:, knee], joints[:, ankle]
    l1 = np.linalg.norm(K - H, axis=-1)
    l2 = np.linalg.norm(A - K, axis=-1)
    d = np.linalg.norm(target - H, axis=-1)
    # soft reach: past ``soft`` × the leg's length the ankle gets ever less of the way towards a far
    # target (never past ``reach``), so that the knee does not snap straight; a leg already straighter
    # may stay as straight
    full = reach * (l1 + l2)
    start = np.minimum(soft * (l1 + l2), full - 1e-6)
    span = full - start
    eased = np.where(d > start, start + span * (1 - np.exp(-np.maximum(d - start, 0) / np.maximum(span, 1e-9))), d)
    d_ok = np.clip(np.maximum(eased, np.minimum(d, np.linalg.norm(A - H, axis=-1))), np.abs(l1 - l2) + 1e-6, l1 + l2)
    R_thigh, R_shin = two_bone_ik(H, K, A, target, d_ok)
    g_hip = R_thigh @ glob[:, hip]
    g_knee = R_shin @ R_thigh @ glob[:, knee]
    parent = glob[:, skeleton.PARENTS[hip]]
    local[:, hip] = np.swapaxes(parent, -1, -2) @ g_hip
    local[:, knee] = np.swapaxes(g_hip, -1, -2) @ g_knee
    g_ankle = glob[:, ankle] if turn is None else turn @ glob[:, ankle]
    local[:, ankle] = np.swapaxes(g_knee, -1, -2) @ g_ankle


def lock_feet(person, settings: FootLockSettings = FootLockSettings()):
    """The person with its planted heel/toe points held on their footprints (module docstring);
    ``info['foot_lock']`` says how many frames were changed and how far the feet were moved (mm)."""
    from scipy.spatial.transform import Rotation

    if person.contact is None or person.n_frames < 2 or not np.any(np.asarray(person.contact) > 0.5):
        return person
    glob, joints, sites = person_kinematics(person)
    ankles = joints[:, [LEGS[0][2], LEGS[1][2]]]
    offsets, turns = foot_moves(sites, ankles, np.asarray(person.contact, np.float64), np.asarray(person.frame_ids),
                                np.asarray(person.trans_world, np.float64), settings)
    local = np.asarray(person.pose_world, np.float64).copy()
    shift = np.linalg.norm(offsets, axis=-1)
    changed = (shift > 0) | (np.linalg.norm(turns, axis=-1) > 0)
    for leg in range(2):
        rows = changed[:, leg]
        if rows.any():
            part = local[rows]
            leg_ik(part, glob[rows], joints[rows], leg, ankles[rows, leg] + offsets[rows, leg], settings.reach,
                   Rotation.from_rotvec(turns[rows, leg]).as_matrix(), settings.soft_reach)
            local[rows] = part
    _, joints_new = skeleton.forward_kinematics(local, person_rest(person), np.asarray(person.trans_world, np.float64))
    pose_cam = np.asarray(person.pose_cam, np.float64).copy()
    pose_cam[:, 1:] = local[:, 1:]   # the camera-frame pose differs in its root only
    info = dict(person.info)
    info["foot_lock"] = {"frames_changed": int(changed.any(axis=1).sum()),
                         "median_mm": round(1000 * float(np.median(shift[changed])), 1) if changed.any() else 0.0,
                         "max_mm": round(1000 * float(shift.max()), 1)}
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    return replace(person, pose_world=f32(local), pose_cam=f32(pose_cam), joints_world=f32(joints_new), info=info)

