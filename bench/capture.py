"""The whole capture, stage by stage: wall and CPU time, frames per second and peak memory.

Clips (made from the bundled sample, so no other asset is needed):
- ``sample``: ``samples/sample.mp4`` as it is (640×360, 30 fps, 180 frames), with its truth;
- ``720p``: the sample upscaled to 1280×720 and played forwards then backwards three times (18 s,
  so the camera path stays continuous), H.264;
- ``1080p``: the same at 1920×1080, 6 s;
- ``crowd``: the stand-in for OpenCV's ``vtest.avi`` (not available offline here): 768×576 at 10 fps,
  30 s, ten pedestrians — the rendered walker of ``tests/data/two_people_cross.mp4`` cut out
  (``tests/test_frontend_clips.rendered_walker``), scaled 0.8–1.3× and walking across a textured
  background both ways at different speeds, re-entering on the other side.

Usage: ``.venv/bin/python -m bench.capture [--clips sample 720p 1080p crowd street] [--person all] [--sequential]``.
Prints a Markdown table per clip: one row per stage (tracking and the footage camera share one
decode by default, so they are one row "track + camera"; ``--sequential`` runs them one after
the other as a capture with a frame range does), then the whole capture against the clip's
duration (× real time). On the sample the accuracy columns of the motion benchmark sit beside it
(camera rotation error, MPJPE, PA-MPJPE, RTE against samples/sample_truth.npz), so a speed change
that costs accuracy shows. CPU time is user + system of this process (all threads); the load
average is printed too, since wall time on a shared machine says little.
"""
from __future__ import annotations

import argparse
import itertools
import os

import numpy as np
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path


REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from wham_blender import pipeline  # noqa: E402
from wham_blender.settings import CaptureSettings  # noqa: E402

SAMPLE = REPO / "samples" / "sample.mp4"
STREET = REPO.parent / "shared" / "data" / "real" / "street.avi"
TRUTH = REPO / "samples" / "sample_truth.npz"


class PeakMemory:
    """Peak resident memory (MiB) of this process while the block runs (sampled every 20 ms)."""

    def __enter__(self):
        self.peak, self._stop = _rss_mib(), threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self):
        while not self._stop.wait(0.02):
            self.peak = max(self.peak, _rss_mib())

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, _rss_mib())
        return False


def _rss_mib() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def make_clip(name: str, folder: Path) -> Path:
    """The benchmark clip ``name`` (see the module docstring), written under ``folder``."""
    if name == "sample":
        return SAMPLE
    if name == "street":
        if not STREET.is_file():
            raise SystemExit(f"the street clip is not at {STREET} (it lives in ../shared/data/real/)")
        return STREET
    if name == "crowd":
        return _write(folder / "crowd.mp4", crowd_frames(), (768, 576), 10)

    from wham_blender.io.video import iter_frames

    size, passes = {"720p": ((1280, 720), 3), "1080p": ((1920, 1080), 1)}[name]
    import cv2

    frames = [cv2.resize(rgb, size, interpolation=cv2.INTER_LINEAR) for _, rgb in iter_frames(str(SAMPLE))]
    played = (rgb for p in range(passes) for rgb in (frames if p % 2 == 0 else frames[::-1]))
    return _write(folder / f"{name}.mp4", played, size, 30)


def _write(path: Path, frames, size, fps) -> Path:
    """H.264 (CRF 20) of ``frames`` (RGB uint8) at ``fps``."""
    import av

    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = size[0], size[1], "yuv420p"
        stream.options = {"crf": "20", "preset": "veryfast"}
        for rgb in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


def crowd_frames(n: int = 300, people: int = 10, size=(768, 576), seed: int = 0):
    """Frames of the ``crowd`` clip (see the module docstring)."""
    import cv2

    sys.path.insert(0, str(REPO / "tests"))
    from test_frontend_clips import paste_people, rendered_walker, textured_background

    patches, _ = rendered_walker(30)
    rng = np.random.default_rng(seed)
    width, height = size
    background = textured_background(width, height, seed=seed)
    scales = rng.uniform(0.8, 1.3, people)
    speeds = rng.uniform(3.0, 8.0, people) * rng.choice([-1, 1], people)
    rows = np.linspace(20, height - 1.3 * 170 - 10, people).astype(int)
    starts = rng.uniform(0, width, people)
    looks = []
    for scale, speed in zip(scales, speeds):
        size_i = (int(110 * scale), int(170 * scale))
        seq = [cv2.resize(p, size_i, interpolation=cv2.INTER_AREA) for p in patches]
        looks.append([q[:, ::-1].copy() for q in seq] if speed < 0 else seq)
    for t in range(n):
        images, positions = [], []
        for i in range(people):
            span = width + looks[i][0].shape[1]
            x = int((starts[i] + speeds[i] * t) % span) - looks[i][0].shape[1]
            images.append(looks[i][(t + 3 * i) % 30])
            positions.append((x, int(rows[i])))
        yield paste_people(background, images, positions)


