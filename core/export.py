"""FBX (Unity / Unreal / generic presets) and glTF-binary export of a baked capture.

Only the capture's own objects are exported (selection is set for the export and restored), the
file is written to a temporary name beside the target and moved into place on success, so a
failed export never leaves a half-written file or clobbers an existing one.

Presets are frozen dataclasses whose fields are the ``bpy.ops.export_scene.fbx`` keywords, each
with the reason for its value (field-notes.md §6).
"""
from __future__ import annotations

import os
import shutil
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import bpy

from ..wham_blender.io.atomic import atomic_path
from ..wham_blender.errors import ExportError, InputError



@dataclass(frozen=True)
class FbxPreset:
    """Keywords for ``export_scene.fbx``; the comments say why each value is what it is."""

    # Armature + skinned body + camera; empties/curves (footprints, trajectory) are Blender-only.
    object_types: frozenset = frozenset({"ARMATURE", "MESH", "CAMERA"})
    # Blender's FBX default axes (−Z forward, Y up): both engines convert Y-up FBX on import.
    axis_forward: str = "-Z"
    axis_up: str = "Y"
    # Bake-space-transform is marked experimental and breaks armature animation (manual).
    bake_space_transform: bool = False
    # Keep metre units and object scale 1: no ×100 "giant root motion" in engines.
    apply_scale_options: str = "FBX_SCALE_NONE"
    global_scale: float = 1.0
    apply_unit_scale: bool = True
    # No "_end" leaf bones: they break engines' humanoid auto-mapping.
    add_leaf_bones: bool = False
    # Bone axes as Blender's (Y along the bone, X secondary), the importers' default.
    primary_bone_axis: str = "Y"
    secondary_bone_axis: str = "X"
    # Keep the armature object as the skeleton's parent node.
    armature_nodetype: str = "NULL"
    # Every bone keyed every frame, start/end forced, no simplification (mocap keys are dense
    # and curve simplification makes feet slide), one take per armature (no NLA/all-actions).
    bake_anim: bool = True
    bake_anim_use_all_bones: bool = True
    bake_anim_force_startend_keying: bool = True
    bake_anim_step: float = 1.0
    bake_anim_simplify_factor: float = 0.0
    bake_anim_use_nla_strips: bool = False
    bake_anim_use_all_actions: bool = False
    # Deform bones only would drop the ``root`` bone (it has no vertex group) → keep all bones.
    use_armature_deform_only: bool = False
    # Shape keys stay shape keys (betas); modifiers are not applied, so morphs survive.
    use_mesh_modifiers: bool = False
    # Custom properties carry the contact probabilities and tracking flag.
    use_custom_props: bool = True
    # Unreal drops a top node named "Armature"; rename the armature to it for the export.
    rename_armature_to: str = ""

    def keywords(self) -> dict:
        kw = asdict(self)
        kw.pop("rename_armature_to")
        kw["object_types"] = set(self.object_types)
        return kw


