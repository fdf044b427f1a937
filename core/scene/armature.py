"""Build the SMPL-topology armature (24 bones, SMPL joint names) in its rest pose.

Rest skeleton sources, in order of preference:
1. the user's SMPL model (``BakeSettings.smpl_dir``) shaped by the clip's mean betas;
2. the ``rest_joints`` the results file says the rotations were solved on;
3. the project's default skeleton (wham_blender/skeleton.py, Drillis & Contini proportions).

Bone axes ("rolls"): each bone's local +Y points from its joint to its child joint, and its
local +Z points to the body's front (Blender −Y) — or up (+Z) for bones that themselves point
forward (the feet). The big hinges then all bend about the bone's local X: knees, elbows,
ankles and the spine flex with an X rotation, as they would in a hand-made Blender rig.
The armature object stays at the origin with identity transform (what game engines want).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector

from ...wham_blender.body import skeleton
from ...wham_blender.errors import InputError, MissingAssetError
from . import coords

ROOT_BONE = "root"
_FRONT = np.array([0.0, -1.0, 0.0])   # body front in Blender axes
_UP = np.array([0.0, 0.0, 1.0])
_MIN_BONE_LENGTH = 0.02               # Blender deletes zero-length bones; keep every bone visible
# Joint whose bone points at this child (joints with several children: pelvis, spine3).
_TAIL_CHILD = {0: 3, 9: 12}


@dataclass(frozen=True)
class SmplModel:
    """The parts of an SMPL model the bake uses (the real loader may provide more)."""

    v_template: np.ndarray   # (V, 3) rest vertices, y-up metres
    shapedirs: np.ndarray    # (V, 3, B) shape blend shapes
    J_regressor: np.ndarray  # (24, V) joint regressor (dense)
    weights: np.ndarray      # (V, 24) skinning weights
    faces: np.ndarray        # (Fc, 3) triangle indices
    path: str = ""

    def rest_joints(self, betas: np.ndarray) -> np.ndarray:
        """Rest joint positions (24, 3) for ``betas`` (B,) (missing/extra betas are zero/ignored)."""
        return self.J_regressor @ self.shaped_vertices(betas)

    def shaped_vertices(self, betas: np.ndarray) -> np.ndarray:
        """Rest vertices (V, 3) with the shape blend shapes of ``betas`` applied."""
        n = min(self.shapedirs.shape[-1], len(betas))
        return self.v_template + self.shapedirs[..., :n] @ np.asarray(betas[:n], dtype=np.float64)


@dataclass(frozen=True)
class RestSkeleton:
    """Rest pose of one armature, in Blender axes with the floor at z = 0.

    ``heads``/``tails`` (24, 3) are bone ends; ``canonical`` (24, 3) are the same joints in the
    results' y-up canonical frame with the pelvis at the origin (what FK on results uses);
    ``site_offsets`` (4, 3) are heel/toe sites relative to their parent joints (canonical frame).
    """

    heads: np.ndarray
    tails: np.ndarray
    z_axes: np.ndarray
    canonical: np.ndarray
    site_offsets: np.ndarray
    pelvis_height: float
    source: str


def load_smpl_model(smpl_dir: str) -> SmplModel:
    """Load the SMPL model from a folder (or file); raise MissingAssetError naming what is missing."""
    path = Path(smpl_dir).expanduser()
    try:
        from ...wham_blender import body_model  # written by the body-model engineer
    except ImportError:
        body_model = None
    if body_model is not None and hasattr(body_model, "load_smpl"):
        found = body_model.find_smpl_model(str(path)) if path.is_dir() else path
        data = body_model.load_smpl(found)
        return SmplModel(np.asarray(data.v_template, np.float64), np.asarray(data.shapedirs, np.float64),
                         _dense(data.J_regressor), np.asarray(data.weights, np.float64),
                         np.asarray(data.faces, np.int64), str(found))
    return _load_smpl_npz(path)


def _load_smpl_npz(path: Path) -> SmplModel:
    """Fallback loader for a plain-array SMPL .npz (no pickles are executed)."""
    candidates = sorted(path.glob("*.npz")) if path.is_dir() else [path]
    for candidate in candidates:
        if not candidate.is_file():
            continue
        with np.load(candidate, allow_pickle=False) as data:
            if {"v_template", "shapedirs", "J_regressor", "weights", "f"} <= set(data.files):
                return SmplModel(data["v_template"].astype(np.float64), data["shapedirs"].astype(np.float64),
                                 data["J_regressor"].astype(np.float64), data["weights"].astype(np.float64),
                                 data["f"].astype(np.int64), str(candidate))
    raise MissingAssetError(f"no SMPL model (.npz with v_template, shapedirs, J_regressor, weights, f) "
                         f"found at {path}: put the SMPL neutral model there or clear the SMPL folder setting")


def _dense(matrix) -> np.ndarray:
    return np.asarray(matrix.toarray() if hasattr(matrix, "toarray") else matrix, dtype=np.float64)


def rest_skeleton(person, smpl: SmplModel | None = None) -> RestSkeleton:
    """Choose and build the rest skeleton of one person (see the module docstring)."""
    floor = None
    if smpl is not None:
        betas = np.asarray(person.betas, dtype=np.float64).mean(axis=0)
        joints = smpl.rest_joints(betas)
        floor = float(smpl.shaped_vertices(betas)[:, 1].min() - joints[0, 1])
        source = "smpl"
    elif person.rest_joints is not None:
        joints = np.asarray(person.rest_joints, dtype=np.float64)
        source = "results"
    else:
        joints = skeleton.default_rest_joints()
        source = "default"
    joints = joints - joints[0]  # pelvis at the origin (the canonical frame of the rotations)
    site_offsets = _site_offsets(joints)
    if floor is None:
        sites = joints[list(skeleton.SITE_PARENTS.values())] + site_offsets
        floor = float(sites[:, 1].min())
    pelvis_height = -floor
    heads = coords.points_to_blender(joints) + np.array([0.0, 0.0, pelvis_height])
    tails = _tails(heads)
    return RestSkeleton(heads, tails, _z_axes(heads, tails), joints, site_offsets, pelvis_height, source)


def _site_offsets(joints: np.ndarray) -> np.ndarray:
    """Heel/toe offsets from their parent joints (4, 3), default proportions scaled to the legs."""
    default = skeleton.default_rest_joints()
    parents = list(skeleton.SITE_PARENTS.values())
    offsets = skeleton.default_sites() - default[parents]
    leg = np.linalg.norm(joints[1] - joints[7]) / np.linalg.norm(default[1] - default[7])
    return offsets * leg


def _tails(heads: np.ndarray) -> np.ndarray:
    """Bone tails (24, 3): the child joint, or a continuation of the parent bone for leaves."""
    tails = np.empty_like(heads)
    children = {j: [c for c in range(24) if skeleton.PARENTS[c] == j] for j in range(24)}
    for j in range(24):
        if j in _TAIL_CHILD:
            tails[j] = heads[_TAIL_CHILD[j]]
        elif children[j]:
            tails[j] = heads[children[j][0]]
        else:
            direction = heads[j] - heads[skeleton.PARENTS[j]]
            if j == 15:  # head: point up, as long as the neck-to-head segment ×1.5
                direction = np.array([0.0, 0.0, 1.5 * np.linalg.norm(direction)])
            elif j in (10, 11):  # toes: level with the floor, forward, 60 % of the ankle-to-ball length
                flat = np.array([direction[0], direction[1], 0.0])
                direction = flat / max(np.linalg.norm(flat), 1e-9) * 0.6 * np.linalg.norm(direction)
            tails[j] = heads[j] + direction   # hands: continue the forearm line
        length = np.linalg.norm(tails[j] - heads[j])
        if length < _MIN_BONE_LENGTH:
            tails[j] = heads[j] + _UP * _MIN_BONE_LENGTH
    return tails


def _z_axes(heads: np.ndarray, tails: np.ndarray) -> np.ndarray:
    """The direction each bone's local Z should face (24, 3): body front, or up for forward bones."""
    y = tails - heads
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    forwardish = np.abs(y @ _FRONT) > 0.7
    return np.where(forwardish[:, None], _UP, _FRONT)


