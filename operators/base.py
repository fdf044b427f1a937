"""What every WHAM operator shares: reading settings, reporting errors, running a job.

``EngineStepMixin`` is the one place that knows how a long step runs:

- ``invoke`` (a click in the UI) starts the job and a 0.1 s window timer, and returns
  RUNNING_MODAL; each tick copies the job's stage, progress and remaining time into
  ``Scene.wham_capture`` (drawn by the panel and the status bar); Esc or ``wham.cancel`` stops it.
- ``execute`` (scripts, and every call in background mode) runs the same job and waits for it.
- When the engine part has finished, ``apply`` writes the result into the scene on the main
  thread; if it fails or is cancelled, everything it created is removed again (core.scene.scene.Transaction).

Subclasses set ``step`` and implement ``make_job(context, settings, keys)`` and
``apply(context, settings, keys, result) -> str`` (the success message).
"""
from __future__ import annotations

import traceback

import bpy

from ..core.jobs import job as jobs
from ..core.scene.scene import Transaction
from ..core.jobs.settings import settings_from_props, step_keys
from ..preferences import get_preferences
from ..wham_blender.errors import CancelledError, WhamError


# Operators that work before Install Engine (they set it up, report on it, or stop a job).
WITHOUT_ENGINE = {"wham.install_engine", "wham.remove_engine", "wham.check_setup", "wham.cancel"}


def needs_engine(cls):
    """Give ``cls.execute``/``invoke`` one clear line naming Install Engine when the engine's packages
    are not there (a stock Blender before Install Engine), never a traceback."""
    if cls.__dict__.get("_wham_guarded") or getattr(cls, "bl_idname", "") in WITHOUT_ENGINE:
        return cls
    from ..core.jobs import engine_env

    def checked(self, context, call):
        engine_env.activate()
        missing = engine_env.blender_side_missing()
        try:
            if not missing:
                return call()
        except ModuleNotFoundError as exc:  # a package the engine's set holds, missing here
            missing = [exc.name or str(exc)]
        message = engine_env.not_installed_message(missing)
        self.report({'ERROR'}, message)
        props = getattr(context.scene, "wham_capture", None) if context.scene else None
        if props is not None:
            props.last_report = message
        return {'CANCELLED'}

    def guard(name, method):   # Blender checks the argument count: one wrapper per signature
        if name == "execute":
            def run(self, context):
                return checked(self, context, lambda: method(self, context))
        else:
            def run(self, context, event):
                return checked(self, context, lambda: method(self, context, event))
        run.__name__, run.__doc__ = method.__name__, method.__doc__
        return run

    for name in ("execute", "invoke"):
        method = getattr(cls, name, None)
        if method is not None:
            setattr(cls, name, guard(name, method))
    cls._wham_guarded = True
    return cls


def capture_props(context):
    return context.scene.wham_capture


def read_settings(context):
    """(StepSettings, step keys) for the current scene and preferences."""
    props, prefs = capture_props(context), get_preferences(context)
    return settings_from_props(props, prefs), step_keys(props, prefs)


def report_error(op, context, exc: BaseException) -> set[str]:
    """Report ``exc`` in one line (a traceback goes to the console for unexpected ones)."""
    if not isinstance(exc, (WhamError, OSError)):
        traceback.print_exc()
    message = jobs.describe_error(exc)
    op.report({'ERROR'}, message)
    capture_props(context).last_report = message
    return {'CANCELLED'}


def report_done(op, context, message: str, level: str = 'INFO') -> set[str]:
    op.report({level}, message)
    capture_props(context).last_report = message
    return {'FINISHED'}


def report_cancelled(op, context, label: str) -> set[str]:
    message = f"{label} cancelled; the scene is unchanged"
    op.report({'WARNING'}, message)
    capture_props(context).last_report = message
    return {'CANCELLED'}


def tag_redraw(context) -> None:
    screen = context.screen
    if screen is None:
        return
    for area in screen.areas:
        if area.type in {'VIEW_3D', 'STATUSBAR', 'PREFERENCES'}:
            area.tag_redraw()


