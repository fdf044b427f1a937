"""Camera motion on footage rendered by Blender (real bpy, Workbench, 320×180): a textured room
seen by a panning camera (pure rotation) and by a camera that also travels (method 'colmap').

The render runs in a subprocess (its own bpy session) and writes PNG frames plus the camera's
matrix_world per frame; the frames are encoded to a video the estimators then decode.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from test_camera_synthetic import rotation_errors_deg
from wham_blender.camera import footage as camera_motion
from wham_blender.camera.footage import estimate_camera

pytest.importorskip("bpy")

RENDER_SCRIPT = r'''
import json, math, sys
import numpy as np
import bpy

out, n, w, h, move = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
rng = np.random.default_rng(0)
size = 512
pix = np.kron(rng.random((size // 8, size // 8, 3)), np.ones((8, 8, 1)))
yy, xx = np.mgrid[0:size, 0:size]
for _ in range(60):
    cx, cy, r = int(rng.integers(0, size)), int(rng.integers(0, size)), int(rng.integers(5, 40))
    pix[(xx - cx) ** 2 + (yy - cy) ** 2 < r * r] = rng.random(3)
image = bpy.data.images.new("wall", size, size)
image.pixels.foreach_set(np.concatenate([pix, np.ones((size, size, 1))], axis=2).astype(np.float32).ravel())
mat = bpy.data.materials.new("wall")
mat.use_nodes = True
tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
tex.image = image
mat.node_tree.links.new(tex.outputs["Color"], mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
mat.node_tree.nodes.active = tex
bpy.ops.mesh.primitive_cube_add(size=10)
bpy.context.active_object.data.materials.append(mat)
cam_data = bpy.data.cameras.new("cam")
cam_data.lens, cam_data.sensor_width, cam_data.sensor_fit = 24.0, 36.0, "HORIZONTAL"
cam = bpy.data.objects.new("cam", cam_data)
scene.collection.objects.link(cam)
scene.camera = cam
cam.rotation_mode = "XYZ"
for f in range(n):
    s = f / max(n - 1, 1)
    cam.location = (0.3 + move * s, -0.4 + 0.5 * move * s, 0.2)
    cam.rotation_euler = (math.radians(90 + 4 * math.sin(2 * math.pi * s)),
                          math.radians(2 * math.sin(3 * s)), math.radians(35 * s))
    cam.keyframe_insert("rotation_euler", frame=f + 1)
    cam.keyframe_insert("location", frame=f + 1)
scene.frame_start, scene.frame_end = 1, n
scene.render.engine = "BLENDER_WORKBENCH"
scene.display.shading.light = "FLAT"
scene.display.shading.color_type = "TEXTURE"
scene.display.render_aa = "8"
scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = w, h, 100
scene.render.image_settings.file_format = "PNG"
scene.render.filepath = out + "/f_"
bpy.ops.render.render(animation=True)
c2w, loc = [], []
for f in range(n):
    scene.frame_set(f + 1)
    c2w.append([list(r) for r in cam.matrix_world.to_3x3()])
    loc.append(list(cam.matrix_world.translation))
json.dump({"c2w": c2w, "loc": loc, "focal_px": cam_data.lens / cam_data.sensor_width * w},
          open(out + "/truth.json", "w"))
'''


def render_room(folder: Path, n: int, move: float, width: int = 320, height: int = 180):
    """Render the room; return (video path, truth cam_R (n,3,3), truth positions (n,3), K)."""
    folder.mkdir(parents=True, exist_ok=True)
    script = folder / "render_room.py"
    script.write_text(RENDER_SCRIPT)
    run = subprocess.run([sys.executable, str(script), str(folder), str(n), str(width), str(height), str(move)],
                         capture_output=True, text=True, timeout=600)
    if run.returncode != 0:
        raise RuntimeError(f"Blender render failed:\n{run.stderr[-2000:]}")
    truth = json.loads((folder / "truth.json").read_text())
    # Blender camera axes (x right, y up, looking down −z) → OpenCV (x right, y down, z forward)
    c2w = np.array(truth["c2w"]) @ np.diag([1.0, -1.0, -1.0])
    w2c = np.swapaxes(c2w, 1, 2)
    cam_R = w2c @ w2c[0].T
    loc = np.array(truth["loc"])
    position = (loc - loc[0]) @ w2c[0].T
    f = truth["focal_px"]
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    video = folder / "room.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (width, height))
    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 100)
    for png in sorted(folder.glob("f_*.png")):
        writer.write(cv2.imread(str(png)))
    writer.release()
    return str(video), cam_R, position, K


@pytest.fixture(scope="module")
def panning_room(tmp_path_factory):
    return render_room(tmp_path_factory.mktemp("room_pan"), n=60, move=0.0)


@pytest.fixture(scope="module")
def travelling_room(tmp_path_factory):
    return render_room(tmp_path_factory.mktemp("room_move"), n=30, move=1.5)


def test_panning_room_rotation_accuracy(panning_room):
    video, truth, _, K = panning_room
    motion = estimate_camera(video, intrinsics=K, method="auto")
    assert motion.source == "footage"
    rel, ab = rotation_errors_deg(motion.cam_R, truth)
    assert np.median(rel) <= 0.05
    assert ab.max() <= 0.5
    assert rotation_errors_deg(np.repeat(np.eye(3)[None], len(truth), 0), truth)[1].max() > 30, \
        "the test camera must really pan"


def test_footage_method_notices_parallax(travelling_room):
    """A travelling camera: rotation alone stops explaining the tracks, the relative pose takes over."""
    video, truth, _, K = travelling_room
    motion = estimate_camera(video, intrinsics=K, method="footage")
    assert motion.info["parallax_frames"] > 0 and "colmap" in motion.info["advice"]
    plain = estimate_camera(video, intrinsics=K, method="footage",
                            settings=camera_motion.FootageSettings(parallax_check=False))
    assert plain.info["parallax_frames"] == 0
    drift = rotation_errors_deg(motion.cam_R, truth)[1].max()
    assert drift < rotation_errors_deg(plain.cam_R, truth)[1].max()


def test_default_intrinsics_are_wham_s(panning_room):
    video, _, _, _ = panning_room
    motion = estimate_camera(video, method="footage", stop=5)
    assert np.isclose(motion.intrinsics[0, 0], np.hypot(320, 180))
    assert np.allclose(motion.intrinsics[:2, 2], [160, 90])


def test_colmap_reconstruction_of_a_travelling_camera(travelling_room):
    video, truth, position, K = travelling_room
    motion = estimate_camera(video, intrinsics=K, method="colmap")
    assert motion.source == "colmap" and motion.info["registered_share"] >= 0.9
    _, ab = rotation_errors_deg(motion.cam_R, truth)
    # measured here: about 2.5° at the end of the 1.7 m, 35° move (320×180, MJPEG); see docs/stage-camera.md
    assert ab.max() < 3.5
    # positions are up to scale (the people fix it later: world/travel.py), so they are not metres
    assert motion.cam_position is None
    est = motion.path_shape
    scale = np.sum(est * position) / np.sum(est * est)
    assert scale > 0
    # measured here: about 12 % of the path length at worst (the vertical axis drifts)
    assert np.abs(est * scale - position).max() < 0.15 * np.linalg.norm(position[-1])


def _scaled_path_error(est: np.ndarray, position: np.ndarray) -> float:
    """Largest distance of the best-scaled path from the truth, as a share of the truth's reach."""
    scale = np.sum(est * position) / np.sum(est * est)
    assert scale > 0
    return float(np.linalg.norm(est * scale - position, axis=1).max() / np.linalg.norm(position, axis=1).max())


def test_footage_method_finds_the_travel_of_a_travelling_camera(travelling_room):
    """issue 27: the background's tracks with the rotations give the camera's path up to a scale."""
    video, truth, position, K = travelling_room
    motion = estimate_camera(video, intrinsics=K, method="footage")
    assert motion.path_shape is not None and motion.cam_position is None
    # measured here: 2.9 % of the 1.7 m reach at worst, and the rotations refined with the path
    # err by at most 0.18° (2.6° before: a rotation fitted without the travel absorbs parallax)
    assert _scaled_path_error(motion.path_shape, position) < 0.05
    assert rotation_errors_deg(motion.path_cam_R, truth)[1].max() < 0.4
    assert motion.info["translation"]["rotations_refined"]["kept"]
    # the rotations as the camera only turns stay beside them, for when the people do not confirm it
    assert rotation_errors_deg(motion.cam_R, truth)[1].max() > 1.0


def test_footage_method_keeps_a_turning_camera_still(panning_room):
    video, _, _, K = panning_room
    motion = estimate_camera(video, intrinsics=K, method="footage")
    assert motion.path_shape is None
    assert motion.info["translation"]["travel_gain"] < 1.5
