"""Baseline solver on synthetic tracks of CMU motion (subject 002; 007 is held out for the benches).

Accuracy (pose, head, neck, spine, stature, bone lengths; issue 28) is measured on tracks made from
the **CMU truth itself**: BlazePose landmarks and COCO keypoints are the CMU rig's own joints (its
legs are longer and its arms much shorter than the default skeleton's proportions, its stature
1.89 m), with face points from adult averages in the CMU head's frame, not the solver's head
layout — so a proportion or posture error of the solver shows.  :func:`synthesize_cmu`.

The mechanical tests (contract, gaps, strides, progress, contacts) use :func:`synthesize`: the
default skeleton retargeted to the motion and the solver's own landmark inverse, seen along the ray
through the hips.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import shared_path
from wham_blender.solvers import baseline
from wham_blender.training import metrics
from wham_blender.world.floor import person_height
from wham_blender.body import ground, kinematics
from wham_blender.training import retarget as cr
from wham_blender.io import results
from wham_blender.body import skeleton
from wham_blender.errors import CancelledError, InputError
from wham_blender.progress import Progress
from wham_blender.people.tracking import Track
from wham_blender import settings as settings_mod
from wham_blender.settings import CaptureSettings

K = np.array([[1000.0, 0.0, 640.0], [0.0, 1000.0, 360.0], [0.0, 0.0, 1.0]])
LEVEL = np.diag([1.0, -1.0, -1.0])  # world-to-camera of a level camera looking along world −z


def camera_path(n, pan_deg=0.0):
    """(n, 3, 3) world-to-camera rotations: level, optionally panning ±pan_deg about +y."""
    yaw = np.radians(pan_deg) * np.sin(np.linspace(0.0, 2.0 * np.pi, n))
    return np.stack([LEVEL @ Rotation.from_rotvec([0.0, a, 0.0]).as_matrix().T for a in yaw])



def _mediapipe_track(keypoints: np.ndarray, rel: np.ndarray, lm_c: np.ndarray) -> Track:
    """A track as the MediaPipe front end would give it: COCO keypoints (F, 17, 3), BlazePose world
    landmarks ``rel`` (F, 33, 3, hip-centred) and the landmarks' own camera-frame points ``lm_c``."""
    n = len(keypoints)
    world = np.concatenate([rel, np.full((n, 33, 1), 0.95)], axis=-1)
    lm_px = np.einsum("ij,fkj->fki", K, lm_c)
    lm_2d = np.concatenate([lm_px[..., :2] / lm_px[..., 2:], np.full((n, 33, 1), 0.9)], axis=-1)
    return Track(track_id=3, frame_ids=np.arange(n, dtype=np.int64), keypoints=keypoints.astype(np.float32),
                 bbox=np.tile(np.float32([640, 360, 2.0]), (n, 1)), landmarks_world=world.astype(np.float32),
                 landmarks_2d=lm_2d.astype(np.float32))


def synthesize(motion, cam_R, px_noise=2.0, lm_noise=0.015, seed=0, offset=(0.3, -1.5, -8.0)):
    """Track + truth for a skeleton motion filmed by a camera at the world origin."""
    rng = np.random.default_rng(seed)
    n = motion.n_frames
    offset = np.asarray(offset)
    joints, sites, coco = motion.joints + offset, motion.sites + offset, motion.coco + offset
    landmarks = baseline.landmarks_from_skeleton(joints, motion.global_rot, sites)

    def to_cam(p):
        return np.einsum("fij,fkj->fki", cam_R, p)

    coco_c, lm_c = to_cam(coco), to_cam(landmarks)
    pix = np.einsum("ij,fkj->fki", K, coco_c)
    pix = pix[..., :2] / pix[..., 2:] + rng.normal(0.0, px_noise, (n, 17, 2))
    keypoints = np.concatenate([pix, np.full((n, 17, 1), 0.9)], axis=-1)
    rel = lm_c - 0.5 * (lm_c[:, 23] + lm_c[:, 24])[:, None]
    rel = np.einsum("fji,fkj->fki", baseline.ray_rotations(keypoints, K), rel)  # crop's view
    rel += rng.normal(0.0, lm_noise, rel.shape)
    track = _mediapipe_track(keypoints, rel, lm_c)
    truth = {"joints_world": joints, "joints_cam": to_cam(joints), "sites_world": sites,
             "contacts": motion.contacts, "root_world": motion.local_rot[:, 0]}
    return track, truth


