"""Finger bones: 30 SMPL-H finger bones under the wrists, keyed from ``person.pose_hands``.

Rest: the rest hand of wham_blender/body/fingers.py (the CC0 MakeHuman hand), scaled so that
its wrist-to-middle-knuckle length equals the skeleton's wrist-to-``*_hand`` bone head distance,
and placed at the wrist head. Each finger bone runs from its joint to the next (the last to the
fingertip); its roll puts the bone's local X on the joint's hinge axis, so a curl towards the palm
is a positive local X rotation, as the knees and elbows of the body rig bend about X. Channels
follow core/bake.py: ``Basis = Bᵀ · C R Cᵀ · B``.

The capture's default mannequin has no fingers, so a small capsule mesh per finger bone
(``<armature> fingers``, rigidly skinned) shows them; a body mesh with real hands would instead
carry vertex groups named after these bones (the hm08 mesh's CC0 finger weights map one-to-one:
``finger{2,3,5,4,1}-{1,2,3}.L/R`` → ``{left,right}_{index,middle,pinky,ring,thumb}{1,2,3}``).

``FINGER_NAME_MAPS`` gives the finger bone names of the Mixamo, Rigify and UE5 skeletons for
retargeting (names from shared/spec/export-notes.md §7).
"""
from __future__ import annotations

import bpy
import numpy as np
from mathutils import Vector

from ...wham_blender.body import fingers as fg
from ...wham_blender.body import skeleton
from . import bake, coords

FINGER_BONES = fg.HAND_JOINT_NAMES
_RADIUS = {"thumb": 0.011, "index": 0.009, "middle": 0.0095, "ring": 0.009, "pinky": 0.008}

_MIXAMO = {"index": "Index", "middle": "Middle", "pinky": "Pinky", "ring": "Ring", "thumb": "Thumb"}
_RIGIFY = {"index": "f_index", "middle": "f_middle", "pinky": "f_pinky", "ring": "f_ring", "thumb": "thumb"}
FINGER_NAME_MAPS = {
    "mixamo": {f"{s}_{f}{k}": f"mixamorig:{s.title()}Hand{_MIXAMO[f]}{k}"
               for s in fg.SIDES for f in fg.FINGERS for k in (1, 2, 3)},
    "rigify": {f"{s}_{f}{k}": f"{_RIGIFY[f]}.0{k}.{s[0].upper()}" for s in fg.SIDES for f in fg.FINGERS for k in (1, 2, 3)},
    "ue5": {f"{s}_{f}{k}": f"{f}_0{k}_{s[0]}" for s in fg.SIDES for f in fg.FINGERS for k in (1, 2, 3)},
}


