"""FBX (Unity / Unreal / generic presets) and glTF-binary export of a baked capture.

Every export works on **copies**: the capture's armatures, body meshes and (where the preset
wants it) camera are duplicated into a temporary scene, re-authored there for the target engine
(units, axes, ground root bone, hierarchy, animation as a named NLA take), exported, and the
temporary scene is deleted. The user's scene, objects, names and actions are never changed.
Files are written to a temporary name beside the target and moved into place on success, so a
failed export never leaves a half-written file or clobbers an existing one.

What each preset does and why (measured in export-notes.md; the docs table is in
docs/export-and-retarget.md):

- ``unreal``: centimetres authored in the data (``scale_length`` 0.01, armature/mesh data ×100,
  location keys ×100), identity axes (Z up, −Y front stays −Y), a ground ``root`` bone that
  carries the horizontal travel and heading (added to the copy when the capture was baked with
  the travel on the pelvis), the armature node named ``Armature`` (UE drops it instead of adding
  a root), character only (no camera).
- ``unity``: metres, Y up, ``FBX_SCALE_ALL`` (UnitScaleFactor 100 = "1 m (File)" in Unity), one
  Empty per character holding its armature and mesh; the −90° X of the Y-up conversion is moved
  into the data (rotate–apply–rotate) so every node imports with identity transforms.
- ``generic``: metres, Z up with identity axes and ``FBX_SCALE_UNITS`` (no scale-100 nodes), the
  capture's camera included.

All presets: one take / clip per person, named after its action (``<capture> P<id> motion``),
starting at t = 0; no leaf bones; every frame keyed, no simplification. GLB: the body is not
parented in the file (no NODE_SKINNED_MESH_NON_ROOT), animations slide to t = 0, the preset picks
root bone and camera the same way.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, fields, replace
from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

from ...wham_blender.body.rotations import make_continuous, matrices_to_quaternions
from ...wham_blender.errors import ExportError, InputError
from ...wham_blender.io.atomic import atomic_path
from ..scene import bake

ROOT_BONE = "root"



@dataclass(frozen=True)
class FbxPreset:
    """Keywords for ``export_scene.fbx`` plus how the copy is re-authored (fields after ``use_custom_props``)."""

    object_types: frozenset = frozenset({"ARMATURE", "MESH", "CAMERA"})
    # Identity axes (Blender's Z up, −Y front): nothing goes into the top nodes (export-notes §2).
    axis_forward: str = "Y"
    axis_up: str = "Z"
    # Bake-space-transform is marked experimental and breaks armature animation (manual).
    bake_space_transform: bool = False
    # FBX_SCALE_UNITS with metres writes UnitScaleFactor 100 and identity nodes (no ×100 nodes).
    apply_scale_options: str = "FBX_SCALE_UNITS"
    global_scale: float = 1.0
    apply_unit_scale: bool = True
    # No "_end" leaf bones: they break engines' humanoid auto-mapping.
    add_leaf_bones: bool = False
    # Bone axes as Blender's (Y along the bone, X secondary), the importers' default.
    primary_bone_axis: str = "Y"
    secondary_bone_axis: str = "X"
    armature_nodetype: str = "NULL"
    # Every bone keyed every frame, start/end forced, no simplification (mocap keys are dense
    # and curve simplification makes feet slide). One take per NLA strip: each person's action
    # goes into a strip named after it, so takes are named after capture and person and start at 0.
    bake_anim: bool = True
    bake_anim_use_all_bones: bool = True
    bake_anim_force_startend_keying: bool = True
    bake_anim_step: float = 1.0
    bake_anim_simplify_factor: float = 0.0
    bake_anim_use_nla_strips: bool = True
    bake_anim_use_all_actions: bool = False
    # Deform-only would drop the ``root`` bone (no vertex group) → keep all bones (we have no helpers).
    use_armature_deform_only: bool = False
    # Shape keys stay shape keys (betas); modifiers are not applied, so morphs survive.
    use_mesh_modifiers: bool = False
    # Custom properties carry the contact probabilities and tracking flag.
    use_custom_props: bool = True
    # --- re-authoring of the export copy (not exporter keywords) ---
    rename_armature_to: str = ""     # Unreal drops a top node named "Armature"
    centimetres: bool = False        # author the copy in cm (scale_length 0.01, data and keys ×100)
    ground_root: bool = False        # make sure a ground ``root`` bone carries the travel
    character_empty: bool = False    # one Empty per character, axis fix moved into the data (Unity)
    with_camera: bool = True         # export the capture camera too

    def keywords(self) -> dict:
        kw = {f.name: getattr(self, f.name) for f in fields(self) if f.name in _FBX_KEYWORDS}
        kw["object_types"] = set(self.object_types)
        return kw


_FBX_KEYWORDS = {f.name for f in fields(FbxPreset)} - {
    "rename_armature_to", "centimetres", "ground_root", "character_empty", "with_camera"}

FBX_PRESETS = {
    # Unreal: cm data, Z up, identity nodes, ground root bone, node "Armature", no camera.
    "unreal": FbxPreset(object_types=frozenset({"ARMATURE", "MESH"}), apply_scale_options="FBX_SCALE_NONE",
                        rename_armature_to="Armature", centimetres=True, ground_root=True, with_camera=False),
    # Unity: metres, Y up, scale baked as "FBX All", one Empty per character, no camera.
    "unity": FbxPreset(object_types=frozenset({"ARMATURE", "MESH", "EMPTY"}), axis_forward="-Z", axis_up="Y",
                       apply_scale_options="FBX_SCALE_ALL", character_empty=True, with_camera=False),
    # Generic DCC exchange: metres, Z up, identity nodes, camera included.
    "generic": FbxPreset(),
}


def check_preset(preset: str) -> FbxPreset:
    if preset not in FBX_PRESETS:
        raise InputError(f"unknown FBX preset {preset!r}: choose one of {', '.join(FBX_PRESETS)}")
    return FBX_PRESETS[preset]


def check_writable(path) -> Path:
    """Raise ExportError unless ``path`` can be created or replaced."""
    path = Path(path).expanduser()
    if path.is_dir():
        raise ExportError(f"cannot write {path}: it is a folder")
    folder = path.parent
    if not folder.is_dir():
        raise ExportError(f"cannot write {path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise ExportError(f"cannot write {path}: permission denied")
    return path


def _capture_objects(capture, types: set[str]) -> list:
    if getattr(capture, "objects", None):      # a retargeted rig (core.retarget.RigExport)
        return [o for o in capture.objects if o.type in types]
    coll = bpy.data.collections.get(capture.collection_name)
    if coll is None:
        raise ExportError(f"capture collection {capture.collection_name!r} is not in this file (bake it first)")
    return [o for o in coll.all_objects if o.type in types]


def _write_atomically(filepath, suffix: str, write) -> str:
    """Run ``write(tmp_path)`` (a path that does not exist yet) and move the result onto ``filepath``."""
    path = check_writable(filepath)
    try:
        with atomic_path(path, suffix=suffix, create=False) as tmp:
            result = write(tmp)
            if "FINISHED" not in result or not os.path.isfile(tmp) or os.path.getsize(tmp) == 0:
                raise ExportError(f"export to {path} failed ({', '.join(sorted(result))})")
    except RuntimeError as exc:  # bpy operators raise RuntimeError with the exporter's message
        raise ExportError(f"export to {path} failed: {str(exc).strip().splitlines()[-1]}") from exc
    return str(path)


# --- animation data helpers (shared with core/retarget/retarget.py) ----------------------------------

def action_fcurves(id_data) -> list:
    """The F-curves of ``id_data``'s active action (its slot's channelbag on 4.4+)."""
    ad = id_data.animation_data
    if ad is None or ad.action is None:
        return []
    action = ad.action
    if not hasattr(action, "slots"):
        return list(action.fcurves)
    slot = ad.action_slot
    if slot is None:
        return []
    for layer in action.layers:
        for strip in layer.strips:
            bag = strip.channelbag(slot)
            if bag is not None:
                return list(bag.fcurves)
    return []


def sample_pose_channels(obj, frames: np.ndarray) -> dict:
    """{bone: (loc (F, 3), quat (F, 4))} of every pose bone's keyed channels, evaluated at ``frames``.

    Bones without keys read their current (rest) basis. Rotation must be quaternions (the bake's).
    """
    curves = {(fc.data_path, fc.array_index): fc for fc in action_fcurves(obj)}
    out = {}
    for pb in obj.pose.bones:
        base = f'pose.bones["{pb.name}"]'
        loc = np.tile(np.array(pb.location, dtype=np.float64), (len(frames), 1))
        quat = np.tile(np.array(pb.rotation_quaternion, dtype=np.float64), (len(frames), 1))
        for i in range(3):
            fc = curves.get((f"{base}.location", i))
            if fc is not None:
                loc[:, i] = [fc.evaluate(f) for f in frames]
        for i in range(4):
            fc = curves.get((f"{base}.rotation_quaternion", i))
            if fc is not None:
                quat[:, i] = [fc.evaluate(f) for f in frames]
        out[pb.name] = (loc, quat)
    return out


def quaternions_to_matrices(q: np.ndarray) -> np.ndarray:
    """(F, 4) w-first quaternions (normalised here) → (F, 3, 3)."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def _frames_of(capture) -> np.ndarray:
    return np.arange(capture.frame_range[0], capture.frame_range[1] + 1, dtype=np.float64)


# --- the export copy ------------------------------------------------------------------------

class _ExportScene:
    """Copies of the capture's characters (and camera) in a temporary scene, re-authored for a preset.

    On enter the originals are renamed aside (`` (exporting)``) so the copies carry the user's
    names; on exit the copies and the scene are deleted and the names restored.
    """

    def __init__(self, capture, settings: FbxPreset, armature_names=None, glb: bool = False):
        self.capture, self.settings, self.glb = capture, settings, glb
        arms = _capture_objects(capture, {"ARMATURE"})
        if armature_names is not None:
            keep = set(armature_names)
            arms = [a for a in arms if a.name in keep]
        self.armatures = arms
        meshes = [o for o in _capture_objects(capture, {"MESH"}) if _deforming_armature(o) in arms]
        cams = [o for o in _capture_objects(capture, {"CAMERA"})] if settings.with_camera else []
        self.sources = arms + meshes + cams
        self.renamed: list = []
        self.created: dict[str, list] = {"objects": [], "actions": [], "armatures": [], "meshes": [],
                                         "cameras": []}
        self.scene = None

    # -- lifecycle
    def __enter__(self):
        user_scene = bpy.context.scene
        try:
            self.scene = bpy.data.scenes.new(f"{self.capture.collection_name} export")
            s = self.scene
            s.render.fps, s.render.fps_base = user_scene.render.fps, user_scene.render.fps_base
            s.frame_start, s.frame_end = self.capture.frame_range
            s.frame_current = s.frame_start
            s.render.resolution_x, s.render.resolution_y = (user_scene.render.resolution_x,
                                                            user_scene.render.resolution_y)
            self._copy_objects()
            self.view_layer = s.view_layers[0]
            self.view_layer.update()
            self._reauthor()
            self.view_layer.update()          # the exporters read the evaluated (re-authored) copies
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc):
        for kind in ("objects", "actions", "armatures", "meshes", "cameras"):
            coll = getattr(bpy.data, kind)
            for block in self.created[kind]:
                if block.name in coll and coll[block.name] == block:
                    coll.remove(block)
        if self.scene is not None and self.scene.name in bpy.data.scenes:
            bpy.data.scenes.remove(self.scene)
        for block, name in reversed(self.renamed):
            block.name = name
        return False

    def override(self):
        return bpy.context.temp_override(scene=self.scene, view_layer=self.view_layer)

    # -- copies
    def _aside(self, block):
        self.renamed.append((block, block.name))
        name = block.name
        block.name = f"{name} (exporting)"
        return name

    def _copy_objects(self) -> None:
        self.copies = {}
        for src in self.sources:
            name = self._aside(src)
            data_name = self._aside(src.data)
            obj = src.copy()
            obj.data = src.data.copy()
            obj.data.name = data_name
            obj.name = name
            self.created["objects"].append(obj)
            self.created[{"ARMATURE": "armatures", "MESH": "meshes", "CAMERA": "cameras"}[src.type]].append(obj.data)
            self.scene.collection.objects.link(obj)
            obj.hide_viewport = obj.hide_render = False
            ad = src.animation_data
            if src.type == "MESH" or ad is None or ad.action is None:
                obj.animation_data_clear()      # the body's visibility keys are Blender-only
            else:
                action_name = self._aside(ad.action)
                action = ad.action.copy()
                action.name = action_name
                self.created["actions"].append(action)
                obj.animation_data.action = action
                if hasattr(action, "slots") and obj.animation_data.action_slot is None and action.slots:
                    obj.animation_data.action_slot = action.slots[0]
            self.copies[src] = obj
        for src, obj in self.copies.items():
            if src.type != "MESH":
                continue
            arm = self.copies[_deforming_armature(src)]
            for mod in obj.modifiers:
                if mod.type == "ARMATURE":
                    mod.object = arm
                # The exporters sample every frame through the depsgraph; evaluating the skin
                # there is wasted work (modifiers are not applied, the skin goes as weights).
                mod.show_viewport = mod.show_render = False
            if self.glb or self.settings.character_empty:
                obj.parent = None            # glTF: a skinned mesh must be a root node
                obj.matrix_world = src.matrix_world.copy()
            elif src.parent is not None:
                obj.parent = self.copies.get(src.parent, src.parent)
                obj.matrix_parent_inverse = src.matrix_parent_inverse.copy()

    # -- preset re-authoring
    def _reauthor(self) -> None:
        st = self.settings
        arms = [self.copies[a] for a in self.armatures]
        meshes = [o for s, o in self.copies.items() if s.type == "MESH"]
        cams = [o for s, o in self.copies.items() if s.type == "CAMERA"]
        for arm in arms:
            self._apply_object_transform(arm, meshes)
        if st.ground_root:
            for arm in arms:
                self._add_ground_root(arm)
        if st.centimetres and not self.glb:
            self.scene.unit_settings.system = "METRIC"
            self.scene.unit_settings.scale_length = 0.01
            scale = Matrix.Scale(100.0, 4)
            for obj in arms + meshes + cams:
                if obj.type == "ARMATURE":
                    obj.data.transform(scale)
                elif obj.type == "MESH":
                    obj.data.transform(scale, shape_keys=True)
                obj.location = obj.location * 100.0
                _scale_location_keys(obj, 100.0)
        if st.character_empty and not self.glb:
            fix = Matrix.Rotation(-np.pi / 2, 4, "X")
            for arm in arms:
                empty = bpy.data.objects.new(f"{arm.name} character", None)
                self.created["objects"].append(empty)
                self.scene.collection.objects.link(empty)
                empty.rotation_euler.x = np.pi / 2
                arm.data.transform(fix)
                arm.parent = empty
                for mesh in meshes:
                    if _deforming_armature(mesh) == arm:
                        mesh.data.transform(fix, shape_keys=True)
                        mesh.parent = empty
                        mesh.matrix_parent_inverse.identity()
        if st.rename_armature_to and not self.glb:
            clash = bpy.data.objects.get(st.rename_armature_to)
            if clash is not None and clash not in arms:
                self._aside(clash)
            for arm in arms:
                arm.name = st.rename_armature_to
        for obj in arms + cams:
            ad = obj.animation_data
            if ad is None or ad.action is None:
                continue
            # FBX: a take per NLA strip; glTF: an animation per NLA track; both named after the
            # action and starting at 0 (other actions in the file, the originals', stay out).
            action = ad.action
            track = ad.nla_tracks.new()
            track.name = action.name
            strip = track.strips.new(action.name, int(action.frame_range[0]), action)
            ad.action = None
            if hasattr(strip, "action_slot") and strip.action_slot is None and action.slots:
                strip.action_slot = action.slots[0]

    def _apply_object_transform(self, arm, meshes) -> None:
        """Move a rig's object transform (an FBX import's 0.01 scale and 90° X) into its data.

        Bones and the meshes it deforms are transformed by the object matrix, the object becomes
        identity, and bone location keys are scaled by the object's (uniform) scale, so the pose
        in the world is unchanged and the file gets no transform nodes above the skeleton.
        """
        world = arm.matrix_world.copy()
        if arm.parent is not None or np.allclose(np.array(world), np.eye(4), atol=1e-9):
            return
        scale = world.to_scale()
        if max(scale) - min(scale) > 1e-6 * max(scale):
            raise ExportError(f"{arm.name} has a non-uniform object scale {tuple(scale)}: apply it before exporting")
        ours = [m for m in meshes if _deforming_armature(m) == arm]
        mesh_worlds = [m.matrix_world.copy() for m in ours]
        arm.data.transform(world)
        arm.matrix_world = Matrix.Identity(4)
        _scale_location_keys(arm, float(scale[0]), bones_only=True)
        for mesh, mw in zip(ours, mesh_worlds):
            mesh.parent = None
            mesh.data.transform(mw, shape_keys=True)
            mesh.matrix_world = Matrix.Identity(4)
            if not (self.glb or self.settings.character_empty):
                mesh.parent = arm
                mesh.matrix_parent_inverse.identity()

    def _add_ground_root(self, arm) -> None:
        """Make sure a ground ``root`` bone carries the travel and heading of the copy.

        A rig without ``root`` (a pelvis-mode bake, Mixamo, Rigify) gets one at the origin above
        its top bones; a rig whose ``root`` exists but is not animated (a retargeted UE5
        Mannequin) keeps it. Either way the hips' horizontal travel and heading move onto the
        root (smoothed like the bake's root mode) and the hips keep the rest, so the pose in the
        world is unchanged.
        """
        bones = arm.data.bones
        keyed = {fc.data_path.split('"')[1] for fc in action_fcurves(arm) if fc.data_path.startswith("pose.bones")}
        if ROOT_BONE in bones:
            if ROOT_BONE in keyed:
                return                                            # a root that already moves
            movers = [b.name for b in bones[ROOT_BONE].children if b.name in keyed]
            if not movers:
                return
            hips, children = movers[0], None
        else:
            children = [b.name for b in bones if b.parent is None]
            hips = next((n for n in children if n in keyed), children[0])
        frames = _frames_of(self.capture)
        loc, quat = sample_pose_channels(arm, frames)[hips]
        rest_p = np.array(bones[hips].matrix_local)
        basis = np.tile(np.eye(4), (len(frames), 1, 1))
        basis[:, :3, :3] = quaternions_to_matrices(quat)
        basis[:, :3, 3] = loc
        m_p = rest_p[None] @ basis          # hips in armature space (a root above them is at rest)
        # Heading: the rest front (−Y) carried by the hips' rotation from their rest.
        facing = np.zeros((len(frames), 3, 3))
        facing[:, :, 2] = (m_p[:, :3, :3] @ rest_p[:3, :3].T) @ np.array([0.0, -1.0, 0.0])
        fps = self.scene.render.fps / self.scene.render.fps_base
        root_rot, root_pos = bake.root_motion(facing, m_p[:, :3, 3], fps)
        if children is not None:
            self._new_root_bone(arm, children)
        rest_r = np.array(arm.data.bones[ROOT_BONE].matrix_local)
        m_r = np.tile(np.eye(4), (len(frames), 1, 1))
        m_r[:, :3, :3] = root_rot @ rest_r[:3, :3]
        m_r[:, :3, 3] = root_pos
        basis_r = np.linalg.inv(rest_r)[None] @ m_r
        basis_p = np.linalg.inv(rest_p)[None] @ rest_r[None] @ np.linalg.inv(m_r) @ m_p
        bag = _channelbag(arm)
        _replace_bone_keys(bag, arm, ROOT_BONE, frames, basis_r)
        _replace_bone_keys(bag, arm, hips, frames, basis_p)

    def _new_root_bone(self, arm, children) -> None:
        from mathutils import Vector
        self.view_layer.objects.active = arm
        with bpy.context.temp_override(scene=self.scene, view_layer=self.view_layer, active_object=arm,
                                       object=arm, selected_objects=[arm]):
            bpy.ops.object.mode_set(mode="EDIT")
            if arm.mode != "EDIT":
                raise ExportError(f"could not edit the export copy of {arm.name}")
            try:
                eb = arm.data.edit_bones
                root = eb.new(ROOT_BONE)
                root.head, root.tail = (0.0, 0.0, 0.0), (0.0, -0.25, 0.0)   # on the ground, facing front
                root.align_roll(Vector((0.0, 0.0, 1.0)))
                for name in children:
                    eb[name].parent = root
            finally:
                bpy.ops.object.mode_set(mode="OBJECT")


