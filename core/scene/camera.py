"""The capture camera: world pose per frame, lens from the intrinsics, the clip as background.

Pose. ``cam_R`` (T, 3, 3) maps results-world vectors to OpenCV camera vectors. The camera centre
comes from ``cam_position`` when the results have it; otherwise from each tracked person, since
``trans_cam = cam_R · (trans_world − centre)`` gives ``centre = trans_world − cam_Rᵀ · trans_cam``
(averaged over the people in view, held/interpolated across frames where nobody is tracked).

Lens. Blender's sensor is fitted to the clip's longer side (36 mm), the focal length is
``f_px · sensor / side_px`` and the principal point becomes ``shift_x/shift_y`` (in units of the
longer side). Pixels are assumed square (``fx`` is used; ``fy`` is ignored).
"""
from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from ...wham_blender.camera.intrinsics import focal_mm_for_sensor
from ...wham_blender.errors import MissingAssetError
from ...wham_blender.body.rotations import make_continuous, matrices_to_quaternions
from . import bake, coords

SENSOR_MM = 36.0


def camera_centres(results, ground: float) -> np.ndarray:
    """Camera centre per video frame (T, 3) in Blender world coordinates (floor at z = 0)."""
    T = results.n_frames
    if results.cam_position is not None:
        centre = np.asarray(results.cam_position, dtype=np.float64)
    else:
        centre = _centres_from_people(results)
    centre = np.array(centre, copy=True)
    centre[:, 1] -= ground
    return coords.points_to_blender(centre).reshape(T, 3)


def _centres_from_people(results) -> np.ndarray:
    T = results.n_frames
    total, count = np.zeros((T, 3)), np.zeros(T)
    for person in results.persons.values():
        ids = person.frame_ids
        R = np.asarray(results.cam_R, dtype=np.float64)[ids]                     # (F, 3, 3)
        centre = person.trans_world - np.einsum("fji,fj->fi", R, person.trans_cam)  # Rᵀ · t_cam
        total[ids] += centre
        count[ids] += 1
    known = np.flatnonzero(count)
    if known.size == 0:
        return np.zeros((T, 3))
    mean = total[known] / count[known, None]
    frames = np.arange(T)
    return np.stack([np.interp(frames, known, mean[:, k]) for k in range(3)], axis=1)


def lens_settings(K: np.ndarray, width: int, height: int) -> dict:
    """Blender camera-data settings reproducing the pinhole ``K`` on a ``width``×``height`` frame."""
    K = np.asarray(K, dtype=np.float64)
    longer = max(width, height)
    fit = "HORIZONTAL" if width >= height else "VERTICAL"
    return {
        "sensor_fit": fit,
        "sensor_width": SENSOR_MM,
        "sensor_height": SENSOR_MM,
        "lens": focal_mm_for_sensor(K, longer, SENSOR_MM),
        # shift moves the frame, so content moves the other way: cx right of centre → shift left.
        "shift_x": float((width / 2.0 - K[0, 2]) / longer),
        # OpenCV v grows downwards, Blender's shift_y upwards.
        "shift_y": float((K[1, 2] - height / 2.0) / longer),
    }


def resolve_clip(results, clip_path: str) -> Path | None:
    """The clip to load as background, or None if the results name none; raise if it is missing."""
    path = clip_path or results.video_path
    if not path:
        return None
    path = Path(path).expanduser()
    if not path.is_file():
        raise MissingAssetError(f"clip for the camera background not found: {path} "
                               f"(set the clip path, or bake without the camera background)")
    return path


def create_camera(scene, collection, name: str, results, ground: float, frame_start: int,
                  clip: Path | None):
    """Animated camera object in ``collection``; set as the scene camera; returns it."""
    data = bpy.data.cameras.new(name)
    for key, value in lens_settings(results.intrinsics, results.width, results.height).items():
        setattr(data, key, value)
    obj = bpy.data.objects.new(name, data)
    collection.objects.link(obj)
    obj.rotation_mode = "QUATERNION"
    frames = np.arange(results.n_frames, dtype=np.float64) + frame_start
    quats = make_continuous(matrices_to_quaternions(coords.camera_world_rotation(results.cam_R)))
    centres = camera_centres(results, ground)
    interp = bake.key_interpolation(np.arange(results.n_frames), interpolate_gaps=True)
    writer = bake.ChannelWriter(obj, f"{name} motion")
    for i in range(3):
        bake.keyframe_property(writer, "location", frames, centres[:, i], interp, i, "Camera")
    for i in range(4):
        bake.keyframe_property(writer, "rotation_quaternion", frames, quats[:, i], interp, i, "Camera")
    obj.location, obj.rotation_quaternion = centres[0], quats[0]
    scene.camera = obj
    scene.render.resolution_x, scene.render.resolution_y = int(results.width), int(results.height)
    scene.render.resolution_percentage = 100
    if clip is not None:
        attach_clip(scene, data, clip, frame_start - int(results.start_frame))
    return obj


def attach_clip(scene, cam_data, clip_path: Path, clip_frame_start: int) -> None:
    """Load the clip as a MovieClip and show it behind the camera, frame-aligned with the scene."""
    clip = bpy.data.movieclips.load(str(clip_path), check_existing=True)
    clip.frame_start = clip_frame_start
    cam_data.show_background_images = True
    bg = cam_data.background_images.new()
    bg.source = "MOVIE_CLIP"
    bg.clip = clip
    bg.alpha = 1.0
    scene.active_clip = clip


