"""Re-solved frames into an existing bake (issue 30, deliverable 3): only the keys inside the range
change, so every key outside it — hand edits included — stays as it is.

``pipeline.resolve`` gives a results object whose rows outside the range are the old ones bit for
bit; here its bone channels (the same ``bake.bone_channels`` as the bake) overwrite, on every baked
armature of a re-solved person, the keys whose frames lie in the range. Quaternions are turned to
the hemisphere of the key just before the range, so the rotation does not flip at the seam. Frames
of the range the bake has no key for are left alone (the re-solve found the person there and the
first bake did not: bake again to get them).
"""
from __future__ import annotations

import numpy as np

from ...wham_blender.body import skeleton
from . import armature, bake, markers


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
    return written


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