WALK = ("data", "cmu", "002", "002_01.bvh")   # walk, 2.8 s


@pytest.fixture(scope="module")
def motion():
    return cr.load_cmu_motion(shared_path(*WALK))


# ------------------------------------------------------------------------------------------
# Tracks from the CMU truth (another skeleton than the solver's)
# ------------------------------------------------------------------------------------------
# Face points in the CMU head's frame (x = the eye line, y = up, z = forward), metres from the eye
# midpoint: adult averages, independent of the solver's HEAD_POINT_FRACTIONS.
CMU_FACE = {"nose": (0.0, -0.035, 0.025), "left_ear": (0.072, -0.025, -0.085), "right_ear": (-0.072, -0.025, -0.085),
            "mouth_left": (0.025, -0.075, 0.010), "mouth_right": (-0.025, -0.075, 0.010)}
COCO_FROM_BLAZEPOSE = [0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28]


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.fixture(scope="module")
def cmu_walk():
    """CMU truth of the walk at 30 fps, floor at y = 0: (joints (F, 24, 3) in SMPL order, hint points)."""
    clip = cr.read_bvh(shared_path(*WALK))
    joints, hints = cr.cmu_positions(clip)
    joints = cr.resample_linear(joints, clip.fps, 30.0)
    hints = {k: cr.resample_linear(v, clip.fps, 30.0) for k, v in hints.items()}
    floor = min(joints[..., 1].min(), min(v[..., 1].min() for v in hints.values()))
    return joints - [0.0, floor, 0.0], {k: v - [0.0, floor, 0.0] for k, v in hints.items()}


def cmu_landmarks(joints, hints):
    """(F, 33, 3) BlazePose landmarks of CMU joints and hint points (world frame)."""
    out = np.zeros((len(joints), 33, 3))
    eye_l, eye_r = hints["left_eye"], hints["right_eye"]
    x = _unit(eye_l - eye_r)
    z = _unit(np.cross(x, _unit(joints[:, 15] - joints[:, 12])))
    head = np.stack([x, np.cross(z, x), z], axis=-1)     # columns: the head's axes
    for name, off in CMU_FACE.items():
        out[:, baseline.BP[name]] = 0.5 * (eye_l + eye_r) + head @ np.asarray(off)
    for i, src in ((1, eye_l), (2, eye_l), (3, eye_l), (4, eye_r), (5, eye_r), (6, eye_r)):
        out[:, i] = src
    for s, side in enumerate(("left", "right")):
        for name in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist"):
            out[:, baseline.BP[f"{side}_{name}"]] = joints[:, skeleton.JOINT_NAMES.index(f"{side}_{name}")]
        out[:, baseline.BP[f"{side}_index"]] = hints[f"{side}_index"]
        out[:, baseline.BP[f"{side}_pinky"]] = hints[f"{side}_pinky"]
        out[:, 21 + s] = 0.5 * (hints[f"{side}_index"] + joints[:, 20 + s])      # thumb
        ankle, toe = joints[:, 7 + s], hints[f"{side}_big_toe"]
        heel = ankle - 0.05 * _unit((toe - ankle) * [1.0, 0.0, 1.0])
        heel[:, 1] = np.maximum(ankle[:, 1] - 0.07, 0.0)
        out[:, baseline.BP[f"{side}_heel"]] = heel
        out[:, baseline.BP[f"{side}_foot_index"]] = toe
    return out


