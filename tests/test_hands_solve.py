"""Finger rotation solve (wham_blender/body/fingers.py) and the results contract's hand arrays.

Synthetic hands are made by the module's own forward kinematics from known angles, turned by a
random hand rotation and given landmark noise; the solve must give the angles back."""
from __future__ import annotations

import json

import numpy as np
import pytest

from wham_blender.body import fingers as fg
from wham_blender.errors import InputError


def _random_hand(side, rng, n=40):
    flex = np.zeros((n, 15))
    spread = np.zeros((n, 15))
    for f in range(5):
        lo = [fg.LIMITS_DEG["thumb" if f == 4 else "finger"][k] for k in range(3)]
        for k in range(3):
            flex[:, f * 3 + k] = np.radians(rng.uniform(0, 0.8 * lo[k][1], n))
        spread[:, f * 3] = np.radians(rng.uniform(0.8 * lo[0][2], 0.8 * lo[0][3], n))
    from scipy.spatial.transform import Rotation
    R = Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix()
    local = fg.compose(side, flex, spread)
    return local, R, fg.hand_fk(side, local, R)


def test_joint_names_are_smplh_order_and_parents_are_the_chain():
    assert fg.HAND_JOINT_NAMES[:3] == ("left_index1", "left_index2", "left_index3")
    assert fg.HAND_JOINT_NAMES[12:15] == ("left_thumb1", "left_thumb2", "left_thumb3")
    assert fg.HAND_JOINT_NAMES[15] == "right_index1" and fg.HAND_JOINT_NAMES[-1] == "right_thumb3"
    assert [n.split("_")[1][:-1] for n in fg.HAND_JOINT_NAMES[:15:3]] == ["index", "middle", "pinky", "ring", "thumb"]
    parents = fg.hand_parents()
    assert len(parents) == 30 and parents[0] == -1 and parents[1] == 0 and parents[2] == 1 and parents[15] == -1


def test_rest_hand_is_the_render_body_hand():
    from bench.render_body import mpfb2_dir
    from bench.render_hands import load_hand_body, rest_template
    from wham_blender.errors import MissingAssetError
    try:
        mpfb2_dir()
    except MissingAssetError as exc:
        pytest.skip(str(exc))
    hb = load_hand_body()
    for side in fg.SIDES:
        assert np.abs(rest_template(hb, side) - fg.rest_hand(side)[1:]).max() < 1e-4
    # palm down in the T-pose, fingers along +x (left) / -x (right), thumb to the front
    assert fg.palm_direction("left")[1] < -0.8 and fg.palm_direction("right")[1] < -0.8
    assert fg.rest_hand("left")[9, 0] > 0.09 and fg.rest_hand("right")[9, 0] < -0.09
    assert fg.rest_hand("left")[4, 2] > 0.05


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("side", fg.SIDES)
def test_solve_recovers_known_finger_angles(side, seed):
    rng = np.random.default_rng(seed)
    local, R, pts = _random_hand(side, rng)
    noisy = pts + rng.normal(0, 0.001, pts.shape)  # 1 mm landmark noise
    flex, spread, R2 = fg.solve_frame_angles(side, noisy, view=None)
    est = fg.compose(side, flex, spread)
    err = fg.angle_errors_deg(est, local)
    # measured: 4.1-4.6° mean, hand rotation 1.2-1.6° over seeds 0-5 and both sides (noise-free: 0.0°)
    assert err.mean() < 5.5, err.mean()
    assert fg.angle_errors_deg(R2, R).mean() < 2.2
    clean = fg.solve_frame_angles(side, pts, view=None)
    assert fg.angle_errors_deg(fg.compose(side, clean[0], clean[1]), local).max() < 0.01


def test_depth_mirrored_segments_are_flipped_back_to_a_curl():
    side = "left"
    flex = np.zeros((1, 15))
    flex[0, 0:3] = np.radians([40, 60, 30])  # index curled
    R = np.eye(3)[None]
    pts = fg.hand_fk(side, fg.compose(side, flex, np.zeros((1, 15))), R)
    # what a single camera may report: the curled index mirrored in depth about its knuckle
    view = fg.palm_direction(side)  # the camera looks along the palm normal (palm away from it)
    bad = pts.copy()
    for i in (6, 7, 8):
        d = bad[0, i] - pts[0, 5]
        bad[0, i] = pts[0, 5] + d - 2 * (d @ view) * view
    f_no, _, _ = fg.solve_frame_angles(side, bad, view=None)
    f_yes, _, _ = fg.solve_frame_angles(side, bad, view=view)
    assert np.degrees(f_no[0, 0]) < -5            # hyperextended without the rule (then clamped)
    assert abs(np.degrees(f_yes[0, 0]) - 40) < 2   # the curl is back
    assert abs(np.degrees(f_yes[0, 1]) - 60) < 2