def timed(fn):
    """(result, wall s, CPU s, peak MiB) of ``fn()``."""
    with PeakMemory() as memory:
        wall, cpu = time.perf_counter(), time.process_time()
        result = fn()
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return result, wall, cpu, memory.peak


def bench_clip(clip: Path, settings: CaptureSettings, sequential: bool) -> tuple[list, object, float]:
    """Rows ``(stage, wall, cpu, fps, peak)`` and the Results of one capture of ``clip``."""
    video = pipeline.probe_clip(clip)
    n = int(video.n_frames)
    rows, done = [], {}
    started = time.perf_counter()
    if not sequential and pipeline._shares_decode(pipeline.STAGES, settings, {}, video):
        (tracks, camera), wall, cpu, peak = timed(lambda: pipeline._track_and_camera(clip, settings, None, video,
                                                                                    solve=True))
        done.update(tracks=tracks, camera=camera)
        parts = tracks.live.get("busy_seconds", {})
        rows.append((f"track + camera{' + hands' if 'hands' in parts else ''} (one decode)", wall, cpu, n / wall, peak))
        for name, seconds in parts.items():  # each thread's working time (they overlap in wall time)
            rows.append((f"  {name} thread", seconds, float("nan"), n / seconds if seconds else float("nan"), float("nan")))
    for stage in pipeline.STAGES:
        if stage.result in done:
            continue
        result, wall, cpu, peak = timed(lambda: stage.run(clip, *(done[i] for i in stage.inputs),
                                                          settings=settings, progress=None, video=video))
        done[stage.result] = result
        rows.append((stage.name, wall, cpu, n / wall, peak))
    total = time.perf_counter() - started
    return rows, done["results"], total / (n / float(video.fps))


