"""``python -m wham_blender camera CLIP [--gyro LOG] [--focal …] -o CAMERA.npz`` end to end
(a real subprocess on a written clip and a written .gcsv log), and a bad log leaving no file."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from test_camera_synthetic import make_clip, rotation_errors_deg, write_video
from test_gyro_sync import FPS, OFFSET, ORIENTATION, synthetic_log, truth_rotations
from wham_blender.camera.motion import CameraMotion

REPO = __import__("pathlib").Path(__file__).resolve().parents[1]


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "wham_blender", "camera", *map(str, args)], cwd=REPO,
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def clip_and_log(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli")
    n = 60
    times = np.arange(n) / FPS
    truth = truth_rotations(times)
    clip = make_clip(cam_R=truth, fps=FPS, occluder=False, seed=8)
    video = write_video(clip, folder / "clip.avi")
    log = synthetic_log(n / FPS + 1.5)
    lines = ["GYROFLOW IMU LOG", "version,1.3", "id,cli_test", f"orientation,{ORIENTATION}",
             "tscale,0.000001", "gscale,0.000001", "t,gx,gy,gz"]
    lines += [f"{round(t * 1e6)},{round(r[0] * 1e6)},{round(r[1] * 1e6)},{round(r[2] * 1e6)}"
              for t, r in zip(log.t, log.rate)]
    gcsv = folder / "clip.gcsv"
    gcsv.write_text("\n".join(lines) + "\n")
    return folder, video, gcsv, truth, clip


def test_cli_camera_from_footage(clip_and_log):
    folder, video, _, truth, clip = clip_and_log
    out = folder / "footage.npz"
    run = run_cli(video, "--camera", "footage", "--focal", clip.K[0, 0], "-o", out)
    assert run.returncode == 0, run.stderr[-2000:]
    motion = CameraMotion.load(out)
    assert motion.source == "footage" and np.isclose(motion.intrinsics[0, 0], clip.K[0, 0])
    rel, ab = rotation_errors_deg(motion.cam_R, truth)
    assert np.median(rel) <= 0.05 and ab.max() <= 0.5


def test_cli_camera_from_gyro_with_auto_sync(clip_and_log):
    folder, video, gcsv, truth, clip = clip_and_log
    out = folder / "gyro.npz"
    run = run_cli(video, "--gyro", gcsv, "--focal", clip.K[0, 0], "-o", out)
    assert run.returncode == 0, run.stderr[-2000:]
    motion = CameraMotion.load(out)
    assert motion.source == "gyro" and abs(motion.info["offset_s"] - OFFSET) < 1 / FPS
    rel, ab = rotation_errors_deg(motion.cam_R, truth)
    assert np.median(rel) <= 0.05 and ab.max() <= 0.5


def test_cli_bad_gyro_log_fails_cleanly(clip_and_log):
    folder, video, _, _, _ = clip_and_log
    bad = folder / "bad.csv"
    bad.write_text("t,gx,gy,gz\n" + "\n".join(f"{i * 0.01},0,0,{'x' if i == 30 else 0}" for i in range(100)))
    out = folder / "never.npz"
    run = run_cli(video, "--gyro", bad, "--gyro-offset", "0", "-o", out)
    assert run.returncode != 0
    assert "line 32" in run.stderr and "not a number" in run.stderr
    assert "Traceback" not in run.stderr
    assert not out.exists()
