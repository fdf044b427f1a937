"""Foot lock: pin planted feet to their footprints, re-runnable after the user edits footprints.

The footprints (core/markers.py) are the source of truth: an empty per contact interval with
``foot``, ``frame_start`` and ``frame_end`` custom properties and an ``… ankle`` child marking
where the ankle should be. Move a footprint, change its frames, delete or duplicate one, then
call ``apply_foot_lock`` again: it always starts from the motion as baked.

Two modes:
- ``"ik"``: one IK constraint per leg on the knee bone (chain of 2: thigh + shin, whose tail is
  the ankle) aiming at a ``… lock`` empty. The empty's location is keyed to the active
  footprint's ankle target and the constraint's influence is keyed 1 inside each interval,
  fading to 0 over ``blend_frames`` outside it. The baked keys are untouched.
- ``"root"``: the root channel (the ``root`` bone in root-bone mode, else the pelvis location) is
  shifted horizontally so planted ankles sit over their targets; between contacts the shift is
  interpolated, so the body never jumps. The shift applied is stored on the armature and taken
  off again before the next run.

In both modes the world path comes first (issue 30, deliverable 4): over the frames of every
footprint the animator moved or added (one whose ankle target is not where the baked ankle was over
its frames, on average, within ``EDITED_M``), the pelvis path is corrected by the smallest shift that
lets each held leg reach its target without stretching (``world/pins.reach_offsets``: the hip within
``REACH`` × the leg's length of the ankle target, every footprint held on that frame counted),
faded in and out over ``PATH_FALLOFF`` frames (``world/pins.pin_curve``). Only the root channel's
keys on those frames change; their values as baked are kept on the armature and put back, bit for
bit, before the next run, so a deleted footprint leaves the path as baked.
"""
from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np

from ...wham_blender.errors import InputError
from . import bake

ANKLES = {"left": ("left_ankle", "left_knee"), "right": ("right_ankle", "right_knee")}
CONSTRAINT_PREFIX = "WHAM foot lock"
CORRECTION_KEY = "wham_root_correction"   # armature property: [frame, dx, dy, dz] rows applied
PATH_KEY = "wham_path_correction"         # armature property: [frame, x, y, z] root keys as they were
EDITED_M = 1e-3      # a footprint's ankle target this far from the baked ankle's mean was edited
REACH = 0.998        # of the leg's length: how far the hip may be from a held ankle target
PATH_FALLOFF = 6     # frames over which the path correction fades in and out
MODES = ("ik", "root")


@dataclass(frozen=True)
class Footprint:
    foot: str
    frame_start: int
    frame_end: int
    target: np.ndarray   # (3,) world position of the ankle during contact


def footprints_of(arm) -> list[Footprint]:
    """The armature's footprints as they are now in the scene (after any user edits)."""
    group = bpy.data.objects.get(arm.get("wham_footprints", ""))
    if group is None:
        raise InputError(f"{arm.name} has no footprints: bake it with contacts on")
    prints = []
    for fp in group.children:
        if "foot" not in fp.keys() or fp["foot"] not in ANKLES:
            continue
        target = next((c for c in fp.children if c.name.endswith("ankle")), fp)
        prints.append(Footprint(fp["foot"], int(fp["frame_start"]), int(fp["frame_end"]),
                                np.array(target.matrix_world.translation)))
    return sorted(prints, key=lambda p: (p.frame_start, p.foot))


def apply_foot_lock(arm, mode: str = "ik", blend_frames: int = 3) -> int:
    """Pin planted feet; returns the number of footprints used. Re-running replaces the last run."""
    if arm is None or arm.type != "ARMATURE" or "wham_person" not in arm.keys():
        raise InputError("foot lock needs a baked capture armature")
    if mode not in MODES:
        raise InputError(f"foot lock mode must be one of {', '.join(MODES)}, got {mode!r}")
    bpy.context.view_layer.update()
    prints = footprints_of(arm)
    remove_foot_lock(arm)
    _correct_path(arm, prints)
    if mode == "ik":
        _ik_lock(arm, prints, max(0, int(blend_frames)))
    else:
        _root_lock(arm, prints)
    return len(prints)


def remove_foot_lock(arm) -> None:
    """Undo a previous foot lock: constraints, lock empties and any root correction."""
    for name, (_, knee) in ANKLES.items():
        pb = arm.pose.bones[knee]
        for con in [c for c in pb.constraints if c.name.startswith(CONSTRAINT_PREFIX)]:
            pb.constraints.remove(con)
        empty = bpy.data.objects.get(_lock_name(arm, name))
        if empty is not None:
            action = empty.animation_data.action if empty.animation_data else None
            bpy.data.objects.remove(empty)
            if action is not None and action.users == 0:
                bpy.data.actions.remove(action)
    if arm.animation_data is not None and arm.animation_data.action is not None:
        _clear_influence_curves(arm)
    if CORRECTION_KEY in arm.keys():
        rows = np.array(arm[CORRECTION_KEY], dtype=np.float64).reshape(-1, 4)
        _shift_root(arm, rows[:, 0], -rows[:, 1:])
        del arm[CORRECTION_KEY]
    if PATH_KEY in arm.keys():
        rows = np.array(arm[PATH_KEY], dtype=np.float32).reshape(-1, 4)
        _set_root(arm, rows[:, 0], rows[:, 1:])
        del arm[PATH_KEY]


