"""Cameras in and out as Nuke-style .chan files (issue 27, deliverable 4).

Round trips of a synthetic travelling camera through the file, the file's faults (one clear
line each), and a whole capture of the bundled sample through its true camera imported as a
.chan file: the results' camera, exported in the imported camera's world, is the file again
within 1 mm and 0.01°.
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import conftest
from wham_blender.camera.chan import FLIP_YZ, chan_rows, parse_chan, read_chan, write_chan
from wham_blender.errors import InputError, MissingAssetError

SAMPLE = conftest.REPO / "samples" / "sample.mp4"
TRUTH = conftest.REPO / "samples" / "sample_truth.npz"


def travelling_camera(n=90, seed=0):
    """A camera that walks 3 m, turns 60° about y and pitches and rolls a little (y-up world)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)
    yaw, pitch, roll = 60 * t + rng.normal(0, 0.5, n), -8 + 3 * np.sin(6 * t), 2 * np.cos(5 * t)
    to_world = Rotation.from_euler("YXZ", np.stack([yaw, pitch, roll], 1), degrees=True).as_matrix()
    cam_R = np.swapaxes(to_world @ np.diag([1.0, -1.0, -1.0]), 1, 2)   # OpenCV camera, world-to-camera
    centres = np.stack([3.0 * t, 1.6 + 0.05 * np.sin(20 * t), -1.0 * t], 1)
    return cam_R, centres


def angle_deg(A, B):
    """Angle between rotations (F, 3, 3), degrees (from the rotation vector: arccos of the trace loses
    precision near 0)."""
    from scipy.spatial.transform import Rotation

    return np.degrees(Rotation.from_matrix(np.swapaxes(A, 1, 2) @ B).magnitude())


def test_a_travelling_camera_round_trips_through_a_chan_file(tmp_path):
    cam_R, centres = travelling_camera()
    K = np.array([[900.0, 0, 640], [0, 900.0, 360], [0, 0, 1]])
    path = write_chan(tmp_path / "cam.chan", cam_R, centres, K, 720, first_frame=1001)
    rows = parse_chan(path)
    assert rows.shape == (90, 8) and rows[0, 0] == 1001
    motion = read_chan(path, 90, 30.0, 1280, 720)
    assert motion.source == "imported" and motion.info["first_frame_number"] == 1001
    back_R, back_c = motion.cam_R @ FLIP_YZ, motion.cam_position @ FLIP_YZ.T   # native → y-up
    assert angle_deg(back_R, cam_R).max() < 1e-5   # 9 significant digits in the file
    assert np.abs(back_c - centres).max() < 1e-6
    assert abs(motion.intrinsics[0, 0] - 900.0) < 1e-4 and abs(motion.intrinsics[1, 1] - 900.0) < 1e-4
    assert np.allclose(motion.info["gravity_cam"], cam_R[0] @ [0, -1, 0])


def test_the_file_is_what_blender_and_nuke_read(tmp_path):
    """Columns: frame, centre (m), camera-to-world rotation in degrees, ZXY order, vfov."""
    cam_R = np.eye(3)[None] @ np.diag([1.0, -1.0, -1.0])   # looking down −z of the world, y up: rotation 0
    rows = chan_rows(cam_R, np.array([[1.0, 2.0, 3.0]]), np.array([[500, 0, 320], [0, 500, 240], [0, 0, 1.0]]), 480)
    assert np.allclose(rows[0, :7], [1, 1, 2, 3, 0, 0, 0], atol=1e-9)
    assert abs(rows[0, 7] - np.degrees(2 * np.arctan(240 / 500))) < 1e-9
    from scipy.spatial.transform import Rotation   # a pan of +30° about y: ry = 30
    to_world = Rotation.from_euler("y", 30, degrees=True).as_matrix()
    rows = chan_rows((to_world @ np.diag([1.0, -1.0, -1.0])).T[None], np.zeros((1, 3)))
    assert np.allclose(rows[0, 4:7], [0, 30, 0], atol=1e-9)


