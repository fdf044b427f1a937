"""The camera's own path (issue 27): its shape from the footage's background (camera/translation.py),
its metres from the people's planted feet (world/travel.py), the travelling camera through the
capture, the bake and back.

Part one is synthetic (exact scenes, pixel noise from three seeds: the solve must hold across
input noise, not at one lucky draw). Part two renders a short held-out travelling clip (CMU
007_08, CC0 body, 480×270, the ``moving`` camera: dolly, push-in, rising and falling) and a still
one, captures them with the README defaults and checks the camera path, the world and the bake
against the truth. Thresholds are the measured values plus a margin (docs/motion-quality.md).
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wham_blender.camera import translation
from wham_blender.camera.motion import CameraMotion, angvel_from_rotations

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def synthetic_tracks(centres: np.ndarray, cam_R: np.ndarray, seed: int, noise_px: float = 0.5,
                     epoch: int = 20, n_points: int = 150) -> translation.BackgroundTracks:
    """Corners of a random scene 4–12 m ahead, each followed over an epoch of frames (tracks
    linked across epochs as the tracker links them), projected with ``noise_px`` pixel noise."""
    rng = np.random.default_rng(seed)
    X = rng.uniform([-6, -3, 4], [6, 2, 12], (3 * n_points, 3))
    tracks = translation.BackgroundTracks()
    for t in range(len(centres)):
        first = (t // epoch) % 3
        keys = np.arange(first * n_points, (first + 2) * n_points) % len(X)   # half the corners carry on
        cam = (X[keys] - centres[t]) @ cam_R[t].T
        px = cam[:, :2] / cam[:, 2:] * K[0, 0] + K[:2, 2] + rng.normal(0, noise_px, (len(keys), 2))
        inside = (cam[:, 2] > 0) & (px[:, 0] > 0) & (px[:, 0] < 640) & (px[:, 1] > 0) & (px[:, 1] < 480)
        tracks.add(t, keys[inside], px[inside], K)
    return tracks


def scaled_error(est: np.ndarray, true: np.ndarray) -> float:
    """Largest distance of the best-scaled path from the truth, as a share of the truth's reach."""
    s = float(np.sum(est * true) / np.sum(est * est))
    assert s > 0
    return float(np.linalg.norm(s * est - true, axis=1).max() / np.linalg.norm(true - true[0], axis=1).max())


T = 60
TURN = Rotation.from_euler("y", np.linspace(0, 12, T)[:, None], degrees=True).as_matrix()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_travelling_camera_gives_its_path_up_to_a_scale(seed):
    centres = np.c_[np.linspace(0, 1.2, T), 0.1 * np.sin(np.linspace(0, 3, T)), np.linspace(0, 0.4, T)]
    tracks = synthetic_tracks(centres, TURN, seed)
    # the rotations as a tracker that ignores the travel would give them: off by up to 0.5°
    wobble = Rotation.from_rotvec(np.radians(0.5) * np.c_[np.sin(np.linspace(0, 4, T)), np.zeros(T),
                                                          np.zeros(T)]).as_matrix()
    path = translation.path_from_background(tracks, wobble @ TURN)
    assert not path.still
    # measured over the seeds: 2.9-7.0 % of the 1.27 m reach at worst; the rotations refined with
    # the path err by 0.23-0.48° at worst, against the 0.5° they were given with
    assert scaled_error(path.centres, centres) < 0.10
    err = np.degrees(Rotation.from_matrix(np.swapaxes(path.cam_R, 1, 2) @ TURN).magnitude())
    assert err.max() < 0.5


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_turning_camera_is_kept_still(seed):
    tracks = synthetic_tracks(np.zeros((T, 3)), TURN, seed)
    path = translation.path_from_background(tracks, TURN)
    assert path.still and not np.any(path.centres)
    assert np.array_equal(path.cam_R, TURN)   # its rotations are left as they were
    assert path.info["travel_gain"] < 1.5   # measured 1.0 (the travel explains nothing a turn does not)


def test_a_long_clip_is_solved_on_every_kth_frame():
    """Past max_frames the sparse solves would grow too costly: the path is solved on every k-th
    frame and interpolated, and it still follows the camera."""
    n = 1500
    centres = np.c_[np.linspace(0, 6.0, n), 0.2 * np.sin(np.linspace(0, 6, n)), np.zeros(n)]
    turn = Rotation.from_euler("y", np.linspace(0, 20, n)[:, None], degrees=True).as_matrix()
    path = translation.path_from_background(synthetic_tracks(centres, turn, 0, epoch=40, n_points=60), turn)
    assert path.info["solved_every"] == 2 and not path.still
    assert scaled_error(path.centres, centres) < 0.05   # measured 0.008, in 1.2 s


def test_background_that_does_not_fit_one_scene_keeps_the_camera_still():
    """Tracks on things that move on their own (not masked) do not make a travelling camera."""
    centres = np.c_[np.linspace(0, 1.2, T), np.zeros(T), np.zeros(T)]
    tracks = synthetic_tracks(centres, TURN, 0)
    rng = np.random.default_rng(5)
    for t in range(T):   # as many corners again, each drifting its own way
        tracks.add(t, 10_000 + np.arange(300), rng.uniform(0, 480, (300, 2)) + t * rng.normal(0, 2, (300, 2)), K)
    path = translation.path_from_background(tracks, TURN)
    assert path.still