def _ankles_over(arm, frames) -> dict[int, dict[str, np.ndarray]]:
    """{scene frame: {'left'/'right': (hip, ankle)}} world positions of the motion as it is now."""
    scene, current, out = bpy.context.scene, bpy.context.scene.frame_current, {}
    M = arm.matrix_world
    for f in sorted(frames):
        scene.frame_set(int(f))
        out[int(f)] = {foot: (np.array(M @ arm.pose.bones[ANKLES[foot][1].replace("knee", "hip")].head),
                              np.array(M @ arm.pose.bones[ankle].head)) for foot, (ankle, _) in ANKLES.items()}
    scene.frame_set(current)
    return out


def _correct_path(arm, prints: list[Footprint]) -> int:
    """Shift the root over the edited footprints' frames so that each held leg reaches (module
    docstring); returns the number of frames whose keys changed."""
    from ...wham_blender.world.pins import pin_curve, reach_offsets

    if not prints:
        return 0
    frames = {f for p in prints for f in range(p.frame_start, p.frame_end + 1)}
    pose = _ankles_over(arm, frames)
    edited = [p for p in prints if np.linalg.norm(
        np.mean([pose[f][p.foot][1] for f in range(p.frame_start, p.frame_end + 1)], axis=0) - p.target) > EDITED_M]
    if not edited:
        return 0
    held = sorted({f for p in edited for f in range(p.frame_start, p.frame_end + 1)})
    scale = float(np.linalg.norm(np.array(arm.matrix_world)[:3, 0]))
    reach = np.array([REACH * scale * (arm.data.bones[knee.replace("knee", "hip")].length + arm.data.bones[knee].length)
                      for _, knee in ANKLES.values()])
    hips = np.array([[pose[f][foot][0] for foot in ANKLES] for f in held])
    targets = np.full(hips.shape, np.nan)
    for n, f in enumerate(held):
        for p in prints:
            if p.frame_start <= f <= p.frame_end:
                targets[n, list(ANKLES).index(p.foot)] = p.target
    shift = reach_offsets(hips, targets, reach)
    keyed = _root_key_frames(arm)
    delta = pin_curve(keyed, held, shift, int(keyed.min()), int(keyed.max()), PATH_FALLOFF)
    moved = np.linalg.norm(delta, axis=1) > 0
    if not moved.any():
        return 0
    originals = _root_values(arm, keyed[moved])
    arm[PATH_KEY] = np.column_stack([keyed[moved], originals]).ravel().tolist()
    _shift_root(arm, keyed[moved], delta[moved])
    return int(moved.sum())


def _key_table(fc) -> tuple[np.ndarray, dict]:
    """An F-curve's keys as (co (n, 2) float32, {frame: row})."""
    co = np.empty(2 * len(fc.keyframe_points), np.float32)
    fc.keyframe_points.foreach_get("co", co)
    co = co.reshape(-1, 2)
    return co, {float(f): k for k, f in enumerate(co[:, 0])}


def _write_keys(fc, co: np.ndarray) -> None:
    """Write the keys (co (n, 2)) back, handles on the keys (the bake's linear channels)."""
    flat = co.ravel()
    fc.keyframe_points.foreach_set("co", flat)
    fc.keyframe_points.foreach_set("handle_left", flat)
    fc.keyframe_points.foreach_set("handle_right", flat)
    fc.update()


def _root_values(arm, frames: np.ndarray) -> np.ndarray:
    """(N, 3) the root channel's key values at ``frames``."""
    out = []
    for fc in _root_curves(arm):
        co, index = _key_table(fc)
        out.append([co[index[float(f)], 1] for f in np.asarray(frames, np.float32)])
    return np.array(out, np.float32).T


def _set_root(arm, frames: np.ndarray, values: np.ndarray) -> None:
    """Put the root channel's keys at ``frames`` back to ``values`` (N, 3), exactly."""
    for i, fc in enumerate(_root_curves(arm)):
        co, index = _key_table(fc)
        for f, v in zip(np.asarray(frames, np.float32), values[:, i]):
            co[index[float(f)], 1] = v
        _write_keys(fc, co)


def _lock_name(arm, foot: str) -> str:
    return f"{arm.name} {foot} lock"


def _ik_lock(arm, prints: list[Footprint], blend: int) -> None:
    collection = arm.users_collection[0]
    for foot, (_, knee) in ANKLES.items():
        mine = [p for p in prints if p.foot == foot]
        if not mine:
            continue
        empty = bpy.data.objects.new(_lock_name(arm, foot), None)
        empty.empty_display_type = "SPHERE"
        empty.empty_display_size = 0.04
        collection.objects.link(empty)
        con = arm.pose.bones[knee].constraints.new("IK")
        con.name = f"{CONSTRAINT_PREFIX} {foot}"
        con.target = empty
        con.chain_count = 2
        con.use_tail = True
        _key_lock_target(empty, mine)
        _key_influence(arm, knee, con.name, mine, blend)


