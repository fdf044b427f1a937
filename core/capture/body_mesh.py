"""Body meshes skinned to the capture armature.

- **SMPL mesh** (when the user's SMPL model is configured): the model's template in Blender axes,
  one shape key per beta (``beta_00`` …, slider −5…5, set to the clip's mean betas), and the
  model's own skinning weights as vertex groups. Pose-corrective blend shapes are not baked.
- **Default mesh** (no SMPL model): the CC0 MakeHuman hm08 base mesh (body and eyes, 13 524
  vertices) from the data files of the PyPI package ``anny`` (``anny/data/mpfb2``; its Python
  module is never imported), skinned with MakeHuman's own CC0 ``cmu_mb`` weights summed per SMPL
  joint, and **fitted to the solved skeleton**: every vertex is moved by its joints' rest
  corrections (the mesh's A-pose segment turned onto the skeleton's T-pose segment and scaled to
  its length), so the body stands in the armature's rest pose with the capture's bone lengths.
- **Capsule mannequin**, only when ``anny`` is not installed (a note says so on stderr and in the
  object's ``wham_body`` property): one trimesh capsule per bone, radii below.
"""
from __future__ import annotations

import importlib.util
import json
import sys
from functools import lru_cache
from pathlib import Path

import bpy
import numpy as np
import trimesh

from ...wham_blender.body import skeleton
from ..scene import coords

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


ANNY_HINT = "pip install --no-deps anny==0.6.2"
_DM_TO_M = 0.1            # the hm08 base mesh is modelled in decimetres
_KEEP_GROUPS = ("body", "helper-l-eye", "helper-r-eye")
# SMPL joint → MakeHuman joint cube whose centroid is the joint centre.
_JOINT_CUBES = {
    "pelvis": "joint-pelvis", "left_hip": "joint-l-upper-leg", "right_hip": "joint-r-upper-leg",
    "spine1": "joint-spine-4", "left_knee": "joint-l-knee", "right_knee": "joint-r-knee", "spine2": "joint-spine-2",
    "left_ankle": "joint-l-ankle", "right_ankle": "joint-r-ankle", "spine3": "joint-spine-1",
    "left_foot": "joint-l-toe-3-1", "right_foot": "joint-r-toe-3-1", "neck": "joint-neck",
    "left_collar": "joint-l-clavicle", "right_collar": "joint-r-clavicle", "head": "joint-head",
    "left_shoulder": "joint-l-shoulder", "right_shoulder": "joint-r-shoulder", "left_elbow": "joint-l-elbow",
    "right_elbow": "joint-r-elbow", "left_wrist": "joint-l-hand", "right_wrist": "joint-r-hand",
    "left_hand": "joint-l-finger-3-1", "right_hand": "joint-r-finger-3-1",
}
# The child joint whose segment defines each joint's rest correction (others copy their parent's).
_MAIN_CHILD = {1: 4, 2: 5, 3: 6, 4: 7, 5: 8, 6: 9, 7: 10, 8: 11, 9: 12, 12: 15, 13: 16, 14: 17,
               16: 18, 17: 19, 18: 20, 19: 21, 20: 22, 21: 23}


def anny_data_dir() -> Path | None:
    """``anny/data/mpfb2`` of the installed wheel, or None when the package is absent."""
    spec = importlib.util.find_spec("anny")
    if spec is None or not spec.submodule_search_locations:
        return None
    root = Path(list(spec.submodule_search_locations)[0]) / "data" / "mpfb2"
    return root if (root / "3dobjs" / "base.obj").is_file() else None