def create_armature(name: str, rest: RestSkeleton, collection, with_root_bone: bool) -> bpy.types.Object:
    """Create the armature object in ``collection`` with 24 SMPL bones (+ ``root`` if asked)."""
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    collection.objects.link(obj)
    obj["wham_rest_source"] = rest.source
    view_layer = bpy.context.view_layer
    previous = view_layer.objects.active
    view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        _add_edit_bones(data, rest, with_root_bone)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        view_layer.objects.active = previous
    return obj


def _add_edit_bones(data, rest: RestSkeleton, with_root_bone: bool) -> None:
    edit_bones = data.edit_bones
    root = None
    if with_root_bone:
        # On the ground under the pelvis, pointing to the body's front (engines' root convention).
        root = edit_bones.new(ROOT_BONE)
        root.head = (0.0, 0.0, 0.0)
        root.tail = tuple(_FRONT * 0.25)
        root.align_roll(Vector(_UP))
    bones = []
    for j, joint in enumerate(skeleton.JOINT_NAMES):
        bone = edit_bones.new(joint)
        bone.head = Vector(rest.heads[j])
        bone.tail = Vector(rest.tails[j])
        bone.align_roll(Vector(rest.z_axes[j]))
        parent = skeleton.PARENTS[j]
        bone.parent = bones[parent] if parent >= 0 else root
        bone.use_connect = False
        bones.append(bone)


def bone_rest_matrices(obj: bpy.types.Object, names) -> np.ndarray:
    """Armature-space rest matrices (N, 4, 4) of the named bones, as Blender stored them."""
    return np.array([np.array(obj.data.bones[n].matrix_local) for n in names])


def validate_smpl_dir(smpl_dir: str) -> SmplModel | None:
    """Load the SMPL model if a folder was given (before anything in the scene is touched)."""
    if not smpl_dir:
        return None
    path = Path(smpl_dir).expanduser()
    if not path.exists():
        raise MissingAssetError(f"SMPL model folder not found: {path}")
    model = load_smpl_model(smpl_dir)
    if model.J_regressor.shape[0] != 24 or model.weights.shape[1] != 24:
        raise InputError(f"SMPL model {model.path}: expected 24 joints, got {model.J_regressor.shape[0]}")
    return model