def _deforming_armature(mesh):
    for mod in mesh.modifiers:
        if mod.type == "ARMATURE" and mod.object is not None:
            return mod.object
    return mesh.parent


def _channelbag(obj):
    ad = obj.animation_data
    action = ad.action
    if not hasattr(action, "slots"):
        return action
    from bpy_extras.anim_utils import action_ensure_channelbag_for_slot
    return action_ensure_channelbag_for_slot(action, ad.action_slot)


def _replace_bone_keys(bag, arm, bone: str, frames: np.ndarray, basis: np.ndarray) -> None:
    """Key ``bone``'s location/rotation_quaternion at every frame from basis matrices (F, 4, 4)."""
    base = f'pose.bones["{bone}"]'
    for fc in [fc for fc in bag.fcurves if fc.data_path in (f"{base}.location", f"{base}.rotation_quaternion")]:
        bag.fcurves.remove(fc)
    arm.pose.bones[bone].rotation_mode = "QUATERNION"
    quats = make_continuous(matrices_to_quaternions(basis[:, :3, :3]))
    linear = np.full(len(frames), bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value,
                     dtype=np.int32)
    for i in range(3):
        bake.write_keys(bag.fcurves.new(f"{base}.location", index=i), frames, basis[:, i, 3], linear)
    for i in range(4):
        bake.write_keys(bag.fcurves.new(f"{base}.rotation_quaternion", index=i), frames, quats[:, i], linear)


