"""wham.estimate_camera and wham.import_gyro: how the camera moved during the clip."""
from __future__ import annotations

import importlib
import os

import bpy
from bpy.props import StringProperty
from bpy.types import Operator

from ..core.jobs import job as jobs
from ..core.jobs.settings import mark_done, step_file
from ..wham_blender.errors import InputError, MissingAssetError, WhamError
from .base import EngineStepMixin, capture_props, report_done, report_error

GYRO_GLOB = "*.gcsv;*.csv;*.txt;*.json;*.mp4;*.mov;*.insv;*.bbl;*.bin"


class WHAM_OT_estimate_camera(EngineStepMixin, Operator):
    """Work out the camera's rotation per frame (static, from the footage, or from the gyro log)"""

    bl_idname = "wham.estimate_camera"
    bl_label = "Estimate Camera"
    step = "camera"

    def make_job(self, context, settings, keys):
        props = capture_props(context)
        tracks_file = props.tracks_file if os.path.isfile(props.tracks_file) else ""
        return jobs.camera_job(settings.clip_path, tracks_file, settings.capture.validated(),
                               step_file(settings, keys, "camera"), jobs.resolve_engine(settings.engine))

    def apply(self, context, settings, keys, result):
        props = capture_props(context)
        props.camera_file = step_file(settings, keys, "camera")
        props.camera_source = str(getattr(result, "source", ""))
        mark_done(props, keys, "camera")
        return f"Camera motion: {props.camera_source or 'estimated'}, {len(result.cam_R)} frames"


def read_gyro_log(path: str):
    """Parse a gyro log with the engine's reader (raises InputError for unusable files)."""
    if not os.path.isfile(path):
        raise MissingAssetError(f"gyro log not found: {path}")
    try:
        gyro = importlib.import_module(f"{__package__.rpartition('.')[0]}.wham_blender.camera.gyro")
    except ImportError as exc:
        from ..core.jobs.job import engine_setup_hint

        raise MissingAssetError(f"the gyro reader cannot load here ({exc}): {engine_setup_hint()}") from None
    return gyro.load_gyro_log(path)


def describe_gyro(log) -> str:
    times = getattr(log, "timestamps", None)
    if times is None:
        times = getattr(log, "t", None)
    if times is None or len(times) < 2:
        return "gyro log read"
    duration = float(times[-1] - times[0])
    return f"{len(times)} samples over {duration:.1f} s ({(len(times) - 1) / max(duration, 1e-9):.0f} Hz)"


class WHAM_OT_import_gyro(Operator):
    """Use a gyroscope log (Gyroflow .gcsv, Sensor Logger CSV, camera file) for the camera rotation"""

    bl_idname = "wham.import_gyro"
    bl_label = "Open Gyro Log"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="File Path", subtype='FILE_PATH')
    filter_glob: StringProperty(default=GYRO_GLOB, options={'HIDDEN'})

    def invoke(self, context, event):
        if bpy.app.background or self.filepath:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        if not self.filepath:
            return report_error(self, context, InputError("no gyro log given: choose a file"))
        path = os.path.abspath(bpy.path.abspath(self.filepath))
        try:
            log = read_gyro_log(path)
        except (WhamError, OSError, ValueError, RuntimeError) as exc:  # parser errors become one line
            return report_error(self, context, exc)
        props = capture_props(context)
        props.gyro_path = path
        props.camera_mode = 'GYRO'
        return report_done(self, context, f"{os.path.basename(path)}: {describe_gyro(log)}")
