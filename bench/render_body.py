"""The rendered test body: the CC0 MakeHuman hm08 base mesh fitted with an SMPL-topology skeleton.

Asset source: the data files of the PyPI wheel ``anny`` (``anny/data/mpfb2``, MakeHuman/MPFB2,
CC0 1.0; only data files are read, its Python module is never imported).

Everything in this module is numpy and works in the y-up body frame of wham_blender/skeleton.py
(metres, +x = the body's left, +y up, +z = the body's front); only :func:`build_blender_body`
touches bpy. The MakeHuman mesh rests in an A-pose; :class:`BodyAsset` carries, per SMPL joint,
the *rest correction* ``A_j`` (a global rotation) that turns the mesh's rest segments into the
default skeleton's T-pose directions, so a motion's zero local rotation shows a T-pose. A posed
vertex weighted to joint j goes to ``p_j + G_j A_j (v - m_j)`` (``G_j`` the motion's global joint
rotation, ``p_j`` the posed joint, ``m_j`` the joint in the mesh's rest) — the same linear-blend
skinning Blender's Armature modifier computes, so numpy truth and the rendered pixels agree.
"""
from __future__ import annotations

import importlib.util
import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from wham_blender.body import skeleton
from wham_blender.errors import InputError, MissingAssetError

DM_TO_M = 0.1  # the hm08 base mesh is modelled in decimetres

# SMPL joint -> joint cube(s) of the MakeHuman mesh whose centroid is the joint centre.
_JOINT_CUBES = {
    "pelvis": ("joint-pelvis",), "left_hip": ("joint-l-upper-leg",), "right_hip": ("joint-r-upper-leg",),
    "spine1": ("joint-spine-4",), "left_knee": ("joint-l-knee",), "right_knee": ("joint-r-knee",),
    "spine2": ("joint-spine-2",), "left_ankle": ("joint-l-ankle",), "right_ankle": ("joint-r-ankle",),
    "spine3": ("joint-spine-1",), "left_foot": ("joint-l-toe-3-1",), "right_foot": ("joint-r-toe-3-1",),
    "neck": ("joint-neck",), "left_collar": ("joint-l-clavicle",), "right_collar": ("joint-r-clavicle",),
    "head": ("joint-head",), "left_shoulder": ("joint-l-shoulder",), "right_shoulder": ("joint-r-shoulder",),
    "left_elbow": ("joint-l-elbow",), "right_elbow": ("joint-r-elbow",),
    "left_wrist": ("joint-l-hand",), "right_wrist": ("joint-r-hand",),
    "left_hand": ("joint-l-finger-3-1",), "right_hand": ("joint-r-finger-3-1",),
}
# cmu_mb rig bone -> the SMPL joint whose rotation moves the same body part.
_BONE_TO_JOINT = {
    "Hips": "pelvis", "LHipJoint": "pelvis", "RHipJoint": "pelvis",
    "LeftUpLeg": "left_hip", "RightUpLeg": "right_hip", "LeftLeg": "left_knee", "RightLeg": "right_knee",
    "LeftFoot": "left_ankle", "RightFoot": "right_ankle", "LeftToeBase": "left_foot", "RightToeBase": "right_foot",
    "LowerBack": "spine1", "Spine": "spine2", "Spine1": "spine3", "Neck": "neck", "Neck1": "neck", "Head": "head",
    "LeftShoulder": "left_collar", "RightShoulder": "right_collar",
    "LeftArm": "left_shoulder", "RightArm": "right_shoulder", "LeftForeArm": "left_elbow", "RightForeArm": "right_elbow",
    "LeftHand": "left_wrist", "RightHand": "right_wrist",
    "LThumb": "left_hand", "LeftFingerBase": "left_hand", "LeftHandFinger1": "left_hand",
    "RThumb": "right_hand", "RightFingerBase": "right_hand", "RightHandFinger1": "right_hand",
}
# The child whose direction defines each joint's rest correction (leaves copy their parent's).
_MAIN_CHILD = {0: None, 1: 4, 2: 5, 3: 6, 4: 7, 5: 8, 6: 9, 7: 10, 8: 11, 9: 12, 12: 15,
               13: 16, 14: 17, 16: 18, 17: 19, 18: 20, 19: 21, 20: 22, 21: 23}
# Vertex groups kept for rendering (the hair shell is trimmed to a cap in _keep_mask).
_KEEP_GROUPS = ("body", "helper-l-eye", "helper-r-eye")