def _scale_location_keys(obj, factor: float, bones_only: bool = False) -> None:
    for fc in action_fcurves(obj):
        if (fc.data_path == "location" and not bones_only) or fc.data_path.endswith(".location"):
            co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
            fc.keyframe_points.foreach_get("co", co)
            co[1::2] *= factor
            fc.keyframe_points.foreach_set("co", co)
            fc.update()


# --- public API -----------------------------------------------------------------------------

def export_fbx(filepath, capture, preset: str = "generic", armature_names=None) -> str:
    """Write the capture (or the named armatures of it) to an FBX file with ``preset``.

    Raises:
        InputError, ExportError, ExportError; the Unreal preset takes one skeleton
        per file (InputError when several are given — use ``export_fbx_files``).
    """
    settings = check_preset(preset)
    check_writable(filepath)
    arms = _capture_objects(capture, {"ARMATURE"})
    if armature_names is not None:
        arms = [a for a in arms if a.name in set(armature_names)]
    if settings.rename_armature_to and len(arms) > 1:
        raise InputError(f"the {preset} preset writes one skeleton per FBX, the capture has {len(arms)}: "
                         f"pass armature_names or use export_fbx_files")
    with _ExportScene(capture, settings, armature_names) as copy, copy.override():
        return _write_atomically(filepath, ".fbx", lambda tmp: bpy.ops.export_scene.fbx(
            filepath=tmp, use_selection=False, use_active_collection=False, **settings.keywords()))