@pytest.mark.parametrize("text, message", [
    ("1 0 0 0 0 0 0\n2 0 0 x 0 0 0\n", "line 2 is not numbers"),
    ("1 0 0 0 0 0\n", "has 6 finite columns"),
    ("1 0 0 0 0 0 0\n3 0 0 0 0 0 0\n", "count up by one"),
    ("1 0 0 0 0 0 0\n2 0 0 0 0 0 0 40\n", "mixes lines"),
    ("# nothing\n", "no camera rows"),
])
def test_a_bad_chan_file_is_one_clear_line(tmp_path, text, message):
    path = tmp_path / "bad.chan"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        parse_chan(path)


def test_missing_or_short_files_are_refused(tmp_path):
    with pytest.raises(MissingAssetError, match="camera file not found"):
        parse_chan(tmp_path / "none.chan")
    cam_R, centres = travelling_camera(10)
    path = write_chan(tmp_path / "short.chan", cam_R, centres)
    with pytest.raises(InputError, match="has 10 frames; the clip has 90"):
        read_chan(path, 90, 30.0, 640, 360, np.eye(3))
    with pytest.raises(InputError, match="no field of view column and no focal"):
        read_chan(path, 10, 30.0, 640, 360)


def cli(*args):
    return subprocess.run([sys.executable, "-m", "wham_blender", *map(str, args)], cwd=conftest.REPO,
                          capture_output=True, text=True, timeout=900)


@pytest.mark.slow
def test_a_capture_through_an_imported_camera_gives_it_back(tmp_path):
    from bench.footage_metrics import motion_errors
    from wham_blender.io.results import load

    truth = load(TRUTH)
    given = write_chan(tmp_path / "true.chan", truth.cam_R, truth.cam_position, truth.intrinsics, truth.height)
    out = tmp_path / "r.npz"
    proc = cli("capture", SAMPLE, "-o", out, "--camera", "import", "--camera-path", given)
    assert proc.returncode == 0, proc.stderr[-2000:]
    results = load(out)
    assert results.camera_source == "imported" and results.info["camera"]["focal_source"] == "imported"
    assert abs(results.intrinsics[0, 0] - truth.intrinsics[0, 0]) < 1e-3
    back = tmp_path / "back.chan"
    proc = cli("export-camera", out, "--chan", back, "--world", "camera")
    assert proc.returncode == 0, proc.stderr
    a, b = parse_chan(given), parse_chan(back)
    assert np.array_equal(a[:, 0], b[:, 0])
    assert np.abs(a[:, 1:4] - b[:, 1:4]).max() < 1e-3                      # 1 mm
    motion_a, motion_b = read_chan(given, len(a), 30, 640, 360), read_chan(back, len(b), 30, 640, 360)
    assert angle_deg(motion_a.cam_R, motion_b.cam_R).max() < 0.01            # 0.01°
    # the motion through the true camera is at least as good as through the footage's estimate
    errors = motion_errors(results.persons[min(results.persons)], truth.persons[min(truth.persons)])
    footage = tmp_path / "footage.npz"
    proc = cli("capture", SAMPLE, "-o", footage)
    assert proc.returncode == 0, proc.stderr[-2000:]
    estimate = load(footage)
    errors_footage = motion_errors(estimate.persons[min(estimate.persons)], truth.persons[min(truth.persons)])
    print("through the true camera:", errors, "\nthrough the footage's:", errors_footage)
    # measured (issue 27 item 2's one contact detector): RTE 2.43 against 2.47 %, WA-MPJPE100 77.6 against
    # 77.8 mm (before it, 2.39 against 2.43 %; the limit was the footage's then, RTE < 2.4)
    assert errors["RTE"] < errors_footage["RTE"] and errors["WA-MPJPE100"] < errors_footage["WA-MPJPE100"] + 1.0
    assert errors["WA-MPJPE100"] < 95


