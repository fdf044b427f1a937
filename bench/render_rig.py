"""Blender side of the test body: mesh, SMPL-topology armature, materials and baked animation.

The armature's bones sit at the MakeHuman mesh's joint centres (its A-pose rest); each frame's
pose is written so that every bone's deformation equals bench.render_body's numpy skinning
transform ``p_j + G_j A_j (v - m_j)``. Coordinates: the numpy side is y-up; Blender is z-up, so
a y-up point p is ``Y_TO_Z @ p`` in Blender.
"""
from __future__ import annotations

from dataclasses import dataclass

import bpy  # first: bmesh and mathutils become importable once bpy is loaded
import bmesh
import numpy as np
from mathutils import Matrix

from wham_blender.body import skeleton

from .render_body import PART_NAMES, BodyAsset, PosedBody

Y_TO_Z = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # y-up (x, y, z) -> Blender (x, -z, y)


@dataclass(frozen=True)
class Outfit:
    """Flat colours (linear RGB) and a fabric pattern seed for one body."""

    shirt: tuple = (0.55, 0.08, 0.06)
    trousers: tuple = (0.05, 0.08, 0.22)
    shoes: tuple = (0.03, 0.03, 0.03)
    skin: tuple = (0.62, 0.40, 0.30)
    hair: tuple = (0.04, 0.025, 0.015)
    seed: int = 0


def to_blender(points: np.ndarray) -> np.ndarray:
    """y-up points (..., 3) to Blender z-up coordinates."""
    return np.asarray(points) @ Y_TO_Z.T