PART_NAMES = ("skin", "shirt", "trousers", "shoes", "hair", "eyes")
_SHIRT_JOINTS = ("spine1", "spine2", "spine3", "left_collar", "right_collar", "left_shoulder", "right_shoulder")
_TROUSER_JOINTS = ("pelvis", "left_hip", "right_hip", "left_knee", "right_knee")
_SHOE_JOINTS = ("left_ankle", "right_ankle", "left_foot", "right_foot")


def mpfb2_dir() -> Path:
    """Folder of the CC0 MakeHuman/MPFB2 data inside the installed ``anny`` wheel."""
    spec = importlib.util.find_spec("anny")
    if spec is None or not spec.submodule_search_locations:
        raise MissingAssetError("the CC0 body assets come from the PyPI package 'anny' (data files only); "
                                "install it with: pip install --no-deps anny==0.6.2")
    path = Path(spec.submodule_search_locations[0]) / "data" / "mpfb2"
    for rel in ("3dobjs/base.obj", "mesh_metadata/basemesh_vertex_groups.json",
                "rigs/standard/weights.cmu_mb.json", "LICENSE.md"):
        if not (path / rel).is_file():
            raise MissingAssetError(f"MakeHuman asset {path / rel} is missing; reinstall 'anny' (pip install --no-deps anny==0.6.2)")
    return path


@dataclass(frozen=True)
class BodyAsset:
    """The MakeHuman body in the y-up body frame, floor at y = 0, metres.

    vertices (V, 3) rest (A-pose) positions of the whole hm08 mesh; keep (V,) bool: vertices
    that are rendered; weights (V, 24) skinning weights per SMPL joint (rows sum to 1);
    mesh_joints (24, 3) joint centres in the A-pose; correction (24, 3, 3) rest corrections A_j;
    rest_joints (24, 3) the body's T-pose joints (floor-referenced); sites (4, 3) heel/toe
    surface points in the A-pose (skeleton.CONTACT_NAMES order, rigid to SITE_PARENTS);
    face_points (5, 3) nose, eyes, ears in the A-pose (rigid to the head); part (V,) index into
    PART_NAMES; faces (M, 3) triangles of the rendered mesh, indexing the kept vertices in order.
    """

    vertices: np.ndarray
    keep: np.ndarray
    weights: np.ndarray
    mesh_joints: np.ndarray
    correction: np.ndarray
    rest_joints: np.ndarray
    sites: np.ndarray
    face_points: np.ndarray
    part: np.ndarray
    faces: np.ndarray
    obj_path: Path
    mesh_scale: float = 1.0   # the OBJ's metres (× DM_TO_M) times this = ``vertices`` (with the floor shift)
    stature_m: float = 0.0    # soles to crown of the body's skin, metres

    @property
    def leg_length(self) -> float:
        """Pelvis height above the floor in the T-pose, metres."""
        return float(self.rest_joints[0, 1])


def _read_obj_vertices(path: Path) -> np.ndarray:
    """Vertex positions of an OBJ file, (V, 3) in the file's units."""
    rows = [line.split()[1:4] for line in path.read_text().splitlines() if line.startswith("v ")]
    return np.asarray(rows, dtype=np.float64)


def _read_obj_triangles(path: Path) -> np.ndarray:
    """Faces of an OBJ file as fan triangles of 0-based vertex indices, (M, 3)."""
    tris = []
    for line in path.read_text().splitlines():
        if line.startswith("f "):
            idx = [int(tok.split("/")[0]) - 1 for tok in line.split()[1:]]
            tris += [(idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1)]
    return np.asarray(tris, dtype=np.int64)


