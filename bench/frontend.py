"""Frames per second of each front-end stage at 720p and 1080p on this machine's CPU.

Footage: one person — the rendered CC0 walker of ``tests/data/two_people_cross.mp4`` cut out
and moved over a texture (``tests/test_frontend_clips.rendered_walker``), upscaled to the target
size and encoded as H.264 (libx264), so decoding costs what a phone clip costs.

Usage: ``.venv/bin/python bench/frontend.py [--frames 60] [--sizes 720 1080]``
Prints a Markdown table. Each cell is frames (or calls) per second of wall-clock time, and in
brackets per second of this process's CPU time (user + system, all threads), which is what the
numbers would be on an idle machine with one core per thread; the load average is printed too.
Stages:
- decode: ``video.iter_frames`` (OpenCV/FFmpeg decode + BGR→RGB);
- follow (per person): a track's BlazePose in tracking mode on its window — the per-frame cost;
- still pose, whole frame: one BlazePose still-mode call (the search makes 2 + one per tile);
- HOG (per call): OpenCV's people detector (the search runs it once);
- search (per call): the whole periodic search (every ``search_interval`` = 10 frames);
- association: one ByteTrack update with two boxes;
- end to end: ``tracking.track_people`` with default settings, model start-up included;
- end to end, fast: ``search_interval=30`` and HOG off (one search a second).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from test_frontend_clips import (paste_people, rendered_walker,  # noqa: E402
                                 textured_background, write_clip)
from wham_blender.people.detection import (BlazePose, DetectionSettings, FrameDetector,  # noqa: E402
                                    HogPersonDetector, square_region)
from wham_blender.people.tracking import ByteTracker, TrackingSettings, track_people  # noqa: E402
from wham_blender.io.video import iter_frames  # noqa: E402


def one_person_frames(n: int) -> list[np.ndarray]:
    """n 640×360 RGB frames of the rendered walker moving 3 px per frame."""
    patches, _ = rendered_walker(30)
    background = textured_background()
    index = [t % 58 if t % 58 < 30 else 57 - t % 58 for t in range(n)]  # ping-pong the cycle
    return [paste_people(background, [patches[i]], [(60 + (3 * t) % 440, 130)])
            for t, i in zip(range(n), index)]


def scaled_clip(frames, height: int, folder: Path) -> Path:
    import cv2

    width = int(round(frames[0].shape[1] * height / frames[0].shape[0])) // 2 * 2
    big = [cv2.resize(f, (width, height), interpolation=cv2.INTER_LINEAR) for f in frames]
    return write_clip(folder / f"bench_{height}p.mp4", big, codec="libx264")


def timed(fn, items) -> tuple[float, float]:
    """(calls per wall second, calls per CPU second) of fn over items, after one warm-up."""
    fn(items[0])
    wall, cpu = time.perf_counter(), time.process_time()
    for item in items:
        fn(item)
    return len(items) / (time.perf_counter() - wall), len(items) / (time.process_time() - cpu)


def bench_size(frames, height: int, folder: Path) -> dict:
    clip = scaled_clip(frames, height, folder)
    wall, cpu = time.perf_counter(), time.process_time()
    decoded = [f for _, f in iter_frames(clip)]
    row = {"decode": (len(decoded) / (time.perf_counter() - wall),
                      len(decoded) / (time.process_time() - cpu))}
    sample = decoded[: max(8, len(decoded) // 4)]
    still = BlazePose(tracking=False)
    person = still.estimate(decoded[0])
    row["still pose, whole frame"] = timed(still.estimate, sample)
    still.close()
    region = square_region(person.box, 2.0) if person is not None else None
    follower = BlazePose(tracking=True)
    row["follow (per person)"] = timed(lambda f: follower.estimate(f, region), decoded)
    follower.close()
    row["HOG (per call)"] = timed(HogPersonDetector().detect, sample)
    with FrameDetector() as finder:
        row["search (per call)"] = timed(lambda f: finder._search(f, []), sample)
    tracker = ByteTracker(TrackingSettings(), fps=30)
    boxes = np.array([[100, 100, 200, 400], [400, 100, 500, 400]], np.float32)

    def associate(t):
        tracker.predict()
        tracker.update(boxes + t, np.array([0.9, 0.9], np.float32))

    row["association (2 people)"] = timed(associate, list(range(200)))
    fast = TrackingSettings(detection=DetectionSettings(search_interval=30, hog_proposals=False))
    for name, settings in (("end to end", TrackingSettings()), ("end to end, fast", fast)):
        wall, cpu = time.perf_counter(), time.process_time()
        tracks = track_people(clip, settings)
        row[name] = (len(decoded) / (time.perf_counter() - wall),
                     len(decoded) / (time.process_time() - cpu))
        row[f"{name}: people tracked"] = len(tracks.tracks)
    return row


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--sizes", type=int, nargs="+", default=[720, 1080])
    args = parser.parse_args(argv)
    frames = one_person_frames(args.frames)
    with tempfile.TemporaryDirectory() as tmp:
        rows = {h: bench_size(frames, h, Path(tmp)) for h in args.sizes}
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"front end, {args.frames} frames, one person; {os.cpu_count()} CPUs, "
          f"load average {load}\n")
    print("| stage: fps wall (fps CPU) | " + " | ".join(f"{h}p" for h in args.sizes) + " |")
    print("|---|" + "---|" * len(args.sizes))
    for stage in next(iter(rows.values())):
        cells = []
        for h in args.sizes:
            value = rows[h][stage]
            cells.append(f"{value[0]:.1f} ({value[1]:.1f})" if isinstance(value, tuple)
                         else str(value))
        print(f"| {stage} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
