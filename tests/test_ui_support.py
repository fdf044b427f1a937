"""Helpers for the UI tests (no tests here): the registered extension, clips and results files.

The clips are real video files written with OpenCV; the results files are real results-contract
files (a person walking along a line in front of a static camera), so the operators under test
read, bake, export and render them through their ordinary code paths.
"""
from __future__ import annotations

import os

import numpy as np

import conftest

WIDTH, HEIGHT, FPS, N_FRAMES = 160, 120, 24.0, 12


def extension():
    """The extension, registered once for the test session (as Blender enables it)."""
    import bpy
    import addon_utils  # importable once bpy is

    pkg = conftest.load_extension()
    if not hasattr(bpy.types.Scene, "wham_capture"):
        # Mark the already-imported package as current, or addon_utils would try to reload it.
        pkg.__time__ = os.path.getmtime(pkg.__file__)
        addon_utils.enable(pkg.__name__, default_set=True)
    return pkg


def write_clip(path, n_frames: int = N_FRAMES, width: int = WIDTH, height: int = HEIGHT, fps: float = FPS):
    """A small MPEG-4 clip of a moving gradient (no people in it)."""
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    x = np.linspace(0, 255, width, dtype=np.float32)
    for i in range(n_frames):
        frame = np.empty((height, width, 3), np.uint8)
        frame[:] = ((x + 8 * i) % 256).astype(np.uint8)[None, :, None]
        writer.write(frame)
    writer.release()
    return path


def walk_results(video_path: str = "", n_frames: int = N_FRAMES, persons=(1,)):
    """A valid Results: each person walks along +x at 1 m/s, 4 m in front of a static camera."""
    from wham_capture.wham_blender.io.results import PersonResult, Results

    f = np.arange(n_frames)
    eye = np.broadcast_to(np.eye(3, dtype=np.float32), (n_frames, 24, 3, 3)).copy()
    cam_R = np.broadcast_to(np.diag([1.0, -1.0, -1.0]).astype(np.float32), (n_frames, 3, 3)).copy()
    people = {}
    for k, tid in enumerate(persons):
        x = (f / FPS - 0.25 + 0.5 * k).astype(np.float32)
        trans_world = np.stack([x, np.full(n_frames, 0.9, np.float32), np.full(n_frames, -4.0, np.float32)], 1)
        trans_cam = np.einsum("tij,tj->ti", cam_R, trans_world).astype(np.float32)
        people[tid] = PersonResult(track_id=tid, frame_ids=f.astype(np.int64), pose_cam=eye, pose_world=eye,
                                   betas=np.zeros((n_frames, 10), np.float32), trans_cam=trans_cam,
                                   trans_world=trans_world, contact=np.zeros((n_frames, 4), np.float32))
    focal = float(np.hypot(WIDTH, HEIGHT))
    K = np.array([[focal, 0, WIDTH / 2], [0, focal, HEIGHT / 2], [0, 0, 1]], np.float32)
    return Results(fps=FPS, n_frames=n_frames, width=WIDTH, height=HEIGHT, intrinsics=K, cam_R=cam_R,
                   cam_angvel=np.zeros((n_frames, 6), np.float32), camera_source="static", persons=people,
                   cam_position=np.zeros((n_frames, 3), np.float32), video_path=str(video_path))


def fresh_scene(cache_dir) -> object:
    """An empty file, the extension enabled, the engine cache in ``cache_dir``; returns the prefs."""
    import bpy

    pkg = extension()
    bpy.ops.wm.read_homefile(use_empty=True)
    prefs = pkg.preferences.get_preferences()
    prefs.cache_dir = str(cache_dir)
    prefs.engine_mode = 'AUTO'
    prefs.python_path = ""
    prefs.checkpoint = ""
    prefs.smpl_dir = ""
    return prefs


def scene_state() -> dict:
    """Names of every data-block and the scene's timing, to check a failed step changed nothing."""
    import bpy

    scene = bpy.context.scene
    kinds = ("objects", "collections", "meshes", "armatures", "actions", "cameras", "movieclips", "images",
             "curves", "materials", "scenes")
    state = {kind: sorted(i.name for i in getattr(bpy.data, kind)) for kind in kinds}
    state["timing"] = (scene.frame_start, scene.frame_end, scene.render.fps, scene.camera and scene.camera.name)
    state["markers"] = sorted(m.name for m in scene.timeline_markers)
    return state


def props_state(props) -> dict:
    """The scene settings' plain values (collections by length) for before/after comparisons."""
    out = {}
    for prop in props.bl_rna.properties:
        name = prop.identifier
        if name in {"rna_type", "name", "last_report"}:
            continue
        value = getattr(props, name)
        out[name] = len(value) if prop.type == 'COLLECTION' else value
    return out


def people_clip(path, n_frames: int = 40):
    """The first ``n_frames`` of the rendered two-people fixture (tests/data/two_people_cross.mp4)."""
    import cv2
    import pytest

    source = conftest.REPO / "tests" / "data" / "two_people_cross.mp4"
    if not source.is_file():
        pytest.skip(f"{source} (the rendered two-people fixture) is missing")
    cap = cv2.VideoCapture(str(source))
    fps = cap.get(cv2.CAP_PROP_FPS)
    frames = [cap.read()[1] for _ in range(n_frames)]
    cap.release()
    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path


_SHARED = {}


def shared_people_run():
    """(people clip, engine cache) shared by the whole test session, so real tracking runs once."""
    import tempfile
    from pathlib import Path

    if not _SHARED:
        root = Path(tempfile.mkdtemp(prefix="wham_ui_people_"))
        _SHARED["clip"] = people_clip(root / "people.mp4")
        _SHARED["cache"] = root / "cache"
    return _SHARED["clip"], _SHARED["cache"]


def fcurve_keys(obj) -> dict:
    """{(data_path, index): (n, 2) key frames and values} of every F-curve of ``obj``'s action."""
    from wham_capture.core.scene.bake import object_fcurves

    out = {}
    for fc in object_fcurves(obj):
        co = np.zeros(2 * len(fc.keyframe_points), np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out[fc.data_path, fc.array_index] = co.reshape(-1, 2)
    return out
