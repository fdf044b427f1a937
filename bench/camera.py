"""Benchmark of the camera-motion methods: accuracy against known truth and frames per second.

Footage: a synthetic 720p clip (homography warps of a procedural texture, a moving occluder given
as a person box; tests/test_camera_synthetic.py), written as MJPEG and decoded again, so the
timing includes decoding. Gyro: a synthetic 200 Hz log of the same motion with a 0.37 s offset.
Room: a Blender Workbench render (tests/test_camera_blender.py) where the camera also travels.

    .venv/bin/python bench/camera.py [--frames 300] [--colmap-frames 40] [--room-frames 30]
    .venv/bin/python bench/camera.py --only-room      # Blender room with a travelling camera

Prints one Markdown table row per method. Numbers depend on the load of the machine.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

from test_camera_synthetic import make_clip, rotation_errors_deg, write_video  # noqa: E402
from wham_blender.camera import footage as camera_motion, gyro  # noqa: E402

from wham_blender.camera.gyro import GyroLog  # noqa: E402
from wham_blender.io.video import iter_frames  # noqa: E402
from wham_blender.errors import CaptureError


def row(name, size, n, seconds, truth, est, extra=""):
    rel, ab = rotation_errors_deg(est, truth)
    print(f"| {name} | {size} | {n} | {n / seconds:.1f} | {np.median(rel):.4f} | {rel.max():.4f} "
          f"| {ab.max():.4f} | {extra} |", flush=True)


def bench_footage(video, clip, n, label, **settings):
    s = camera_motion.FootageSettings(**settings)
    t = time.perf_counter()
    motion = camera_motion.estimate_camera(video, intrinsics=clip.K, tracks=clip.boxes, method="footage",
                                           settings=s)
    dt = time.perf_counter() - t
    h, w = clip.frames[0].shape[:2]
    row(label, f"{w}×{h}", n, dt, clip.cam_R, motion.cam_R,
        f"{len(motion.info['keyframes'])} keyframes, {motion.info['link_config']}")
    return motion


def bench_gyro(clip, footage, fps):
    n = len(clip.cam_R)
    times = np.arange(n) / fps
    # gyro rates from the truth rotations: finite differences of the per-frame relative rotations
    from scipy.spatial.transform import Rotation, Slerp

    offset = 0.37
    rate_hz = 200.0
    c2w = Rotation.from_matrix(np.swapaxes(clip.cam_R, 1, 2))
    tg = np.arange(0.0, times[-1] + offset + 0.5, 1.0 / rate_hz)
    tv = np.clip(tg - offset, 0, times[-1])
    q = Slerp(times, c2w)(tv)
    dtq = 1.0 / rate_hz
    w_cam = (q[:-1].inv() * q[1:]).as_rotvec() / dtq
    w_cam = np.vstack([w_cam, w_cam[-1:]])
    w_cam = np.vstack([w_cam[:1], 0.5 * (w_cam[1:] + w_cam[:-1])])
    A = gyro.imu_to_camera("YxZ")
    rng = np.random.default_rng(0)
    log = GyroLog(t=tg, rate=w_cam @ A + rng.normal(0, 0.002, w_cam.shape) + [0.003, -0.002, 0.001],
                  orientation="YxZ", source_format="synthetic")
    t = time.perf_counter()
    motion = gyro.camera_from_gyro(log, times, fps, footage_motion=footage, intrinsics=clip.K)
    dt = time.perf_counter() - t
    row("gyro (auto sync vs footage)", f"{len(tg)} samples", n, dt, clip.cam_R, motion.cam_R,
        f"offset {motion.info['offset_s']:.4f} s (truth {offset})")
    t = time.perf_counter()
    motion = gyro.camera_from_gyro(log, times, fps, offset=offset, intrinsics=clip.K, remove_bias=False)
    dt = time.perf_counter() - t
    row("gyro (manual offset, no bias removal)", f"{len(tg)} samples", n, dt, clip.cam_R, motion.cam_R, "")


def bench_colmap(n, tmp):
    clip = make_clip(n=n, width=640, height=360, yaw_deg=8, seed=5)
    video = write_video(clip, Path(tmp) / "colmap.avi")
    t = time.perf_counter()
    try:
        motion = camera_motion.estimate_camera(video, intrinsics=clip.K, tracks=clip.boxes, method="colmap")
    except CaptureError as exc:
        print(f"| colmap | 640×360 | {n} | – | – | – | – | failed: {exc} |")
        return
    dt = time.perf_counter() - t
    row("colmap (SIFT + incremental mapping)", "640×360", n, dt, clip.cam_R, motion.cam_R,
        f"registered {motion.info['registered']}/{n} (pure rotation: ill-posed for SfM)")


def bench_room(tmp, n):
    """Blender-rendered textured room (320×180), camera travelling 1.5 m while turning 35°."""
    from test_camera_blender import render_room

    video, truth, position, K = render_room(Path(tmp) / "room", n=n, move=1.5)
    for label, method, settings in (("room, footage (parallax check on)", "footage", None),
                                    ("room, footage (parallax check off)", "footage",
                                     camera_motion.FootageSettings(parallax_check=False)),
                                    ("room, colmap", "colmap", None)):
        t = time.perf_counter()
        motion = camera_motion.estimate_camera(video, intrinsics=K, method=method, settings=settings)
        dt = time.perf_counter() - t
        extra = f"parallax frames {motion.info.get('parallax_frames', '–')}"
        if motion.cam_position is not None:
            est = motion.cam_position
            scale = np.sum(est * position) / np.sum(est * est)
            err = np.abs(est * scale - position).max() / np.linalg.norm(position[-1])
            extra = f"registered {motion.info['registered']}/{n}, path error {100 * err:.0f} % of its length"
        row(label, "320×180", n, dt, truth, motion.cam_R, extra)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--colmap-frames", type=int, default=40, help="0 skips the colmap row")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--room-frames", type=int, default=30, help="Blender room with translation; 0 skips")
    parser.add_argument("--only-room", action="store_true", help="run only the Blender room rows")
    args = parser.parse_args()
    import cv2

    cv2.setNumThreads(args.threads)
    print("| method | frame size | frames | fps | rel. error median (°) | rel. max (°) | drift max (°) | notes |")
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        if args.only_room:
            bench_room(tmp, args.room_frames)
            return
        clip = make_clip(n=args.frames, width=1280, height=720, seed=1)
        video = write_video(clip, Path(tmp) / "bench720.avi")
        t = time.perf_counter()
        count = sum(1 for _ in iter_frames(str(video), 0, args.frames))
        print(f"| decoding only (upper bound for any footage method) | 1280×720 | {count} | "
              f"{count / (time.perf_counter() - t):.1f} | – | – | – | MJPEG via the front end's reader |", flush=True)
        footage = bench_footage(video, clip, args.frames, "footage (default, tracked at 640 px)")
        bench_footage(video, clip, args.frames, "footage, fast preset (480 px, 300 corners, 11 px LK)",
                      process_width=480, max_corners=300, lk_window=11, lk_iterations=10)
        bench_footage(video, clip, args.frames, "footage, full 1280 px", process_width=1280)
        for width in (480, 400, 320):  # the KLT resolution study (issue 18)
            bench_footage(video, clip, args.frames, f"footage, tracked at {width} px", process_width=width)
        bench_footage(video, clip, args.frames, "footage + MediaPipe segmentation", segment_people=True)
        bench_footage(video, clip, args.frames, "footage, no link classification", classify_links=False)
        t = time.perf_counter()
        camera_motion.estimate_camera(video, method="static")
        print(f"| static | 1280×720 | {args.frames} | {args.frames / (time.perf_counter() - t):.0f} | 0 | 0 | – | "
              f"identity, no decoding |")
        bench_gyro(clip, footage, clip.fps)
        if args.colmap_frames:
            bench_colmap(args.colmap_frames, tmp)
        if args.room_frames:
            bench_room(tmp, args.room_frames)


if __name__ == "__main__":
    main()
