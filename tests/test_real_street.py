"""A real street clip with 20–30 people in view (issue 26): the whole capture stays within its
bounds. The clip has no truth, so only the bounds are asserted: memory, pose graphs, CPU time,
people seen and followed, and a terminal free of third-party lines.

``../shared/data/real/street.avi`` (1280×720, 50 fps, 205 frames; its README says what it is).
Measured on the 2-core machine: 14-33 s wall, 16-41 s CPU (the day's CPU speed halves or doubles
it: the CPU time is judged in BlazePose looks), 1.0-1.25 GB peak RSS, 3 pose graphs.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared_path
from bench.capture import pose_look_cpu as look_cost, run_cli as run_child

pytestmark = pytest.mark.slow


def on_street(command: str, folder) -> tuple[object, object, dict]:
    """``python -m wham_blender COMMAND street.avi -o FOLDER/out.npz``: (clip, output, the measured run)."""
    clip = shared_path("data", "real", "street.avi")
    out = folder / "out.npz"
    run = run_child([command, str(clip), "-o", str(out)])
    assert run["rc"] == 0, run["stderr"][-2000:]
    return clip, out, run


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    """(the measured run, its results meta, the CPU seconds of one BlazePose look on this machine:
    the mean of one measure before and one after the capture)."""
    clip = shared_path("data", "real", "street.avi")
    before = look_cost(clip)
    _, out, run = on_street("capture", tmp_path_factory.mktemp("street"))
    look = (before + look_cost(clip)) / 2
    with np.load(out) as data:
        meta = json.loads(str(data["meta"]))
    print(f"street: peak {run['peak_mib']:.0f} MiB, CPU {run['cpu_s']:.1f} s ({run['cpu_s'] / look:.0f} BlazePose "
          f"looks' worth; one look {1000 * look:.1f} ms), people {meta['info']['people']}")
    return run, meta, look, out


def test_memory_and_pose_graphs_are_bounded(street):
    run, meta, _, _ = street
    people = meta["info"]["people"]
    assert run["peak_mib"] < 2048  # the goal; measured 1.0-1.25 GB (14.7 GB and rising before the bound)
    assert people["pose_graphs"] <= people["max_followed"] == 3
    assert people["solved"] and len(people["solved"]) == 1


def test_the_crowd_is_seen_but_not_followed(street):
    people = street[1]["info"]["people"]
    assert people["seen"] > people["max_followed"]
    assert people["most_seen_in_a_frame"] > people["max_followed"]


def test_cpu_time_is_bounded(street):
    # in units of this machine's BlazePose look (bench.capture.pose_look_cpu): measured 1721 looks' worth
    # for the 4.1 s clip, 676 of them BlazePose's own (40.6 s of CPU on a day of 23.6 ms looks, 16-19 s on a
    # fast day; 1460 at the commit that bounded the crowd, before the focal and translation estimates;
    # before the bound, 13 min of CPU had not finished it)
    run, _, look, _ = street
    assert run["cpu_s"] < 2100 * look, (run["cpu_s"], look)


def test_the_subjects_visit_to_her_neighbour_is_dropped(street):
    """For frames 140-143 BlazePose's tracking window slid onto the woman beside the subject and back
    (seen on the frames; 0.24-0.46 torso lengths from where the frames around put her torso, every
    other frame under 0.2): those frames are dropped from her track (a gap the solver fills), and
    nothing else of hers is."""
    from wham_blender.io import results as results_mod

    people = street[1]["info"]["people"]
    assert people["excursion_frames_dropped"] >= 4
    res = results_mod.load(street[3])
    subject = max(res.persons.values(), key=lambda p: p.n_frames)
    missing = sorted(set(range(int(subject.frame_ids[0]), int(subject.frame_ids[-1]) + 1)) - set(subject.frame_ids.tolist()))
    assert set(range(140, 144)) <= set(missing) and all(138 <= f <= 145 for f in missing), missing


def test_no_third_party_lines_reach_the_terminal(street):
    lines = [l for l in street[0]["stderr"].splitlines() if l.strip()]
    assert not lines, lines[:5]


@pytest.fixture(scope="module")
def street_tracks(tmp_path_factory):
    clip, out, _ = on_street("track", tmp_path_factory.mktemp("street_tracks"))
    return clip, out


def test_a_person_seen_at_box_level_can_be_followed_in_full_afterwards(street_tracks, tmp_path):
    from collections import Counter

    from wham_blender.people.detection import box_iou
    from wham_blender.people.tracking import Tracks

    clip, path = street_tracks
    tracks = Tracks.load(path)
    counts = Counter(int(i) for i in tracks.seen[:, 0])
    outcomes = {}
    for seen_id, _ in counts.most_common(6):  # the people seen most often
        out = tmp_path / f"follow{seen_id}.npz"
        run = run_child(["follow", str(clip), "--tracks", str(path), "--seen", str(seen_id), "-o", str(out)])
        lines = [l for l in run["stderr"].splitlines() if l.strip()]
        outcomes[seen_id] = (run["rc"], lines, out)
        if run["rc"]:
            assert len(lines) == 1 and lines[0].startswith("error: ") and not out.exists(), lines
    already = [i for i, (rc, lines, _) in outcomes.items() if rc and "already" in lines[0]]
    followed = [i for i, (rc, _, _) in outcomes.items() if rc == 0]
    assert already, outcomes  # the followed people are among the seen ones, and are refused
    assert followed, outcomes
    for seen_id in followed:
        updated = Tracks.load(outcomes[seen_id][2])
        new_id = max(updated.tracks)
        assert new_id == max(tracks.tracks) + 1 and set(updated.tracks) == set(tracks.tracks) | {new_id}
        new = updated.tracks[new_id]
        assert len(new) >= 30
        for tid, old in tracks.tracks.items():  # a different person from every track there was
            shared, a, b = np.intersect1d(old.frame_ids, new.frame_ids, return_indices=True)
            if len(shared):
                box = lambda t, r: np.concatenate([t.landmarks_2d[r, :, :2].min(1), t.landmarks_2d[r, :, :2].max(1)], 1)
                assert (np.diag(box_iou(box(old, a), box(new, b))) > 0.5).mean() < 0.5, (seen_id, tid)
        assert updated.settings["people"]["followed_later"] == [seen_id]
