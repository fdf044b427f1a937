"""The actor's height (issue 28, deliverable 1, first half): ``--height`` fixes the scale of the
solved skeleton, hence the camera-frame depth and the world path, per track or for everyone.

Real captures of the bundled sample and of the rendered two-people clip through the CLI."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import conftest
from wham_blender.errors import InputError
from wham_blender.settings import CaptureSettings, parse_height

SAMPLE = conftest.REPO / "samples" / "sample.mp4"
CROSSING = conftest.REPO / "tests" / "data" / "two_people_cross.mp4"


def capture(clip, out, *flags):
    proc = subprocess.run([sys.executable, "-m", "wham_blender", "capture", str(clip), "-o", str(out), *flags],
                          cwd=conftest.REPO, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    from wham_blender.io.results import load

    return load(out)


def stature(person) -> float:
    from wham_blender.world.floor import person_height

    return person_height(person.rest_joints)


@pytest.fixture(scope="module")
def sample_runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("height")
    return capture(SAMPLE, folder / "default.npz"), capture(SAMPLE, folder / "short.npz", "--height", "1.55")


def test_a_given_height_is_the_solved_skeletons(sample_runs):
    default, short = (r.persons[min(r.persons)] for r in sample_runs)
    assert abs(stature(short) - 1.55) < 0.01 * 1.55                        # within 1 %
    assert short.info["height_source"] == "given" and short.info["refine"]["scale"] == 1.0
    assert default.info["height_source"] == "estimated"          # issue 28: solved from the clip
    print("statures: default", stature(default), "given 1.55:", stature(short))


def test_the_height_scales_the_depth_and_the_path(sample_runs):
    default, short = (r.persons[min(r.persons)] for r in sample_runs)
    ratio = np.median(np.linalg.norm(short.trans_cam, axis=1)) / np.median(np.linalg.norm(default.trans_cam, axis=1))
    expected = 1.55 / stature(default)
    assert abs(ratio - expected) < 0.03, (ratio, expected)                 # a smaller person is nearer
    path = lambda p: np.linalg.norm(np.diff(p.trans_world[:, [0, 2]], axis=0), axis=1).sum()  # noqa: E731
    assert abs(path(short) / path(default) - expected) < 0.08


@pytest.mark.slow
def test_heights_per_track(tmp_path):
    results = capture(CROSSING, tmp_path / "two.npz", "--person", "all", "--height", "0:1.60,1:1.90")
    assert sorted(results.persons) == [0, 1]
    assert abs(stature(results.persons[0]) - 1.60) < 0.016
    assert abs(stature(results.persons[1]) - 1.90) < 0.019


@pytest.mark.parametrize("text, message", [("tall", "metres like 1.62"), ("3.1", "not a person's standing height"),
                                           ("0:1.6,x:1.7", "per track like")])
def test_a_bad_height_is_one_clear_line(text, message):
    with pytest.raises(InputError, match=message):
        CaptureSettings(height=text).validated()


def test_height_forms():
    assert parse_height("") == {} and parse_height("1.62") == {-1: 1.62}
    assert parse_height("0:1.62, 3:1.85") == {0: 1.62, 3: 1.85}
    settings = CaptureSettings(height="0:1.62")
    assert settings.height_of(0) == 1.62 and settings.height_of(1) is None


@pytest.fixture(scope="module")
def open_runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("height_open")
    return (capture(SAMPLE, folder / "default.npz", "--solver", "open_wham"),
            capture(SAMPLE, folder / "short.npz", "--solver", "open_wham", "--height", "1.55"))


def test_the_open_solver_takes_a_given_height(open_runs):
    """The open network's default 1.70 m skeleton, scaled to the actor: size and depth together
    (the same pixels show a k times larger body k times further away), the world path with them."""
    default, short = (r.persons[min(r.persons)] for r in open_runs)
    assert abs(stature(short) - 1.55) < 0.01 * 1.55
    assert short.info["height_source"] == "given" and short.info["refine"]["scale"] == 1.0
    k = 1.55 / 1.70
    ratio = np.median(np.linalg.norm(short.trans_cam, axis=1)) / np.median(np.linalg.norm(default.trans_cam, axis=1))
    # measured 0.911 against k = 0.912 (the default's refinement rescaled its bones, not its depth)
    assert abs(ratio - k) < 0.03, (ratio, k)
    path = lambda p: np.linalg.norm(np.diff(p.trans_world[:, [0, 2]], axis=0), axis=1).sum()  # noqa: E731
    assert abs(path(short) / path(default) - k) < 0.08                 # measured 0.915
