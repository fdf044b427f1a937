"""wham.capture: every step in one go (clip → tracks → camera → solve → bake → save/export).

``bpy.ops.wham.capture(filepath='clip.mp4', save_blend='out.blend', export_fbx='out.fbx',
export_glb='out.glb')`` works the same in the UI (modal, Esc cancels) and headless
(``blender -b --python-expr ...``). Outputs are written only when every step succeeded.
"""
from __future__ import annotations

import contextlib
import os
from dataclasses import replace

import bpy
from bpy.props import StringProperty
from bpy.types import Operator

from ..core.jobs import job as jobs
from ..core.jobs.settings import STEPS, mark_done, step_file, step_keys
from ..preferences import get_preferences
from ..wham_blender.errors import InputError
from .bake import store_baked
from .base import EngineStepMixin, capture_props, read_settings, write_status
from .clip import probe_clip, store_clip
from ..wham_blender.io.atomic import atomic_path
from .track import fill_track_list, thumbnail_dir


def _output_path(path: str, label: str) -> str:
    """Absolute output path whose folder exists (InputError otherwise); '' stays ''."""
    if not path:
        return ""
    path = os.path.abspath(bpy.path.abspath(path))
    if not os.path.isdir(os.path.dirname(path)):
        raise InputError(f"{label}: the folder {os.path.dirname(path)} does not exist")
    return path


class WHAM_OT_capture(EngineStepMixin, Operator):
    """Run every step on a clip: track, camera, solve, bake, then save and export what is asked for"""

    bl_idname = "wham.capture"
    bl_label = "Capture"
    step = "capture"

    filepath: StringProperty(name="Clip", subtype='FILE_PATH', description="Video file (default: the Clip panel's)")
    save_blend: StringProperty(name="Save .blend", subtype='FILE_PATH', description="Save a copy of the file here")
    export_fbx: StringProperty(name="Export FBX", subtype='FILE_PATH')
    export_glb: StringProperty(name="Export GLB", subtype='FILE_PATH')

    def _start(self, context) -> None:
        settings, _ = read_settings(context)
        clip = os.path.abspath(bpy.path.abspath(self.filepath)) if self.filepath else settings.clip_path
        if not clip:
            raise InputError("no clip given: pick a video in the Clip panel or pass filepath=")
        self._clip_info = probe_clip(clip)
        self._outputs = {"blend": _output_path(self.save_blend, "save_blend"),
                         "fbx": _output_path(self.export_fbx, "export_fbx"),
                         "glb": _output_path(self.export_glb, "export_glb")}
        settings = replace(settings, clip_path=clip, bake=replace(settings.bake, clip_path=clip))
        # The same keys and file names as the single steps, so both share the cache.
        keys = step_keys(capture_props(context), get_preferences(context), clip_path=clip)
        self._files = jobs.CaptureFiles(tracks=step_file(settings, keys, "track"),
                                        camera=step_file(settings, keys, "camera"),
                                        results=step_file(settings, keys, "solve"),
                                        thumbnails=thumbnail_dir(settings, keys))
        self._settings, self._keys = settings, keys
        self._job = jobs.begin(jobs.capture_job(clip, settings.capture.validated(), self._files,
                                                jobs.resolve_engine(settings.engine)))
        write_status(capture_props(context), self._job.poll())

    def apply(self, context, settings, keys, result):
        from ..core.capture.bake_file import bake_results

        props = capture_props(context)
        baked = bake_results(self._files.results, settings.bake, context=context, progress=self._job.progress)
        self._job.progress.check_cancelled()
        self._write_outputs(context, baked)
        # The scene's settings change only now that everything has succeeded.
        store_clip(props, settings.clip_path, self._clip_info, keys["clip"])
        fill_track_list(props, result.tracks, result.thumbnails)
        props.tracks_file, props.camera_file, props.results_file = (
            self._files.tracks, self._files.camera, self._files.results)
        props.camera_source = str(getattr(result.camera, "source", ""))
        store_baked(props, baked)
        for step in STEPS:
            mark_done(props, keys, step)
        written = [p for p in self._outputs.values() if p]
        first, last = baked.frame_range
        return (f"Captured {len(baked.armature_names)} person(s), frames {first}–{last}"
                + (f" → {', '.join(written)}" if written else ""))

    def _write_outputs(self, context, baked) -> None:
        """Write every output to a temporary name, then move them all into place (or none)."""
        from ..core.export.export import export_fbx, export_fbx_files, export_glb

        preset = capture_props(context).export_preset
        writers = {"fbx": lambda tmp: export_fbx(tmp, baked, preset),
                   "glb": lambda tmp: export_glb(tmp, baked, preset),
                   "blend": lambda tmp: bpy.ops.wm.save_as_mainfile(filepath=tmp, copy=True)}
        with contextlib.ExitStack() as stack:  # all files move into place at the end, or none does
            for kind, path in self._outputs.items():
                if kind == "fbx" and path and preset == "unreal" and len(baked.armature_names) > 1:
                    export_fbx_files(path, baked, preset)  # Unreal takes one skeleton per file
                elif path:
                    writers[kind](stack.enter_context(atomic_path(path, create=False)))
