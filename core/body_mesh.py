"""Body meshes skinned to the capture armature.

- **SMPL mesh** (when the user's SMPL model is configured): the model's template in Blender axes,
  one shape key per beta (``beta_00`` …, slider −5…5, set to the clip's mean betas), and the
  model's own skinning weights as vertex groups. Pose-corrective blend shapes are not baked.
- **Default mesh** (no SMPL model): the project's own mannequin, one capsule per bone built with
  trimesh from the rest skeleton, with radii below (metres for a 1.70 m body, scaled with the
  leg length). Each capsule is skinned to its bone, blending linearly into the parent bone over
  the first quarter of its length so joints bend smoothly. It is generated from numbers in this
  file only, so it carries the project's licence and no third-party asset.
"""
from __future__ import annotations

import bpy
import numpy as np
import trimesh

from ..wham_blender.body import skeleton
from . import coords

# Capsule radius per bone (metres at 1.70 m height): named by the bone's joint.
_RADII = {
    "pelvis": 0.12, "left_hip": 0.075, "right_hip": 0.075, "spine1": 0.115, "left_knee": 0.055,
    "right_knee": 0.055, "spine2": 0.12, "left_ankle": 0.035, "right_ankle": 0.035, "spine3": 0.125,
    "left_foot": 0.02, "right_foot": 0.02, "neck": 0.05, "left_collar": 0.05, "right_collar": 0.05,
    "head": 0.095, "left_shoulder": 0.05, "right_shoulder": 0.05, "left_elbow": 0.04,
    "right_elbow": 0.04, "left_wrist": 0.035, "right_wrist": 0.035, "left_hand": 0.03, "right_hand": 0.03,
}
_BLEND_FRACTION = 0.25   # share of a capsule's length (from its head) blended into the parent bone
_WEIGHT_STEP = 1.0 / 64  # weights are grouped in steps for bulk vertex-group assignment


def default_body(rest) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mannequin geometry for a RestSkeleton: vertices (V, 3) Blender axes, faces (Fc, 3), weights (V, 24)."""
    scale = np.linalg.norm(rest.canonical[1] - rest.canonical[7]) / np.linalg.norm(
        skeleton.default_rest_joints()[1] - skeleton.default_rest_joints()[7])
    verts, faces, weights, offset = [], [], [], 0
    for j, name in enumerate(skeleton.JOINT_NAMES):
        head, tail = rest.heads[j], rest.tails[j]
        v, f = _capsule(head, tail, _RADII[name] * scale)
        w = np.zeros((len(v), 24))
        u = np.clip((v - head) @ (tail - head) / max(np.dot(tail - head, tail - head), 1e-12), 0.0, 1.0)
        parent = skeleton.PARENTS[j]
        to_parent = 0.5 * np.clip(1.0 - u / _BLEND_FRACTION, 0.0, 1.0) if parent >= 0 else np.zeros(len(v))
        w[:, j] = 1.0 - to_parent
        if parent >= 0:
            w[:, parent] += to_parent
        verts.append(v)
        faces.append(f + offset)
        weights.append(w)
        offset += len(v)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(weights)


def _capsule(head: np.ndarray, tail: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Capsule around the segment head→tail: vertices (V, 3), faces (Fc, 3)."""
    axis = tail - head
    length = float(np.linalg.norm(axis))
    mesh = trimesh.creation.capsule(height=max(length, 1e-3), radius=radius, count=[12, 8])
    z = axis / max(length, 1e-12)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    frame = np.stack([x, np.cross(z, x), z], axis=1)  # columns: capsule axes in the world
    verts = np.asarray(mesh.vertices) @ frame.T + (head + tail) / 2.0
    return verts, np.asarray(mesh.faces, dtype=np.int64)


def smpl_body(model, rest, betas: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """SMPL template in the armature's rest placement.

    Returns:
        basis (V, 3), shape-key deltas (B, V, 3) per unit beta, faces (Fc, 3), weights (V, 24),
        all with vertices in Blender axes so that basis + Σ βₖ·deltaₖ matches the rest skeleton.
    """
    pelvis = model.rest_joints(betas)[0]
    lift = np.array([0.0, 0.0, rest.pelvis_height])
    basis = coords.points_to_blender(model.v_template - pelvis) + lift
    deltas = np.stack([coords.points_to_blender(model.shapedirs[:, :, k])
                       for k in range(model.shapedirs.shape[-1])])
    return basis, deltas, model.faces, model.weights


def create_mesh_object(name: str, collection, armature_obj, verts: np.ndarray, faces: np.ndarray,
                       weights: np.ndarray):
    """Mesh object parented to ``armature_obj`` with vertex groups and an Armature modifier."""
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts.tolist(), [], faces.tolist())
    mesh.validate(clean_customdata=False)
    for poly in mesh.polygons:
        poly.use_smooth = True
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    obj.parent = armature_obj
    _assign_weights(obj, weights)
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = armature_obj
    mesh.materials.append(body_material())
    return obj


BODY_MATERIAL = "WHAM body"
_BODY_COLOUR = (0.62, 0.52, 0.45, 1.0)   # a neutral clay tone, linear RGB


def body_material():
    """The body's material (shared by all bodies of a file): a Principled BSDF in a clay tone.

    Engines and glTF viewers then get a named, lit material instead of their "no material" default.
    """
    mat = bpy.data.materials.get(BODY_MATERIAL)
    if mat is None:
        mat = bpy.data.materials.new(BODY_MATERIAL)
        mat.diffuse_color = _BODY_COLOUR            # Workbench and the viewport's solid mode
        mat.use_nodes = True
        bsdf = mat.node_tree.nodes.get("Principled BSDF")
        if bsdf is not None:
            bsdf.inputs["Base Color"].default_value = _BODY_COLOUR
            bsdf.inputs["Roughness"].default_value = 0.7
    return mat


def _assign_weights(obj, weights: np.ndarray) -> None:
    quantised = np.round(weights / _WEIGHT_STEP) * _WEIGHT_STEP
    for j, name in enumerate(skeleton.JOINT_NAMES):
        group = obj.vertex_groups.new(name=name)
        column = quantised[:, j]
        for value in np.unique(column[column > 0]):
            group.add(np.flatnonzero(column == value).tolist(), float(value), "REPLACE")


def add_beta_shape_keys(obj, basis: np.ndarray, deltas: np.ndarray, betas: np.ndarray) -> None:
    """Shape keys ``beta_00`` … one per beta, set to the clip's mean ``betas`` (B,)."""
    obj.shape_key_add(name="Basis", from_mix=False)
    for k, delta in enumerate(deltas):
        key = obj.shape_key_add(name=f"beta_{k:02d}", from_mix=False)
        key.slider_min, key.slider_max = -5.0, 5.0
        key.data.foreach_set("co", (basis + delta).astype(np.float32).ravel())
        key.value = float(betas[k]) if k < len(betas) else 0.0
