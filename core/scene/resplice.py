"""Re-solved frames into an existing bake (issue 30, deliverable 3): only the keys inside the range
change, so every key outside it — hand edits included — stays as it is.

``pipeline.resolve`` gives a results object whose rows outside the range are the old ones bit for
bit; here its bone channels (the same ``bake.bone_channels`` as the bake) overwrite, on every baked
armature of a re-solved person, the keys whose frames lie in the range. Quaternions are turned to
the hemisphere of the key just before the range, so the rotation does not flip at the seam. Frames
of the range the bake has no key for are left alone (the re-solve found the person there and the
first bake did not: bake again to get them).

Pinned poses (issue 30, deliverable 4): ``find_pins`` tells the animator's keys inside the range
from the bake's by comparing every key of a body bone with the value the bake wrote there — the
same ``bake.bone_channels`` of the results file the armature was last baked or re-solved from. A
bone whose key differs by more than ``PIN_DEGREES`` / ``PIN_METRES`` (quaternions compared as
rotations, so a sign flip is no edit), or any key on a frame the bake did not key, is a pin. Pins go
to the engine in results axes (``world/pins.py``): a bone's rotation as its SMPL local rotation
(Basis → B·Basis·Bᵀ in Blender axes → Cᵀ·…·C), the pelvis position back through ``sites_to_blender``;
in root-bone mode the pelvis's world rotation and position through the root's key at that frame (an
edited root key pins both).
"""
from __future__ import annotations

import numpy as np

from ...wham_blender.body import skeleton
from . import armature, bake, coords, markers

PIN_DEGREES = 0.05     # a bone key further than this from the bake's is the animator's
PIN_METRES = 1e-4


def splice_person_keys(arm, person, results, ground: float, frame_start: int, a: int, b: int, fps: float) -> int:
    """Overwrite ``arm``'s bone keys at scene frames ``frame_start + [a, b]`` with ``person``'s motion;
    returns the number of keys written."""
    root_bone = arm.get("wham_root_mode") == "root_bone"
    rest = armature.bone_rest_matrices(arm, skeleton.JOINT_NAMES)
    root_rest = np.array(arm.data.bones[armature.ROOT_BONE].matrix_local) if root_bone else None
    pelvis = markers.sites_to_blender(person.trans_world, ground)
    channels = bake.bone_channels(person.pose_world, pelvis, rest, root_rest, fps)
    frames = frame_start + np.asarray(person.frame_ids, np.float64)
    inside = (person.frame_ids >= a) & (person.frame_ids <= b)
    written = 0
    curves = {(fc.data_path, fc.array_index): fc for fc in bake.object_fcurves(arm)}
    for name, ch in channels.items():
        base = f'pose.bones["{name}"]'
        quat = np.array(ch.quaternion, np.float64)
        keys = [curves.get((f"{base}.rotation_quaternion", i)) for i in range(4)]
        if all(k is not None for k in keys):
            written += _overwrite(keys, frames, quat, inside, quaternion=True)
        if ch.location is not None:
            keys = [curves.get((f"{base}.location", i)) for i in range(3)]
            if all(k is not None for k in keys):
                written += _overwrite(keys, frames, np.asarray(ch.location, np.float64), inside)
    _forget_corrections(arm, frame_start + a, frame_start + b)
    return written


def _forget_corrections(arm, lo: int, hi: int) -> None:
    """The foot lock's root shifts (core/scene/foot_lock.py) on the re-solved frames are in the new keys now
    (they differ from the bake, so they went in as pins): take those rows out of the record the next
    Apply Contact Edits undoes, so it does not undo them a second time."""
    from .foot_lock import CORRECTION_KEY, PATH_KEY

    for key in (CORRECTION_KEY, PATH_KEY):
        if key in arm.keys():
            rows = np.array(arm[key], np.float64).reshape(-1, 4)
            rows = rows[(rows[:, 0] < lo) | (rows[:, 0] > hi)]
            if len(rows):
                arm[key] = rows.ravel().tolist()
            else:
                del arm[key]


def _overwrite(fcurves, frames: np.ndarray, values: np.ndarray, inside: np.ndarray, quaternion: bool = False) -> int:
    """Set the keys of ``fcurves`` (one per component) at ``frames[inside]`` to ``values[inside]``."""
    cos = []
    for fc in fcurves:
        co = np.zeros(2 * len(fc.keyframe_points), np.float32)
        fc.keyframe_points.foreach_get("co", co)
        cos.append(co.reshape(-1, 2))
    key_frames = np.round(cos[0][:, 0]).astype(np.int64)
    where = {int(f): k for k, f in enumerate(key_frames)}
    want = [(where[int(round(f))], v) for f, v, keep in zip(frames, values, inside) if keep and int(round(f)) in where]
    if not want:
        return 0
    rows = np.array([k for k, _ in want])
    new = np.array([v for _, v in want])
    if quaternion:
        before = rows.min() - 1
        if before >= 0:   # the hemisphere of the key before the range (it may be a hand edit)
            ref = np.array([c[before, 1] for c in cos])
            flip = np.sign(new @ ref)
            new = new * np.where(flip == 0, 1.0, flip)[:, None]
    for i, fc in enumerate(fcurves):
        cos[i][rows, 1] = new[:, i]
        fc.keyframe_points.foreach_set("co", cos[i].ravel())
        fc.update()
    return len(rows) * len(fcurves)


