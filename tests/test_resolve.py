"""Re-solve a range (issue 30, deliverable 5 and the engine side of 3): frames A-B of a results file
solved again with other options and spliced in; everything outside the range is the input's, bit
for bit; the seams are no rougher than the clip itself; the range improves when the change is a fix.

The bundled sample captured with the open WHAM (its poses are worse: PA-MPJPE ~107 mm on these
frames), then frames 60-120 re-solved with the baseline solver, through the CLI."""
from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import fields, replace

import numpy as np
import pytest

import conftest
from bench.footage_metrics import motion_errors
from wham_blender.io.results import PersonResult, load

SAMPLE = conftest.REPO / "samples" / "sample.mp4"
TRUTH = conftest.REPO / "samples" / "sample_truth.npz"
A, B = 60, 120


def cli(*args):
    return subprocess.run([sys.executable, "-m", "wham_blender", *map(str, args)], cwd=conftest.REPO,
                          capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("resolve")
    before, after = folder / "open.npz", folder / "fixed.npz"
    proc = cli("capture", SAMPLE, "-o", before, "--solver", "open_wham")
    assert proc.returncode == 0, proc.stderr[-2000:]
    proc = cli("resolve", before, "--frames", f"{A}-{B}", "--solver", "baseline", "-o", after)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.startswith(f"frames {A}–{B} solved again: person 0")
    return load(before), load(after), folder


def rows(person: PersonResult, lo: int, hi: int) -> PersonResult:
    keep = (person.frame_ids >= lo) & (person.frame_ids <= hi)
    per_row = {f.name: getattr(person, f.name)[keep] for f in fields(person)
               if f.name not in ("track_id", "model", "weights_sha256", "rest_joints", "info")
               and getattr(person, f.name) is not None}
    return replace(person, **per_row)


def test_everything_outside_the_range_is_the_input_bit_for_bit(runs):
    before, after, _ = runs
    for name in ("cam_R", "cam_angvel", "intrinsics"):
        assert np.array_equal(getattr(before, name), getattr(after, name))
    p, q = before.persons[0], after.persons[0]
    outside_p = (p.frame_ids < A) | (p.frame_ids > B)
    outside_q = (q.frame_ids < A) | (q.frame_ids > B)
    for f in fields(PersonResult):
        x, y = getattr(p, f.name), getattr(q, f.name)
        if isinstance(x, np.ndarray) and x.ndim and len(x) == len(p.frame_ids):
            assert np.array_equal(x[outside_p], y[outside_q]), f.name
    assert np.array_equal(p.rest_joints, q.rest_joints)


def test_the_range_improves_with_the_better_solver(runs):
    before, after, _ = runs
    truth = load(TRUTH)
    true = truth.persons[min(truth.persons)]
    old = motion_errors(rows(before.persons[0], A, B), true)
    new = motion_errors(rows(after.persons[0], A, B), true)
    print("range before", old, "after", new)
    assert new["PA-MPJPE"] < old["PA-MPJPE"] - 15     # measured 107 → 84 mm
    assert new["MPJPE"] < old["MPJPE"] - 25           # measured 165 → 125 mm


def test_the_seams_are_no_rougher_than_the_clip(runs):
    _, after, _ = runs
    J = after.persons[0].joints_world.astype(np.float64)
    frames = after.persons[0].frame_ids
    accel = np.linalg.norm(J[2:] - 2 * J[1:-1] + J[:-2], axis=-1).max(axis=1)   # centred on frames[1:-1]
    seams = [np.flatnonzero(frames[1:-1] == f)[0] for f in (A - 1, A, B, B + 1)]
    assert accel[seams].max() < np.percentile(accel, 99), (accel[seams], np.percentile(accel, 99))  # 0.047 vs 0.056


def test_the_results_say_what_was_solved_again(runs):
    _, after, folder = runs
    record = after.info["resolves"][-1]
    assert record["frames"] == [A, B] and record["settings"]["solver"] == "baseline"
    assert record["persons"]["0"]["rows_replaced"] == B - A + 1
    again = folder / "twice.npz"
    proc = cli("resolve", folder / "fixed.npz", "--frames", "20-60", "-o", again)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert [r["frames"] for r in load(again).info["resolves"]] == [[A, B], [20, 60]]


@pytest.mark.parametrize("frames, message", [("60", "a range like 60-120"), ("170-200", "not inside the clip"),
                                             ("60-70", "needs at least 25 frames")])
def test_a_bad_range_is_one_line_and_writes_nothing(runs, tmp_path, frames, message):
    _, _, folder = runs
    out = tmp_path / "never.npz"
    proc = cli("resolve", folder / "open.npz", "--frames", frames, "-o", out)
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1 and message in proc.stderr, proc.stderr
    assert not out.exists()
