"""Quick visual check: the baked body rendered over the footage through the animated camera.

``PreviewRender`` works frame by frame so a modal operator can render one frame per timer tick
(Esc stops it) and background mode can loop. Steps:

1. each frame of the baked range is rendered with Workbench and a transparent film to a PNG
   with alpha, through the baked camera (``render_next``);
2. ``finish`` lays the clip (channel 1) and the rendered frames (channel 2, Alpha Over) into a
   temporary scene's sequencer and renders that to ``<out>/frame_####.png`` and ``<out>/preview.mp4``
   with Blender's own FFmpeg, then removes the temporary scene and restores the render settings.

Nothing is written to the output folder before ``finish``; ``abort`` removes the layer frames.
Also here: ``track_thumbnails``, one small crop per tracked person for the People list.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import bpy

from ...wham_blender.errors import InputError


@dataclass(frozen=True)
class PreviewSettings:
    """What to render: output folder, size, which frames."""

    output_dir: str
    resolution_percent: int = 50    # of the clip's size
    frame_step: int = 1             # render every N-th frame of the bake
    max_frames: int = 0             # 0 = the whole baked range
    write_mp4: bool = True
    write_png: bool = True


@dataclass(frozen=True)
class PreviewOutput:
    png_dir: str
    mp4_path: str
    n_frames: int


_RENDER_FIELDS = ("engine", "resolution_x", "resolution_y", "resolution_percentage", "film_transparent",
                  "filepath", "use_file_extension")


class PreviewRender:
    """Render a baked capture over its clip, one frame per ``render_next()`` call."""

    def __init__(self, scene, camera_name: str, frame_range: tuple[int, int], settings: PreviewSettings,
                 collection_name: str = ""):
        camera = bpy.data.objects.get(camera_name or "")
        if camera is None or camera.type != 'CAMERA':
            raise InputError("the preview needs the baked camera: bake with Camera ticked")
        if not settings.output_dir:
            raise InputError("no output folder for the preview")
        if not (settings.write_png or settings.write_mp4):
            raise InputError("the preview writes nothing: ask for PNG frames, an MP4 or both")
        self.scene, self.camera, self.settings = scene, camera, settings
        self.clip = _background_clip(camera)
        first, last = int(frame_range[0]), int(frame_range[1])
        frames = list(range(first, last + 1, max(1, settings.frame_step)))
        self.frames = frames[:settings.max_frames] if settings.max_frames > 0 else frames
        if not self.frames:
            raise InputError(f"empty frame range {first}–{last}")
        self.index = 0
        self.layer_dir = tempfile.mkdtemp(prefix="wham_preview_")
        self._saved = _save_render_settings(scene)
        self._images = {img.session_uid for img in bpy.data.images}
        self._hidden = _hide_others(scene, bpy.data.collections.get(collection_name or ""))
        self._configure()

    @property
    def total(self) -> int:
        return len(self.frames)

    def _configure(self) -> None:
        scene, r = self.scene, self.scene.render
        r.engine = 'BLENDER_WORKBENCH'
        width, height = self.clip.size if self.clip is not None else (r.resolution_x, r.resolution_y)
        r.resolution_x, r.resolution_y = int(width), int(height)
        r.resolution_percentage = self.settings.resolution_percent
        r.film_transparent = True
        r.use_file_extension = True
        scene.camera = self.camera
        image = r.image_settings
        _set_media(image, 'IMAGE')
        image.file_format, image.color_mode = 'PNG', 'RGBA'

    def render_next(self) -> bool:
        """Render the next frame's body layer; False once every frame is done."""
        if self.index >= len(self.frames):
            return False
        frame = self.frames[self.index]
        self.scene.frame_set(frame)
        self.scene.render.filepath = os.path.join(self.layer_dir, f"layer_{self.index:05d}.png")
        bpy.ops.render.render(write_still=True, scene=self.scene.name)
        self.index += 1
        return self.index < len(self.frames)

    def finish(self) -> PreviewOutput:
        """Composite the layers over the clip and write the PNG frames and the MP4."""
        try:
            out = Path(bpy.path.abspath(self.settings.output_dir))
            out.mkdir(parents=True, exist_ok=True)
            comp = self._composite_scene()
            try:
                png_dir = mp4 = ""
                if self.settings.write_png:
                    _render_sequence(comp, 'PNG', str(out / "frame_"))
                    png_dir = str(out)
                if self.settings.write_mp4:
                    mp4 = str(out / "preview.mp4")
                    _render_sequence(comp, 'MP4', mp4)
            finally:
                bpy.data.scenes.remove(comp)
            return PreviewOutput(png_dir=png_dir, mp4_path=mp4, n_frames=len(self.frames))
        finally:
            self.abort()

    def abort(self) -> None:
        """Put the render settings back and delete the layer frames."""
        if self._saved is not None:
            _restore_render_settings(self.scene, self._saved)
            self._saved = None
        for obj in self._hidden:
            obj.hide_render = False
        self._hidden = []
        for img in [i for i in bpy.data.images if i.session_uid not in self._images]:
            bpy.data.images.remove(img)  # the "Render Result" our renders created
        shutil.rmtree(self.layer_dir, ignore_errors=True)

    def _composite_scene(self):
        """A temporary scene whose sequencer puts the layers over the clip, one frame per layer."""
        src = self.scene.render
        comp = bpy.data.scenes.new("WHAM preview composite")
        r = comp.render
        r.resolution_x, r.resolution_y = src.resolution_x, src.resolution_y
        r.resolution_percentage = src.resolution_percentage
        r.fps, r.fps_base = src.fps, src.fps_base
        comp.frame_start, comp.frame_end = 1, len(self.frames)
        sed = comp.sequence_editor_create()
        strips = sed.strips if hasattr(sed, "strips") else sed.sequences  # 5.0 renamed sequences → strips
        if self.clip is not None:
            self._add_clip_frames(strips)
        layers = sorted(os.listdir(self.layer_dir))
        image = strips.new_image("body", os.path.join(self.layer_dir, layers[0]), 2, 1, fit_method='FIT')
        for name in layers[1:]:
            image.elements.append(name)
        image.blend_type = 'ALPHA_OVER'
        return comp

    def _add_clip_frames(self, strips) -> None:
        """One single-frame movie strip per rendered frame, so frame steps stay aligned."""
        path = bpy.path.abspath(self.clip.filepath)
        if self.settings.frame_step == 1:
            strip = strips.new_movie("clip", path, 1, 1 - (self.frames[0] - self.clip.frame_start), fit_method='FIT')
            strip.frame_final_start, strip.frame_final_end = 1, len(self.frames) + 1
            return
        for i, frame in enumerate(self.frames):
            strip = strips.new_movie(f"clip {i}", path, 1, 1 + i - (frame - self.clip.frame_start), fit_method='FIT')
            strip.frame_final_start, strip.frame_final_end = 1 + i, 2 + i


