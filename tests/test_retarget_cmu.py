"""CMU → default skeleton retargeting on real CMU clips."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import shared_path
from wham_blender.io import bvh
from wham_blender.body import kinematics
from wham_blender.training import retarget as cr
from wham_blender.body import skeleton
from wham_blender.errors import InputError


def angle_deg(a, b):
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


@pytest.fixture(scope="module")
def walk():
    path = shared_path("data", "cmu", "007", "007_01.bvh")
    return path, cr.load_cmu_motion(path)


def test_shapes_rate_and_consistency(walk):
    path, m = walk
    clip = bvh.read_bvh(path)
    duration = (clip.n_frames - 1) * clip.frame_time
    assert m.fps == 30.0 and m.name == "007_01"
    assert m.n_frames == int(np.floor(duration * 30 + 1e-6)) + 1
    f = m.n_frames
    for arr, shape in ((m.local_rot, (f, 24, 3, 3)), (m.root_pos, (f, 3)), (m.rest_joints, (24, 3)),
                       (m.joints, (f, 24, 3)), (m.coco, (f, 17, 3)), (m.sites, (f, 4, 3)), (m.contacts, (f, 4))):
        assert arr.shape == shape and np.all(np.isfinite(arr))
    assert np.allclose(m.local_rot @ np.swapaxes(m.local_rot, -1, -2), np.eye(3), atol=1e-6)
    assert np.allclose(np.linalg.det(m.local_rot), 1.0, atol=1e-6)
    # joints are the FK of the stored rotations on the default skeleton
    assert np.allclose(m.rest_joints, skeleton.default_rest_joints(skeleton.DEFAULT_HEIGHT))
    _, fk = skeleton.forward_kinematics(m.local_rot, m.rest_joints, m.root_pos)
    assert np.allclose(fk, m.joints, atol=1e-9)
    assert np.allclose(m.joints[:, 0], m.root_pos)


def test_bones_point_where_the_cmu_bones_point(walk):
    path, m = walk
    clip = bvh.read_bvh(path)
    cmu, _ = cr.cmu_positions(clip)
    src = np.round(np.arange(m.n_frames) / m.fps * clip.fps).astype(int)  # same instants
    cmu = cmu[src]
    limbs = [(1, 4), (4, 7), (7, 10), (2, 5), (5, 8), (8, 11), (16, 18), (18, 20), (20, 22),
             (17, 19), (19, 21), (21, 23), (13, 16), (14, 17), (9, 12), (12, 15)]
    for parent, child in limbs:
        err = angle_deg(m.joints[:, child] - m.joints[:, parent], cmu[:, child] - cmu[:, parent])
        assert err.max() < 1.5, (skeleton.JOINT_NAMES[child], err.max())
    # The torso is fitted as a whole: the hip and collar lines follow the CMU ones closely.
    for a, b in ((1, 2), (13, 14)):
        assert np.median(angle_deg(m.joints[:, a] - m.joints[:, b], cmu[:, a] - cmu[:, b])) < 10.0


def test_feet_stay_on_the_floor_and_root_scales_with_leg_length(walk):
    path, m = walk
    heights = m.sites[..., 1]
    assert abs(np.percentile(heights.min(axis=1), 2.0)) < 1e-6  # floor moved to y = 0
    assert heights.min() > -0.03
    # Standing pelvis height of the default skeleton (SMPL convention: pelvis-origin rest).
    rest_floor = skeleton.default_rest_joints(floor_origin=True)
    assert abs(np.median(m.root_pos[:, 1]) - rest_floor[0, 1]) < 0.06
    clip = bvh.read_bvh(path)
    cmu, _ = cr.cmu_positions(clip)
    scale = cr._leg_length(m.rest_joints) / cr._leg_length(cmu)
    travelled = m.root_pos[-1, [0, 2]] - m.root_pos[0, [0, 2]]
    cmu_travel = (cmu[-1, 0] - cmu[0, 0])[[0, 2]] * scale
    assert np.allclose(travelled, cmu_travel, atol=0.03)
    # Feet in contact barely move (the scaled root keeps the footing).
    speed = np.linalg.norm(np.diff(m.sites, axis=0), axis=-1)
    planted = m.contacts[1:] > 0.5
    assert speed[planted].mean() < 0.01


def test_heading_follows_the_walk(walk):
    _, m = walk
    direction = m.root_pos[-1] - m.root_pos[0]
    walk_yaw = np.arctan2(direction[0], direction[2])
    diff = np.angle(np.exp(1j * (m.heading - walk_yaw)))
    assert np.degrees(np.abs(np.median(diff))) < 15.0
    front = m.local_rot[:, 0, :, 2]
    assert np.allclose(np.arctan2(front[:, 0], front[:, 2]), m.heading)


def test_contacts_follow_the_gait(walk):
    _, m = walk
    c = m.contacts > 0.5
    assert np.all((m.contacts >= 0) & (m.contacts <= 1))
    assert c.any(axis=1).mean() > 0.9  # walking: some foot is nearly always down
    left, right = c[:, :2].any(axis=1), c[:, 2:].any(axis=1)
    assert (left & ~right).sum() > 5 and (right & ~left).sum() > 5  # single-support phases of both
    # A foot in contact is low; a foot high in the air is not in contact.
    assert np.all(m.sites[..., 1][c] < 0.12)
    assert not np.any(c[m.sites[..., 1] > 0.2])


def test_contact_label_formula():
    v_t, alpha = 0.01, 5.0
    for fps in (30.0, 60.0):
        speeds = np.array([0.0, 0.5, 1.0, 2.0]) * v_t * 30.0 / fps  # per-frame at this rate
        sites = np.zeros((5, 4, 3))
        sites[1:, :, 2] = np.cumsum(np.repeat(speeds[:, None], 4, axis=1), axis=0)
        labels = kinematics.contact_labels(sites, fps)
        expect = 1 / (1 + np.exp(alpha * (np.array([0.0, 0.5, 1.0, 2.0]) - 1.0)))
        assert np.allclose(labels[1:, 0], expect)
        assert np.allclose(labels[0], labels[1])
    with pytest.raises(InputError, match=r"\(F, 4, 3\)"):
        kinematics.contact_labels(np.zeros((5, 3, 3)), 30.0)
    with pytest.raises(InputError, match="fps"):
        kinematics.contact_labels(np.zeros((5, 4, 3)), 0.0)


def test_coco_points_from_the_skeleton(walk):
    _, m = walk
    g = m.global_rot
    coco = kinematics.coco_from_joints(m.joints, g)
    assert np.allclose(coco, m.coco)
    for c, j in kinematics.COCO_BODY_JOINTS.items():
        assert np.allclose(coco[:, c], m.joints[:, j])
    head = m.joints[:, 15]
    right_ax, up_ax, front_ax = (g[:, 15, :, k] for k in range(3))
    rel = coco[:, :5] - head[:, None]
    assert np.all(np.einsum("fkc,fc->fk", rel, front_ax)[:, :3] > 0)  # nose and eyes in front
    assert np.all(np.einsum("fc,fc->f", rel[:, 1] - rel[:, 2], right_ax) > 0)  # left eye on the +x side
    ear_gap = np.linalg.norm(coco[:, 3] - coco[:, 4], axis=1)
    eye_gap = np.linalg.norm(coco[:, 1] - coco[:, 2], axis=1)
    assert np.all(ear_gap > eye_gap) and np.all(np.einsum("fkc,fc->fk", rel, up_ax) > 0)
    # Batched call over any leading shape.
    assert kinematics.coco_from_joints(m.joints[None, :3], g[None, :3]).shape == (1, 3, 17, 3)


def test_held_out_split():
    cmu = shared_path("data", "cmu")
    stems = {p.stem for p in cmu.glob("*/*.bvh")}
    assert {s for s in stems if s.startswith("007_")} <= set(cr.HELD_OUT)
    assert set(cr.HELD_OUT) <= stems  # every held-out clip exists
    assert any(not s.startswith("007_") for s in cr.HELD_OUT)
    train, held = cr.split_clips(cmu.glob("*/*.bvh"))
    assert {p.stem for p in held} == set(cr.HELD_OUT)
    assert not {p.stem for p in train} & set(cr.HELD_OUT) and len(train) + len(held) == len(stems)
    assert cr.is_held_out(Path("/x/007_05.bvh")) and not cr.is_held_out("002_01")


@pytest.mark.parametrize("stem,flat_floor", [("002/002_04", True), ("005/005_06", True),
                                             ("006/006_02", True), ("003/003_01", False)])
def test_other_subjects_retarget_cleanly(stem, flat_floor):
    path = shared_path("data", "cmu", f"{stem}.bvh")
    m = cr.load_cmu_motion(path, fps=30.0)
    assert np.all(np.isfinite(m.joints)) and np.all(np.isfinite(m.contacts))
    if flat_floor:  # 003 walks on uneven terrain: steps go below the estimated floor
        assert m.sites[..., 1].min() > -0.05
    # The fit adds no jumps of its own: each joint moves about as fast as its CMU source joint.
    clip = bvh.read_bvh(path)
    cmu, _ = cr.cmu_positions(clip)
    cmu = cmu[np.round(np.arange(m.n_frames) / m.fps * clip.fps).astype(int)]
    step = np.linalg.norm(np.diff(m.joints, axis=0), axis=-1)
    cmu_step = np.linalg.norm(np.diff(cmu, axis=0), axis=-1)
    assert np.all(step <= 1.2 * cmu_step + 0.05)


def test_height_and_rate_options():
    path = shared_path("data", "cmu", "007", "007_02.bvh")
    tall = cr.load_cmu_motion(path, fps=20.0, height=1.90)
    assert tall.fps == 20.0
    assert np.allclose(tall.rest_joints, skeleton.default_rest_joints(1.90))
    base = cr.load_cmu_motion(path)
    assert abs(tall.n_frames / base.n_frames - 20.0 / 30.0) < 0.05
    assert np.median(tall.root_pos[:, 1]) > np.median(base.root_pos[:, 1])


def test_bad_inputs_raise_clear_errors(tmp_path):
    path = shared_path("data", "cmu", "007", "007_01.bvh")
    with pytest.raises(InputError, match="fps"):
        cr.load_cmu_motion(path, fps=0)
    with pytest.raises(InputError, match="height"):
        cr.load_cmu_motion(path, height=17.0)
    tiny = tmp_path / "tiny.bvh"
    tiny.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
                    " End Site\n {\n OFFSET 0 10 0\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.0333\n0 0 0\n1 0 0\n")
    with pytest.raises(InputError, match="CC_Base_Pelvis"):
        cr.load_cmu_motion(tiny)
    clip = bvh.read_bvh(path)
    joints, _ = cr.cmu_positions(clip)
    with pytest.raises(InputError, match="mirrored"):
        cr._check_axes(joints * np.array([-1.0, 1.0, 1.0]), path)
    with pytest.raises(InputError, match="head is not above"):
        cr._check_axes(joints * np.array([1.0, -1.0, 1.0]), path)


@pytest.mark.parametrize("stem", ["007/007_02", "005/005_11", "002/002_03"])
def test_knees_and_elbows_bend_the_anatomical_way(stem):
    from scipy.spatial.transform import Rotation

    m = cr.load_cmu_motion(shared_path("data", "cmu", f"{stem}.bvh"))
    rv = np.degrees(Rotation.from_matrix(m.local_rot.reshape(-1, 3, 3)).as_rotvec()).reshape(m.n_frames, 24, 3)
    # Knee flexion turns the shank backwards: a positive rotation about +x (rest: leg along −y).
    knees = rv[:, [4, 5]]
    assert (knees[..., 0] > -5.0).mean() > 0.98
    assert np.median(np.abs(knees[..., 1:])) < 8.0  # a hinge: little rotation off its axis
    # Elbow flexion swings the forearm to the front (+z): about −y on the left, +y on the right.
    assert (rv[:, 18, 1] < 5.0).mean() > 0.98 and (rv[:, 19, 1] > -5.0).mean() > 0.98