def synthesize_cmu(cmu, cam_R, px_noise=2.0, lm_noise=0.015, seed=0, depth=8.0):
    """Track + truth of the CMU truth filmed by a camera at the world origin, the walk ``depth`` m away.

    COCO keypoints: the landmarks' COCO points projected (plus pixel noise); world landmarks:
    hip-centred, in the camera's axes (MediaPipe's, plus noise)."""
    joints, hints = cmu
    rng = np.random.default_rng(seed)
    n = len(joints)
    offset = np.array([-0.5 * (joints[0, 0, 0] + joints[-1, 0, 0]), -1.5, -depth - 0.5 * (joints[0, 0, 2] + joints[-1, 0, 2])])
    to_cam = lambda p: np.einsum("fij,fkj->fki", cam_R, p)  # noqa: E731
    lm_c = to_cam(cmu_landmarks(joints, hints) + offset)
    pix = np.einsum("ij,fkj->fki", K, lm_c[:, COCO_FROM_BLAZEPOSE])
    pix = pix[..., :2] / pix[..., 2:] + rng.normal(0.0, px_noise, (n, 17, 2))
    keypoints = np.concatenate([pix, np.full((n, 17, 1), 0.9)], axis=-1)
    rel = lm_c - 0.5 * (lm_c[:, 23] + lm_c[:, 24])[:, None] + rng.normal(0.0, lm_noise, lm_c.shape)
    track = _mediapipe_track(keypoints, rel, lm_c)
    lengths = {k: float(np.median(v)) for k, v in skeleton.segment_lengths(joints).items()}
    truth = {"joints_world": joints + offset, "joints_cam": to_cam(joints + offset), "segments": lengths,
             "stature": skeleton.stature_of_segments(lengths)}
    return track, truth


