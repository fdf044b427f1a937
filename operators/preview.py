"""wham.render_preview: the baked body over the footage, as PNG frames and an MP4."""
from __future__ import annotations

import os

import bpy
from bpy.props import BoolProperty, IntProperty, StringProperty
from bpy.types import Operator

from ..core.jobs import job as jobs
from ..core.scene.preview import PreviewRender, PreviewSettings
from .bake import baked_from_props
from ..wham_blender.errors import CancelledError, InputError, WhamError
from .base import capture_props, report_cancelled, report_done, report_error, tag_redraw, write_status


def default_preview_dir(props) -> str:
    clip = bpy.path.abspath(props.clip_path)
    base = os.path.splitext(clip)[0] if clip else os.path.join(bpy.app.tempdir or ".", "capture")
    return base + "_preview"


class WHAM_OT_render_preview(Operator):
    """Render the baked body over the footage through the capture camera (PNG frames and MP4)"""

    bl_idname = "wham.render_preview"
    bl_label = "Render Preview"

    directory: StringProperty(name="Output Folder", subtype='DIR_PATH',
                              description="Folder for frame_####.png and preview.mp4 (default: next to the clip)")
    resolution_percent: IntProperty(name="Resolution %", min=5, max=100, default=50)
    frame_step: IntProperty(name="Frame Step", min=1, default=1)
    max_frames: IntProperty(name="Max Frames", min=0, default=0, description="0 = the whole baked range")
    write_png: BoolProperty(name="PNG Frames", default=True)
    write_mp4: BoolProperty(name="MP4", default=True)

    _render: PreviewRender | None = None
    _job: jobs.Job | None = None
    _timer = None

    def _start(self, context) -> None:
        props = capture_props(context)
        settings = PreviewSettings(output_dir=self.directory or default_preview_dir(props),
                                   resolution_percent=self.resolution_percent, frame_step=self.frame_step,
                                   max_frames=self.max_frames, write_png=self.write_png, write_mp4=self.write_mp4)
        baked_from_props(props)  # the last bake, or the capture recorded in the file; one line if none
        self._job = jobs.begin(jobs.InlineJob("Preview"))
        try:
            self._render = PreviewRender(context.scene, props.baked_camera,
                                         (props.baked_frame_start, props.baked_frame_end), settings,
                                         collection_name=props.baked_collection)
        except BaseException:
            jobs.end(self._job)
            raise

    def _step(self, context) -> bool:
        """Render one frame; True while frames remain. Raises CancelledError once cancelled."""
        more = self._render.render_next()
        self._job.progress.update("render", self._render.index, self._render.total, "preview frames")
        write_status(capture_props(context), self._job.poll())
        return more

    def _end(self, context, error: BaseException | None):
        try:
            write_status(capture_props(context), None)
            if error is None:
                out = self._render.finish()
                where = ", ".join(p for p in (out.mp4_path, out.png_dir and f"{out.png_dir}/frame_*.png") if p)
                return report_done(self, context, f"Preview of {out.n_frames} frame(s) → {where}")
            self._render.abort()
            if isinstance(error, CancelledError):
                return report_cancelled(self, context, "Preview")
            return report_error(self, context, error)
        except Exception as exc:  # a failed composite/encode is reported, the settings are restored
            self._render.abort()
            return report_error(self, context, exc)
        finally:
            jobs.end(self._job)

    def execute(self, context):
        try:
            self._start(context)
        except WhamError as exc:
            return report_error(self, context, exc)
        try:
            while self._step(context):
                pass
        except Exception as exc:  # cancelled or failed mid-way: settings back, nothing written
            return self._end(context, exc)
        return self._end(context, None)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            self._start(context)
        except WhamError as exc:
            return report_error(self, context, exc)
        self._timer = context.window_manager.event_timer_add(0.05, window=context.window)
        context.window_manager.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        if event.type == 'ESC' and event.value == 'PRESS':
            self._job.cancel()
            return {'RUNNING_MODAL'}  # Esc is ours while a step runs; the next tick ends it
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        try:
            more = self._step(context)
        except Exception as exc:  # see execute
            context.window_manager.event_timer_remove(self._timer)
            return self._end(context, exc)
        tag_redraw(context)
        if more:
            return {'RUNNING_MODAL'}
        context.window_manager.event_timer_remove(self._timer)
        return self._end(context, None)

    def cancel(self, context):
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
        if self._render is not None:
            self._render.abort()
        if self._job is not None:
            jobs.end(self._job)