@pytest.mark.parametrize("seed, drifting", [(0, 60), (1, 24), (2, 28)])
def test_a_background_three_quarters_rigid_still_gives_the_travel(seed, drifting):
    """A travelling camera whose background is 70-75 % rigid (the held-out render `dolly_b` of
    bench/motion_quality.py: 74 %) is still found to travel; the real street clip's crowd leaves
    60-68 % (held still, and the people's feet must confirm a travel too, world/travel.py)."""
    centres = np.c_[np.linspace(0, 1.2, T), np.zeros(T), np.zeros(T)]
    tracks = synthetic_tracks(centres, TURN, seed)
    rng = np.random.default_rng(5 + seed)
    for t in range(T):
        tracks.add(t, 10_000 + np.arange(drifting), rng.uniform(0, 480, (drifting, 2))
                   + t * rng.normal(0, 2, (drifting, 2)), K)
    path = translation.path_from_background(tracks, TURN)
    assert 0.70 <= path.info["inlier_share"] < 0.75     # the scene the test is about (measured 0.715-0.736)
    assert not path.still and scaled_error(path.centres, centres) < 0.05   # measured 0.021-0.028


def test_the_path_travels_with_the_camera_file(tmp_path):
    R = np.repeat(np.eye(3)[None], 5, 0)
    motion = CameraMotion(cam_R=R, cam_angvel=angvel_from_rotations(R, 30.0), source="footage", intrinsics=K,
                          fps=30.0, path_shape=np.arange(15.0).reshape(5, 3), path_cam_R=R, path_intrinsics=2 * K)
    back = CameraMotion.load(motion.save(tmp_path / "camera.npz"))
    for name in ("path_shape", "path_cam_R", "path_intrinsics"):
        np.testing.assert_array_equal(getattr(back, name), getattr(motion, name))


# --------------------------------------------------------------------------------------------
# Rendered held-out footage: the capture, the world and the bake of a travelling camera

bpy = pytest.importorskip("bpy")
torch = pytest.importorskip("torch")

import conftest  # noqa: E402
from bench import motion_quality as mq  # noqa: E402
from wham_blender import pipeline  # noqa: E402
from wham_blender.io import results as results_mod  # noqa: E402
from wham_blender.settings import CaptureSettings  # noqa: E402

TRAVELLING = mq.Clip("t_moving", "007_08", 0.2, 2.2, "moving", 1.5, False, seed=4)


@pytest.fixture(scope="module")
def travelling(tmp_path_factory):
    torch.set_num_threads(2)
    cache = tmp_path_factory.getbasetemp() / "camera_travel"
    mp4, truth_path = mq.render(TRAVELLING, cache, conftest.shared_path("data", "cmu"))
    out = {"truth": results_mod.load(truth_path), "mp4": mp4, "dir": cache}
    # travel off with the foot lock off too: the lock would bend the legs over the path's error, which
    # hides the skating that the camera's missing travel causes (FS 3.0 with it, the path as wrong)
    for key, travel in (("on", True), ("off", False), ("again", True)):
        settings = CaptureSettings(cache_dir=str(cache / "cache"), camera_travel=travel, hands=False, foot_lock=travel)
        out[key] = pipeline.capture(str(mp4), cache / f"{key}.npz", settings)
    return out


def test_the_travelling_camera_is_found_and_fixes_the_world(travelling):
    truth, on, off = travelling["truth"], travelling["on"], travelling["off"]
    q_on, q_off = mq.quality(on, truth), mq.quality(off, truth)
    print("\ntravel on ", {k: round(v, 3) for k, v in q_on.items() if isinstance(v, float)})
    print("travel off", {k: round(v, 3) for k, v in q_off.items() if isinstance(v, float)})
    found = on.info["camera"]["translation"]
    assert found["source"] == "footage+people" and off.info["camera"]["translation"]["source"] == "none"
    assert on.cam_position is not None and np.ptp(on.cam_position, axis=0).max() > 0.5
    # measured with the travel / without: camera path 4.7 / 29 % of its travel, RTE 2.1 / 8.4 %,
    # W-MPJPE100 96 / 692, WA-MPJPE100 65 / 214 mm, foot skating 4.9 / 11.3 mm/frame, the walk's
    # slope 0.02 / 1.7°; the focal length 376 px (estimated; the render's is 400). The floor's tilt
    # was 9.9 / 3.3° from the feet, horizon and bodies alone; with gravity from the background's
    # vertical lines (camera/vertical.py) 1.03 / 0.74°; with the one contact detector's footsteps (issue 27
    # item 2) 0.77°. The baseline's lean away from this side camera undone (world/lean.py, issue 28): the
    # spine's direction 11.3 -> 4.9° off the truth's, MPJPE 87 -> 64 mm, W-MPJPE100 92 -> 91, FS 3.8 -> 3.8.
    assert q_on["cam_path%"] < 7.0 and q_off["cam_path%"] > 3 * q_on["cam_path%"]
    assert q_on["RTE"] < 3.0 < q_off["RTE"]
    # measured W-MPJPE100 91.2, WA-MPJPE100 64.2, FS 3.75 (limits 130 / 85 / 6.5 before the fifth round of issue 28);
    # with the foot lock (world/footlock.py) W-MPJPE100 95.7, WA-MPJPE100 64.3, FS 2.1
    assert q_on["W-MPJPE100"] < 110.0 and q_on["WA-MPJPE100"] < 75.0
    assert q_on["slope_deg"] < 0.5 and q_on["FS"] < 3.0 and q_off["FS"] > 4.5
    assert q_on["tilt_deg"] < 1.5 and on.info["world"]["vertical_lines"]["used"]
    assert q_on["spine_err"] < 7.0 and q_on["MPJPE"] < 75.0     # the body stands up (world/lean.py)
    assert abs(on.intrinsics[0, 0] / truth.intrinsics[0, 0] - 1) < 0.1