def job_tick(op, context, event, props, redraw=None) -> set[str]:
    """The modal step every job operator shares: Esc cancels the job (its next tick ends it), each
    timer tick polls it and writes its status to ``props`` for the panels (``redraw``: more areas
    to redraw); the job's end goes to ``op._finish(context, status)``."""
    if event.type == 'ESC' and event.value == 'PRESS':
        op._job.cancel()
        return {'RUNNING_MODAL'}
    if event.type != 'TIMER':
        return {'PASS_THROUGH'}
    status = op._job.poll()
    if props is not None:
        write_status(props, status)
    tag_redraw(context)
    if redraw is not None:
        redraw(context)
    if not status.finished:
        return {'RUNNING_MODAL'}
    context.window_manager.event_timer_remove(op._timer)
    return op._finish(context, status)


def write_status(props, status: jobs.JobStatus | None) -> None:
    """Copy a job status into the scene's job fields (None clears them)."""
    props.job_running = status is not None and not status.finished
    props.job_label = status.label if status else ""
    props.job_stage = status.stage if status else ""
    props.job_progress = status.fraction if status else 0.0
    props.job_eta = status.eta if status and status.eta is not None else -1.0
    props.job_message = status.message if status else ""


class EngineStepMixin:
    """Run one step's engine work as a job, then apply its result on the main thread."""

    step = ""
    _job: jobs.Job | None = None
    _timer = None

    def make_job(self, context, settings, keys) -> jobs.Job:
        raise NotImplementedError

    def apply(self, context, settings, keys, result) -> str | tuple[str, str]:
        """Write the result into the scene; return the report text (or ``(level, text)``)."""
        raise NotImplementedError

    def _start(self, context) -> None:
        self._settings, self._keys = read_settings(context)
        self._job = jobs.begin(self.make_job(context, self._settings, self._keys))
        write_status(capture_props(context), self._job.poll())

    def execute(self, context):
        try:
            self._start(context)
        except (WhamError, OSError) as exc:  # bad input, missing asset, busy, unwritable cache
            return report_error(self, context, exc)
        return self._finish(context, self._job.wait())

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            self._start(context)
        except (WhamError, OSError) as exc:  # bad input, missing asset, busy, unwritable cache
            return report_error(self, context, exc)
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        return job_tick(self, context, event, capture_props(context))   # drawn by the panel and the status bar

    def cancel(self, context):
        """Blender ended the modal operator (e.g. a file was loaded): stop the job, keep nothing."""
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
        if self._job is not None:
            self._job.cancel()
            jobs.end(self._job)
        write_status(capture_props(context), None)

    def _finish(self, context, status: jobs.JobStatus):
        props = capture_props(context)
        job = self._job
        try:
            write_status(props, None)
            if status.cancelled:
                return report_cancelled(self, context, job.label)
            if status.error:
                self.report({'ERROR'}, f"{job.label} failed: {status.error}")
                props.last_report = f"{job.label} failed: {status.error}"
                return {'CANCELLED'}
            return self._apply_guarded(context, job)
        finally:
            jobs.end(job)
            tag_redraw(context)

    def _apply_guarded(self, context, job: jobs.Job):
        """Apply the result; on any failure or cancel, remove what apply created."""
        try:
            with Transaction(context.scene):  # any failure or cancel leaves the scene as it was
                message = self.apply(context, self._settings, self._keys, job.outcome())
        except CancelledError:
            return report_cancelled(self, context, job.label)
        except Exception as exc:  # reported in one line
            return report_error(self, context, exc)
        if isinstance(message, tuple):  # (level, text): a result worth a warning, e.g. nobody found
            return report_done(self, context, message[1], message[0])
        return report_done(self, context, message)


class InlineStepMixin(EngineStepMixin):
    """A step that must run on the main thread (it writes bpy data) but can still be cancelled.

    ``work(context, settings, keys, progress) -> str`` runs inside a registered job, so
    ``wham.cancel`` (or another thread in background mode) can stop it at its next progress update.
    """

    def work(self, context, settings, keys, progress) -> str:
        raise NotImplementedError

    def invoke(self, context, event):
        return self.execute(context)

    def execute(self, context):
        try:
            settings, keys = read_settings(context)
        except WhamError as exc:
            return report_error(self, context, exc)
        job = jobs.InlineJob(self.bl_label)
        try:
            jobs.begin(job)
            with Transaction(context.scene):  # a failure or cancel puts the scene back as it was
                message = self.work(context, settings, keys, job.progress)
        except CancelledError:
            return report_cancelled(self, context, self.bl_label)
        except Exception as exc:  # reported in one line
            return report_error(self, context, exc)
        finally:
            jobs.end(job)
            write_status(capture_props(context), None)
        return report_done(self, context, message)