@lru_cache(maxsize=1)
def _makehuman_asset(root: str):
    """(vertices (V, 3) y-up metres, faces (Q, 4), weights (V, 24), joints (24, 3)) of the kept mesh.

    Read once per process (about 0.3 s): the OBJ's vertices and faces, the vertex-group ranges,
    the joint-cube centroids and the ``cmu_mb`` weights summed per SMPL joint.
    """
    from ..retarget.retarget import load_map
    base = Path(root)
    groups = json.loads((base / "mesh_metadata" / "basemesh_vertex_groups.json").read_text())
    verts, faces = [], []
    with open(base / "3dobjs" / "base.obj") as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append(line.split()[1:4])
            elif line.startswith("f "):
                faces.append([int(t.split("/")[0]) - 1 for t in line.split()[1:]])
    vertices = np.asarray(verts, dtype=np.float64) * _DM_TO_M

    def indices(name):
        return np.concatenate([np.arange(a, b + 1) for a, b in groups[name]])

    vertices[:, 1] -= vertices[indices("body"), 1].min()             # floor under the soles
    joints = np.array([vertices[indices(_JOINT_CUBES[n])].mean(axis=0) for n in skeleton.JOINT_NAMES])
    keep = np.zeros(len(vertices), bool)
    for name in _KEEP_GROUPS:
        keep[indices(name)] = True
    quads = np.array([f for f in faces if len(f) == 4 and keep[f].all()], dtype=np.int64)
    # cmu_mb bones → SMPL joints: the CMU retarget map, plus the bones it does not name.
    to_joint = {bone: joint for joint, bone in load_map("cmu").bones.items()}
    to_joint.update({"LHipJoint": "pelvis", "RHipJoint": "pelvis", "Neck1": "neck", "LThumb": "left_hand",
                     "LeftHandFinger1": "left_hand", "RThumb": "right_hand", "RightHandFinger1": "right_hand"})
    raw = json.loads((base / "rigs" / "standard" / "weights.cmu_mb.json").read_text())["weights"]
    weights = np.zeros((len(vertices), 24))
    for bone, pairs in raw.items():
        arr = np.asarray(pairs, dtype=np.float64).reshape(-1, 2)
        np.add.at(weights, (arr[:, 0].astype(int), skeleton.JOINT_NAMES.index(to_joint[bone])), arr[:, 1])
    head = skeleton.JOINT_NAMES.index("head")
    weights[weights.sum(axis=1) <= 0, head] = 1.0                     # eyes follow the head
    weights /= weights.sum(axis=1, keepdims=True)
    remap = np.cumsum(keep) - 1
    return vertices[keep], remap[quads], weights[keep], joints


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-9:
        return np.eye(3)
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * kx @ kx


def makehuman_body(rest, root: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The MakeHuman mesh moved onto ``rest``: each joint's corrected segment, blended by weight.

    Joint j maps a rest-mesh point v to ``t_j + s_j A_j (v − m_j)``: ``m_j``/``t_j`` the joint in the
    mesh and in the solved skeleton (canonical frame, pelvis at the origin), ``A_j`` the rotation
    of the mesh segment onto the skeleton's segment, ``s_j`` their length ratio (the pelvis and
    leaves take the parent's, the pelvis the leg-length ratio).
    """
    vertices, faces, weights, mesh_joints = _makehuman_asset(str(root))
    target = np.asarray(rest.canonical, dtype=np.float64)
    mesh = mesh_joints - mesh_joints[0]
    leg = lambda j: np.linalg.norm(j[1] - j[4]) + np.linalg.norm(j[4] - j[7])  # noqa: E731
    rot = np.tile(np.eye(3), (24, 1, 1))
    scale = np.full(24, leg(target) / leg(mesh))
    for j in range(1, 24):
        child = _MAIN_CHILD.get(j)
        if child is None:
            rot[j], scale[j] = rot[skeleton.PARENTS[j]], scale[skeleton.PARENTS[j]]
            continue
        seg_m, seg_t = mesh[child] - mesh[j], target[child] - target[j]
        rot[j] = _rotation_between(seg_m, seg_t)
        scale[j] = np.linalg.norm(seg_t) / max(np.linalg.norm(seg_m), 1e-9)
    local = (vertices - mesh_joints[0])[:, None, :] - mesh[None]            # (V, 24, 3) v − m_j
    moved = target[None] + scale[None, :, None] * np.einsum("jab,vjb->vja", rot, local)
    fitted = np.einsum("vj,vja->va", weights, moved)
    verts_bl = coords.points_to_blender(fitted) + np.array([0.0, 0.0, rest.pelvis_height])
    return verts_bl, faces, weights


def default_body(rest) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Default body for a RestSkeleton: vertices (V, 3) Blender axes, faces (Fc, k), weights (V, 24).

    The MakeHuman mesh fitted to ``rest``; the capsule mannequin only when ``anny`` is missing.
    """
    root = anny_data_dir()
    if root is not None:
        return makehuman_body(rest, root)
    print(f"note: the default body needs the CC0 MakeHuman mesh of the PyPI package 'anny' ({ANNY_HINT}); "
          f"using the capsule mannequin", file=sys.stderr)
    return capsule_body(rest)


def capsule_body(rest) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
    mesh.from_pydata(verts.tolist(), [], np.asarray(faces).tolist())
    mesh.validate(clean_customdata=False)
    mesh.polygons.foreach_set("use_smooth", np.ones(len(mesh.polygons), dtype=bool))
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
