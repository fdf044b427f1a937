"""Batch throughput: ``.venv/bin/python bench/batch.py [--clips 4] [--seconds 2] [--engine ray] [--workers 1 2]``.

Cuts ``--clips`` clips of ``--seconds`` from samples/sample.mp4 (different start times, so each
clip is its own content and nothing is skipped), then runs ``python -m wham_blender batch`` on
them once per ``--workers`` value into a fresh output folder, and prints

- per run: wall seconds, clips/min, wall seconds per clip, the mean per-clip seconds (one clip's
  capture + bake as the task saw it) and the children's CPU seconds and peak memory per clip
  (from ``summary.json``, which records them per clip), and the machine's 1-minute load average
  during the run (other users' work competes for the same cores);
- a projection per node for a cluster: a node of C cores and M GiB runs
  W = min(C, M / peak memory per clip) clips at once, and its throughput is bounded both by
  W / (seconds per clip when running alone) and by C / (CPU seconds per clip). Clips are
  independent tasks, so a cluster of K such nodes does K times that (the clips and outputs on
  shared storage; the driver's own work per clip is a few milliseconds).

Extra arguments after ``--`` go to the batch (e.g. ``-- --camera static``).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "samples" / "sample.mp4"
NODES = ((2, 24), (8, 32), (16, 64), (32, 128), (64, 256))   # (cores, GiB) of a cluster node


def cut_clips(folder: Path, n: int, seconds: float) -> list[Path]:
    import cv2

    cap = cv2.VideoCapture(str(SAMPLE))
    fps = cap.get(cv2.CAP_PROP_FPS)
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    frames = [cap.read()[1] for _ in range(total)]
    cap.release()
    length = round(seconds * fps)
    if length > total:
        raise SystemExit(f"error: --seconds {seconds} is longer than the {total / fps:.1f} s sample")
    paths = []
    for k in range(n):
        start = round(k * (total - length) / max(1, n - 1))
        path = folder / f"clip{k:02d}.mp4"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
        for frame in frames[start:start + length]:
            writer.write(frame)
        writer.release()
        paths.append(path)
    return paths


def run(clips: Path, out: Path, engine: str, workers: int, extra: list[str]) -> dict:
    argv = [sys.executable, "-m", "wham_blender", "batch", str(clips), "-o", str(out), "--engine", engine,
            "--workers", str(workers), *extra]
    load_before = os.getloadavg()[0]
    started = time.monotonic()
    result = subprocess.run(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wall = time.monotonic() - started
    load = (load_before + os.getloadavg()[0]) / 2   # the machine's 1-minute load: others' work competes too
    if result.returncode != 0:
        raise SystemExit(f"error: batch failed ({result.returncode}): {result.stderr.strip().splitlines()[-1:]}")
    summary = json.loads((out / "summary.json").read_text())
    clips_done = [c for c in summary["clips"].values() if c["status"] == "done"]
    return {"engine": engine, "workers": workers, "clips": len(clips_done), "wall": wall,
            "batch_seconds": summary["seconds"],
            "clip_seconds": statistics.mean(c["seconds"] for c in clips_done),
            "cpu_seconds": statistics.mean(c.get("cpu_seconds", 0.0) for c in clips_done),
            "rss_mb": max(c.get("max_rss_mb", 0.0) for c in clips_done), "load": load}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--clips", type=int, default=4)
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--engine", choices=("local", "ray"), default="ray")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = p.parse_args(argv)
    root = Path(tempfile.mkdtemp(prefix="wham_bench_batch_"))
    try:
        clips = root / "clips"
        clips.mkdir()
        cut_clips(clips, args.clips, args.seconds)
        rows = [run(clips, root / f"out{w}", args.engine, w, extra) for w in args.workers]
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(f"{args.clips} clips of {args.seconds:g} s ({SAMPLE.name} cuts), engine {args.engine}"
          + (f", batch flags {' '.join(extra)}" if extra else ""))
    print(f"| workers | wall s | clips/min | wall s per clip | s per clip (task) | CPU s per clip | peak MiB per clip "
          f"| load ({os.cpu_count()} cores) |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['workers']} | {r['wall']:.1f} | {60 * r['clips'] / r['wall']:.2f} | {r['wall'] / r['clips']:.1f} "
              f"| {r['clip_seconds']:.1f} | {r['cpu_seconds']:.1f} | {r['rss_mb']:.0f} | {r['load']:.1f} |")
    alone = min(rows, key=lambda r: r["workers"])
    t1, cpu = alone["clip_seconds"], statistics.mean(r["cpu_seconds"] for r in rows)
    rss_gib = max(r["rss_mb"] for r in rows) / 1024
    print()
    print(f"Projection per node from the per-clip costs ({t1:.1f} s alone, {cpu:.1f} CPU s, "
          f"{rss_gib * 1024:.0f} MiB peak per clip):")
    print("| node | workers | clips/min (bound) | clips/hour |")
    print("|---|---:|---:|---:|")
    for cores, gib in NODES:
        workers = max(1, min(cores, int(gib / rss_gib) if rss_gib > 0 else cores))
        per_min = 60 * min(workers / t1, cores / cpu if cpu > 0 else float("inf"))
        print(f"| {cores} cores, {gib} GiB | {workers} | {per_min:.1f} | {60 * per_min:.0f} |")
    print("A cluster of K nodes: K times its node's row (independent tasks, clips on shared storage).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
