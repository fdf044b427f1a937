"""Camera rotation from footage (real decoding of a written clip, the real tracker), static
detection, the WHAM angular-velocity encoding, intrinsics and the saved file."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from test_camera_synthetic import make_clip, rotation_errors_deg, write_video
from wham_blender.camera import footage as camera_motion, masks
from wham_blender.camera.motion import CameraMotion, angvel_from_rotations
from wham_blender.camera.footage import estimate_camera
from wham_blender.errors import InputError, MissingAssetError
from wham_blender.camera.intrinsics import intrinsics_matrix


@pytest.fixture(scope="module")
def long_clip():
    return make_clip(n=300, seed=11)


@pytest.fixture(scope="module")
def clip_file(tmp_path_factory):
    clip = make_clip(n=90, seed=2)
    return clip, write_video(clip, tmp_path_factory.mktemp("cam") / "pan.avi")


def test_rotation_accuracy_and_drift_over_300_frames(long_clip):
    """Issue target: median per-frame error ≤ 0.05°, drift ≤ 0.5° over 300 frames (occluder masked)."""
    clip = long_clip
    motion = camera_motion.track_rotations(enumerate(clip.frames), len(clip.frames), clip.K, clip.fps, clip.boxes)
    rel, ab = rotation_errors_deg(motion.cam_R, clip.cam_R)
    assert np.median(rel) <= 0.05
    assert ab.max() <= 0.5
    assert np.allclose(motion.cam_R[0], np.eye(3))
    assert len(motion.info["keyframes"]) >= 2, "a 20° pan must renew the keyframe"
    # rotation only: pycolmap should not call the keyframe links "parallax"
    assert camera_motion.parallax_share(motion.info) < 0.5


def test_estimate_camera_on_a_decoded_video(clip_file):
    clip, path = clip_file
    motion = estimate_camera(path, intrinsics=clip.K, tracks=clip.boxes)
    assert motion.source == "footage" and motion.n_frames == len(clip.frames)
    rel, ab = rotation_errors_deg(motion.cam_R, clip.cam_R)
    assert np.median(rel) <= 0.05 and ab.max() <= 0.5
    assert motion.cam_angvel.shape == (len(clip.frames), 6)


def test_frame_range_gives_rotations_relative_to_its_first_frame(clip_file):
    clip, path = clip_file
    motion = estimate_camera(path, intrinsics=clip.K, tracks=clip.boxes, start=30, stop=60)
    truth = clip.cam_R[30:60] @ clip.cam_R[30].T
    assert motion.n_frames == 30 and motion.info["start"] == 30
    assert rotation_errors_deg(motion.cam_R, truth)[1].max() < 0.1


def test_static_clip_gives_zero_angular_velocity(tmp_path):
    clip = make_clip(n=40, static=True, occluder=True, seed=4)
    path = write_video(clip, tmp_path / "still.avi")
    motion = estimate_camera(path, intrinsics=clip.K, tracks=clip.boxes, method="auto")
    assert motion.source == "static" and motion.info["detected_static"]
    assert np.all(motion.cam_angvel == 0) and np.allclose(motion.cam_R, np.eye(3))
    forced = estimate_camera(path, method="static")
    assert forced.source == "static" and np.all(forced.cam_angvel == 0)


def test_person_boxes_are_ignored():
    """The mask covers the (enlarged) person box, and the masked tracker stays accurate."""
    clip = make_clip(n=40, seed=6)
    masked = camera_motion.track_rotations(enumerate(clip.frames), 40, clip.K, clip.fps, clip.boxes)
    # no corner may be taken inside the box: the box region is ignored at every keyframe
    mask = masks.ignore_mask((360, 640), clip.boxes[0], 1.0, 0.1)
    x0, y0, x1, y1 = clip.boxes[0][0]
    assert mask[int((y0 + y1) / 2), int((x0 + x1) / 2)] and not mask[5, 5]
    assert np.median(rotation_errors_deg(masked.cam_R, clip.cam_R)[0]) <= 0.05


def test_tracks_object_boxes_are_converted():
    from wham_blender.people.tracking import Track, Tracks
    from wham_blender.io.video import VideoInfo

    track = Track(track_id=7, frame_ids=np.array([3, 4]), keypoints=np.zeros((2, 17, 3), np.float32),
                  bbox=np.array([[100.0, 120.0, 0.5], [110.0, 120.0, 0.5]], np.float32))
    tracks = Tracks(video=VideoInfo(path="x.mp4", fps=30.0, n_frames=10, width=640, height=360),
                    tracks={7: track})
    boxes = masks.person_boxes_by_frame(tracks)
    assert boxes[3] == [(50.0, 70.0, 150.0, 170.0)] and 5 not in boxes
    with pytest.raises(InputError):
        masks.person_boxes_by_frame(object())


def test_angvel_encoding_matches_the_spec():
    """6D of R_t R_{t+1}ᵀ (first two rows) − [1,0,0,0,1,0], × fps, last row = row 0."""
    fps = 25.0
    angles = np.radians([0.0, 1.0, 3.0, 3.5])
    R = Rotation.from_euler("y", angles[:, None]).as_matrix().transpose(0, 2, 1)  # world-to-camera
    enc = angvel_from_rotations(R, fps)
    assert enc.shape == (4, 6)
    for t in range(3):
        rel = R[t] @ R[t + 1].T
        d = angles[t + 1] - angles[t]
        assert np.allclose(enc[t], (rel[:2].ravel() - [1, 0, 0, 0, 1, 0]) * fps)
        # rotation about y by d: the small-angle entry (row 0, column 2) is ±sin(d)·fps
        assert np.isclose(abs(enc[t][2]), np.sin(d) * fps)
    assert np.allclose(enc[-1], enc[0])
    assert np.all(angvel_from_rotations(np.repeat(np.eye(3)[None], 5, 0), fps) == 0)
    with pytest.raises(InputError):
        angvel_from_rotations(np.eye(3), fps)


def test_angvel_is_what_the_network_reads():
    """The encoding decodes (Gram–Schmidt on rows, as WHAM does) back to the relative rotation."""
    torch = pytest.importorskip("torch")
    R = Rotation.from_rotvec(np.cumsum(np.random.default_rng(0).normal(0, 0.02, (6, 3)), 0)).as_matrix()
    fps = 30.0
    enc = torch.tensor(angvel_from_rotations(R, fps) / fps + [1, 0, 0, 0, 1, 0])
    a1, a2 = enc[:, :3], enc[:, 3:]
    b1 = torch.nn.functional.normalize(a1, dim=-1)
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    dec = torch.stack([b1, b2, torch.cross(b1, b2, dim=-1)], dim=-2).numpy()
    assert np.allclose(dec[:-1], R[:-1] @ np.swapaxes(R[1:], 1, 2), atol=1e-9)


def test_save_and_load_round_trip(tmp_path, long_clip):
    R = long_clip.cam_R[:10]
    motion = CameraMotion(cam_R=R, cam_angvel=angvel_from_rotations(R, 30.0), source="footage",
                          intrinsics=long_clip.K, fps=30.0, info={"inliers": np.array([1, 2])},
                          cam_position=np.zeros((10, 3)))
    path = motion.save(tmp_path / "cam.npz")
    back = CameraMotion.load(path)
    assert np.allclose(back.cam_R, R) and back.source == "footage" and back.info["inliers"] == [1, 2]
    assert back.cam_position.shape == (10, 3) and back.fps == 30.0
    np.load(path, allow_pickle=False).close()


def test_loading_a_wrong_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, cam_R=np.zeros((2, 3, 3)))
    with pytest.raises(InputError, match="meta"):
        CameraMotion.load(bad)
    with pytest.raises(MissingAssetError):
        CameraMotion.load(tmp_path / "absent.npz")


def test_bad_inputs_raise_and_write_nothing(tmp_path, clip_file):
    _, path = clip_file
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(MissingAssetError):
        estimate_camera(tmp_path / "absent.mp4")
    with pytest.raises(InputError, match="method"):
        estimate_camera(path, method="slam")
    with pytest.raises(InputError, match="empty"):
        estimate_camera(path, start=500)
    with pytest.raises(InputError, match="intrinsics"):
        estimate_camera(path, intrinsics=np.eye(2))
    not_video = tmp_path / "notes.mp4"
    not_video.write_text("hello")
    with pytest.raises(InputError):
        estimate_camera(not_video)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(before + ["notes.mp4"])


def test_intrinsics_variants():
    K = intrinsics_matrix(1280, 720)
    assert np.isclose(K[0, 0], np.hypot(1280, 720)) and K[0, 2] == 640 and K[1, 2] == 360
    assert np.isclose(intrinsics_matrix(1280, 720, focal_px=1000)[1, 1], 1000)
    assert np.isclose(intrinsics_matrix(1920, 1080, focal_mm=24, sensor_width_mm=36)[0, 0], 1280)
    assert np.isclose(intrinsics_matrix(1000, 500, fov_deg=90)[0, 0], 500)
    for kwargs in ({"focal_px": -1}, {"focal_mm": 24}, {"fov_deg": 180}, {"focal_px": 900, "fov_deg": 60},
                   {"sensor_width_mm": 36}):
        with pytest.raises(InputError):
            intrinsics_matrix(1280, 720, **kwargs)
    with pytest.raises(InputError):
        intrinsics_matrix(0, 720)


def test_user_focal_length_reaches_the_motion(clip_file):
    clip, path = clip_file
    K = intrinsics_matrix(640, 360, focal_px=clip.K[0, 0])
    motion = estimate_camera(path, intrinsics=K, stop=10)
    assert np.allclose(motion.intrinsics, K)


def test_focal_length_is_self_calibrated_from_the_rotation():
    """Footage shot at f = 500 px but tracked with WHAM's default √(W²+H²) ≈ 734 px: the
    estimate finds the real focal length, and estimate_focal re-solves the rotations with it."""
    clip = make_clip(n=60, seed=3, focal=500.0)
    default_K = intrinsics_matrix(640, 360)
    plain = camera_motion.track_rotations(enumerate(clip.frames), 60, default_K, clip.fps, clip.boxes)
    assert abs(plain.info["focal_estimate_px"] / 500.0 - 1) < 0.02
    assert "advice_focal" in plain.info
    fixed = camera_motion.track_rotations(enumerate(clip.frames), 60, default_K, clip.fps, clip.boxes,
                                          camera_motion.FootageSettings(estimate_focal=True))
    assert abs(fixed.intrinsics[0, 0] / 500.0 - 1) < 0.02
    rel_plain, ab_plain = rotation_errors_deg(plain.cam_R, clip.cam_R)
    rel, ab = rotation_errors_deg(fixed.cam_R, clip.cam_R)
    assert np.median(rel) <= 0.05 and ab.max() <= 0.5 < ab_plain.max()


def test_no_focal_estimate_without_rotation():
    clip = make_clip(n=20, static=True, seed=4)
    motion = camera_motion.track_rotations(enumerate(clip.frames), 20, clip.K, clip.fps, clip.boxes,
                                           camera_motion.FootageSettings(estimate_focal=True))
    assert motion.info["focal_estimate_px"] is None and np.allclose(motion.intrinsics, clip.K)


def test_hard_footage_blur_jpeg_noise():
    """The spec's 'hard' variant: Gaussian blur σ=1.5, JPEG quality 50, noise σ=6."""
    import cv2

    clip = make_clip(n=60, seed=9, noise=6.0)
    hard = []
    for frame in clip.frames:
        blurred = cv2.GaussianBlur(frame, (0, 0), 1.5)
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(blurred, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 50])
        assert ok
        hard.append(cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB))
    motion = camera_motion.track_rotations(enumerate(hard), 60, clip.K, clip.fps, clip.boxes)
    rel, ab = rotation_errors_deg(motion.cam_R, clip.cam_R)
    assert np.median(rel) <= 0.05 and ab.max() <= 0.5


def test_default_focal_passed_explicitly_counts_as_unknown(clip_file):
    """The pipeline always passes K; WHAM's default focal length still means 'not known'."""
    clip, path = clip_file
    motion = estimate_camera(path, intrinsics=intrinsics_matrix(640, 360), stop=10)
    assert motion.info["parallax_check"] is False
    motion = estimate_camera(path, intrinsics=clip.K * np.array([[1.01, 1, 1], [1, 1.01, 1], [1, 1, 1]]), stop=10)
    assert motion.info["parallax_check"] is True


def test_cancel_stops_tracking_and_the_reader_thread(clip_file):
    import threading

    from wham_blender.errors import CancelledError
    from wham_blender.progress import Progress

    class CancelAfter(Progress):
        def emit(self):
            if self.done >= 5:
                self.cancel()

    _, path = clip_file
    with pytest.raises(CancelledError):
        estimate_camera(path, method="footage", progress=CancelAfter())
    for thread in threading.enumerate():
        if thread.name == "wham-frame-reader":
            thread.join(timeout=2.0)
    assert not any(t.name == "wham-frame-reader" and t.is_alive() for t in threading.enumerate())
