"""The actor's height against a rendered truth (issue 28): a 1.55 m subject, far from the 1.70 m
prior, walking past a panning camera (held-out CMU 007_08, the CC0 body scaled to 1.55 m from
soles to crown).

A single view cannot tell a small person near the camera from a tall one further away, and
MediaPipe's world landmarks carry no stature (they measure 1.62-1.63 m for the 1.55, 1.67 and
1.95 m bodies alike, docs/motion-quality.md), so without ``--height`` the skeleton is the prior's
size and the world path is too long by the same factor. With ``--height`` the skeleton, the
depth and the path take the actor's true size. Limits: the measured values (README defaults,
2026-12-24) plus a margin.
"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("bpy")
torch = pytest.importorskip("torch")

import conftest  # noqa: E402
from bench import render_footage as rf  # noqa: E402
from bench.motion_quality import path_length, proportion_errors, world_rotation_to_truth  # noqa: E402
from bench.render_scene import RenderSettings  # noqa: E402
from wham_blender import pipeline  # noqa: E402
from wham_blender.io import results as results_mod  # noqa: E402
from wham_blender.settings import CaptureSettings  # noqa: E402
from wham_blender.world.floor import person_height  # noqa: E402

STATURE = 1.55
BVH = conftest.REPO.parent / "shared" / "data" / "cmu" / "007" / "007_08.bvh"


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    torch.set_num_threads(2)
    assert BVH.is_file(), f"{BVH} is missing: ../shared/data/cmu is part of CI"
    cache = tmp_path_factory.getbasetemp() / "footage"
    cache.mkdir(exist_ok=True)
    mp4, truth_path = rf.cached_render(cache, BVH, 0.1, 2.0, variant="pan_tilt", seed=4,
                                       settings=RenderSettings(width=480, height=270), stature_m=STATURE)
    truth = results_mod.load(truth_path)
    work = tmp_path_factory.mktemp("height_render")
    out = {}
    for name, height in (("default", ""), ("given", f"{STATURE}")):
        out[name] = pipeline.capture(mp4, work / f"{name}.npz", CaptureSettings(height=height,
                                                                              cache_dir=str(work / "cache")))
    return truth, out


def _person(res):
    return res.persons[max(res.persons, key=lambda k: res.persons[k].n_frames)]


def _path_ratio(res, truth) -> float:
    """The subject's horizontal path length against the truth's."""
    p, t = _person(res), truth.persons[0]
    _, ip, it = np.intersect1d(p.frame_ids, t.frame_ids, return_indices=True)
    M = world_rotation_to_truth(res.cam_R, truth.cam_R)
    return path_length(np.asarray(p.trans_world)[ip] @ M.T, res.fps) / path_length(np.asarray(t.trans_world)[it], truth.fps)


def test_the_render_is_the_asked_stature(captures):
    truth, _ = captures
    assert truth.info["stature_m"] == STATURE
    # the body's own skeleton scales with it (the mesh as modelled: 1.666 m tall, skeleton 1.711 m)
    assert abs(person_height(truth.persons[0].rest_joints) - 1.711 * STATURE / 1.666) < 0.005


def test_a_given_height_gives_the_true_size_and_path(captures):
    truth, out = captures
    given = proportion_errors(_person(out["given"]), truth.persons[0], STATURE)
    default = proportion_errors(_person(out["default"]), truth.persons[0], STATURE)
    ratio_given, ratio_default = _path_ratio(out["given"], truth), _path_ratio(out["default"], truth)
    print(f"\nheight error given {given['height_err%']:+.2f} %, default {default['height_err%']:+.2f} %; "
          f"bones given {given['bone_err%']:.1f} %, default {default['bone_err%']:.1f} %; "
          f"path given {ratio_given:.3f}, default {ratio_default:.3f} of the truth's")
    assert abs(given["height_err%"]) < 1.0                      # the goal: within 1 % with --height (0.00)
    assert given["bone_err%"] < 5.0                             # measured 3.3 %
    # without it the skeleton is the prior's size: the actor comes out taller (+10.1 %) and the path longer
    assert default["height_err%"] > 5.0
    assert abs(ratio_given - 1.0) < 0.09                       # measured 1.058
    assert ratio_default > ratio_given + 0.05                  # measured 1.151 against 1.058