def test_a_capture_from_cached_tracks_gets_the_first_capture_s_camera(travelling):
    """The first capture runs the camera during tracking (one decode) and masks what tracking sees
    as it goes; a later one reads the cached tracks: both mask the same boxes (Tracks.masked), so
    they give the same camera, travel and world, bit for bit."""
    first, again = travelling["on"], travelling["again"]
    np.testing.assert_array_equal(first.cam_R, again.cam_R)
    np.testing.assert_array_equal(first.cam_position, again.cam_position)
    for tid, person in first.persons.items():
        np.testing.assert_array_equal(person.trans_world, again.persons[tid].trans_world)


COCO_FROM_SMPL = {5: 16, 6: 17, 7: 18, 8: 19, 9: 20, 10: 21, 11: 1, 12: 2, 13: 4, 14: 5, 15: 7, 16: 8}


def test_the_baked_camera_travels_and_stays_registered_with_the_body(travelling, tmp_path):
    """issue 27, deliverable 3: the animated camera in the .blend and the GLB follows the path,
    and the baked joints seen through it land on the person's 2D keypoints."""
    from bpy_extras.object_utils import world_to_camera_view

    conftest.load_extension()
    from wham_capture.core.capture import bake_file
    from wham_capture.core.scene import coords
    from wham_capture.wham_blender.body import skeleton

    results = travelling["on"]
    blend, glb = tmp_path / "travel.blend", tmp_path / "travel.glb"
    bpy.ops.wm.read_factory_settings(use_empty=True)
    cap = bake_file.bake_results(str(travelling["dir"] / "on.npz"), bake_file.BakeSettings(with_mesh=False))
    scene = bpy.context.scene
    cam, arm = bpy.data.objects[cap.camera_name], bpy.data.objects[cap.armature_names[0]]
    person = results.persons[cap.person_ids[0]] if hasattr(cap, "person_ids") else next(iter(results.persons.values()))
    want_centres = coords.points_to_blender(np.asarray(results.cam_position, np.float64)
                                            - np.array([0.0, cap.ground_height, 0.0]))
    errors, moved = [], []
    for frame in range(0, results.n_frames, 5):
        scene.frame_set(cap.frame_range[0] + frame)
        moved.append(np.array(cam.matrix_world.translation))
        np.testing.assert_allclose(moved[-1], want_centres[frame], atol=1e-4)
        row = int(np.searchsorted(person.frame_ids, frame))
        if row >= len(person.frame_ids) or person.frame_ids[row] != frame:
            continue
        for coco, joint in COCO_FROM_SMPL.items():
            kp = person.keypoints_2d[row, coco]
            if kp[2] < 0.5:
                continue
            ndc = world_to_camera_view(scene, cam, arm.matrix_world @ arm.pose.bones[skeleton.JOINT_NAMES[joint]].head)
            errors.append(np.hypot(ndc.x * results.width - kp[0], (1 - ndc.y) * results.height - kp[1]))
    assert np.ptp(np.array(moved), axis=0).max() > 0.5          # the camera travels in the scene
    box = float(np.median(person.bbox[:, 2])) * 200.0
    # measured: 6.0 px median, 13 px at the 90th percentile, of a 143 px person box
    assert np.median(errors) < 0.06 * box and np.percentile(errors, 90) < 0.12 * box
    # the GLB carries the camera's travel: its node's translation is animated over the clip
    from wham_capture.core.export import export

    export.export_glb(str(glb), cap)
    import json
    import struct

    data = glb.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    gltf = json.loads(data[20:20 + length])
    cams = {i for i, n in enumerate(gltf["nodes"]) if "camera" in n or any(
        "camera" in gltf["nodes"][c] for c in n.get("children", []))}
    paths = {(ch["target"]["node"], ch["target"]["path"]) for a in gltf.get("animations", []) for ch in a["channels"]}
    assert any(node in cams and path == "translation" for node, path in paths), sorted(paths)[:10]
