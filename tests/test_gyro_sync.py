"""Gyro log → camera rotation: integration, axis mapping, bias and automatic sync, with known truth.

The truth is an angular-velocity function ω(τ) of video time τ in the OpenCV camera frame. A gyro
log samples it on its own clock (gyro time = video time + 0.37 s), in an IMU frame given by a
Gyroflow orientation string, with bias and noise; the footage is rendered from the same truth by
homography warps (tests/test_camera_synthetic.py) and tracked by the real footage estimator.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from test_camera_synthetic import make_clip, rotation_errors_deg
from wham_blender.camera import footage as camera_motion
from wham_blender.camera.motion import static_motion
from wham_blender.camera import gyro
from wham_blender.errors import InputError
from wham_blender.camera.gyro import GyroLog

FPS = 30.0
OFFSET = 0.37
ORIENTATION = "YxZ"
BIAS = np.array([0.004, -0.003, 0.002])


def omega(tau: np.ndarray) -> np.ndarray:
    """Truth angular velocity (N, 3) rad/s in the OpenCV camera frame at video times tau."""
    return np.stack([0.12 * np.sin(2 * np.pi * 0.7 * tau + 0.3),
                     0.25 * np.sin(2 * np.pi * 0.23 * tau) + 0.18 * np.sin(2 * np.pi * 1.1 * tau + 1.0),
                     0.08 * np.sin(2 * np.pi * 0.5 * tau + 2.0)], axis=-1)


def truth_rotations(frame_times: np.ndarray, dt: float = 1e-4) -> np.ndarray:
    """World-to-camera (T, 3, 3), world = frame 0, by fine integration of omega."""
    tau = np.arange(frame_times[0], frame_times[-1] + dt, dt)
    q = gyro.integrate(tau, omega(tau))
    c2w = Rotation.from_quat(q, scalar_first=True)
    from scipy.spatial.transform import Slerp

    c2w_f = Slerp(tau, c2w)(np.clip(frame_times, tau[0], tau[-1])).as_matrix()
    return np.swapaxes(c2w_f, 1, 2) @ c2w_f[0]


def synthetic_log(duration: float, rate_hz: float = 200.0, noise: float = 0.002, seed: int = 0) -> GyroLog:
    """IMU samples on the gyro clock [0, duration]: video time = gyro time − OFFSET."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 1.0 / rate_hz)
    w_cam = omega(t - OFFSET)
    A_cam = gyro.imu_to_camera(ORIENTATION)
    w_imu = w_cam @ A_cam + BIAS + rng.normal(0, noise, w_cam.shape)  # A_cam orthogonal: Aᵀ·w
    return GyroLog(t=t, rate=w_imu, orientation=ORIENTATION, source_format="synthetic")


@pytest.fixture(scope="module")
def scene():
    n = 100
    times = np.arange(n) / FPS
    cam_R = truth_rotations(times)
    clip = make_clip(cam_R=cam_R, fps=FPS, occluder=True, seed=3)
    footage = camera_motion.track_rotations(enumerate(clip.frames), n, clip.K, FPS, clip.boxes)
    log = synthetic_log(n / FPS + 1.5)
    return times, cam_R, clip, footage, log


def test_orientation_string_round_trip_and_mapping():
    for s in ("XYZ", "YxZ", "zYx", "xyz"):
        A = gyro.orientation_matrix(s)
        assert gyro.orientation_string(A) == s
        assert np.allclose(A @ A.T, np.eye(3))
    # 'YxZ': Gyroflow x = IMU y, Gyroflow y = −IMU x, z = z (as telemetry-parser applies it)
    assert np.allclose(gyro.orientation_matrix("YxZ") @ [1.0, 2.0, 3.0], [2.0, -1.0, 3.0])
    assert np.isclose(np.linalg.det(gyro.GYROFLOW_TO_OPENCV), 1.0)


def test_bad_orientation_is_rejected():
    with pytest.raises(gyro.InputError, match="orientation"):
        gyro.orientation_matrix("XXZ")


def test_gyro_with_manual_offset_matches_truth(scene):
    times, cam_R, _, _, log = scene
    motion = gyro.camera_from_gyro(log, times, FPS, offset=OFFSET, intrinsics=np.eye(3))
    assert motion.source == "gyro" and motion.cam_R.shape == (len(times), 3, 3)
    rel, ab = rotation_errors_deg(motion.cam_R, cam_R)
    assert np.median(rel) < 0.05
    # bias estimated from a still window is impossible here (never still): drift is bounded by BIAS
    assert ab.max() < np.degrees(np.linalg.norm(BIAS)) * times[-1] * 1.5 + 0.1
    assert motion.cam_angvel.shape == (len(times), 6)


def test_auto_sync_finds_the_offset_within_one_frame(scene):
    times, cam_R, clip, footage, log = scene
    motion = gyro.camera_from_gyro(log, times, FPS, footage_motion=footage, intrinsics=clip.K)
    assert abs(motion.info["offset_s"] - OFFSET) < 1.0 / FPS
    assert motion.info["sync"] == "footage" and motion.info["sync_correlation"] > 0.9
    rel, ab = rotation_errors_deg(motion.cam_R, cam_R)
    assert np.median(rel) < 0.05 and ab.max() < 0.5
    # the bias was removed using the footage
    assert np.allclose(motion.info["bias_rad_s"], BIAS, atol=1.5e-3)