def _angle(a, b):
    cos = (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def posture_and_proportions(res, truth):
    """The bench's columns (bench/motion_quality.py) for a synthetic solve against the CMU truth."""
    pc, tc = cam_joints(res), truth["joints_cam"]
    pw, tw = res.joints_world, truth["joints_world"]
    up = np.array([0.0, 1.0, 0.0])
    lengths = skeleton.segment_lengths(res.rest_joints)
    bone = {k: 100.0 * (lengths[k] / truth["segments"][k] - 1.0) for k in lengths}
    return {"PA": float(metrics.pa_mpjpe(pc, tc).mean()),
            "droop": float(np.median(_angle(pw[:, 15] - pw[:, 12], up)) - np.median(_angle(tw[:, 15] - tw[:, 12], up))),
            "neck_head": float(np.median(_angle(pc[:, 15] - pc[:, 12], tc[:, 15] - tc[:, 12]))),
            "spine": float(np.median(_angle(pc[:, 12] - pc[:, 0], tc[:, 12] - tc[:, 0]))),
            "height": 100.0 * (person_height(res.rest_joints) / truth["stature"] - 1.0),
            "bone": float(np.median(np.abs(list(bone.values())))), "bones": bone}


def cam_joints(res):
    return skeleton.forward_kinematics(res.pose_cam, res.rest_joints, res.trans_cam)[1]


def rel_error(pred, true):
    return np.linalg.norm((pred - pred[:, :1]) - (true - true[:, :1]), axis=-1).mean()


def test_clean_track_is_recovered(cmu_walk):
    cam_R = camera_path(len(cmu_walk[0]))
    track, truth = synthesize_cmu(cmu_walk, cam_R, px_noise=0.0, lm_noise=0.0)
    res = baseline.solve_baseline(track, cam_R, K, 30.0)
    assert res.model == "baseline" and res.track_id == 3
    pred = cam_joints(res)
    # another skeleton's joints: the solved one has its own spine, collars and feet, and its
    # stature is 8 % short (below): measured 0.057 m root-relative (0.044 with the height given),
    # PA-MPJPE 25.4 mm (45.9 with the default proportions)
    assert rel_error(pred, truth["joints_cam"]) < 0.065
    assert posture_and_proportions(res, truth)["PA"] < 29.0
    # the stature comes mostly from its prior (1.70 m against the truth's 1.89), so the depth is
    # 8 % short: measured 0.67 m at 8–10 m (0.044 m with the height given)
    assert np.linalg.norm(res.trans_cam - truth["joints_cam"][:, 0], axis=1).mean() < 0.75
    assert np.allclose(res.trans_world, res.joints_world[:, 0], atol=1e-5)  # pelvis joint


def test_noisy_track_with_panning_camera(cmu_walk, motion):
    n = len(cmu_walk[0])
    cam_R = camera_path(n, pan_deg=20.0)
    track, truth = synthesize_cmu(cmu_walk, cam_R)
    res = baseline.solve_baseline(track, cam_R, K, 30.0)
    assert rel_error(cam_joints(res), truth["joints_cam"]) < 0.08          # measured 0.072
    # The camera's pan is removed from the world root orientation.  The reference is the
    # retargeted motion's root (the default skeleton's pelvis frame fitted to the same CMU truth,
    # so the two pelvis definitions differ: measured 19.4° in both frames); a pan left in the
    # root would add up to 20° to one of them only.
    root = motion.local_rot[:n, 0]
    world_err = np.degrees(np.linalg.norm(Rotation.from_matrix(
        np.swapaxes(res.pose_world[:, 0], 1, 2) @ root).as_rotvec(), axis=1))
    cam_err = np.degrees(np.linalg.norm(Rotation.from_matrix(
        np.swapaxes(res.pose_cam[:, 0], 1, 2) @ (cam_R @ root)).as_rotvec(), axis=1))
    assert np.median(world_err) < 23.0 and np.median(cam_err) < 23.0
    assert abs(np.median(world_err) - np.median(cam_err)) < 2.0
    # Smoothing: the solved motion is less jittery than a solve without it.
    raw = baseline.solve_baseline(track, cam_R, K, 30.0, baseline.BaselineSettings(
        pose_smoothing_s=0.0, trans_window_s=0.0))
    accel = lambda j: np.linalg.norm(np.diff(j, 2, axis=0), axis=-1).mean()  # noqa: E731
    assert accel(res.joints_world) < 0.5 * accel(raw.joints_world)


@pytest.mark.parametrize("seed", [0, 1])
def test_head_neck_and_spine_follow_the_truth(cmu_walk, seed):
    """Issue 28: the head's droop, the neck → head and pelvis → neck directions against the CMU
    truth's own joints (the two skeletons place their neck and head joints differently)."""
    cam_R = camera_path(len(cmu_walk[0]), pan_deg=20.0)
    track, truth = synthesize_cmu(cmu_walk, cam_R, seed=seed)
    m = posture_and_proportions(baseline.solve_baseline(track, cam_R, K, 30.0), truth)
    print({k: v for k, v in m.items() if k != "bones"})
    assert abs(m["droop"]) < 5.5          # measured −3.9° / −4.2° (seeds 0 / 1; −5.4° without noise)
    assert m["neck_head"] < 9.0           # measured 7.5° / 6.7°
    assert m["spine"] < 7.5               # measured 6.1° / 5.8°


def test_bone_lengths_and_stature_from_the_clip(cmu_walk):
    """Issue 28: the CMU rig (1.89 m by the skeleton's head-to-ankle span; long legs, short arms)."""
    cam_R = camera_path(len(cmu_walk[0]), pan_deg=20.0)
    track, truth = synthesize_cmu(cmu_walk, cam_R)
    solved = posture_and_proportions(baseline.solve_baseline(track, cam_R, K, 30.0), truth)
    default = posture_and_proportions(baseline.solve_baseline(
        track, cam_R, K, 30.0, baseline.BaselineSettings(proportions=False)), truth)
    given_res = baseline.solve_baseline(track, cam_R, K, 30.0, baseline.BaselineSettings(height=truth["stature"]))
    given = posture_and_proportions(given_res, truth)
    print("solved", solved, "\ndefault", default, "\ngiven", given)
    # With the stature given, every bone is the truth's within 5 % (measured median 1.1 %, worst
    # 3.7 %: the upper arm) and the stature within 1 % (0.0 %).
    assert abs(given["height"]) < 1.0 and given["bone"] < 2.0 and max(map(abs, given["bones"].values())) < 5.5
    assert given_res.info["height_source"] == "given" and given_res.info["proportions"]["source"] == "given"
    # Without it the stature is its prior fused with the landmarks' span (σ 4 % against 7 %): a
    # 1.89 m body comes out 1.75 m (−7.8 %), and the bones share that scale (median 6.8 %) ...
    assert -9.0 < solved["height"] < -6.5 and solved["bone"] < 8.0
    # ... while the default skeleton misses its proportions: −10.3 % and a median 12.4 %, shins −16 %
    assert solved["bone"] < default["bone"] - 4.0 and solved["PA"] < default["PA"] - 15.0   # 27.5 against 46.5 mm


def test_velocity_reset_reduces_foot_sliding(motion):
    cam_R = camera_path(motion.n_frames)
    track, truth = synthesize(motion, cam_R, seed=1)

    def sliding(res):
        glob = skeleton.forward_kinematics(res.pose_world, res.rest_joints, res.trans_world)[0]
        sites = kinematics.sites_from_joints(res.joints_world, glob, res.rest_joints)
        speed = np.linalg.norm(np.diff(sites[..., [0, 2]], axis=0), axis=-1)
        return speed[truth["contacts"][1:] > 0.5].mean()

    with_reset = baseline.solve_baseline(track, cam_R, K, 30.0)
    without = baseline.solve_baseline(track, cam_R, K, 30.0, baseline.BaselineSettings(velocity_reset=False))
    assert sliding(with_reset) < 0.9 * sliding(without)
    # Contacts are estimated, not copied: they agree with the mocap labels most of the time.
    agree = ((with_reset.contact > 0.5) == (truth["contacts"] > 0.5)).mean()
    assert agree > 0.7


def test_result_follows_the_contract_and_round_trips(motion, tmp_path):
    n_video = motion.n_frames + 20
    cam_R = camera_path(n_video)
    track, _ = synthesize(motion, cam_R[:motion.n_frames])
    # A track that starts later in the video and has a gap.
    keep = np.ones(motion.n_frames, bool)
    keep[30:36] = False
    ids = np.arange(motion.n_frames)[keep] + 10
    track = Track(track.track_id, ids.astype(np.int64), track.keypoints[keep], track.bbox[keep],
                  track.landmarks_world[keep], track.landmarks_2d[keep])
    cam_R_video = np.concatenate([np.repeat(cam_R[:1], 10, 0), cam_R[:n_video - 10]])
    res = baseline.solve_baseline(track, cam_R_video, K, 30.0)
    assert np.array_equal(res.frame_ids, ids)
    out = results.Results(fps=30.0, n_frames=n_video, width=1280, height=720, intrinsics=K.astype(np.float32),
                          cam_R=cam_R_video.astype(np.float32), cam_angvel=np.zeros((n_video, 6), np.float32),
                          camera_source="static", persons={res.track_id: res})
    loaded = results.load(out.save(tmp_path / "r.npz")).persons[3]
    assert loaded.model == "baseline" and loaded.info["skeleton"] == "solved"
    assert loaded.info["proportions"]["source"] == "estimated" and set(loaded.info["proportions"]["segments_m"]) == set(skeleton.SEGMENTS)
    rebuilt, _ = skeleton.rest_joints_from_segments(loaded.info["proportions"]["segments_m"])  # the solved skeleton
    assert np.allclose(loaded.rest_joints, rebuilt, atol=1e-3)
    assert loaded.contact.shape == (len(ids), 4) and np.all((loaded.contact >= 0) & (loaded.contact <= 1))
    # pose_cam and pose_world differ only in the root, by the camera rotation.
    assert np.allclose(loaded.pose_cam[:, 1:], loaded.pose_world[:, 1:])
    assert np.allclose(cam_R_video[ids] @ loaded.pose_world[:, 0], loaded.pose_cam[:, 0], atol=1e-5)
    # trans_cam is the pelvis in the camera: cam_R · trans_world (camera at the origin) up to
    # the contact correction, which moves the world path by centimetres, not metres.
    back = np.einsum("fij,fj->fi", cam_R_video[ids], loaded.trans_world)
    assert np.linalg.norm(back - loaded.trans_cam, axis=1).max() < 0.3


def test_frames_without_world_landmarks_are_filled(motion):
    cam_R = camera_path(motion.n_frames)
    track, truth = synthesize(motion, cam_R, px_noise=0.0, lm_noise=0.0)
    world = track.landmarks_world.copy()
    world[20:26] = 0.0  # MediaPipe returned no world landmarks there
    holes = Track(track.track_id, track.frame_ids, track.keypoints, track.bbox, world, track.landmarks_2d)
    res = baseline.solve_baseline(holes, cam_R, K, 30.0)
    assert res.info["pose_solved_frames"] == motion.n_frames - 6
    err = np.linalg.norm((cam_joints(res) - res.trans_cam[:, None]) -
                         (truth["joints_cam"] - truth["joints_cam"][:, :1]), axis=-1).mean(axis=1)
    assert err[20:26].max() < 0.08


def test_low_confidence_frames_are_interpolated(motion):
    cam_R = camera_path(motion.n_frames)
    track, truth = synthesize(motion, cam_R, px_noise=0.0, lm_noise=0.0)
    kp = track.keypoints.copy()
    kp[40:44, :, 2] = 0.1  # below WHAM's 0.3 threshold
    res = baseline.solve_baseline(Track(3, track.frame_ids, kp, track.bbox, track.landmarks_world), cam_R, K, 30.0)
    assert res.info["translation_solved_frames"] == motion.n_frames - 4
    assert np.linalg.norm(res.trans_cam[40:44] - truth["joints_cam"][40:44, 0], axis=1).max() < 0.15


def test_bad_inputs_raise_and_leave_inputs_untouched(motion):
    cam_R = camera_path(motion.n_frames)
    track, _ = synthesize(motion, cam_R)
    before = {k: np.copy(getattr(track, k)) for k in ("keypoints", "landmarks_world", "frame_ids")}
    cam_before = cam_R.copy()
    bad = [
        (dict(cam_R=cam_R[:10]), "past the camera"),
        (dict(intrinsics=np.eye(2)), "intrinsics"),
        (dict(intrinsics=np.diag([0.0, 1000.0, 1.0])), "positive focal"),
        (dict(fps=0.0), "fps"),
        (dict(cam_R=cam_R * 2.0), "rotation"),
    ]
    for change, needle in bad:
        args = dict(track=track, cam_R=cam_R, intrinsics=K, fps=30.0) | change
        with pytest.raises(InputError, match=needle):
            baseline.solve_baseline(**args)
    n = motion.n_frames
    tracks = [
        (Track(3, track.frame_ids, track.keypoints, track.bbox, None), "landmarks_world"),
        (Track(3, track.frame_ids, track.keypoints[:-1], track.bbox, track.landmarks_world), "keypoints"),
        (Track(3, track.frame_ids[::-1].copy(), track.keypoints, track.bbox, track.landmarks_world), "increasing"),
        (Track(3, track.frame_ids, np.full_like(track.keypoints, np.nan), track.bbox, track.landmarks_world), "NaN"),
        (Track(3, track.frame_ids, track.keypoints * [1, 1, 0], track.bbox, track.landmarks_world), "keypoints scoring"),
        (Track(3, track.frame_ids, track.keypoints, track.bbox, np.zeros((n, 33, 4), np.float32)), "world landmarks"),
    ]
    for bad_track, needle in tracks:
        with pytest.raises(InputError, match=needle):
            baseline.solve_baseline(bad_track, cam_R, K, 30.0)
    with pytest.raises(InputError, match="height"):
        baseline.solve_baseline(track, cam_R, K, 30.0, baseline.BaselineSettings(height=0.1))
    with pytest.raises(InputError, match="cam_position"):
        baseline.solve_baseline(track, cam_R, K, 30.0, cam_position=np.zeros((3, 3)))
    for k, v in before.items():
        assert np.array_equal(getattr(track, k), v, equal_nan=True)
    assert np.array_equal(cam_R, cam_before)


def test_progress_and_cancel(motion):
    cam_R = camera_path(motion.n_frames)
    track, _ = synthesize(motion, cam_R)
    seen = []

    class Sink(Progress):
        def emit(self):
            seen.append((self.stage, self.done, self.total))

    baseline.solve_baseline(track, cam_R, K, 30.0, progress=Sink())
    assert seen[0] == ("baseline", 0.0, 4.0) and seen[-1] == ("baseline", 4.0, 4.0)
    sink = Sink()
    sink.cancel()
    with pytest.raises(CancelledError):
        baseline.solve_baseline(track, cam_R, K, 30.0, progress=sink)


def test_tilted_world_still_finds_contacts(motion):
    # The camera looks down 12°, but camera motion "static" says level: the solver's world is
    # tilted and its floor is not y = const.  Contacts must not depend on that.
    pitch = Rotation.from_rotvec([np.radians(12.0), 0.0, 0.0]).as_matrix()
    true_R = np.einsum("ij,fjk->fik", pitch, camera_path(motion.n_frames))
    track, truth = synthesize(motion, true_R, seed=2)
    level = baseline.solve_baseline(track, true_R, K, 30.0)
    tilted = baseline.solve_baseline(track, camera_path(motion.n_frames), K, 30.0)
    agree = lambda r: ((r.contact > 0.5) == (truth["contacts"] > 0.5)).mean()  # noqa: E731
    assert agree(tilted) > 0.75 and abs(agree(tilted) - agree(level)) < 0.05
    heights = lambda sites: sites @ ground.floor_frame(sites)[0] - ground.floor_frame(sites)[1]  # noqa: E731
    level_h = heights(truth["sites_world"])
    tilted_h = heights(truth["sites_world"] @ pitch.T)  # the same feet on a tilted floor
    diff = tilted_h - level_h
    assert np.abs(diff - np.median(diff)).max() < 0.015 and abs(np.median(diff)) < 0.03


def _stage_inputs(motion, tmp_path):
    """A synthetic walk as the pipeline's solve stage receives it: (tracks, camera, cam_R, truth)."""
    from wham_blender import pipeline
    from wham_blender.camera.motion import CameraMotion
    from wham_blender.people.tracking import Tracks
    from wham_blender.io.video import VideoInfo

    n = motion.n_frames
    cam_R = camera_path(n)
    track, truth = synthesize(motion, cam_R)
    # Camera motion lives in the first camera frame (y down); the pipeline turns it y-up.
    camera = CameraMotion(cam_R=cam_R @ pipeline.FLIP_YZ, cam_angvel=np.zeros((n, 6)), source="static",
                          intrinsics=K, fps=30.0)
    info = VideoInfo(path=str(tmp_path / "clip.mp4"), fps=30.0, n_frames=n, width=1280, height=720,
                     timestamps=np.arange(n) / 30.0)
    return Tracks(info, {3: track}, {}), camera, cam_R, truth


def test_capture_path_uses_the_default_solver_and_records_it(motion, tmp_path):
    from wham_blender import pipeline

    tracks, camera, cam_R, truth = _stage_inputs(motion, tmp_path)
    settings = CaptureSettings(hands=False)  # synthetic tracks: there is no clip to find hands in
    assert not settings.checkpoint
    out = pipeline.run_solve(tmp_path / "clip.mp4", tracks, camera, settings)
    solver = pipeline.default_solver()
    assert out.info["solver"] == solver
    person = results.load(out.save(tmp_path / "r.npz")).persons[3]
    if solver == "baseline":
        assert person.model == "baseline" and person.weights_sha256 == ""
        # the world stage levels the world on the floor it finds; this synthetic world is level already
        from wham_blender.body.rotations import rotation_angles_deg

        assert rotation_angles_deg(np.swapaxes(out.cam_R, 1, 2) @ cam_R).max() < 1.0
        # ... and puts its floor at y = 0: the synthetic camera stood 1.5 m above the feet
        offset = (person.joints_world - truth["joints_world"]).reshape(-1, 3).mean(axis=0)
        assert abs(offset[1] - 1.5) < 0.1 and np.hypot(offset[0], offset[2]) < 0.05
        assert np.linalg.norm(person.joints_world - offset - truth["joints_world"], axis=-1).mean() < 0.08


def test_the_open_model_can_be_chosen_explicitly_and_is_recorded(motion, tmp_path):
    from wham_blender import pipeline
    from wham_blender.errors import InputError

    with pytest.raises(InputError, match="solver 'smpl'"):
        CaptureSettings(solver="smpl").validated()
    if not settings_mod.open_model_available():
        pytest.skip("the open WHAM weights are not in this checkout")
    tracks, camera, _, _ = _stage_inputs(motion, tmp_path)
    settings = CaptureSettings(solver="open_wham", hands=False).validated()  # no clip: no hands
    out = pipeline.run_solve(tmp_path / "clip.mp4", tracks, camera, settings)
    person = results.load(out.save(tmp_path / "r.npz")).persons[3]
    assert out.info["solver"] == "open_wham" and out.info["settings"]["solver"] == "open_wham"
    assert person.model == "open_wham" and len(person.weights_sha256) == 64


def test_choosing_the_open_model_without_its_weights_names_the_file(tmp_path):
    """A checkout without models/open_wham.pt: the choice fails up front with the missing file named."""
    import shutil
    import subprocess
    import sys

    from conftest import REPO

    shutil.copytree(REPO / "wham_blender", tmp_path / "wham_blender", ignore=shutil.ignore_patterns("*.pt", "__pycache__"))
    code = ("from wham_blender.settings import CaptureSettings\n"
            "CaptureSettings(solver='open_wham').validated()")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "MissingAssetError" in proc.stderr and "open_wham.pt" in proc.stderr
    shipped = sorted(p.name for p in (REPO / "wham_blender" / "models").iterdir() if p.name != "open_wham.pt")
    assert sorted(p.name for p in (tmp_path / "wham_blender" / "models").iterdir()) == shipped  # nothing written


def test_track_gaps_are_gaps_in_time(motion):
    cam_R = camera_path(motion.n_frames)
    track, truth = synthesize(motion, cam_R, seed=4)
    keep = np.ones(motion.n_frames, bool)
    keep[25:45] = False  # the person was not detected for 2/3 of a second
    gapped = Track(3, track.frame_ids[keep], track.keypoints[keep], track.bbox[keep], track.landmarks_world[keep])
    full = baseline.solve_baseline(track, cam_R, K, 30.0)
    part = baseline.solve_baseline(gapped, cam_R, K, 30.0)
    assert np.array_equal(part.frame_ids, track.frame_ids[keep])
    # Around the gap the path keeps moving as the walker did; it does not jump between rows.
    err_part = np.linalg.norm(part.joints_world - truth["joints_world"][keep], axis=-1).mean()
    err_full = np.linalg.norm(full.joints_world[keep] - truth["joints_world"][keep], axis=-1).mean()
    assert err_part < err_full + 0.02
    step = np.linalg.norm(part.trans_world[25] - part.trans_world[24])  # rows 24 | 25 span the gap
    true_step = np.linalg.norm(truth["joints_world"][45, 0] - truth["joints_world"][24, 0])
    assert abs(step - true_step) < 0.15


@pytest.mark.parametrize("length", [1, 2, 5])
def test_very_short_tracks_still_solve(motion, length):
    cam_R = camera_path(motion.n_frames)
    track, truth = synthesize(motion, cam_R, seed=5)
    short = Track(3, track.frame_ids[:length], track.keypoints[:length], track.bbox[:length],
                  track.landmarks_world[:length])
    res = baseline.solve_baseline(short, cam_R, K, 30.0)
    assert res.n_frames == length and np.all(np.isfinite(res.joints_world))
    assert np.linalg.norm(res.joints_world - truth["joints_world"][:length], axis=-1).mean() < 0.25


def test_processing_stride_is_read_from_the_frame_ids(motion):
    n = motion.n_frames
    cam_R = camera_path(n)
    track, truth = synthesize(motion, cam_R, seed=6)
    every = baseline.solve_baseline(track, cam_R, K, 30.0)
    # The same walk tracked on every 2nd video frame (stride 2: 15 processed frames a second).
    half = slice(0, n, 2)
    strided = Track(3, track.frame_ids[half], track.keypoints[half], track.bbox[half], track.landmarks_world[half])
    res = baseline.solve_baseline(strided, cam_R, K, 15.0)
    assert np.array_equal(res.frame_ids, track.frame_ids[half])
    err = np.linalg.norm(res.joints_world - truth["joints_world"][half], axis=-1).mean()
    err_every = np.linalg.norm(every.joints_world[half] - truth["joints_world"][half], axis=-1).mean()
    assert err < err_every + 0.02
    agree = ((res.contact > 0.5) == (truth["contacts"][half] > 0.5)).mean()
    assert agree > 0.7


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_first_frame_pose_from_the_first_second_equals_the_whole_solve(motion, seed):
    """WHAM's keypoint-only path seeds its first frame with the baseline; one second of the track
    gives the same first-frame pose as the whole track (the pose smoothing spans a few frames)."""
    cam_R = camera_path(motion.n_frames, pan_deg=20.0)
    track, _ = synthesize(motion, cam_R, seed=seed)
    whole = baseline.solve_baseline(track, cam_R, K, 30.0).pose_cam[0]
    first = baseline.first_frame_pose(track, cam_R, K, 30.0)
    assert np.abs(first - whole).max() < 1e-6