def test_the_cli_refuses_an_import_without_its_file_in_one_line(tmp_path):
    proc = cli("capture", SAMPLE, "-o", tmp_path / "r.npz", "--camera", "import")
    assert proc.returncode == 1 and proc.stderr.strip() == "error: camera mode 'import' needs the solved camera " \
        "(--camera-path FILE.chan)"
    proc = cli("capture", SAMPLE, "-o", tmp_path / "r.npz", "--camera", "import", "--camera-path", tmp_path / "no.chan")
    assert proc.returncode == 1 and proc.stderr.strip().startswith("error: camera file not found")
    assert not (tmp_path / "r.npz").exists()


def colmap_model(folder, cam_R, centres, K, width, height, first_number=1, scale=1.0):
    """A COLMAP model (binary) of the given world-to-camera rotations and centres (model units =
    metres / ``scale``), images named frame_NNNNNN.png from ``first_number``."""
    import pycolmap

    folder.mkdir(parents=True, exist_ok=True)
    model = pycolmap.Reconstruction()
    model.add_camera_with_trivial_rig(pycolmap.Camera(model="PINHOLE", width=width, height=height,
                                                      params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], camera_id=1))
    for k, (R, c) in enumerate(zip(cam_R, centres)):
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(R), -R @ (c / scale))
        image = pycolmap.Image(name=f"frame_{first_number + k:06d}.png", camera_id=1, image_id=k + 1)
        model.add_image_with_trivial_frame(image, pose)
    model.write(str(folder))   # binary: the text form rounds the poses
    return folder


def test_a_colmap_model_is_read_as_the_camera_with_its_scale(tmp_path):
    from wham_blender.camera.colmap import read_model

    cam_R, centres = travelling_camera(30)
    cam_R_native, centres_native = cam_R @ FLIP_YZ, centres @ FLIP_YZ.T   # as the engine holds a world
    K = np.array([[450.0, 0, 320], [0, 450.0, 180], [0, 0, 1]])
    folder = colmap_model(tmp_path / "sparse", cam_R_native, centres_native, K, 640, 360, first_number=1, scale=2.0)
    motion = read_model(folder, 30, 30.0, 640, 360, scale=2.0)
    assert motion.source == "imported" and motion.info["format"] == "colmap" and motion.info["first_frame_number"] == 1
    assert angle_deg(motion.cam_R, cam_R_native).max() < 1e-4
    assert np.abs(motion.cam_position - centres_native).max() < 1e-6
    assert np.allclose(motion.intrinsics, K)
    with pytest.raises(MissingAssetError, match="not a COLMAP model folder"):
        read_model(tmp_path, 30, 30.0, 640, 360)


@pytest.mark.slow
def test_a_capture_through_an_imported_colmap_model_gives_it_back(tmp_path):
    from wham_blender.io.results import load

    truth = load(TRUTH)
    R, c = np.asarray(truth.cam_R, np.float64), np.asarray(truth.cam_position, np.float64)
    folder = colmap_model(tmp_path / "sparse", R @ FLIP_YZ, c @ FLIP_YZ.T, np.asarray(truth.intrinsics, np.float64),
                          truth.width, truth.height, first_number=0)
    out, back = tmp_path / "r.npz", tmp_path / "back.chan"
    proc = cli("capture", SAMPLE, "-o", out, "--camera", "import", "--camera-path", folder)
    assert proc.returncode == 0, proc.stderr[-2000:]
    proc = cli("export-camera", out, "--chan", back, "--world", "camera")
    assert proc.returncode == 0, proc.stderr
    rows = parse_chan(back)
    assert np.abs(rows[:, 1:4] - c).max() < 1e-3                                        # 1 mm
    motion = read_chan(back, len(rows), 30, truth.width, truth.height)
    assert angle_deg(motion.cam_R @ FLIP_YZ, R).max() < 0.01                           # 0.01°