def export_fbx_files(filepath, capture, preset: str = "generic") -> list[str]:
    """FBX export that splits into one file per armature when the preset needs it (Unreal).

    The first armature goes to ``filepath``, the others to ``<stem>_<n><suffix>`` beside it.
    """
    settings = check_preset(preset)
    if not settings.rename_armature_to or len(capture.armature_names) <= 1:
        return [export_fbx(filepath, capture, preset)]
    path = Path(filepath)
    written = []
    for n, name in enumerate(capture.armature_names):
        target = path if n == 0 else path.with_name(f"{path.stem}_{n + 1}{path.suffix}")
        written.append(export_fbx(target, capture, preset, armature_names=[name]))
    return written


def export_glb(filepath, capture, preset: str = "generic") -> str:
    """Write the capture's characters (and, with the generic preset, the camera) to a .glb."""
    settings = check_preset(preset)
    check_writable(filepath)
    with _ExportScene(capture, settings, glb=True) as copy, copy.override():
        return _write_atomically(filepath, ".glb", lambda tmp: bpy.ops.export_scene.gltf(
            filepath=tmp, export_format="GLB", use_selection=False, use_active_scene=True,
            export_animations=True,          # the motion
            export_cameras=settings.with_camera,
            export_yup=True,                 # glTF is y-up by definition
            export_force_sampling=True,      # sample every frame: the keys are dense mocap
            export_frame_range=True,         # only the capture's frame range
            export_animation_mode="NLA_TRACKS",  # one animation per track = per action, named after it
            export_anim_slide_to_zero=True,  # the clip starts at t = 0
            export_morph=True,               # beta shape keys (SMPL body)
            export_skins=True,
            export_def_bones=False,          # keep the ``root`` bone
            export_extras=True,              # custom properties (contacts, tracked)
            export_apply=False,
            export_materials="EXPORT",       # the body's material
        ))


def save_blend(filepath, keep_backup: bool = False) -> str:
    """Save a copy of the current file to ``filepath`` (the open file keeps its own path).

    ``keep_backup``: an existing ``filepath`` is kept as ``<filepath>1`` (Blender's ``.blend1``)
    once the new file has been written."""
    def write(tmp):
        result = bpy.ops.wm.save_as_mainfile(filepath=tmp, copy=True, check_existing=False)
        if keep_backup and os.path.isfile(filepath) and "FINISHED" in result:
            shutil.copy2(filepath, str(filepath) + "1")
        return result
    return _write_atomically(filepath, ".blend", write)


def preset_with(preset: str, **changes) -> FbxPreset:
    """A copy of a named preset with some fields changed (for callers who need a variant)."""
    return replace(check_preset(preset), **changes)