def test_manual_offset_overrides_sync(scene):
    times, _, clip, footage, log = scene
    motion = gyro.camera_from_gyro(log, times, FPS, offset=0.2, footage_motion=footage, intrinsics=clip.K)
    assert motion.info["offset_s"] == 0.2 and motion.info["sync"] == "manual"


def test_orientation_auto_recovers_the_axis_mapping(scene):
    times, _, clip, footage, log = scene
    unlabeled = GyroLog(t=log.t, rate=log.rate, orientation="XYZ", source_format="plain")
    motion = gyro.camera_from_gyro(unlabeled, times, FPS, orientation="auto", footage_motion=footage)
    assert motion.info["orientation"] == ORIENTATION
    assert motion.info["orientation_fit_deg"] < 5


def test_gyro_angvel_matches_footage_angvel(scene):
    """Both sources give the WHAM encoding the network consumes, and they agree."""
    times, _, clip, footage, log = scene
    motion = gyro.camera_from_gyro(log, times, FPS, footage_motion=footage)
    diff = np.abs(motion.cam_angvel - footage.cam_angvel)
    assert np.median(diff) < np.radians(0.05) * FPS  # 0.05° per frame, in the ×fps encoding
    assert np.abs(footage.cam_angvel).max() > 0.05


def test_unknown_offset_without_footage_is_an_error(scene):
    times, _, _, _, log = scene
    with pytest.raises(InputError, match="offset"):
        gyro.camera_from_gyro(log, times, FPS)


def test_log_not_covering_the_clip_is_an_error(scene):
    times, _, _, _, log = scene
    short = GyroLog(t=log.t[:100], rate=log.rate[:100], orientation=ORIENTATION)
    with pytest.raises(InputError, match="covers"):
        gyro.camera_from_gyro(short, times, FPS, offset=OFFSET)


def test_static_footage_cannot_be_synced(scene):
    times, _, clip, _, log = scene
    still = static_motion(len(times), FPS, clip.K)
    with pytest.raises(InputError, match="no rotation"):
        gyro.camera_from_gyro(log, times, FPS, footage_motion=still)


def test_still_window_bias_estimate():
    t = np.arange(0, 4, 0.005)
    rate = np.tile(BIAS, (len(t), 1)) + np.random.default_rng(1).normal(0, 0.001, (len(t), 3))
    rate[t > 2] += omega(t[t > 2])
    log = GyroLog(t=t, rate=rate)
    assert np.allclose(gyro.estimate_bias(log), BIAS, atol=5e-4)


def test_frame_range_and_search_centre(scene):
    times, cam_R, clip, footage, log = scene
    motion = gyro.camera_from_gyro(log, times, FPS, offset=OFFSET, start=30, stop=90, intrinsics=clip.K)
    assert motion.n_frames == 60
    truth = cam_R[30:90] @ cam_R[30].T
    # no footage and never still: the bias stays in, so the drift is bounded by it
    duration = times[89] - times[30]
    assert rotation_errors_deg(motion.cam_R, truth)[1].max() < np.degrees(np.linalg.norm(BIAS)) * duration * 1.5 + 0.1
    assert np.median(rotation_errors_deg(motion.cam_R, truth)[0]) < 0.05
    # a log that starts 5 s earlier: outside the default ±3 s, found around a rough centre
    shifted = GyroLog(t=log.t + 5.0, rate=log.rate, orientation=ORIENTATION)
    synced = gyro.camera_from_gyro(shifted, times, FPS, footage_motion=footage,
                                   sync=gyro.SyncSettings(center_s=4.0, window_s=2.0))
    assert abs(synced.info["offset_s"] - (OFFSET + 5.0)) < 1.0 / FPS
    with pytest.raises(InputError):
        gyro.camera_from_gyro(log, times, FPS, offset=OFFSET, start=99)


def test_network_trajectory_decoder_consumes_both_sources(scene):
    """Footage and gyro angular velocity feed WHAM's trajectory decoder alike (and differ from a
    static camera), with the network's own input checks."""
    torch = pytest.importorskip("torch")
    from wham_blender.solvers.network_modules import TrajectoryDecoder

    torch.set_num_threads(2)
    torch.manual_seed(0)
    times, _, clip, footage, log = scene
    from_gyro = gyro.camera_from_gyro(log, times, FPS, footage_motion=footage)
    decoder = TrajectoryDecoder().eval()
    f = 8
    context = torch.randn(1, f, 563)
    init_root = torch.tensor([[[1.0, 0, 0, 0, 1, 0]]])
    outs = {}
    for name, angvel in (("footage", footage.cam_angvel), ("gyro", from_gyro.cam_angvel),
                         ("static", np.zeros_like(footage.cam_angvel))):
        with torch.no_grad():
            root, vel = decoder(context, init_root, torch.tensor(angvel[None, :f], dtype=torch.float32))
        assert torch.isfinite(root).all() and torch.isfinite(vel).all()
        outs[name] = root
    moving_vs_static = (outs["footage"] - outs["static"]).abs().max()
    gyro_vs_footage = (outs["footage"] - outs["gyro"]).abs().max()
    assert moving_vs_static > 0
    assert gyro_vs_footage < 0.2 * moving_vs_static