def _curve_values(curves, frames: np.ndarray) -> np.ndarray | None:
    """(N, len(curves)) values of the F-curves evaluated at ``frames``; None when a curve is missing."""
    if any(c is None for c in curves):
        return None
    return np.array([[c.evaluate(float(f)) for c in curves] for f in frames], np.float64)


def _key_frames(curves) -> set[int]:
    out = set()
    for c in curves:
        if c is None:
            continue
        co = np.zeros(2 * len(c.keyframe_points), np.float32)
        c.keyframe_points.foreach_get("co", co)
        out |= set(np.round(co[0::2]).astype(int).tolist())
    return out


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return Rotation.from_quat(np.concatenate([q[..., 1:], q[..., :1]], axis=-1)).as_matrix()


def _angle_deg(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    q1 = q1 / np.linalg.norm(q1, axis=-1, keepdims=True)
    q2 = q2 / np.linalg.norm(q2, axis=-1, keepdims=True)
    return np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(q1 * q2, axis=-1)), 0.0, 1.0)))


def find_pins(arm, person, ground: float, frame_start: int, a: int, b: int, fps: float) -> dict:
    """The animator's keys on ``arm`` inside video frames [a, b] as pins for ``pipeline.resolve``:
    {video frame: {joint name: [w, x, y, z], 'trans_world': [x, y, z]}} in results axes (module docstring)."""
    from ...wham_blender.world.pins import TRANS_KEY

    root_bone = arm.get("wham_root_mode") == "root_bone"
    names = skeleton.JOINT_NAMES
    rest = armature.bone_rest_matrices(arm, names)
    B = rest[:, :3, :3]
    root_rest = np.array(arm.data.bones[armature.ROOT_BONE].matrix_local) if root_bone else None
    channels = bake.bone_channels(person.pose_world, markers.sites_to_blender(person.trans_world, ground),
                                  rest, root_rest, fps)
    baked_row = {int(f): r for r, f in enumerate(person.frame_ids)}
    curves = {(fc.data_path, fc.array_index): fc for fc in bake.object_fcurves(arm)}
    lo, hi = frame_start + a, frame_start + b

    def bone(name):
        base = f'pose.bones["{name}"]'
        rot = [curves.get((f"{base}.rotation_quaternion", i)) for i in range(4)]
        loc = [curves.get((f"{base}.location", i)) for i in range(3)]
        return rot, loc

    def edits(name):
        """(scene frames whose rotation was edited, ... whose location was edited) of one bone."""
        rot, loc = bone(name)
        out = []
        for group, baked in ((rot, channels[name].quaternion), (loc, channels[name].location)):
            if baked is None or any(c is None for c in group):
                out.append(set())
                continue
            frames = np.array(sorted(f for f in _key_frames(group) if lo <= f <= hi), np.int64)
            values = _curve_values(group, frames)
            edited = set()
            for f, v in zip(frames, values if values is not None else []):
                r = baked_row.get(int(f) - frame_start)
                if r is None:
                    edited.add(int(f))
                elif len(v) == 4 and _angle_deg(v, baked[r]) > PIN_DEGREES:
                    edited.add(int(f))
                elif len(v) == 3 and np.linalg.norm(v - baked[r]) > PIN_METRES:
                    edited.add(int(f))
            out.append(edited)
        return out

    pins: dict[int, dict] = {}
    C = coords.YUP_TO_ZUP
    root_rot_frames = root_loc_frames = set()
    if root_bone:
        root_rot_frames, root_loc_frames = edits(armature.ROOT_BONE)
    for j, name in enumerate(names):
        rot_frames, loc_frames = edits(name)
        if j == 0:
            rot_frames = rot_frames | root_rot_frames | root_loc_frames
            loc_frames = loc_frames | root_rot_frames | root_loc_frames
        rot, loc = bone(name)
        for f in sorted(rot_frames):
            world = B[j] @ _quat_matrix(_curve_values(rot, [f])[0]) @ B[j].T
            if j == 0 and root_bone:
                world = _root_world(arm, bone, f, root_rest)[0] @ world
            R = C.T @ world @ C
            pins.setdefault(f - frame_start, {})[name] = _matrix_quat(R).tolist()
        for f in sorted(loc_frames) if j == 0 else ():
            local = _curve_values(loc, [f])[0] @ B[0].T
            if root_bone:
                root_rot, root_pos = _root_world(arm, bone, f, root_rest)
                P = root_rot @ (local + rest[0, :3, 3] - root_rest[:3, 3]) + root_pos
            else:
                P = local + rest[0, :3, 3]
            p = C.T @ P
            p[1] += ground
            pins.setdefault(f - frame_start, {})[TRANS_KEY] = p.tolist()
    return pins


def _root_world(arm, bone, f: int, root_rest: np.ndarray):
    """(rotation, position) of the root bone at scene frame ``f`` in armature space (its keys)."""
    rot, loc = bone(armature.ROOT_BONE)
    Br = root_rest[:3, :3]
    return Br @ _quat_matrix(_curve_values(rot, [f])[0]) @ Br.T, _curve_values(loc, [f])[0] @ Br.T


def _matrix_quat(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])
