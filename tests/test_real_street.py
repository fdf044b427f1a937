"""A real street clip with 20–30 people in view (issue 26): the whole capture stays within its
bounds. The clip has no truth, so only the bounds are asserted: memory, pose graphs, CPU time,
people seen and followed, and a terminal free of third-party lines.

``../shared/data/real/street.avi`` (1280×720, 50 fps, 205 frames; its README says what it is).
Measured on the 2-core machine: 14 s wall, 18 s CPU, 1.3 GB peak RSS, 3 pose graphs.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared_path
from test_crowd import run_child

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    clip = shared_path("data", "real", "street.avi")
    out = tmp_path_factory.mktemp("street") / "street.npz"
    run = run_child(["capture", str(clip), "-o", str(out)])
    assert run["rc"] == 0, run["stderr"][-2000:]
    with np.load(out) as data:
        meta = json.loads(str(data["meta"]))
    print(f"street: peak {run['peak_mib']:.0f} MiB, CPU {run['cpu_s']:.1f} s, people {meta['info']['people']}")
    return run, meta


def test_memory_and_pose_graphs_are_bounded(street):
    run, meta = street
    people = meta["info"]["people"]
    assert run["peak_mib"] < 2048  # the goal; measured 1.3 GB (14.7 GB and rising before the bound)
    assert people["pose_graphs"] <= people["max_followed"] == 3
    assert people["solved"] and len(people["solved"]) == 1


def test_the_crowd_is_seen_but_not_followed(street):
    people = street[1]["info"]["people"]
    assert people["seen"] > people["max_followed"]
    assert people["most_seen_in_a_frame"] > people["max_followed"]


def test_cpu_time_is_bounded(street):
    # measured 18 s of CPU for the 4.1 s clip (before the bound: 13 min of CPU had not finished it)
    assert street[0]["cpu_s"] < 40


def test_no_third_party_lines_reach_the_terminal(street):
    lines = [l for l in street[0]["stderr"].splitlines() if l.strip()]
    assert not lines, lines[:5]
