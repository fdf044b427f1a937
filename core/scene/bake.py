"""Write per-frame bone motion as keyframes, in bulk, on every Action API from 4.2 to 5.0.

Two halves:
- ``bone_channels`` (numpy only): SMPL local rotations + pelvis positions → each pose bone's
  ``rotation_quaternion`` / ``location`` channels, derived from the armature's own rest matrices.
- ``keyframe_channels`` (bpy): one F-curve per channel filled with ``keyframe_points.add`` and
  ``foreach_set`` — about 150× faster than ``keyframe_insert`` (blender-notes.md §1).

The math: a pose bone's armature-space matrix is ``M_j = M_p · Rest_p⁻¹ · Rest_j · Basis_j``. For a
joint whose SMPL local rotation (in the canonical body frame, relative to its parent) is ``R_j``
and whose rest orientation is ``B_j``, this gives ``Basis_j = B_jᵀ · C R_j Cᵀ · B_j`` with ``C``
the y-up→Z-up rotation: the SMPL rotation, re-expressed in the bone's own axes.
"""
from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np
from scipy.ndimage import gaussian_filter1d

from ...wham_blender.body import skeleton
from ...wham_blender.body.rotations import make_continuous, matrices_to_quaternions
from . import coords

ROOT_SMOOTHING_S = 0.1  # seconds; Gaussian σ of the root bone's travel and heading (see docs)


@dataclass(frozen=True)
class Channels:
    """Keyable values of one pose bone over the tracked frames."""

    quaternion: np.ndarray            # (F, 4) w first, sign-continuous
    location: np.ndarray | None       # (F, 3) bone-local, or None when only rotated


def bone_channels(local_rotations: np.ndarray, pelvis: np.ndarray, rest: np.ndarray,
                  root_rest: np.ndarray | None = None, fps: float = 30.0) -> dict[str, Channels]:
    """Pose-bone channels for every bone.

    Args:
        local_rotations: (F, 24, 3, 3) SMPL local rotations, joint 0 = world root orientation
            (results axes, y-up).
        pelvis: (F, 3) pelvis head positions in Blender world (armature) space.
        rest: (24, 4, 4) armature-space rest matrices of the SMPL bones (``Bone.matrix_local``).
        root_rest: (4, 4) rest matrix of the ``root`` bone, or None in pelvis mode.
        fps: frame rate, for the root's smoothing window.

    Returns:
        {bone name: Channels}; ``root`` is included in root-bone mode.
    """
    B = rest[:, :3, :3]                                      # (24, 3, 3)
    world = coords.rotations_to_blender(local_rotations)     # (F, 24, 3, 3) C R Cᵀ
    basis = np.swapaxes(B, -1, -2)[None] @ world @ B[None]   # (F, 24, 3, 3)
    heads = rest[:, :3, 3]
    out = {}
    if root_rest is None:
        loc = (pelvis - heads[0]) @ B[0]                     # Bᵀ (P − h), row form
    else:
        root_rot, root_pos = root_motion(world[:, 0] @ B[0], pelvis, fps)  # (F,3,3), (F,3)
        Br = root_rest[:3, :3]
        out["root"] = Channels(_quats(np.swapaxes(Br, -1, -2) @ root_rot @ Br), root_pos @ Br)
        # Pelvis relative to the root: rotation Rzᵀ·G·B and location Bᵀ(Rzᵀ(P − t) − h).
        root_rot_t = np.swapaxes(root_rot, -1, -2)
        basis[:, 0] = np.swapaxes(B[0], -1, -2) @ root_rot_t @ world[:, 0] @ B[0]
        local = np.einsum("fij,fj->fi", root_rot_t, pelvis - root_pos) - (heads[0] - root_rest[:3, 3])
        loc = local @ B[0]
    for j, name in enumerate(skeleton.JOINT_NAMES):
        out[name] = Channels(_quats(basis[:, j]), loc if j == 0 else None)
    return out


