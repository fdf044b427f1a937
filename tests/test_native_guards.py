"""Tiny and extreme frames never reach native code that cannot take them.

OpenCV's HOG corrupted the heap on 1×1 / 2×2 images and segfaulted on 200×64 (smaller than its
64×128 window); each call runs in a child process so a regression shows as a failed test with
the child's exit status instead of taking the test run down.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SIZES = [(1, 1), (2, 2), (200, 64), (16, 2000), (48, 48), (64, 128), (128, 64), (2000, 16)]

CHILD = """
import sys, numpy as np
sys.path.insert(0, {repo!r})
from wham_blender.people.detection import BlazePose, FrameDetector, HogPersonDetector
w, h = {w}, {h}
rng = np.random.default_rng(0)
img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
boxes, scores = HogPersonDetector(0.25).detect(img)
assert boxes.shape == (0, 4), boxes
with FrameDetector() as finder:            # whole frame, tiles, HOG crops, all on this frame
    people = finder.detect(img, {{}})
    finder.detect(img, {{0: np.array([0, 0, w, h], np.float32)}}, {{1: np.array([0, 0, w, h], np.float32)}})
print("ok", len(people))
"""


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_detectors_take_any_frame_size_without_crashing(size):
    pytest.importorskip("mediapipe")
    w, h = size
    run = subprocess.run([sys.executable, "-c", CHILD.format(repo=str(REPO), w=w, h=h)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, f"rc {run.returncode}: {run.stderr[-800:]}"
    assert run.stdout.strip().startswith("ok")