def finger_rest(heads24: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heads, tails and local-X (hinge) axes (30, 3) in Blender axes, from the 24 bone heads."""
    heads, tails, xaxes = np.zeros((30, 3)), np.zeros((30, 3)), np.zeros((30, 3))
    for s, side in enumerate(fg.SIDES):
        wrist = heads24[fg.WRIST_OF_SIDE[side]]
        hand = heads24[skeleton.JOINT_NAMES.index(f"{side}_hand")]
        scale = np.linalg.norm(hand - wrist) / fg.REST_HAND_LENGTH
        pts = wrist + coords.points_to_blender(fg.rest_hand(side, scale))
        frames = fg.joint_frames(side)
        for f, finger in enumerate(fg.FINGERS):
            chain = fg.MP_CHAINS[finger]
            for k in range(3):
                j = s * 15 + f * 3 + k
                heads[j], tails[j] = pts[chain[k]], pts[chain[k + 1]]
                xaxes[j] = coords.points_to_blender(frames[f * 3 + k].e3[None])[0]
    return heads, tails, xaxes


def add_finger_bones(arm_obj) -> list[str]:
    """Add the 30 finger bones (children of the wrist bones) to an armature built by core.armature."""
    data = arm_obj.data
    heads24 = np.array([np.array(data.bones[n].head_local) for n in skeleton.JOINT_NAMES])
    heads, tails, xaxes = finger_rest(heads24)
    view_layer = bpy.context.view_layer
    previous = view_layer.objects.active
    view_layer.objects.active = arm_obj
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        eb = data.edit_bones
        parents = fg.hand_parents()
        made = []
        for j, name in enumerate(FINGER_BONES):
            bone = eb.new(name)
            bone.head, bone.tail = Vector(heads[j]), Vector(tails[j])
            y = (tails[j] - heads[j]) / np.linalg.norm(tails[j] - heads[j])
            bone.align_roll(Vector(np.cross(xaxes[j], y)))  # local Z = X × Y, so local X = the hinge
            side = fg.SIDES[j // 15]
            bone.parent = eb[skeleton.JOINT_NAMES[fg.WRIST_OF_SIDE[side]]] if parents[j] < 0 else made[parents[j]]
            bone.use_connect = False
            made.append(bone)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        view_layer.objects.active = previous
    return list(FINGER_BONES)


def finger_channels(pose_hands: np.ndarray, rest: np.ndarray) -> dict[str, bake.Channels]:
    """Channels of the finger bones: pose_hands (F, 30, 3, 3), rest (30, 4, 4) bone rest matrices."""
    B = rest[:, :3, :3]
    world = coords.rotations_to_blender(np.asarray(pose_hands, np.float64))
    basis = np.swapaxes(B, -1, -2)[None] @ world @ B[None]
    return {name: bake.Channels(bake._quats(basis[:, j]), None) for j, name in enumerate(FINGER_BONES)}


def bake_fingers(arm_obj, person, frames: np.ndarray, interp: np.ndarray, writer, coll=None,
                 with_mesh: bool = True):
    """Finger bones + keys (+ the finger capsules) for one baked person; None when it has no hands."""
    if person.pose_hands is None:
        return None
    add_finger_bones(arm_obj)
    rest = np.array([np.array(arm_obj.data.bones[n].matrix_local) for n in FINGER_BONES])
    for name, ch in finger_channels(person.pose_hands, rest).items():
        arm_obj.pose.bones[name].rotation_mode = "QUATERNION"
        base = f'pose.bones["{name}"]'
        for i in range(4):
            bake.write_keys(writer.fcurve(f"{base}.rotation_quaternion", i, name), frames, ch.quaternion[:, i], interp)
    if person.hand_confidence is not None:
        for s, side in enumerate(fg.SIDES):
            prop = f"hand_confidence_{side}"
            arm_obj[prop] = 0.0
            bake.keyframe_property(writer, f'["{prop}"]', frames, np.asarray(person.hand_confidence[:, s], float),
                                   interp, group="Capture")
    arm_obj["wham_fingers"] = True
    if with_mesh and coll is not None:
        return finger_mesh(f"{arm_obj.name} fingers", coll, arm_obj)
    return None


def finger_mesh(name: str, coll, arm_obj):
    """A capsule per finger bone, each rigidly weighted to its bone (for the default mannequin)."""
    verts, faces, groups = [], [], []
    for j, bname in enumerate(FINGER_BONES):
        bone = arm_obj.data.bones[bname]
        h, t = np.array(bone.head_local), np.array(bone.tail_local)
        finger = bname.split("_")[1][:-1]
        v, f = _tube(h, t, _RADIUS[finger] * (1.0 - 0.12 * (int(bname[-1]) - 1)))
        faces.append(f + sum(len(x) for x in verts))
        verts.append(v)
        groups.append(np.full(len(v), j))
    verts, faces, groups = np.concatenate(verts), np.concatenate(faces), np.concatenate(groups)
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts.tolist(), [], faces.tolist())
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    coll.objects.link(obj)
    for j, bname in enumerate(FINGER_BONES):
        obj.vertex_groups.new(name=bname).add(np.nonzero(groups == j)[0].tolist(), 1.0, "REPLACE")
    obj.parent = arm_obj
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = arm_obj
    return obj


def _tube(head: np.ndarray, tail: np.ndarray, radius: float, sides: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """A closed six-sided tube from head to tail: vertices (2·sides + 2, 3), triangles."""
    axis = tail - head
    length = np.linalg.norm(axis)
    y = axis / max(length, 1e-9)
    ref = np.array([0.0, 0.0, 1.0]) if abs(y[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(y, ref)
    u /= np.linalg.norm(u)
    w = np.cross(y, u)
    ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = radius * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * w)
    verts = np.concatenate([head + ring, tail + ring, [head - 0.3 * radius * y, tail + 0.6 * radius * y]])
    faces = []
    a0, b0, c0, c1 = 0, sides, 2 * sides, 2 * sides + 1
    for i in range(sides):
        n = (i + 1) % sides
        faces += [(a0 + i, a0 + n, b0 + n), (a0 + i, b0 + n, b0 + i), (c0, a0 + n, a0 + i), (c1, b0 + i, b0 + n)]
    return verts, np.asarray(faces)