def scene_camera_rows(scene, camera_obj, n_frames: int, frame_start: int, width: int, height: int):
    """A Blender camera's animation over a clip as the engine's imported camera (.chan rows, y-up).

    Video frame i is scene frame ``frame_start + i``. Blender's world is z-up; the results world is
    y-up (``coords.YUP_TO_ZUP``); Blender's camera axes are the .chan file's (x right, y up, looking
    down −z). The focal length in pixels follows the camera's sensor fit over the clip's width or height.

    Returns:
        (cam_R (T, 3, 3) world-to-camera OpenCV axes, centres (T, 3) m, K (3, 3)), y-up world.
    """
    from ...wham_blender.errors import InputError

    if camera_obj is None or camera_obj.type != 'CAMERA':
        raise InputError("the scene has no active camera: set one (e.g. the one Blender's motion tracker solved)")
    zup_to_yup = coords.YUP_TO_ZUP.T
    now = scene.frame_current
    rotations, centres = [], []
    try:
        for i in range(n_frames):
            scene.frame_set(frame_start + i)
            m = np.array(camera_obj.matrix_world, np.float64)
            r = m[:3, :3] / np.linalg.norm(m[:3, :3], axis=0)   # no scale
            to_world = zup_to_yup @ r                              # the camera's axes in the y-up world
            rotations.append((to_world @ coords.OPENCV_TO_BLENDER_CAMERA).T)
            centres.append(zup_to_yup @ m[:3, 3])
    finally:
        scene.frame_set(now)
    data = camera_obj.data
    sensor = data.sensor_height if data.sensor_fit == 'VERTICAL' else data.sensor_width
    across = height if data.sensor_fit == 'VERTICAL' or (data.sensor_fit == 'AUTO' and height > width) else width
    focal = data.lens / sensor * across
    K = np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])
    return np.stack(rotations), np.stack(centres), K


def scene_camera_key(camera_obj) -> str:
    """A cheap fingerprint of a camera's animation and lens (the step keys are made on every redraw)."""
    import hashlib

    if camera_obj is None:
        return "none"
    h = hashlib.sha1(camera_obj.name.encode())
    h.update(np.array(camera_obj.matrix_world, np.float64).tobytes())
    for fc in bake.object_fcurves(camera_obj):
        pts = np.zeros(2 * len(fc.keyframe_points), np.float32)
        fc.keyframe_points.foreach_get("co", pts)
        h.update(fc.data_path.encode() + bytes([fc.array_index]) + pts.tobytes())
    if camera_obj.type == 'CAMERA':
        h.update(np.array([camera_obj.data.lens, camera_obj.data.sensor_width, camera_obj.data.sensor_height]).tobytes())
    return h.hexdigest()[:12]


OVERLAY_DEPTH = 1.0   # m in front of the camera: the 2D keypoints drawn where the camera sees them
OVERLAY_SIZE = 0.006  # empty display size at that depth (≈ a few pixels)


def create_keypoint_overlay(collection, camera_obj, name: str, person, results, frame_start: int):
    """The person's 2D keypoints as 17 small sphere empties riding with the camera, 1 m in front of it,
    each where its keypoint is in the picture: looking through the baked camera, they sit on the
    footage's person, so a body that does not is seen by scrubbing (issue 30). A keypoint that is
    not seen (score ≤ 0.3, or the person untracked) shrinks to nothing. Returns the parent empty."""
    from ...wham_blender.body.skeleton import COCO_NAMES

    parent = bpy.data.objects.new(name, None)
    parent.empty_display_size = 0.01
    collection.objects.link(parent)
    parent.parent = camera_obj
    K = np.asarray(results.intrinsics, np.float64)
    T = int(results.n_frames)
    frames = np.arange(T, dtype=np.float64) + frame_start
    kp = np.zeros((T, len(COCO_NAMES), 3))
    kp[np.asarray(person.frame_ids)] = np.asarray(person.keypoints_2d, np.float64)
    seen = kp[..., 2] > 0.3
    local = np.stack([(kp[..., 0] - K[0, 2]) / K[0, 0], -(kp[..., 1] - K[1, 2]) / K[1, 1],
                      -np.ones(kp.shape[:2])], axis=-1) * OVERLAY_DEPTH
    linear = bake.key_interpolation(np.arange(T), interpolate_gaps=True)
    constant = bake.key_interpolation(np.arange(0, 2 * T, 2), False)
    for j, joint in enumerate(COCO_NAMES):
        dot = bpy.data.objects.new(f"{name} {joint}", None)
        dot.empty_display_type = 'SPHERE'
        collection.objects.link(dot)
        dot.parent = parent
        writer = bake.ChannelWriter(dot, f"{dot.name} motion")
        for i in range(3):
            bake.keyframe_property(writer, "location", frames, local[:, j, i], linear, i, "Keypoint")
        bake.keyframe_property(writer, "empty_display_size", frames, np.where(seen[:, j], OVERLAY_SIZE, 0.0),
                               constant, 0, "Keypoint")
    return parent