def _key_lock_target(empty, prints: list[Footprint]) -> None:
    frames = np.array([p.frame_start for p in prints], dtype=np.float64)
    targets = np.array([p.target for p in prints])
    constant = bake.key_interpolation(np.arange(0, 2 * len(prints), 2), False)
    writer = bake.ChannelWriter(empty, f"{empty.name} motion")
    for i in range(3):
        bake.keyframe_property(writer, "location", frames, targets[:, i], constant, i, "Foot lock")
    empty.location = targets[0]


def _key_influence(arm, knee: str, con_name: str, prints: list[Footprint], blend: int) -> None:
    frames, values = [], []
    for p in prints:
        frames += [p.frame_start - blend, p.frame_start, p.frame_end, p.frame_end + blend]
        values += [0.0, 1.0, 1.0, 0.0]
    frames, values = np.array(frames, dtype=np.float64), np.array(values)
    order = np.argsort(frames, kind="stable")
    frames, values = frames[order], values[order]
    keep = np.concatenate([[True], np.diff(frames) > 0])   # overlapping ramps: first key wins
    frames, values = frames[keep], values[keep]
    path = f'pose.bones["{knee}"].constraints["{con_name}"].influence'
    fc = _channels(arm).fcurves.new(path, index=0)
    linear = bake.key_interpolation(np.arange(len(frames)), True)
    bake.write_keys(fc, frames, values, linear)


def _channels(obj):
    """The F-curve container of an object's action, on either Action API."""
    action = obj.animation_data.action
    if hasattr(action, "fcurves") and not hasattr(action, "slots"):
        return action
    if hasattr(action, "layers") and action.layers:
        return action.layers[0].strips[0].channelbag(obj.animation_data.action_slot)
    return action


def _clear_influence_curves(arm) -> None:
    bag = _channels(arm)
    for fc in [f for f in bag.fcurves if CONSTRAINT_PREFIX in f.data_path]:
        bag.fcurves.remove(fc)


def _root_lock(arm, prints: list[Footprint]) -> None:
    """Shift the root horizontally so planted ankles stay over their targets."""
    scene = bpy.context.scene
    frames = sorted({f for p in prints for f in range(p.frame_start, p.frame_end + 1)})
    if not frames:
        return
    errors = {}
    current = scene.frame_current
    for f in frames:
        scene.frame_set(f)
        for p in (p for p in prints if p.frame_start <= f <= p.frame_end):
            ankle = np.array(arm.matrix_world @ arm.pose.bones[ANKLES[p.foot][0]].head)
            errors.setdefault(f, []).append(p.target - ankle)
    scene.frame_set(current)
    known = np.array(sorted(errors), dtype=np.float64)
    shift = np.array([np.mean(errors[int(f)], axis=0) for f in known])
    shift[:, 2] = 0.0                                      # horizontal only: keep the body's height
    keyed = _root_key_frames(arm)
    delta = np.stack([np.interp(keyed, known, shift[:, k]) for k in range(3)], axis=1)
    _shift_root(arm, keyed, delta)
    arm[CORRECTION_KEY] = np.column_stack([keyed, delta]).ravel().tolist()


def _root_bone(arm) -> str:
    return "root" if "root" in arm.pose.bones else "pelvis"


def _root_curves(arm):
    bag = _channels(arm)
    path = f'pose.bones["{_root_bone(arm)}"].location'
    curves = [bag.fcurves.find(path, index=i) for i in range(3)]
    if any(c is None for c in curves):
        raise InputError(f"{arm.name} has no location keys on its {_root_bone(arm)} bone")
    return curves


def _root_key_frames(arm) -> np.ndarray:
    fc = _root_curves(arm)[0]
    co = np.empty(2 * len(fc.keyframe_points), np.float32)
    fc.keyframe_points.foreach_get("co", co)
    return co[0::2].astype(np.float64)


def _shift_root(arm, frames: np.ndarray, delta_world: np.ndarray) -> None:
    """Add world-space offsets (N, 3) to the root bone's location keys at ``frames`` (N,)."""
    bone = arm.data.bones[_root_bone(arm)]
    to_local = np.array(bone.matrix_local)[:3, :3].T @ np.array(arm.matrix_world)[:3, :3].T
    local = delta_world @ to_local.T                       # (N, 3) in the bone's rest axes
    for i, fc in enumerate(_root_curves(arm)):
        co, index = _key_table(fc)
        rows = [index.get(float(f)) for f in np.asarray(frames, np.float32)]
        hit = np.array([r is not None for r in rows])
        co[np.array([r for r in rows if r is not None], dtype=np.int64), 1] += local[hit, i]
        _write_keys(fc, co)