def _hide_others(scene, collection) -> list:
    """Hide from render every object outside the capture's collection; return them to unhide later."""
    if collection is None:
        return []
    keep = set(collection.all_objects)
    hidden = [obj for obj in scene.objects if obj not in keep and not obj.hide_render]
    for obj in hidden:
        obj.hide_render = True
    return hidden


def _background_clip(camera):
    """The movie clip shown behind the baked camera, or None."""
    for bg in camera.data.background_images:
        if bg.source == 'MOVIE_CLIP' and bg.clip is not None:
            return bg.clip
    return None


def _set_media(image_settings, media: str) -> None:
    if hasattr(image_settings, "media_type"):  # 5.0: images and videos are separate media types
        image_settings.media_type = media


def _render_sequence(scene, kind: str, filepath: str) -> None:
    r = scene.render
    r.use_sequencer = True
    if kind == 'PNG':
        _set_media(r.image_settings, 'IMAGE')
        r.image_settings.file_format = 'PNG'
        r.image_settings.color_mode = 'RGB'
    else:
        _set_media(r.image_settings, 'VIDEO')
        r.image_settings.file_format = 'FFMPEG'
        r.ffmpeg.format, r.ffmpeg.codec = 'MPEG4', 'H264'
        r.ffmpeg.constant_rate_factor = 'MEDIUM'
    r.filepath = filepath
    bpy.ops.render.render(animation=True, scene=scene.name)


def _save_render_settings(scene) -> dict:
    r = scene.render
    saved = {name: getattr(r, name) for name in _RENDER_FIELDS}
    image = r.image_settings
    saved["_media"] = getattr(image, "media_type", None)
    saved["_format"], saved["_color"] = image.file_format, image.color_mode
    saved["_camera"], saved["_frame"] = scene.camera, scene.frame_current
    return saved


def _restore_render_settings(scene, saved: dict) -> None:
    r = scene.render
    for name in _RENDER_FIELDS:
        setattr(r, name, saved[name])
    if saved["_media"] is not None:
        r.image_settings.media_type = saved["_media"]
    r.image_settings.file_format, r.image_settings.color_mode = saved["_format"], saved["_color"]
    scene.camera = saved["_camera"]
    scene.frame_set(saved["_frame"])


def track_thumbnails(clip_path: str, tracks, folder, size: int = 96) -> dict[int, str]:
    """One PNG crop per track at its middle frame, {track id: path}; {} when OpenCV is missing here."""
    import importlib.util

    if importlib.util.find_spec("cv2") is None or not tracks.tracks:
        return {}
    import cv2
    import numpy as np

    from ...wham_blender.io.video import iter_frames

    wanted = {}
    for tid, track in tracks.tracks.items():
        mid = len(track.frame_ids) // 2
        wanted.setdefault(int(track.frame_ids[mid]), []).append((tid, np.asarray(track.bbox[mid], dtype=float)))
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    last = max(wanted)
    for index, frame in iter_frames(clip_path, start=min(wanted), stop=last + 1):
        for tid, box in wanted.get(index, ()):
            crop = _crop(frame, box, size)
            if crop is not None:
                path = folder / f"person_{tid}.png"
                cv2.imwrite(str(path), cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))
                out[tid] = str(path)
    return out


def _crop(frame, box, size: int):
    """Square crop around a WHAM bbox ``(cx, cy, s)`` (s = box size / 200 px), resized to ``size``."""
    import cv2

    h, w = frame.shape[:2]
    cx, cy, half = float(box[0]), float(box[1]), float(box[2]) * 100.0
    x1, x2 = int(max(0, cx - half)), int(min(w, cx + half))
    y1, y2 = int(max(0, cy - half)), int(min(h, cy + half))
    if x2 - x1 < 2 or y2 - y1 < 2:
        return None
    return cv2.resize(frame[y1:y2, x1:x2], (size, size), interpolation=cv2.INTER_AREA)