def root_motion(pelvis_rotation: np.ndarray, pelvis: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Ground root: heading about +Z and horizontal travel, lightly smoothed.

    Args:
        pelvis_rotation: (F, 3, 3) armature-space rotation of the pelvis bone (its +Z = front).
        pelvis: (F, 3) pelvis positions.

    Returns:
        (rotation (F, 3, 3) about +Z, position (F, 3) with z = 0). The root's rest faces −Y, so
        the rotation is applied on top of it.
    """
    forward = pelvis_rotation[:, :, 2]        # pelvis bone's local +Z axis = the body's front
    yaw = coords.yaw_from_forward(forward)
    position = np.array(pelvis, dtype=np.float64, copy=True)
    position[:, 2] = 0.0
    sigma = ROOT_SMOOTHING_S * fps
    if len(yaw) > 1 and sigma > 0:
        yaw = gaussian_filter1d(yaw, sigma, mode="nearest")
        position[:, :2] = gaussian_filter1d(position[:, :2], sigma, axis=0, mode="nearest")
    return coords.rotation_about_z(yaw), position


def _quats(rotations: np.ndarray) -> np.ndarray:
    return make_continuous(matrices_to_quaternions(rotations))


# --- Blender side ---------------------------------------------------------------------------

def _interpolation_value(name: str) -> int:
    return bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items[name].value


class ChannelWriter:
    """F-curve factory for one ID's action, hiding the 4.2/4.3 vs 4.4+ (slots) Action APIs."""

    def __init__(self, id_data, action_name: str):
        ad = id_data.animation_data or id_data.animation_data_create()
        self.action = bpy.data.actions.new(action_name)
        ad.action = self.action
        self._groups = {}
        self._bag = self._channelbag(ad, id_data)

    def _channelbag(self, ad, id_data):
        action = self.action
        if not hasattr(action, "slots"):           # 4.2/4.3: legacy actions
            return action
        slot = ad.action_slot
        if slot is None:
            slot = action.slots.new(id_type=id_data.id_type, name=id_data.name)
            ad.action_slot = slot
        try:
            from bpy_extras.anim_utils import action_ensure_channelbag_for_slot  # 5.0+
        except ImportError:
            layer = action.layers[0] if action.layers else action.layers.new("Layer")
            strip = layer.strips[0] if layer.strips else layer.strips.new(type="KEYFRAME")
            return strip.channelbag(slot, ensure=True)
        return action_ensure_channelbag_for_slot(action, slot)

    def fcurve(self, data_path: str, index: int = 0, group: str = ""):
        fc = self._bag.fcurves.new(data_path, index=index)
        if group:
            grp = self._groups.get(group)
            if grp is None:
                grp = self._groups[group] = self._bag.groups.new(group)
            fc.group = grp
        return fc


def write_keys(fc, frames: np.ndarray, values: np.ndarray, interpolation: np.ndarray) -> None:
    """Fill an empty F-curve with keys at ``frames`` (N,), ``values`` (N,), ``interpolation`` (N,) ints."""
    n = len(frames)
    points = fc.keyframe_points
    points.add(n)
    co = np.empty((n, 2), dtype=np.float32)
    co[:, 0], co[:, 1] = frames, values
    points.foreach_set("co", co.ravel())
    # Handles are left as added: linear/constant keys never read them, and skipping both the
    # handle writes and ``fc.update()`` halves the time of a bulk bake.
    points.foreach_set("interpolation", np.asarray(interpolation, dtype=np.int32))


def key_interpolation(frame_ids: np.ndarray, interpolate_gaps: bool) -> np.ndarray:
    """Interpolation mode per key (N,): LINEAR, or CONSTANT on the key before an untracked gap."""
    linear, constant = _interpolation_value("LINEAR"), _interpolation_value("CONSTANT")
    interp = np.full(len(frame_ids), linear, dtype=np.int32)
    if not interpolate_gaps and len(frame_ids) > 1:
        interp[:-1][np.diff(frame_ids) > 1] = constant
    return interp


def keyframe_channels(obj, channels: dict[str, Channels], frames: np.ndarray, interp: np.ndarray,
                      action_name: str) -> ChannelWriter:
    """Key every bone's channels on ``obj`` (an armature) at scene ``frames`` (N,)."""
    writer = ChannelWriter(obj, action_name)
    for name, ch in channels.items():
        pose_bone = obj.pose.bones[name]
        pose_bone.rotation_mode = "QUATERNION"
        base = f'pose.bones["{name}"]'
        for i in range(4):
            write_keys(writer.fcurve(f"{base}.rotation_quaternion", i, name), frames, ch.quaternion[:, i], interp)
        if ch.location is not None:
            for i in range(3):
                write_keys(writer.fcurve(f"{base}.location", i, name), frames, ch.location[:, i], interp)
    return writer


def keyframe_property(writer: ChannelWriter, data_path: str, frames: np.ndarray, values: np.ndarray,
                      interp: np.ndarray, index: int = 0, group: str = "") -> None:
    """Key one scalar channel (a custom property or an RNA property) through ``writer``."""
    write_keys(writer.fcurve(data_path, index, group), frames, values, interp)


def object_fcurves(obj) -> list:
    """The F-curves of an object's action (Blender 5.0's slotted actions, or 4.x's legacy list)."""
    ad = obj.animation_data
    if ad is None or ad.action is None:
        return []
    if hasattr(ad.action, "fcurves"):
        return list(ad.action.fcurves)
    from bpy_extras import anim_utils

    bag = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot) if ad.action_slot else None
    return list(bag.fcurves) if bag is not None else []