def test_joint_limits_clamp_impossible_bends():
    side = "right"
    flex = np.zeros((1, 15))
    flex[0, 1] = np.radians(170)  # a PIP folded back on itself
    pts = fg.hand_fk(side, fg.compose(side, flex, np.zeros((1, 15))))
    f, _, _ = fg.solve_frame_angles(side, pts, view=None)
    assert np.degrees(f[0, 1]) <= fg.LIMITS_DEG["finger"][1][1] + 1e-6


def test_low_confidence_holds_the_last_pose_and_fades_to_rest():
    rng = np.random.default_rng(3)
    fps = 30.0
    F = 40
    flex = np.zeros((F, 15))
    flex[:, :12] = np.radians(50)
    pts = fg.hand_fk("left", fg.compose("left", flex, np.zeros((F, 15))))
    conf = np.ones(F)
    conf[10:] = 0.0
    pts[10:] = np.nan  # lost
    local, _, weight = fg.solve_hand("left", pts + rng.normal(0, 0.0005, pts.shape), conf, fps)
    angle = fg.angle_errors_deg(local, np.eye(3))[:, 1]  # the index PIP
    assert abs(angle[9] - 50) < 3
    assert abs(angle[10] - angle[9]) < 5                  # held
    fade = int(fg.HandSolveSettings().fade_s * fps)
    assert angle[10 + fade // 2] == pytest.approx(angle[9] / 2, abs=4)  # half-way to rest
    assert angle[10 + fade] < 0.5 and weight[10 + fade] == 0            # at rest
    assert np.all(np.diff(weight[10:]) <= 1e-9) and weight[5] == 1


def test_smoothing_reduces_frame_to_frame_jitter():
    rng = np.random.default_rng(4)
    F = 60
    flex = np.tile(np.radians(np.linspace(0, 60, F))[:, None], (1, 15))
    clean = fg.hand_fk("right", fg.compose("right", flex, np.zeros((F, 15))))
    noisy = clean + rng.normal(0, 0.002, clean.shape)
    raw = fg.compose("right", *fg.solve_frame_angles("right", noisy, view=None)[:2])
    smooth, _, _ = fg.solve_hand("right", noisy, np.ones(F), 30.0)
    truth = fg.compose("right", flex, np.zeros((F, 15)))
    assert fg.angle_errors_deg(smooth, truth).mean() < fg.angle_errors_deg(raw, truth).mean()


def test_wrists_turn_towards_the_measured_hand():
    F = 5
    pose = np.tile(np.eye(3), (F, 24, 1, 1))
    from scipy.spatial.transform import Rotation
    pose[:, 0] = Rotation.from_euler("x", 180, degrees=True).as_matrix()  # y-up body seen by a y-down camera
    wrist = Rotation.from_euler("z", 35, degrees=True).as_matrix()
    glob = pose[:, 0]  # every joint above the wrist has identity local rotations
    hand = np.stack([glob @ wrist, glob], axis=1)  # left turned 35°, right at rest
    out = fg.refine_wrists(pose, hand, np.array([[1.0, 1.0]] * 4 + [[0.5, 0.0]]))
    assert fg.angle_errors_deg(out[:4, 20], wrist).max() < 1e-6
    assert fg.angle_errors_deg(out[4, 20], np.eye(3)) == pytest.approx(17.5, abs=1e-6)  # half weight
    assert fg.angle_errors_deg(out[:, 21], np.eye(3)).max() < 1e-6
    # an impossible wrist (beyond the limit) is left alone
    far = np.stack([glob @ Rotation.from_euler("z", 150, degrees=True).as_matrix(), glob], axis=1)
    assert fg.angle_errors_deg(fg.refine_wrists(pose, far, np.ones((F, 2)))[:, 20], np.eye(3)).max() < 1e-6


def test_solve_refuses_an_unknown_side():
    with pytest.raises(ValueError, match="side"):
        fg.rest_hand("middle")


# --- the results contract -------------------------------------------------------------------

def _results(F=6, hands=True):
    from wham_blender.io.results import PersonResult, Results
    eye = np.tile(np.eye(3, dtype=np.float32), (F, 24, 1, 1))
    p = PersonResult(track_id=0, frame_ids=np.arange(F), pose_cam=eye, pose_world=eye,
                     betas=np.zeros((F, 10), np.float32), trans_cam=np.zeros((F, 3), np.float32),
                     trans_world=np.zeros((F, 3), np.float32), contact=np.zeros((F, 4), np.float32))
    if hands:
        p.pose_hands = np.tile(np.eye(3, dtype=np.float32), (F, 30, 1, 1))
        p.pose_hands[:, 1] = fg.axis_angle(np.array([0, 0, 1.0]), 0.5)
        p.hand_confidence = np.full((F, 2), 0.9, np.float32)
    return Results(fps=30.0, n_frames=F, width=64, height=48, intrinsics=np.eye(3, dtype=np.float32),
                   cam_R=np.tile(np.eye(3, dtype=np.float32), (F, 1, 1)), cam_angvel=np.zeros((F, 6), np.float32),
                   camera_source="static", persons={0: p})


def test_results_round_trip_pose_hands_and_confidence(tmp_path):
    from wham_blender.io import results
    assert results.SCHEMA_VERSION == 2
    r = _results()
    r.save(tmp_path / "r.npz")
    back = results.load(tmp_path / "r.npz")
    assert np.allclose(back.persons[0].pose_hands, r.persons[0].pose_hands)
    assert back.persons[0].hand_confidence.shape == (6, 2)
    assert json.loads(str(np.load(tmp_path / "r.npz")["meta"]))["schema_version"] == 2


def test_version_1_files_without_hands_still_load(tmp_path):
    from wham_blender.io import results
    r = _results(hands=False)
    r.save(tmp_path / "v1.npz")
    data = dict(np.load(tmp_path / "v1.npz"))
    meta = json.loads(str(data["meta"]))
    meta["schema_version"] = 1
    data["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "v1.npz", **data)
    back = results.load(tmp_path / "v1.npz")
    assert back.persons[0].pose_hands is None and back.persons[0].hand_confidence is None


def test_wrong_hand_shapes_name_the_key(tmp_path):
    r = _results()
    r.persons[0].pose_hands = np.zeros((6, 15, 3, 3), np.float32)
    with pytest.raises(InputError, match="person.0.pose_hands"):
        r.save(tmp_path / "bad.npz")
    r = _results()
    r.persons[0].hand_confidence = np.zeros((5, 2), np.float32)
    with pytest.raises(InputError, match="person.0.hand_confidence"):
        r.save(tmp_path / "bad.npz")


def test_no_hands_flag_round_trips_through_the_flag_table():
    import argparse

    from wham_blender import settings as st
    parser = argparse.ArgumentParser()
    st.add_flags(parser, [st.SOLVE])
    assert st.settings_from_args(parser.parse_args([])).hands is True
    off = st.settings_from_args(parser.parse_args(["--no-hands"]))
    assert off.hands is False
    assert st.to_argv(off, [st.SOLVE]) == ["--no-hands"]
    assert "--no-hands" not in st.to_argv(st.CaptureSettings(), [st.SOLVE])
    fast = st.settings_from_args(parser.parse_args(["--hand-model", "full", "--hand-stride", "2"]))
    assert (fast.hand_model, fast.hand_stride) == ("full", 2)
    assert st.to_argv(fast, [st.SOLVE]) == ["--hand-model", "full", "--hand-stride", "2"]
    with pytest.raises(InputError, match="hand_stride"):
        st.settings_from_args(parser.parse_args(["--hand-stride", "0"]))
    with pytest.raises(InputError, match="hand model"):
        st.CaptureSettings(hand_model="huge").validated()


def test_a_hand_stride_interpolates_the_skipped_rows():
    from wham_blender.people import hands
    with pytest.raises(InputError, match="stride"):
        hands.HandSettings(stride=0)
    F = 7
    p = {"image": np.full((F, 2, 21, 3), np.nan), "world": np.full((F, 2, 21, 3), np.nan), "conf": np.zeros((F, 2))}
    for i in (0, 2, 6):  # rows 1 (between 0 and 2) are filled; 3-5 (a gap longer than the stride) are not
        p["image"][i, 0] = i
        p["world"][i, 0] = 10 * i
        p["conf"][i, 0] = 0.9 if i else 0.7
    hands._interpolate_skipped(p, 2)
    assert np.allclose(p["image"][1, 0], 1.0) and np.allclose(p["world"][1, 0], 10.0) and p["conf"][1, 0] == 0.7
    assert np.isnan(p["world"][4, 0]).all() and p["conf"][4, 0] == 0 and p["conf"][:, 1].sum() == 0