FBX_PRESETS = {
    # Unity: apply scale "FBX All" so the file's unit is baked into the transforms and Unity
    # imports the body at 1:1 without its "convert units" step (field-notes §6).
    "unity": FbxPreset(apply_scale_options="FBX_SCALE_ALL"),
    # Unreal: metre scene, scale 1 (the FBX stores centimetres and UE reads them as such), and
    # the armature node named "Armature" so UE does not add an extra root bone above ``root``/pelvis.
    "unreal": FbxPreset(rename_armature_to="Armature"),
    # Generic DCC exchange: Blender's defaults plus the skeleton/bake settings above.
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
    coll = bpy.data.collections.get(capture.collection_name)
    if coll is None:
        raise ExportError(f"capture collection {capture.collection_name!r} is not in this file (bake it first)")
    return [o for o in coll.all_objects if o.type in types]


class _HelpersExcluded:
    """Exclude the capture's helper collections (footprints) from the view layer while exporting.

    Exporters call ``frame_set`` for every frame, and each frame change costs the depsgraph time
    for every object in the view layer; hundreds of footprint empties made long exports
    quadratic. Excluded collections are not evaluated. Restored on exit.
    """

    def __init__(self, capture):
        self.capture_name = capture.collection_name
        self.excluded: list[str] = []

    def _helper_layers(self) -> list:
        """The view layer's LayerCollections of the capture's helper collections (looked up fresh)."""
        bpy.context.view_layer.update()   # sync the layer-collection tree with the new collections
        top = bpy.context.view_layer.layer_collection.children.get(self.capture_name)
        if top is None:
            return []
        return [lc for lc in top.children if lc.collection.get("wham_helpers")]

    def __enter__(self):
        for lc in self._helper_layers():
            if not lc.exclude:
                self.excluded.append(lc.name)
        for name in self.excluded:   # re-fetch each time: toggling exclude rebuilds the tree
            bpy.context.view_layer.layer_collection.children[self.capture_name].children[name].exclude = True
        bpy.context.view_layer.update()   # resync the view layer's object bases before anyone iterates them
        return self

    def __exit__(self, *exc):
        for name in self.excluded:
            top = bpy.context.view_layer.layer_collection.children.get(self.capture_name)
            if top is not None and name in top.children:
                top.children[name].exclude = False
        bpy.context.view_layer.update()
        return False


class _Selection:
    """Select exactly ``objects`` for an exporter's ``use_selection`` and restore afterwards."""

    def __init__(self, objects):
        self.objects = objects

    def __enter__(self):
        view_layer = bpy.context.view_layer
        self._selected = [o for o in view_layer.objects if o.select_get()]
        self._active = view_layer.objects.active
        for o in self._selected:
            o.select_set(False)
        for o in self.objects:
            o.select_set(True)
        view_layer.objects.active = self.objects[0] if self.objects else None
        return self

    def __exit__(self, *exc):
        view_layer = bpy.context.view_layer
        for o in self.objects:
            if o.name in view_layer.objects:
                o.select_set(False)
        for o in self._selected:
            o.select_set(True)
        view_layer.objects.active = self._active
        return False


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


def export_fbx(filepath, capture, preset: str = "generic", armature_names=None) -> str:
    """Write the capture (or the named armatures of it) to an FBX file with ``preset``.

    Raises:
        InputError, ExportError, ExportError; the Unreal preset takes one skeleton
        per file (InputError when several are given — use ``export_fbx_files``).
    """
    settings = check_preset(preset)
    check_writable(filepath)
    objects = _capture_objects(capture, set(settings.object_types))
    if armature_names is not None:
        keep = set(armature_names)
        objects = [o for o in objects if o.type != "ARMATURE" or o.name in keep]
        objects = [o for o in objects if o.type != "MESH" or (o.parent is not None and o.parent.name in keep)]
    armatures = [o for o in objects if o.type == "ARMATURE"]
    if settings.rename_armature_to and len(armatures) > 1:
        raise InputError(f"the {preset} preset writes one skeleton per FBX, the capture has {len(armatures)}: "
                         f"pass armature_names or use export_fbx_files")
    renamed = []   # (object, original name), restored in reverse order
    try:
        if settings.rename_armature_to:
            clash = bpy.data.objects.get(settings.rename_armature_to)
            if clash is not None and clash not in armatures:   # someone else's "Armature": step aside
                renamed.append((clash, clash.name))
                clash.name = f"{settings.rename_armature_to} (renamed for export)"
            for a in armatures:
                renamed.append((a, a.name))
                a.name = settings.rename_armature_to
        with _Selection(objects), _HelpersExcluded(capture):
            return _write_atomically(filepath, ".fbx", lambda tmp: bpy.ops.export_scene.fbx(
                filepath=tmp, use_selection=True, use_active_collection=False, **settings.keywords()))
    finally:
        for obj, name in reversed(renamed):
            obj.name = name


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


def export_glb(filepath, capture) -> str:
    """Write the capture's armatures, meshes and camera, with their animation, to a .glb."""
    objects = _capture_objects(capture, {"ARMATURE", "MESH", "CAMERA"})
    with _Selection(objects), _HelpersExcluded(capture):
        return _write_atomically(filepath, ".glb", lambda tmp: bpy.ops.export_scene.gltf(
            filepath=tmp, export_format="GLB", use_selection=True,
            export_animations=True,          # the motion
            export_cameras=True,             # the solved camera and its animation
            export_yup=True,                 # glTF is y-up by definition
            export_force_sampling=True,      # sample every frame: the keys are dense mocap
            export_frame_range=True,         # only the capture's frame range
            export_animation_mode="ACTIONS",
            export_morph=True,               # beta shape keys (SMPL body)
            export_skins=True,
            export_def_bones=False,          # keep the ``root`` bone
            export_extras=True,              # custom properties (contacts, tracked)
            export_apply=False,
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
