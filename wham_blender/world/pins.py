"""Pinned poses and contact reach (issue 30, deliverable 4, engine side).

**Pins** are poses an animator set by hand inside a re-solved range: per person and video frame, a
joint's local rotation (results axes: the ``pose_world`` rotation of that joint relative to its
parent, joint 0 the world root orientation) and/or the pelvis position (``trans_world``, results
world metres). ``pin_person`` pulls a (spliced) person onto them: at a pinned frame the joint's
rotation and the pelvis position are the pin's exactly; around it the correction (a rotation vector
right-multiplied onto the motion, an offset added to the path) fades in and out with a smoothstep
over ``PIN_FALLOFF`` frames, and between two pins of one joint closer than twice that it is
interpolated from one to the other, so the motion never pops. The correction never reaches outside
the range: rows outside it stay bit for bit.

The pins file (``resolve --pins PINS.json``; docs/cli.md#pins)::

    {"0": {"75": {"left_elbow": [w, x, y, z], "trans_world": [x, y, z]}, ...}, ...}

person id → video frame → joint name (``skeleton.JOINT_NAMES``) → quaternion (w first, results axes,
normalised on reading) or ``"trans_world"`` → pelvis position.

**Reach** (``reach_offsets``): where a foot is held on a footprint, the smallest shift of the pelvis
that lets every held leg reach its target without stretching (hip within the leg's length of the
ankle target), as used by Apply Contact Edits (core/scene/foot_lock.py) to correct the world path over the
edited contacts before the leg IK plants the foot.
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import InputError

PIN_FALLOFF = 8          # frames over which a pin's correction fades in and out
TRANS_KEY = "trans_world"


def load_pins(path) -> dict:
    """The pins file as JSON (one clear error for an unreadable or malformed file)."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(f"pins file not found: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"pins file {path} is not valid JSON ({exc}): see docs/cli.md#pins for its format") from None


def check_pins(raw, results, a: int, b: int) -> dict[int, dict[int, dict]]:
    """Validated pins {person id: {frame: {joint index: (3, 3) rotation, 'trans_world': (3,)}}}; raises
    InputError naming the first bad entry (unknown person or joint, a frame outside A-B, bad values)."""
    from ..body.skeleton import JOINT_NAMES
    from scipy.spatial.transform import Rotation

    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise InputError("pins must be a JSON object {person id: {frame: {joint: [w, x, y, z]}}} (docs/cli.md#pins)")
    out = {}
    for pid, frames in raw.items():
        try:
            tid = int(pid)
        except (TypeError, ValueError):
            raise InputError(f"pins: person {pid!r} is not a track id") from None
        if tid not in results.persons:
            raise InputError(f"pins: unknown person {tid} (the results have {', '.join(map(str, sorted(results.persons)))})")
        if not isinstance(frames, dict):
            raise InputError(f"pins: person {tid} must map frames to joints")
        mine = {}
        for fkey, joints in frames.items():
            try:
                f = int(fkey)
            except (TypeError, ValueError):
                raise InputError(f"pins: person {tid}: frame {fkey!r} is not a frame number") from None
            if not a <= f <= b:
                raise InputError(f"pins: person {tid} frame {f} is outside the re-solved range {a}-{b}")
            if not isinstance(joints, dict) or not joints:
                raise InputError(f"pins: person {tid} frame {f} must map joint names to values")
            entry = {}
            for name, value in joints.items():
                v = np.asarray(value, np.float64) if isinstance(value, list) else None
                if name == TRANS_KEY:
                    if v is None or v.shape != (3,) or not np.isfinite(v).all():
                        raise InputError(f"pins: person {tid} frame {f}: {TRANS_KEY} must be [x, y, z] in metres")
                    entry[TRANS_KEY] = v
                    continue
                if name not in JOINT_NAMES:
                    raise InputError(f"pins: person {tid} frame {f}: unknown joint {name!r} "
                                     f"(one of {', '.join(JOINT_NAMES)} or {TRANS_KEY})")
                if v is None or v.shape != (4,) or not np.isfinite(v).all() or np.linalg.norm(v) < 1e-6:
                    raise InputError(f"pins: person {tid} frame {f}: {name} must be a quaternion [w, x, y, z]")
                w, x, y, z = v / np.linalg.norm(v)
                entry[JOINT_NAMES.index(name)] = Rotation.from_quat([x, y, z, w]).as_matrix()
            mine[f] = entry
        out[tid] = mine
    return out


