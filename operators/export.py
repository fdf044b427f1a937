"""wham.export_fbx and wham.export_glb: write the baked capture for other applications."""
from __future__ import annotations

import os

import bpy
from bpy.props import EnumProperty, StringProperty
from bpy.types import Operator

from ..properties import PRESET_ITEMS
from .bake import baked_from_props, results_file_of
from .base import capture_props, report_done, report_error


def default_export_path(props, ext: str) -> str:
    """The Export panel's path with ``ext``, or the clip's name next to the clip."""
    base = bpy.path.abspath(props.export_path) if props.export_path else ""
    if not base:
        clip = bpy.path.abspath(props.clip_path)
        base = os.path.splitext(clip)[0] if clip else os.path.join(bpy.app.tempdir or ".", "capture")
    return bpy.path.ensure_ext(os.path.splitext(base)[0] if base.lower().endswith((".fbx", ".glb")) else base, ext)


class _PickFile:
    """A file chosen in the file browser (or given), defaulting to the clip's name with ``ext``."""

    filepath: StringProperty(name="File Path", subtype='FILE_PATH')
    ext = ""

    def invoke(self, context, event):
        if not self.filepath:
            self.filepath = default_export_path(capture_props(context), self.ext)
        if bpy.app.background:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def target(self, props) -> str:
        return os.path.abspath(bpy.path.abspath(self.filepath or default_export_path(props, self.ext)))


class _ExportBase(_PickFile):
    def execute(self, context):
        props = capture_props(context)
        path = self.target(props)
        try:
            capture = baked_from_props(props)
            self.write(path, capture)  # core.export.export writes atomically
        except Exception as exc:  # exporter failures of any kind become one report line
            return report_error(self, context, exc)
        return report_done(self, context, f"Exported {len(capture.armature_names)} armature(s) to {path}")


class WHAM_OT_export_fbx(_ExportBase, Operator):
    """Export the baked capture as FBX with a preset for Unity, Unreal or generic use"""

    bl_idname = "wham.export_fbx"
    bl_label = "Export FBX"
    ext = ".fbx"

    filter_glob: StringProperty(default="*.fbx", options={'HIDDEN'})
    preset: EnumProperty(name="Preset", items=(("SCENE", "From Panel", "The Export panel's preset"),) + PRESET_ITEMS,
                         default='SCENE')

    def write(self, path, capture):
        from ..core.export.export import export_fbx

        preset = capture_props(bpy.context).export_preset if self.preset == 'SCENE' else self.preset
        export_fbx(path, capture, preset)


class WHAM_OT_export_glb(_ExportBase, Operator):
    """Export the baked capture as binary glTF (.glb) with the preset's root bone and camera choice"""

    bl_idname = "wham.export_glb"
    bl_label = "Export GLB"
    ext = ".glb"

    filter_glob: StringProperty(default="*.glb", options={'HIDDEN'})
    preset: EnumProperty(name="Preset", items=(("SCENE", "From Panel", "The Export panel's preset"),) + PRESET_ITEMS,
                         default='SCENE')

    def write(self, path, capture):
        from ..core.export.export import export_glb

        preset = capture_props(bpy.context).export_preset if self.preset == 'SCENE' else self.preset
        export_glb(path, capture, preset)


class WHAM_OT_export_camera(_PickFile, Operator):
    """Export the solved camera as a Nuke-style .chan file (frame tx ty tz rx ry rz vfov; y-up metres, degrees,
    ZXY), for Nuke, Houdini or Blender's Nuke (.chan) importer"""

    bl_idname = "wham.export_camera"
    bl_label = "Export Camera (.chan)"
    ext = ".chan"

    filter_glob: StringProperty(default="*.chan", options={'HIDDEN'})
    world: EnumProperty(name="World", items=(
        ("results", "Capture", "The capture's world: gravity down, the floor at height 0 (as baked)"),
        ("camera", "Camera's Own", "The world of the camera the capture used (an imported or scene camera's own)")),
        default='results')

    def execute(self, context):
        from ..wham_blender.camera.chan import export_results_camera
        from ..wham_blender.io.results import load

        props = capture_props(context)
        path = self.target(props)
        try:
            results = load(results_file_of(props, context))
            export_results_camera(results, path, self.world)
        except Exception as exc:  # one report line
            return report_error(self, context, exc)
        return report_done(self, context, f"Exported the {results.camera_source} camera ({results.n_frames} frames) to {path}")
