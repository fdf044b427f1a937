"""wham.install_engine / wham.remove_engine: the engine's own environment (Preferences).

Install creates (or completes, or updates) a venv from Blender's Python under the extension's
user folder with the pinned engine set (``core/jobs/engine_env``); in the UI it is a modal job
with a progress bar in the Preferences and the status bar (Esc or Cancel stops pip), under
``blender -b`` it blocks until done. Afterwards the engine runs there: no other step.
"""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, StringProperty
from bpy.types import Operator

from ..core.jobs import engine_env
from ..core.jobs import job as jobs
from ..preferences import get_preferences
from ..wham_blender.errors import WhamError
from .base import job_tick, tag_redraw, write_status


def _redraw_preferences(context) -> None:
    """The Preferences window draws the install's progress bar."""
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == 'PREFERENCES':
                area.tag_redraw()


def _props(context):
    return getattr(context.scene, "wham_capture", None) if context.scene else None


def _report(op, context, level: str, message: str) -> None:
    op.report({level}, message)
    props = _props(context)
    if props is not None:
        props.last_report = message


def _summary(versions: dict) -> str:
    keys = ("torch", "opencv-contrib-python-headless", "mediapipe", "pycolmap", "scipy")
    return ", ".join(f"{k.replace('opencv-contrib-python-headless', 'opencv')} {versions[k]}"
                     for k in keys if k in versions)


class WHAM_OT_install_engine(Operator):
    """Install WHAM Capture's engine (torch, OpenCV, MediaPipe, …) into its own Python environment in the
    extension's user folder; resumes an interrupted install, updates one made with other pins"""

    bl_idname = "wham.install_engine"
    bl_label = "Install Engine"

    wheels_dir: StringProperty(name="Wheel Folder", subtype='DIR_PATH', default="",
                               description="Install offline from this folder of wheels (empty: the Preferences' "
                               "Offline Wheels, or the package index)")
    update: BoolProperty(name="Update", default=False, options={'SKIP_SAVE'},
                         description="Run pip again even when the environment matches the pins")

    _job = None
    _timer = None

    def _start(self, context) -> None:
        prefs = get_preferences(context)
        wheels = bpy.path.abspath(self.wheels_dir or (prefs.engine_wheels_dir if prefs is not None else ""))
        wheels = wheels.rstrip("/\\") if wheels else ""
        env = engine_env.engine_env()
        engine_env.check_wheels_dir(wheels)
        if env.state() != "CURRENT" or self.update:
            engine_env.check_space(env)
        job = engine_env.EngineInstallJob(env, wheels, force=self.update)
        self._job = jobs.begin(job)

    def execute(self, context):
        try:
            self._start(context)
        except (WhamError, OSError) as exc:
            return self._fail(context, exc)
        return self._finish(context, self._job.wait())

    def _fail(self, context, exc) -> set[str]:
        _report(self, context, 'ERROR', jobs.describe_error(exc))
        return {'CANCELLED'}

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            self._start(context)
        except (WhamError, OSError) as exc:
            return self._fail(context, exc)
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        return job_tick(self, context, event, _props(context), _redraw_preferences)

    def cancel(self, context):
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
        if self._job is not None:
            self._job.cancel()
            self._job.wait(10)
            jobs.end(self._job)

    def _finish(self, context, status) -> set[str]:
        job = self._job
        try:
            if _props(context) is not None:
                write_status(_props(context), None)
            if status.cancelled:
                _report(self, context, 'WARNING', "Install Engine cancelled: nothing half-installed is used; "
                        "Install Engine again resumes it")
                return {'CANCELLED'}
            if status.error:
                _report(self, context, 'ERROR', f"Install Engine failed: {status.error} (log: {job.env.log})")
                return {'CANCELLED'}
            engine_env.activate(job.env)
            if job.nothing_to_do:
                _report(self, context, 'INFO', f"the engine is up to date in {job.env.venv}; nothing to do")
            else:
                _report(self, context, 'INFO', f"engine installed in {job.env.venv} "
                        f"({_summary(job.versions)}); Capture runs there now")
            return {'FINISHED'}
        finally:
            jobs.end(job)
            tag_redraw(context)


class WHAM_OT_remove_engine(Operator):
    """Delete the engine's environment from the extension's user folder (Install Engine makes it again)"""

    bl_idname = "wham.remove_engine"
    bl_label = "Remove Engine"

    def execute(self, context):
        running = jobs.active_job()
        if isinstance(running, engine_env.EngineInstallJob) and not running.finished:
            _report(self, context, 'ERROR', "Install Engine is running: cancel it first, then Remove")
            return {'CANCELLED'}
        env = engine_env.engine_env()
        try:
            removed = engine_env.remove(env)
        except (WhamError, OSError) as exc:
            return self._fail(context, exc)
        if not removed:
            _report(self, context, 'INFO', f"no engine to remove in {env.root}")
        else:
            _report(self, context, 'INFO', f"engine removed from {env.root}; Install Engine puts it back")
        return {'FINISHED'}

    def _fail(self, context, exc) -> set[str]:
        _report(self, context, 'ERROR', jobs.describe_error(exc))
        return {'CANCELLED'}
