"""wham.import_clip: choose the video and read its fps, size, frame count and rotation."""
from __future__ import annotations

import importlib.util
import os

import bpy
from bpy.props import StringProperty
from bpy.types import Operator

from ..core.jobs.settings import refresh_states, step_keys
from ..preferences import get_preferences
from ..wham_blender.errors import InputError, MissingAssetError
from .base import capture_props, report_done, report_error

VIDEO_GLOB = "*.mp4;*.mov;*.m4v;*.avi;*.mkv;*.webm;*.mts;*.mpg;*.mpeg"


def probe_clip(path: str) -> dict:
    """fps, n_frames, width, height, rotation, vfr of a clip (the engine's probe, or Blender's)."""
    if not os.path.isfile(path):
        raise MissingAssetError(f"video file not found: {path}")
    if importlib.util.find_spec("cv2") is not None:
        from ..wham_blender.io.video import probe_video

        info = probe_video(path)
        return {"fps": info.fps, "n_frames": info.n_frames, "width": info.width, "height": info.height,
                "rotation": info.rotation, "vfr": info.variable_frame_rate}
    return _probe_with_blender(path)


def _probe_with_blender(path: str) -> dict:
    """Blender's own FFmpeg reader, for when OpenCV does not import in Blender's Python."""
    try:
        clip = bpy.data.movieclips.load(path, check_existing=False)
    except RuntimeError as exc:
        raise InputError(f"{path}: Blender cannot open it as a video ({exc})") from None
    try:
        if clip.frame_duration <= 0 or clip.size[0] <= 0:
            raise InputError(f"{path}: the clip contains no video frames")
        return {"fps": float(clip.fps), "n_frames": int(clip.frame_duration), "width": int(clip.size[0]),
                "height": int(clip.size[1]), "rotation": 0, "vfr": False}
    finally:
        bpy.data.movieclips.remove(clip)


def store_clip(props, path: str, info: dict, key: str) -> None:
    """Write the clip info; a different clip clears every later step's results."""
    if os.path.abspath(bpy.path.abspath(props.clip_path)) != path:
        props.tracks.clear()
        for name in ("tracks_file", "camera_file", "results_file", "key_track", "key_camera",
                     "key_solve", "key_bake", "camera_source"):
            setattr(props, name, "")
    props.clip_path = path
    props.clip_fps, props.clip_frames = info["fps"], info["n_frames"]
    props.clip_width, props.clip_height = info["width"], info["height"]
    props.clip_rotation, props.clip_vfr = info["rotation"], info["vfr"]
    props.key_clip = key
    refresh_states(props, get_preferences())


class WHAM_OT_import_clip(Operator):
    """Choose the video to capture from and read its frame rate, size, length and rotation"""

    bl_idname = "wham.import_clip"
    bl_label = "Open Clip"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="File Path", subtype='FILE_PATH')
    filter_glob: StringProperty(default=VIDEO_GLOB, options={'HIDDEN'})
    filter_movie: bpy.props.BoolProperty(default=True, options={'HIDDEN'})

    def invoke(self, context, event):
        if bpy.app.background or self.filepath:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        props = capture_props(context)
        path = os.path.abspath(bpy.path.abspath(self.filepath or props.clip_path))
        if not self.filepath and not props.clip_path:
            return report_error(self, context, InputError("no clip given: choose a video file"))
        try:
            info = probe_clip(path)
        except (InputError, MissingAssetError, OSError) as exc:
            return report_error(self, context, exc)
        store_clip(props, path, info, step_keys(props, get_preferences(context), clip_path=path)["clip"])
        rotation = f", rotated {info['rotation']}°" if info["rotation"] else ""
        vfr = ", variable frame rate" if info["vfr"] else ""
        return report_done(self, context, f"{os.path.basename(path)}: {info['width']}×{info['height']}, "
                                          f"{info['fps']:.3g} fps, {info['n_frames']} frames{rotation}{vfr}")