def run_cli(argv, env=None, cwd=REPO) -> dict:
    """Run ``python -m wham_blender ARGV`` as a child; returns ``rc``, ``wall_s``, ``cpu_s`` (user +
    system, from ``os.wait4``), ``peak_mib`` and ``stderr``.

    The peak is the child's own ``VmHWM`` (/proc/PID/status), read every 20 ms while it runs (the
    high-water mark only grows, so the last reading is the peak but for its last 20 ms). The
    ``ru_maxrss`` that ``wait4`` reports is no use here: Linux carries the parent's high-water mark
    over the child's exec, so a child of a 7 GB pytest process reports 7 GB."""
    import subprocess

    start = time.perf_counter()
    child = subprocess.Popen([sys.executable, "-m", "wham_blender", *map(str, argv)], cwd=cwd, env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    peak = [0.0]
    status_file = f"/proc/{child.pid}/status"

    def watch():
        while child.returncode is None:
            try:
                with open(status_file) as status:
                    for line in status:
                        if line.startswith("VmHWM:"):
                            peak[0] = max(peak[0], int(line.split()[1]) / 1024.0)
            except (OSError, ValueError):
                return
            time.sleep(0.02)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    err = child.stderr.read()
    child.stderr.close()
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    watcher.join()
    return {"rc": child.returncode, "wall_s": time.perf_counter() - start, "cpu_s": usage.ru_utime + usage.ru_stime,
            "peak_mib": peak[0], "stderr": err.decode(errors="replace")}


def pose_look_cpu(clip, looks: int = 30) -> float:
    """CPU seconds of one BlazePose look (tracking mode) on this machine now: the median over
    three rounds of ``looks`` frames of ``clip``, after a first look that builds the graph.

    The unit the tests judge tracking's CPU time in: the same commit tracks a clip in half or in
    twice the CPU time depending on the day's CPU, and BlazePose is most of tracking's cost."""
    from wham_blender.io.video import iter_frames
    from wham_blender.people.detection import BlazePose

    frames = [frame for _, frame in itertools.islice(iter_frames(str(clip)), looks)]
    model = BlazePose(tracking=True)
    try:
        model.estimate(frames[0])
        rounds = []
        for _ in range(3):
            start = time.process_time()
            for frame in frames:
                model.estimate(frame)
            rounds.append((time.process_time() - start) / len(frames))
    finally:
        model.close()
    return float(np.median(rounds))


def whole_command(clip: Path, folder: Path, person: str = "subject") -> tuple[float, float, float]:
    """(wall s, CPU s, peak RSS MiB) of ``python -m wham_blender capture CLIP -o RESULT.npz`` as a user
    runs it (start-up, preflight, every stage and the results file; README defaults)."""
    run = run_cli(["capture", clip, "-o", folder / "result.npz", "--person", person])
    if run["rc"]:
        raise SystemExit(f"capture of {clip} failed (exit {run['rc']}): {run['stderr'][-500:]}")
    return run["wall_s"], run["cpu_s"], run["peak_mib"]


def accuracy(results) -> dict:
    """The motion benchmark's columns for the sample against its truth."""
    from bench.footage_metrics import camera_errors, motion_errors
    from wham_blender.io.results import load

    truth = load(TRUTH)
    person = max(results.persons.values(), key=lambda p: p.n_frames)
    out = camera_errors(results.cam_R, truth.cam_R)
    out.update(motion_errors(person, truth.persons[min(truth.persons)]))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", nargs="+", default=["sample", "720p", "1080p"], choices=("sample", "720p", "1080p", "crowd", "street"))
    parser.add_argument("--sequential", action="store_true", help="track, then camera (two decodes)")
    parser.add_argument("--no-command", action="store_true", help="skip timing the whole CLI command")
    parser.add_argument("--person", default="subject", help="who is solved: subject (default), all, or ids")
    args = parser.parse_args(argv)
    from wham_blender.io.chatter import QuietNative

    with QuietNative():  # MediaPipe's native log lines would bury the tables
        return _run(args)


def _run(args) -> int:
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; "
          f"{'sequential stages' if args.sequential else 'one decode for tracking and camera'}\n")
    with tempfile.TemporaryDirectory(prefix="wham_bench_capture_") as tmp:
        for name in args.clips:
            clip = make_clip(name, Path(tmp))
            settings = CaptureSettings(person=args.person)
            rows, results, realtime = bench_clip(clip, settings, args.sequential)
            print(f"### {name} ({results.width}×{results.height}, {results.n_frames} frames)\n")
            print("| stage | wall s | CPU s | frames/s (wall) | peak MiB |")
            print("|---|---:|---:|---:|---:|")
            stages = [r for r in rows if not r[0].startswith("  ")]
            for stage, wall, cpu, fps, peak in rows:
                if stage.startswith("  "):  # a thread of the one-decode pass: its busy time
                    print(f"| &nbsp;&nbsp;{stage.strip()} (busy) | {wall:.1f} | | {fps:.1f} | |")
                else:
                    print(f"| {stage} | {wall:.1f} | {cpu:.1f} | {fps:.1f} | {peak:.0f} |")
            print(f"| **whole capture** | {sum(r[1] for r in stages):.1f} | {sum(r[2] for r in stages):.1f} | "
                  f"{results.n_frames / sum(r[1] for r in stages):.1f} | {max(r[4] for r in stages):.0f} |")
            print(f"\n{realtime:.2f}× real time (stages only; no start-up)")
            people = results.info.get("people", {})
            if people:
                print(f"people: {people.get('seen')} seen (most in one search {people.get('most_seen_in_a_frame')}), "
                      f"{people.get('tracks')} tracks, at most {people.get('max_followed')} followed in full, "
                      f"{people.get('pose_graphs')} pose graphs made, {people.get('pose_looks')} BlazePose looks "
                      f"({people.get('pose_looks', 0) / max(1, results.n_frames):.1f} per frame), solved {people.get('solved')}")
            if not args.no_command:
                wall, cpu, peak = whole_command(clip, Path(tmp), args.person)
                duration = results.n_frames / float(results.fps)
                print(f"whole command `python -m wham_blender capture`: {wall:.1f} s wall, {cpu:.1f} s CPU, "
                      f"peak {peak:.0f} MiB = {wall / duration:.2f}× real time ({duration:.1f} s clip)")
            if name == "sample" and TRUTH.is_file():
                acc = accuracy(results)
                print("accuracy vs truth (default focal guess): "
                      + ", ".join(f"{k} {v:.3g}" for k, v in acc.items()))
            print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