def _fabric_image(name: str, colour: tuple, seed: int, size: int = 256, stripes: bool = False) -> bpy.types.Image:
    """A packed RGB image: the colour modulated by smooth noise (and optional stripes)."""
    rng = np.random.default_rng(seed)
    noise = rng.random((size // 16, size // 16))
    from scipy.ndimage import zoom
    smooth = zoom(noise, 16, order=3)[:size, :size]
    fine = rng.random((size, size))
    shade = 0.75 + 0.35 * smooth + 0.12 * fine
    if stripes:
        shade *= 0.8 + 0.2 * (np.sin(np.arange(size) / size * 2 * np.pi * 24)[:, None] > 0)
    rgb = np.clip(np.asarray(colour)[None, None, :] * shade[..., None], 0, 1)
    rgba = np.concatenate([rgb, np.ones((size, size, 1))], axis=2).astype(np.float32)
    img = bpy.data.images.new(name, size, size, alpha=False)
    img.pixels.foreach_set(rgba.ravel())
    img.pack()
    return img


def make_material(name: str, colour: tuple, image: bpy.types.Image | None = None,
                  roughness: float = 0.7, subsurface: float = 0.0) -> bpy.types.Material:
    """Principled material whose base colour is ``image`` (or the flat colour); Workbench shows either."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    mat.diffuse_color = (*colour, 1.0)  # Workbench MATERIAL colour
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*colour, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    if subsurface:
        bsdf.inputs["Subsurface Weight"].default_value = subsurface
    if image is not None:
        tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
        tex.image = image
        mat.node_tree.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
        mat.node_tree.nodes.active = tex  # Workbench TEXTURE mode shows the active image node
    return mat


def _import_mesh(body: BodyAsset, name: str) -> bpy.types.Object:
    before = set(bpy.data.objects)
    bpy.ops.wm.obj_import(filepath=str(body.obj_path), global_scale=0.1 * body.mesh_scale, forward_axis="NEGATIVE_Z",
                          up_axis="Y", import_vertex_groups=False, use_split_objects=False,
                          use_split_groups=False, validate_meshes=False)
    obj = next(o for o in bpy.data.objects if o not in before)
    obj.name = obj.data.name = name
    mesh = obj.data
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3) @ np.asarray(obj.matrix_world.to_3x3()).T + np.asarray(obj.matrix_world.translation)
    expected = to_blender(body.vertices)
    shift = (expected - co).mean(0)
    if len(co) != len(expected) or np.abs(co + shift - expected).max() > 1e-4:
        raise RuntimeError("Blender's OBJ importer changed the hm08 vertex order; the CC0 weights cannot be mapped")
    mesh.vertices.foreach_set("co", expected.ravel())
    obj.matrix_world = Matrix.Identity(4)
    mesh.update()
    return obj


def _assign_weights_and_parts(obj: bpy.types.Object, body: BodyAsset, outfit: Outfit) -> None:
    mesh = obj.data
    mesh.materials.clear()
    for j, jname in enumerate(skeleton.JOINT_NAMES):
        group = obj.vertex_groups.new(name=jname)
        col = body.weights[:, j]
        idx = np.nonzero(col > 0)[0]
        for w in np.unique(col[idx]):  # one call per distinct weight value
            group.add(idx[col[idx] == w].tolist(), float(w), "REPLACE")
    colours = {"skin": outfit.skin, "shirt": outfit.shirt, "trousers": outfit.trousers,
               "shoes": outfit.shoes, "hair": outfit.hair, "eyes": (0.02, 0.02, 0.025)}
    for k, part in enumerate(PART_NAMES):
        image = None
        if part in ("shirt", "trousers"):
            image = _fabric_image(f"{obj.name}_{part}", colours[part], outfit.seed * 7 + k, stripes=part == "shirt")
        mesh.materials.append(make_material(f"{obj.name}_{part}", colours[part], image,
                                            subsurface=0.05 if part == "skin" else 0.0))
    n_loops = len(mesh.loops)
    loop_vert = np.empty(n_loops, np.int64)
    mesh.loops.foreach_get("vertex_index", loop_vert)
    starts = np.empty(len(mesh.polygons), np.int64)
    mesh.polygons.foreach_get("loop_start", starts)
    first_vertex = loop_vert[starts]
    mesh.polygons.foreach_set("material_index", body.part[first_vertex].astype(np.int32))
    mesh.polygons.foreach_set("use_smooth", np.ones(len(mesh.polygons), bool))


def _delete_unkept(obj: bpy.types.Object, keep: np.ndarray) -> None:
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bm.verts.ensure_lookup_table()
    bmesh.ops.delete(bm, geom=[bm.verts[i] for i in np.nonzero(~keep)[0]], context="VERTS")
    bm.to_mesh(obj.data)
    bm.free()


def build_armature(name: str, names, parents, joints: np.ndarray, tail: float = 0.06) -> bpy.types.Object:
    """An armature of bones ``names`` with heads at ``joints`` (results world, y-up), each pointing
    ``tail`` m up (orientation is irrelevant: poses are matrices), parented by ``parents`` (-1 = root)."""
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    heads = to_blender(joints)
    bones = []
    for j, jname in enumerate(names):
        eb = arm.edit_bones.new(jname)
        eb.head = heads[j]
        eb.tail = heads[j] + np.array([0.0, 0.0, tail])
        if parents[j] >= 0:
            eb.parent = bones[parents[j]]
        bones.append(eb)
    bpy.ops.object.mode_set(mode="OBJECT")
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    return obj


def _build_armature(body: BodyAsset, name: str) -> bpy.types.Object:
    return build_armature(name, skeleton.JOINT_NAMES, skeleton.PARENTS, body.mesh_joints)


def build_blender_body(body: BodyAsset, name: str, outfit: Outfit = Outfit()) -> tuple[bpy.types.Object, bpy.types.Object]:
    """Create the skinned MakeHuman body; returns (armature object, mesh object)."""
    mesh_obj = _import_mesh(body, name + "_mesh")
    _assign_weights_and_parts(mesh_obj, body, outfit)
    _delete_unkept(mesh_obj, body.keep)
    arm_obj = _build_armature(body, name)
    mesh_obj.parent = arm_obj
    mod = mesh_obj.modifiers.new("Armature", "ARMATURE")
    mod.object = arm_obj
    mod.use_vertex_groups = True
    return arm_obj, mesh_obj


def _channelbag(obj: bpy.types.Object, action_name: str):
    """F-curve container of a fresh action on ``obj`` (4.4+ layered actions, or legacy)."""
    action = bpy.data.actions.new(action_name)
    ad = obj.animation_data_create()
    ad.action = action
    if not hasattr(action, "slots"):
        return action  # Blender < 4.4: the action holds the F-curves
    slot = ad.action_slot or action.slots.new(id_type="OBJECT", name=obj.name)
    ad.action_slot = slot
    from bpy_extras import anim_utils
    if hasattr(anim_utils, "action_ensure_channelbag_for_slot"):
        return anim_utils.action_ensure_channelbag_for_slot(action, slot)
    layer = action.layers.new("Layer")
    strip = layer.strips.new(type="KEYFRAME")
    return strip.channelbag(slot, ensure=True)


def key_channels(obj: bpy.types.Object, channels: dict[str, np.ndarray], frame_start: int = 1) -> None:
    """Bake per-frame values: ``{data_path: (F, n)}`` to LINEAR keys at frame_start..frame_start+F-1."""
    bag = _channelbag(obj, obj.name + "_action")
    linear = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
    for path, values in channels.items():
        values = np.asarray(values, dtype=np.float64)
        frames = np.arange(frame_start, frame_start + len(values), dtype=np.float64)
        for i in range(values.shape[1]):
            fc = bag.fcurves.new(path, index=i)
            fc.keyframe_points.add(len(values))
            co = np.stack([frames, values[:, i]], axis=1).astype(np.float32)
            fc.keyframe_points.foreach_set("co", co.ravel())
            fc.keyframe_points.foreach_set("interpolation", np.full(len(values), linear, np.int32))
            fc.update()


def _mat4(lin: np.ndarray, trans: np.ndarray) -> np.ndarray:
    m = np.zeros(lin.shape[:-2] + (4, 4))
    m[..., :3, :3] = lin
    m[..., :3, 3] = trans
    m[..., 3, 3] = 1.0
    return m


def _quat_wxyz(rot: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) to sign-continuous quaternions (..., 4) w, x, y, z."""
    from scipy.spatial.transform import Rotation
    flat = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat()  # x, y, z, w
    q = np.concatenate([flat[:, 3:], flat[:, :3]], axis=1).reshape(rot.shape[:-2] + (4,))
    for f in range(1, q.shape[0]):
        flip = np.sum(q[f] * q[f - 1], axis=-1) < 0
        q[f][flip] *= -1
    return q


def animate_body(arm_obj: bpy.types.Object, posed: PosedBody, frame_start: int = 1) -> None:
    """Key every bone so its deformation equals ``posed.deform`` (y-up) at each frame."""
    n_frames = posed.deform.shape[0]
    conv = _mat4(Y_TO_Z, np.zeros(3))
    deform = _mat4(posed.deform[..., :3], posed.deform[..., 3])         # (F, 24, 4, 4) y-up
    deform_b = conv @ deform @ conv.T                                   # Blender frame
    bones = arm_obj.data.bones  # the collection's order is not the creation order: look up by name
    rest = np.asarray([np.asarray(bones[name].matrix_local) for name in skeleton.JOINT_NAMES])  # (24, 4, 4)
    posed_m = deform_b @ rest[None]                                     # bone pose matrices
    basis = np.empty_like(posed_m)
    for j in range(24):
        p = skeleton.PARENTS[j]
        if p < 0:
            basis[:, j] = np.linalg.inv(rest[j]) @ posed_m[:, j]
        else:
            basis[:, j] = np.linalg.inv(rest[j]) @ rest[p] @ np.linalg.inv(posed_m[:, p]) @ posed_m[:, j]
    quats = _quat_wxyz(basis[..., :3, :3])
    channels = {}
    for j, name in enumerate(skeleton.JOINT_NAMES):
        channels[f'pose.bones["{name}"].location'] = basis[:, j, :3, 3]
        channels[f'pose.bones["{name}"].rotation_quaternion'] = quats[:, j]
    key_channels(arm_obj, channels, frame_start)
    bpy.context.scene.frame_end = max(bpy.context.scene.frame_end, frame_start + n_frames - 1)
