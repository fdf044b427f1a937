"""The command line: help on every subcommand, one-line errors and non-zero exits."""
from __future__ import annotations

import subprocess
import sys

import pytest

from conftest import REPO

SUBCOMMANDS = ("track", "camera", "solve", "capture", "bake", "batch", "check")


def _cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "wham_blender", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_every_subcommand_has_help(command):
    proc = _cli(command, "--help")
    assert proc.returncode == 0
    assert f"python -m wham_blender {command}" in proc.stdout


@pytest.mark.parametrize("args, reason", [
    (("capture", "no_such_clip.mp4", "-o", "x.npz"), "clip not found"),
    (("track", "no_such_clip.mp4", "-o", "x.npz"), "clip not found"),
    (("capture", "README.md", "-o", "x.npz", "--camera", "gyro"), "needs a gyro log"),
    (("capture", "README.md", "-o", "x.npz", "--person", "tall"), "person must be"),
    (("capture", "README.md", "-o", "x.npz", "--checkpoint", "missing.pth.tar"), "checkpoint not found"),
    (("bake", "no_such_results.npz", "--blend", "x.blend"), "not found"),
])
def test_failures_exit_non_zero_with_one_line(tmp_path, args, reason):
    proc = _cli(*args)
    assert proc.returncode == 1
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert lines and lines[-1].startswith("error: ") and reason in lines[-1], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (REPO / "x.npz").exists() and not (REPO / "x.blend").exists()
