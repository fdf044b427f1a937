"""The one contact detector, floor fit and path fusion every solver uses (body/ground.py, issue 27 item 2),
on CMU mocap truth: real footfalls, with per-frame depth noise as a monocular solve has it."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import shared_path
from wham_blender.body import ground
from wham_blender.training import retarget as cr

WALKS = (("002", "002_01.bvh"), ("007", "007_04.bvh"))   # a straight walk; a walk with turns
RAY = np.array([0.3, -0.1, 1.0]) / np.linalg.norm([0.3, -0.1, 1.0])   # a camera's view ray
PITCH = Rotation.from_rotvec([np.radians(12.0), 0.0, 0.0]).as_matrix()


@pytest.fixture(scope="module", params=WALKS, ids=lambda w: w[1][:-4])
def walk(request):
    """Heel/toe points and pelvis path of the walk (a CMU file's first frame is its T-pose: dropped)."""
    m = cr.load_cmu_motion(shared_path("data", "cmu", *request.param))
    return SimpleNamespace(sites=m.sites[1:], root_pos=m.root_pos[1:])


def truth_planted(sites):
    """(F, 4) the mocap's planted heel/toe points: moving under 1 cm to the next frame (the bench's rule)."""
    planted = np.zeros(sites.shape[:2], bool)
    planted[:-1] = np.linalg.norm(np.diff(sites, axis=0), axis=-1) < 0.01
    return planted


def f1(contact, planted):
    c = contact > 0.5
    return 2 * (c & planted).sum() / max(c.sum() + planted.sum(), 1)


def noisy(walk, seed):
    """The walk as a monocular solve gives it: the whole body jitters along the view ray (2 cm per
    frame), each point a little more (4 mm)."""
    rng = np.random.default_rng(seed)
    depth = rng.normal(0.0, 0.02, len(walk.sites))[:, None] * RAY
    return walk.sites + depth[:, None] + rng.normal(0.0, 0.004, walk.sites.shape), walk.root_pos + depth


@pytest.mark.parametrize("seed", range(3))
def test_detector_finds_the_mocap_footfalls_in_any_tilt(walk, seed):
    sites, root = noisy(walk, seed)
    contact = ground.detect_contacts(sites, 30.0, root)
    assert contact.shape == (len(sites), 4) and set(np.unique(contact)) <= {0.0, 1.0}
    assert f1(contact, truth_planted(walk.sites)) > 0.83            # measured 0.90-0.91 (002), 0.94 (007)
    # the floor is fitted to the feet: a world tilted 12° (a pitched camera called level) finds the same
    tilted = ground.detect_contacts(sites @ PITCH.T, 30.0, root @ PITCH.T)
    assert (tilted == contact).mean() > 0.98                         # measured 0.991-1.0
    # twice the frame rate: the same footfalls (speeds are per 30 fps frame, smoothing in time)
    idx = np.arange(len(sites))
    fine = np.stack([np.interp(np.arange(0, len(sites) - 1, 0.5), idx, sites[:, k // 3, k % 3])
                     for k in range(12)], axis=1).reshape(-1, 4, 3)
    fine_root = np.stack([np.interp(np.arange(0, len(sites) - 1, 0.5), idx, root[:, c]) for c in range(3)], axis=1)
    assert (ground.detect_contacts(fine, 60.0, fine_root)[::2] == contact[:-1]).mean() > 0.9


def test_detector_edge_cases():
    still = np.zeros((3, 4, 3))                       # shorter than min_frames: still and low
    assert ground.detect_contacts(still, 30.0).all()
    high = still + [0.0, 0.5, 0.0]                    # 50 cm above the given floor is never planted
    assert not ground.detect_contacts(high, 30.0, floor=(ground.UP, 0.0)).any()
    run = np.zeros((40, 4, 3))
    run[..., 2] = 0.2 * np.arange(40)[:, None]        # both feet moving at 6 m/s: nothing planted
    assert not ground.detect_contacts(run, 30.0, floor=(ground.UP, 0.0)).any()


def test_footsteps_and_floor_fit_recover_a_tilted_floor(walk):
    contact = truth_planted(walk.sites).astype(float)
    runs = sum(np.count_nonzero(np.diff(np.r_[0, contact[:, 2 * f:2 * f + 2].any(1), 0]) == 1) for f in range(2))
    steps = ground.footsteps(walk.sites, contact)
    assert len(steps) == runs                         # one point per planted stretch of a foot
    for seed in range(3):
        rng = np.random.default_rng(seed)
        sites = (walk.sites + rng.normal(0.0, 0.01, walk.sites.shape)) @ PITCH.T
        c = ground.detect_contacts(sites, 30.0, walk.root_pos @ PITCH.T)
        # a walk fixes the tilt along its path, the camera's level x axis the roll about it
        horizon = np.tile(PITCH @ [1.0, 0.0, 0.0], (30, 1))
        up, d, info = ground.fit_floor(ground.footsteps(sites, c), horizon_axes=horizon)
        assert np.degrees(np.arccos(up @ (PITCH @ ground.UP))) < 1.6   # measured 0.08-0.26 (002), 1.09-1.26 (007:
        #                                                                the retargeted steps lie 0-9 cm apart in height)
        assert info["points"] == len(ground.footsteps(sites, c))
    # with no evidence but a prior, the prior is the answer; the strongest prior comes last
    g = PITCH @ ground.UP
    up, _, _ = ground.fit_floor(np.zeros((0, 3)), [(ground.UP, 30.0), (g, 0.5)])
    assert np.degrees(np.arccos(np.clip(up @ g, -1, 1))) < 0.5


def test_foot_anchored_velocity_rule():
    n = 6
    feet = np.zeros((n, 4, 3))
    feet[:, :, 2] = -0.02 * np.arange(n)[:, None]  # feet slide back relative to the root
    root_vel = np.zeros((n, 3))
    contact = np.zeros((n, 4))
    contact[:, 0] = 0.9  # only the left heel is planted
    out = ground.foot_anchored_velocity(root_vel, feet, contact)
    # Planted heel world velocity = −0.02 → the root must move +0.02 to keep it still.
    assert np.allclose(out[1:, 2], 0.02 / (1 + 1e-4 / 1), atol=1e-5) and np.allclose(out[0], 0.0)
    assert np.allclose(ground.foot_anchored_velocity(root_vel, feet, np.zeros((n, 4))), root_vel)


def test_fuse_path_limits_and_view_rays():
    rng = np.random.default_rng(0)
    anchor = rng.normal(size=(20, 3))
    vel = rng.normal(size=(20, 3))
    integrated = ground.fuse_path(anchor, vel, 0.0)
    assert np.allclose(integrated, anchor[0] + np.concatenate([[np.zeros(3)], np.cumsum(vel[1:], 0)]), atol=1e-4)
    assert np.allclose(ground.fuse_path(anchor, vel, 1e8), anchor, atol=1e-5)
    # held across the rays, free along them: the path takes the anchor across and the velocities along
    rays = np.tile([0.0, 0.0, 1.0], (20, 1))
    x = ground.fuse_path(anchor, vel, 1e8, 0.0, rays)
    assert np.allclose(x[:, :2], anchor[:, :2], atol=1e-4)
    assert np.allclose(x[:, 2], integrated[:, 2], atol=1e-3)


@pytest.mark.parametrize("seed", range(3))
def test_world_path_plants_the_feet_and_follows_the_anchor(walk, seed):
    """A noisy camera-consistent path (depth jitter) becomes one in which planted feet hold still,
    and which stays on the true path."""
    sites, anchor = noisy(walk, seed)
    feet_rel = walk.sites - walk.root_pos[:, None]   # the body's own pose is good; its place is not
    contact = ground.detect_contacts(anchor[:, None] + feet_rel, 30.0, anchor)
    vel = np.zeros_like(anchor)
    vel[1:] = np.diff(anchor, axis=0)
    path = ground.world_path(anchor, vel, feet_rel, contact, 30.0, 0.3, smoothing_seconds=0.1)
    planted = truth_planted(walk.sites)[:-1]

    def sliding(p):
        step = np.linalg.norm(np.diff(p[:, None] + feet_rel, axis=0), axis=-1)
        return step[planted].mean()

    assert sliding(path) < 0.35 * sliding(anchor)                   # measured 0.20-0.26
    assert np.sqrt(np.mean(np.sum((path - walk.root_pos) ** 2, 1))) < 0.02   # measured 0.009-0.010 m


@pytest.mark.parametrize("seed", range(3))
def test_a_brief_lift_inside_a_plant_is_one_plant(walk, seed):
    """The refinement holds each planted stretch at one place: a plant cut in two by a frame or
    two of fast motion (a solver's foot jumping while the real one stands) would be held at two
    places with a jump between (docs/motion-quality.md, eighth round). ``close_gap`` joins such
    pieces; no real swing is that short, so real steps stay apart."""
    sites, root = noisy(walk, seed)
    joined = ground.ContactSettings(close_gap=3)
    base = ground.detect_contacts(sites, 30.0, root) > 0.5
    closed = ground.detect_contacts(sites, 30.0, root, settings=joined) > 0.5
    idx = np.arange(len(sites))
    for j in range(4):   # only gaps of at most 3 frames are filled; every step taken stays a step
        assert np.all(closed[:, j] >= base[:, j])
        runs = ground.frame_runs(closed[:, j], idx)
        assert all(a - b > 3 for (_, b), (a, _) in zip(runs[:-1], runs[1:]))
    planted = truth_planted(walk.sites)
    assert f1(closed, planted) > f1(base, planted) - 0.01
    # a stance whose foot jumps 25 cm forward in 2 frames in its middle and stays there (as the
    # refined left foot of the bench's `moving` did, 20 cm at frames 29-30, while the truth's stood)
    runs = ground.frame_runs(planted[:, 0] & planted[:, 1], idx)
    a, b = max(runs, key=lambda r: r[1] - r[0])
    m = (a + b) // 2
    jumped = sites.copy()
    jumped[m, :2] += [0.0, 0.0, 0.125]
    jumped[m + 1:, :2] += [0.0, 0.0, 0.25]
    cut = ground.detect_contacts(jumped, 30.0, root) > 0.5
    held = ground.detect_contacts(jumped, 30.0, root, settings=joined) > 0.5
    inside = slice(m - 2, m + 4)
    assert not cut[inside, 0].all() and held[inside, 0].all()
    # at 60 fps the gap is counted in 30 fps frames: the same stance is held at twice the rate
    fine = np.repeat(jumped, 2, axis=0)
    held_fine = ground.detect_contacts(fine, 60.0, np.repeat(root, 2, axis=0), settings=joined) > 0.5
    assert held_fine[2 * (m - 2):2 * (m + 4), 0].all()