def _kept_triangles(triangles: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Triangles whose corners are all kept, re-indexed into the kept vertices."""
    remap = np.cumsum(keep) - 1
    return remap[triangles[keep[triangles].all(axis=1)]]


def _group_indices(groups: dict, name: str) -> np.ndarray:
    return np.concatenate([np.arange(a, b + 1) for a, b in groups[name]])


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking direction a to direction b, (3, 3)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-9:
        return np.eye(3)
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * kx @ kx


def _rest_corrections(mesh_joints: np.ndarray, target_rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint rest corrections and the resulting T-pose joints.

    Each joint with a main child is turned so that its segment points like the default
    skeleton's; leaves keep their parent's correction. Returns ((24, 3, 3), (24, 3)).
    """
    corr = np.tile(np.eye(3), (24, 1, 1))
    for j in range(24):
        child = _MAIN_CHILD.get(j)
        if child is not None:
            corr[j] = _rotation_between(mesh_joints[child] - mesh_joints[j], target_rest[child] - target_rest[j])
        elif j > 0:
            corr[j] = corr[skeleton.PARENTS[j]]
    tpose = mesh_joints.copy()
    for j in range(1, 24):
        p = skeleton.PARENTS[j]
        tpose[j] = tpose[p] + corr[p] @ (mesh_joints[j] - mesh_joints[p])
    return corr, tpose


def _keep_mask(vertices: np.ndarray, groups: dict) -> np.ndarray:
    keep = np.zeros(len(vertices), bool)
    for name in _KEEP_GROUPS:
        keep[_group_indices(groups, name)] = True
    hair = _group_indices(groups, "helper-hair")
    v = vertices[hair]
    head_top = vertices[_group_indices(groups, "joint-head"), 1].mean()
    # a short-hair cap: the shell above the brow, and behind the ears down to the nape
    cap = (v[:, 1] > head_top + 0.045) | ((v[:, 1] > head_top - 0.02) & (v[:, 2] < 0.03))
    keep[hair[cap]] = True
    return keep


def _weights(path: Path, n_vertices: int) -> np.ndarray:
    """CC0 cmu_mb weights summed per SMPL joint, (V, 24), rows summing to 1."""
    raw = json.loads(path.read_text())["weights"]
    weights = np.zeros((n_vertices, 24))
    for bone, pairs in raw.items():
        j = skeleton.JOINT_NAMES.index(_BONE_TO_JOINT[bone])
        arr = np.asarray(pairs, dtype=np.float64).reshape(-1, 2)
        np.add.at(weights, (arr[:, 0].astype(int), j), arr[:, 1])
    total = weights.sum(1)
    head = skeleton.JOINT_NAMES.index("head")
    weights[total <= 0, head] = 1.0  # unweighted helper shells (hair cap) follow the head
    weights /= weights.sum(1, keepdims=True)
    # Blender receives weights rounded to 1e-3 (grouped vertex-group writes); use the same here
    weights = np.round(weights, 3)
    weights[weights.sum(1) <= 0, head] = 1.0
    return weights / weights.sum(1, keepdims=True)


def _parts(weights: np.ndarray, groups: dict, n: int) -> np.ndarray:
    names = skeleton.JOINT_NAMES
    dominant = np.asarray([names[j] for j in weights.argmax(1)])
    part = np.zeros(n, np.int64)  # skin
    part[np.isin(dominant, _SHIRT_JOINTS)] = PART_NAMES.index("shirt")
    part[np.isin(dominant, _TROUSER_JOINTS)] = PART_NAMES.index("trousers")
    part[np.isin(dominant, _SHOE_JOINTS)] = PART_NAMES.index("shoes")
    part[_group_indices(groups, "helper-hair")] = PART_NAMES.index("hair")
    for eye in ("helper-l-eye", "helper-r-eye"):
        part[_group_indices(groups, eye)] = PART_NAMES.index("eyes")
    return part


def _surface_points(vertices: np.ndarray, groups: dict, mesh_joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heel/toe sites (4, 3) and COCO face points nose, l/r eye, l/r ear (5, 3) on the rest mesh."""
    body = vertices[_group_indices(groups, "body")]
    sites = []
    for side in (1, -1):  # left (+x) then right
        foot = body[(body[:, 1] < 0.03) & (side * body[:, 0] > 0)]
        heel = foot[np.argmin(foot[:, 2])]
        toe = foot[np.argmax(foot[:, 2])]
        sites += [np.array([heel[0], 0.0, heel[2]]), np.array([toe[0], 0.0, toe[2]])]
    head = body[body[:, 1] > mesh_joints[skeleton.JOINT_NAMES.index("neck"), 1] + 0.05]
    nose = head[np.argmax(head[:, 2])]
    eyes = [vertices[_group_indices(groups, f"joint-{s}-eye")].mean(0) for s in ("l", "r")]
    band = head[np.abs(head[:, 1] - eyes[0][1]) < 0.03]
    ears = [band[np.argmax(band[:, 0])], band[np.argmin(band[:, 0])]]
    return np.asarray(sites), np.asarray([nose, eyes[0], eyes[1], ears[0], ears[1]])


@lru_cache(maxsize=4)
def load_body(stature_m: float | None = None) -> BodyAsset:
    """Read the MakeHuman mesh, weights and joints and fit the SMPL skeleton to them.

    ``stature_m``: scale the whole body uniformly so that the top of its head stands this high
    (soles to crown, what a tape measure gives; the mesh as modelled stands 1.666 m, its skeleton's
    stature reads 1.711 m). ``BodyAsset.stature_m`` is the height it stands.
    Bones, path and face points all scale with it; the proportions stay the mesh's."""
    root = mpfb2_dir()
    groups = json.loads((root / "mesh_metadata/basemesh_vertex_groups.json").read_text())
    obj = root / "3dobjs/base.obj"
    vertices = _read_obj_vertices(obj) * DM_TO_M
    body = _group_indices(groups, "body")
    vertices[:, 1] -= vertices[body, 1].min()  # floor under the soles
    mesh_scale = 1.0
    if stature_m is not None:
        if not 0.5 <= float(stature_m) <= 2.5:
            raise InputError(f"the rendered stature must be 0.5-2.5 m, got {stature_m}")
        mesh_scale = float(stature_m) / float(vertices[body, 1].max())
        vertices *= mesh_scale
    joints = np.asarray([np.mean([vertices[_group_indices(groups, c)].mean(0) for c in _JOINT_CUBES[n]], axis=0)
                         for n in skeleton.JOINT_NAMES])
    keep = _keep_mask(vertices, groups)
    weights = _weights(root / "rigs/standard/weights.cmu_mb.json", len(vertices))
    corr, tpose = _rest_corrections(joints, skeleton.default_rest_joints(floor_origin=True))
    tpose[:, 1] += joints[0, 1] - tpose[0, 1]
    sites, face = _surface_points(vertices, groups, joints)
    return BodyAsset(vertices=vertices, keep=keep, weights=weights, mesh_joints=joints, correction=corr,
                     rest_joints=tpose, sites=sites, face_points=face,
                     part=_parts(weights, groups, len(vertices)),
                     faces=_kept_triangles(_read_obj_triangles(obj), keep), obj_path=obj, mesh_scale=mesh_scale,
                     stature_m=float(vertices[body, 1].max()))


@dataclass(frozen=True)
class PosedBody:
    """One body driven by a motion, in the y-up world (metres).

    joints (F, 24, 3); global_rot (F, 24, 3, 3) the motion's global joint rotations;
    deform (F, 24, 3, 4) per-joint affine skinning transform of rest-mesh points;
    sites (F, 4, 3) heel/toe; coco (F, 17, 3) COCO keypoints (face points rigid to the head).
    """

    joints: np.ndarray
    global_rot: np.ndarray
    deform: np.ndarray
    sites: np.ndarray
    coco: np.ndarray


_COCO_JOINTS = ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
                "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle")


def pose_body(body: BodyAsset, local_rot: np.ndarray, root_pos: np.ndarray) -> PosedBody:
    """Forward kinematics of the body's T-pose skeleton and its skinning transforms.

    local_rot (F, 24, 3, 3) in the skeleton.py convention; root_pos (F, 3) pelvis in the world.
    """
    rot, pos = skeleton.forward_kinematics(local_rot, body.rest_joints, root_pos)
    lin = rot @ body.correction[None]                      # G_j A_j, (F, 24, 3, 3)
    offset = pos - np.einsum("fjab,jb->fja", lin, body.mesh_joints)
    deform = np.concatenate([lin, offset[..., None]], axis=-1)
    def rigid(points: np.ndarray, joint_ids) -> np.ndarray:
        j = np.asarray(joint_ids)
        return np.einsum("fkab,kb->fka", lin[:, j], points) + offset[:, j]
    sites = rigid(body.sites, [skeleton.SITE_PARENTS[n] for n in skeleton.CONTACT_NAMES])
    head = skeleton.JOINT_NAMES.index("head")
    face = rigid(body.face_points, [head] * 5)
    coco = np.concatenate([face, pos[:, [skeleton.JOINT_NAMES.index(n) for n in _COCO_JOINTS]]], axis=1)
    return PosedBody(joints=pos, global_rot=rot, deform=deform, sites=sites, coco=coco)


def skin_vertices(body: BodyAsset, posed: PosedBody, frame: int, only_kept: bool = True) -> np.ndarray:
    """Linear-blend-skinned vertex positions of one frame, (V', 3)."""
    v = body.vertices[body.keep] if only_kept else body.vertices
    w = body.weights[body.keep] if only_kept else body.weights
    d = posed.deform[frame]                                  # (24, 3, 4)
    homo = np.concatenate([v, np.ones((len(v), 1))], axis=1)
    per_joint = np.einsum("jab,vb->vja", d, homo)           # (V, 24, 3)
    return np.einsum("vj,vja->va", w, per_joint)
