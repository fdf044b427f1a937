"""The command line talks like a tool: a progress bar per stage on a terminal, one summary line,
no third-party chatter; scripts (a pipe, ``--progress json``, ``--quiet``) get no bar.

The real CLI tracks the bundled sample under a pseudo-terminal (``pty``) and under a pipe.
"""
from __future__ import annotations

import json
import os
import pty
import re
import select
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "samples" / "sample.mp4"
CHATTER = re.compile(r"(^|\r)([IWEF]\d{4} \d\d:\d\d:|INFO: Created TensorFlow|WARNING: All log messages)", re.M)


def under_pty(argv) -> tuple[int, str]:
    """Run ``python -m wham_blender ARGV`` with a terminal on stdin/stdout/stderr; (exit code, all output)."""
    master, slave = pty.openpty()
    child = subprocess.Popen([sys.executable, "-m", "wham_blender", *map(str, argv)], cwd=REPO,
                             stdin=slave, stdout=slave, stderr=slave)
    os.close(slave)
    out = b""
    while True:
        ready, _, _ = select.select([master], [], [], 1.0)
        if ready:
            try:
                data = os.read(master, 65536)
            except OSError:  # the terminal closed with the child
                break
            if not data:
                break
            out += data
        elif child.poll() is not None:
            break
    child.wait()
    os.close(master)
    return child.returncode, out.decode(errors="replace")


def under_pipe(argv) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "wham_blender", *map(str, argv)], cwd=REPO,
                          capture_output=True, text=True, timeout=600)


def test_a_terminal_gets_one_bar_per_stage_and_a_summary_line(tmp_path):
    rc, out = under_pty(["track", SAMPLE, "-o", tmp_path / "t.npz"])
    assert rc == 0, out[-2000:]
    assert re.search(r"track people: +100%\|.*\| 180/180 frames \[", out), out[-1500:]
    assert "frame/s]" in out                         # the rate, and the time left before it
    assert not CHATTER.search(out), CHATTER.search(out).group(0)
    last = out.replace("\r\n", "\n").strip().splitlines()[-1]
    assert re.fullmatch(r"1 track\(s\), \d+ people seen .* → .*t\.npz in \d+\.\d s \(track people \d+\.\d s.*\)", last), last


def test_a_pipe_gets_no_bar_and_the_same_summary(tmp_path):
    proc = under_pipe(["track", SAMPLE, "-o", tmp_path / "t.npz"])
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip() == ""                 # no bar, no chatter
    assert re.fullmatch(r"1 track\(s\), .* in \d+\.\d s \(track people \d+\.\d s.*\)\n", proc.stdout), proc.stdout


def test_quiet_and_json_are_for_scripts(tmp_path):
    rc, out = under_pty(["track", SAMPLE, "-o", tmp_path / "q.npz", "--quiet"])
    assert rc == 0 and out.strip() == "", out[-500:]
    rc, out = under_pty(["track", SAMPLE, "-o", tmp_path / "j.npz", "--progress", "json"])
    assert rc == 0 and "%|" not in out
    events = [json.loads(l) for l in out.replace("\r", "").splitlines() if l.startswith("{")]
    assert events and events[-1]["stage"] == "track people" and events[-1]["done"] == events[-1]["total"] == 180


def test_verbose_lets_the_libraries_speak(tmp_path):
    proc = under_pipe(["track", SAMPLE, "-o", tmp_path / "v.npz", "--stop", "20", "--min-track-frames", "5",
                       "--verbose"])
    assert proc.returncode == 0, proc.stderr
    assert CHATTER.search(proc.stderr)               # MediaPipe's own lines, unfiltered


def test_the_bake_prints_only_its_own_line(tmp_path):
    """Blender's own lines while the bake saves and exports (its FBX and glTF exporters' logs,
    "Info: Saved copy as …", "Read blend: …") are chatter too; --verbose lets them through."""
    results = REPO / "samples" / "sample_truth.npz"
    argv = ["bake", results, "--blend", tmp_path / "s.blend", "--fbx", tmp_path / "s.fbx", "--glb", tmp_path / "s.glb"]
    proc = under_pipe(argv)
    assert proc.returncode == 0, proc.stderr
    lines = (proc.stdout + proc.stderr).splitlines()
    assert len(lines) == 1 and lines[0].startswith("baked 1 armature(s)"), lines[:8]
    loud = under_pipe([*argv, "--verbose"])
    assert loud.returncode == 0 and "glTF 2.0 export" in loud.stdout + loud.stderr