def smoothstep(t):
    """3t² − 2t³ of t clipped to [0, 1]: a fade with no step in its slope at either end."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def pin_curve(frames: np.ndarray, pin_frames, values, lo: int, hi: int, falloff: int = PIN_FALLOFF) -> np.ndarray:
    """Correction (N, D) at ``frames`` from values (K, D) that must hold exactly at ``pin_frames`` (K,):
    between pins closer than ``2 × falloff`` smoothstep-interpolated from one to the next, elsewhere
    fading to 0 over ``falloff`` frames (sooner where the range [lo, hi] ends: 0 outside it)."""
    f = np.asarray(frames, np.float64)
    order = np.argsort(pin_frames)
    pf = np.asarray(pin_frames, np.float64)[order]
    pv = np.asarray(values, np.float64).reshape(len(pf), -1)[order]
    out = np.zeros((len(f), pv.shape[1]))
    inside = (f >= lo) & (f <= hi)
    for n, x in enumerate(f):
        if not inside[n] or not len(pf):
            continue
        k = int(np.searchsorted(pf, x, side="right")) - 1     # last pin at or before x
        if k >= 0 and pf[k] == x:
            out[n] = pv[k]
            continue
        left = k >= 0
        right = k + 1 < len(pf)
        if left and right and pf[k + 1] - pf[k] <= 2 * falloff:
            out[n] = pv[k] + (pv[k + 1] - pv[k]) * smoothstep((x - pf[k]) / (pf[k + 1] - pf[k]))
            continue
        if left:
            width = min(falloff, hi + 1 - pf[k])
            out[n] += pv[k] * (1.0 - smoothstep((x - pf[k]) / width))
        if right:
            width = min(falloff, pf[k + 1] - (lo - 1))
            out[n] += pv[k + 1] * (1.0 - smoothstep((pf[k + 1] - x) / width))
    return out


def pin_person(person, pins: dict, cam_R: np.ndarray, centres: np.ndarray, a: int, b: int,
               falloff: int = PIN_FALLOFF):
    """``person`` pulled onto its pins {frame: {joint index: R, 'trans_world': p}} (module docstring);
    returns (PersonResult, info). Only rows inside [a, b] near a pin change; the rest are bit for bit."""
    from scipy.spatial.transform import Rotation

    from ..body import skeleton
    from ..body.ground import person_rest

    ids = np.asarray(person.frame_ids)
    row_of = {int(f): r for r, f in enumerate(ids)}
    used = {f: e for f, e in pins.items() if f in row_of}
    skipped = sorted(set(pins) - set(used))
    pose = np.array(person.pose_world, np.float64)
    trans = np.array(person.trans_world, np.float64)
    changed = np.zeros(len(ids), bool)
    joints = sorted({j for e in used.values() for j in e if j != TRANS_KEY})
    for j in joints:
        frames = sorted(f for f, e in used.items() if j in e)
        deltas = [Rotation.from_matrix(pose[row_of[f], j].T @ used[f][j]).as_rotvec() for f in frames]
        c = pin_curve(ids, frames, deltas, a, b, falloff)
        hit = np.linalg.norm(c, axis=1) > 0
        pose[hit, j] = pose[hit, j] @ Rotation.from_rotvec(c[hit]).as_matrix()
        for f in frames:                       # exactly the pin (the rotation vector round trip is ~1e-16)
            pose[row_of[f], j] = used[f][j]
        changed |= hit
    frames = sorted(f for f, e in used.items() if TRANS_KEY in e)
    if frames:
        offsets = [used[f][TRANS_KEY] - trans[row_of[f]] for f in frames]
        c = pin_curve(ids, frames, offsets, a, b, falloff)
        hit = np.linalg.norm(c, axis=1) > 0
        trans[hit] += c[hit]
        for f in frames:
            trans[row_of[f]] = used[f][TRANS_KEY]
        changed |= hit
    for f in used:
        changed[row_of[f]] = True
    info = {"pinned_frames": len(used), "pins_skipped": skipped, "rows_moved": int(changed.sum())}
    if not changed.any():
        return person, info
    rows = np.flatnonzero(changed)
    rest = person_rest(person)
    f32 = lambda x: np.array(x, np.float32)  # noqa: E731
    pose_world, trans_world = f32(person.pose_world), f32(person.trans_world)
    pose_world[rows], trans_world[rows] = pose[rows], trans[rows]
    Rc = np.asarray(cam_R, np.float64)[ids[rows]]
    pose_cam, trans_cam = f32(person.pose_cam), f32(person.trans_cam)
    new_cam = pose[rows].copy()
    new_cam[:, 0] = Rc @ pose[rows, 0]
    pose_cam[rows] = new_cam
    trans_cam[rows] = np.einsum("fij,fj->fi", Rc, trans[rows] - np.asarray(centres, np.float64)[ids[rows]])
    joints_world = None
    if person.joints_world is not None:
        joints_world = f32(person.joints_world)
        joints_world[rows] = skeleton.forward_kinematics(pose[rows], rest, trans[rows])[1]
    return replace(person, pose_world=pose_world, trans_world=trans_world, pose_cam=pose_cam, trans_cam=trans_cam,
                   joints_world=joints_world, info=dict(person.info, pinned=info)), info


def reach_offsets(hips: np.ndarray, targets: np.ndarray, reach: np.ndarray, iterations: int = 60) -> np.ndarray:
    """Per frame, the smallest shift d (3,) of the pelvis with |hip_k + d − target_k| ≤ reach_k for every
    held leg k (Dykstra's projection onto the intersection of the balls; 0 where every leg reaches).

    hips, targets: (F, K, 3) (a target NaN where that leg is free); reach: (K,) leg lengths (any units,
    any axes: the test is rigid)."""
    hips, targets = np.asarray(hips, np.float64), np.asarray(targets, np.float64)
    out = np.zeros((len(hips), 3))
    for t in range(len(hips)):
        held = [k for k in range(hips.shape[1]) if np.isfinite(targets[t, k]).all()]
        if not held:
            continue
        centres = [targets[t, k] - hips[t, k] for k in held]        # d must lie in each ball
        radii = [float(reach[k]) for k in held]
        if all(np.linalg.norm(c) <= r for c, r in zip(centres, radii)):
            continue
        x = np.zeros(3)
        carry = [np.zeros(3) for _ in held]
        for _ in range(iterations):
            for i, (c, r) in enumerate(zip(centres, radii)):
                y = x + carry[i]
                gap = y - c
                dist = np.linalg.norm(gap)
                p = y if dist <= r else c + gap * (r / dist)
                carry[i] = y - p
                x = p
        out[t] = x
    return out
