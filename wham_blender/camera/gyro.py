"""Camera rotation from a gyro log: axis mapping, bias, integration, sync to the footage.

Frames and clocks:

- A :class:`GyroLog` holds rates in the **IMU frame**. Gyroflow's orientation string (e.g. ``YxZ``)
  maps them into Gyroflow's camera frame: output axis i is the IMU axis named by letter i,
  negated when the letter is lowercase. Gyroflow's camera frame has x up, y left, z backward
  (out of the back of the camera); ``GYROFLOW_TO_OPENCV`` turns it into the OpenCV camera frame
  (x right, y down, z forward) used by cam_R.
- ``offset`` is the gyro clock minus the video clock: video time ``t`` is gyro time ``t + offset``.
  When it is not given it is found by correlating the per-frame rotation angle of the footage
  (CameraMotion from camera_motion.py) with the gyro's integrated angle over each frame interval,
  which does not depend on the axis mapping.
- The result's cam_R follows camera_motion.py: world-to-camera, world = the first frame's camera.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .motion import CameraMotion, angvel_from_rotations
from ..body.rotations import quaternion_multiply
from ..errors import InputError
from ..io.gyro_formats import check_orientation, read_log
from .intrinsics import check_intrinsics

__all__ = ["InputError", "GyroLog", "InputError", "SyncSettings", "load_gyro_log",
           "camera_from_gyro", "orientation_matrix", "orientation_string", "sync_offset",
           "GYROFLOW_TO_OPENCV"]

# Columns: Gyroflow's x (up), y (left), z (backward) written in OpenCV camera axes.
GYROFLOW_TO_OPENCV = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass
class GyroLog:
    """Gyro samples of one log: time (N,) seconds on the log's clock, rate (N, 3) rad/s, IMU frame."""

    t: np.ndarray
    rate: np.ndarray
    orientation: str = "XYZ"
    source_format: str = "plain"
    path: str = ""
    info: dict = field(default_factory=dict)
    accel: np.ndarray | None = None   # (N, 3) accelerometer in the IMU frame (any unit), when logged

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def sample_rate(self) -> float:
        return float((len(self.t) - 1) / self.duration)

    @property
    def embedded(self) -> bool:
        """True for telemetry recorded by the camera itself (already on the video's clock)."""
        return bool(self.info.get("embedded", False))


@dataclass(frozen=True)
class SyncSettings:
    """Automatic time-offset search."""

    window_s: float = 3.0        # search offsets in center ± window (embedded logs: ± 0.5 s)
    center_s: float = 0.0        # a rough offset to search around (e.g. from the logger's clock)
    coarse_step_s: float = 0.004
    fine_step_s: float = 0.0005
    min_correlation: float = 0.5  # below this the sync is reported as failed


def load_gyro_log(path, units: str | None = None) -> GyroLog:
    """Read a gyro log (.gcsv, Sensor Logger CSV, plain CSV, or a camera file with telemetry).

    ``units`` ('rad/s' or 'deg/s') overrides the rate unit of CSV logs whose header does not say.
    Errors (:class:`InputError`) name the file and line.
    """
    t, rate, orientation, fmt, info = read_log(path, units)
    accel = info.pop("accel", None)
    return GyroLog(t=t, rate=rate, orientation=orientation, source_format=fmt, path=str(path), info=info,
                   accel=accel)


# ------------------------------------------------------------------------- axis mapping


def orientation_matrix(orientation: str) -> np.ndarray:
    """(3, 3) signed permutation A with ``rate_gyroflow = A @ rate_imu`` for a string like ``YxZ``."""
    check_orientation(orientation)
    A = np.zeros((3, 3))
    for row, letter in enumerate(orientation):
        A[row, "xyz".index(letter.lower())] = 1.0 if letter.isupper() else -1.0
    return A


def orientation_string(A: np.ndarray) -> str:
    """Inverse of :func:`orientation_matrix` for a signed permutation matrix."""
    out = ""
    for row in np.asarray(A):
        col = int(np.argmax(np.abs(row)))
        letter = "xyz"[col]
        out += letter.upper() if row[col] > 0 else letter
    return out


def imu_to_camera(orientation: str) -> np.ndarray:
    """(3, 3) rotation taking IMU-frame rates to OpenCV camera-frame rates."""
    return GYROFLOW_TO_OPENCV @ orientation_matrix(orientation)


# ------------------------------------------------------------------------- integration


def integrate(t: np.ndarray, rate_cam: np.ndarray) -> np.ndarray:
    """Camera-to-world orientations (N, 4) quaternions (w, x, y, z) at the samples, q[0] = identity.

    ``rate_cam`` (N, 3) rad/s in the camera frame; the rate between two samples is their mean
    (trapezoid rule), applied on the right (body rates): ``Q_{k+1} = Q_k · Exp(ω dt)``.
    """
    from scipy.spatial.transform import Rotation

    steps = Rotation.from_rotvec(0.5 * (rate_cam[1:] + rate_cam[:-1]) * np.diff(t)[:, None]).as_quat(scalar_first=True)
    q = np.empty((len(t), 4))
    q[0] = (1.0, 0.0, 0.0, 0.0)
    for k, s in enumerate(steps):
        q[k + 1] = quaternion_multiply(q[k], s)
        if k % 256 == 0:
            q[k + 1] /= np.linalg.norm(q[k + 1])
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def rotations_at(log_t: np.ndarray, quats: np.ndarray, times: np.ndarray) -> np.ndarray:
    """World-to-camera (T, 3, 3) at ``times`` (log clock), re-anchored so the first is identity."""
    from scipy.spatial.transform import Rotation, Slerp

    clamped = np.clip(times, log_t[0], log_t[-1])
    c2w = Slerp(log_t, Rotation.from_quat(quats, scalar_first=True))(clamped).as_matrix()
    w2c = np.swapaxes(c2w, 1, 2)
    return w2c @ c2w[0]


# ------------------------------------------------------------------------- sync


def footage_interval_angles(motion: CameraMotion) -> np.ndarray:
    """Rotation angle (T-1,) in radians between consecutive frames of a CameraMotion."""
    R = np.asarray(motion.cam_R, np.float64)
    rel = R[:-1] @ np.swapaxes(R[1:], 1, 2)
    return np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))


def sync_offset(log: GyroLog, frame_times: np.ndarray, footage: CameraMotion,
                settings: SyncSettings = SyncSettings(), window_s: float | None = None) -> tuple[float, float]:
    """Best gyro-minus-video offset (s) and its correlation, from rotation-rate magnitudes.

    For each offset o, the gyro's integrated rate over every frame interval [t_i + o, t_{i+1} + o]
    gives an angle; the offset whose angles correlate best with the footage's is chosen (coarse
    grid, then a fine grid and a parabola through the peak).
    """
    frame_times = np.asarray(frame_times, np.float64)
    target = footage_interval_angles(footage)
    if len(target) < 10:
        raise InputError("automatic gyro sync needs at least 11 frames of footage motion")
    if target.std() < 1e-5:
        raise InputError("the footage shows (almost) no rotation, so the gyro cannot be synced "
                            "to it automatically; give the offset by hand (--gyro-offset)")
    cum = _cumulative_integral(log.t, log.rate)
    window = settings.window_s if window_s is None else window_s
    coarse = settings.center_s + np.arange(-window, window + 1e-12, settings.coarse_step_s)
    score = _offset_scores(log.t, cum, frame_times, target, coarse)
    best = coarse[int(np.nanargmax(score))]
    fine = np.arange(best - 2 * settings.coarse_step_s, best + 2 * settings.coarse_step_s + 1e-12,
                     settings.fine_step_s)
    fine_score = _offset_scores(log.t, cum, frame_times, target, fine)
    i = int(np.nanargmax(fine_score))
    offset = float(fine[i])
    if 0 < i < len(fine) - 1:
        y0, y1, y2 = fine_score[i - 1:i + 2]
        denom = y0 - 2 * y1 + y2
        if denom < 0:
            offset += 0.5 * (y0 - y2) / denom * settings.fine_step_s
    return offset, float(fine_score[i])


def _cumulative_integral(t: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """(N, 3) running integral of the rate vector (trapezoid), 0 at the first sample."""
    inc = 0.5 * (rate[1:] + rate[:-1]) * np.diff(t)[:, None]
    return np.vstack([np.zeros((1, 3)), np.cumsum(inc, axis=0)])


def _offset_scores(t, cum, frame_times, target, offsets, block: int = 2_000_000) -> np.ndarray:
    """Correlation of gyro interval angles with ``target`` (T-1,) for each offset (M,)."""
    scores = np.full(len(offsets), np.nan)
    per = max(1, block // (3 * len(frame_times)))
    tz = target - target.mean()
    tn = np.linalg.norm(tz)
    for s in range(0, len(offsets), per):
        o = offsets[s:s + per]
        times = frame_times[None, :] + o[:, None]                      # (m, T)
        inside = (times[:, 0] >= t[0]) & (times[:, -1] <= t[-1])
        pos = np.stack([np.interp(times, t, cum[:, k]) for k in range(3)], axis=-1)
        ang = np.linalg.norm(np.diff(pos, axis=1), axis=-1)            # (m, T-1)
        az = ang - ang.mean(axis=1, keepdims=True)
        corr = (az @ tz) / (np.linalg.norm(az, axis=1) * tn + 1e-12)
        # offsets whose frames run past the log are allowed but pay for the missing part
        coverage = np.mean((times >= t[0]) & (times <= t[-1]), axis=1)
        scores[s:s + per] = np.where(inside, corr, corr * coverage ** 2)
    return scores


def estimate_orientation(log: GyroLog, frame_times: np.ndarray, footage: CameraMotion,
                         offset: float) -> tuple[str, float]:
    """Gyroflow orientation string that best maps this log onto the footage's rotation, and the
    mean angle (degrees) between the mapped gyro and footage rotation vectors."""
    from scipy.spatial.transform import Rotation

    cum = _cumulative_integral(log.t, log.rate)
    times = np.asarray(frame_times, np.float64) + offset
    pos = np.stack([np.interp(times, log.t, cum[:, k]) for k in range(3)], axis=-1)
    g = np.diff(pos, axis=0)                                            # IMU frame, per interval
    R = np.asarray(footage.cam_R, np.float64)
    f = Rotation.from_matrix(R[:-1] @ np.swapaxes(R[1:], 1, 2)).as_rotvec()  # camera frame
    keep = np.linalg.norm(f, axis=1) > 1e-5
    if keep.sum() < 5:
        raise InputError("too little footage rotation to estimate the IMU orientation")
    fit, _ = Rotation.align_vectors(f[keep], g[keep])
    M = fit.as_matrix()
    best, best_err = None, np.inf
    for candidate in _proper_signed_permutations():
        err = np.linalg.norm(M - GYROFLOW_TO_OPENCV @ candidate)
        if err < best_err:
            best, best_err = candidate, err
    mapped = g[keep] @ (GYROFLOW_TO_OPENCV @ best).T
    cos = np.sum(mapped * f[keep], 1) / (np.linalg.norm(mapped, axis=1) * np.linalg.norm(f[keep], axis=1) + 1e-12)
    return orientation_string(best), float(np.degrees(np.median(np.arccos(np.clip(cos, -1, 1)))))


def _proper_signed_permutations():
    from itertools import permutations, product

    for perm in permutations(range(3)):
        for signs in product((1.0, -1.0), repeat=3):
            A = np.zeros((3, 3))
            for row, (col, sign) in enumerate(zip(perm, signs)):
                A[row, col] = sign
            if np.linalg.det(A) > 0:
                yield A


# ------------------------------------------------------------------------- bias


def estimate_bias(log: GyroLog, window_s: float = 0.5, max_std: float = 0.02) -> np.ndarray:
    """(3,) rad/s: mean rate over the stillest ``window_s`` of the log, or zeros if never still."""
    n = max(3, int(round(window_s * log.sample_rate)))
    if n >= len(log.t):
        return np.zeros(3)
    c = np.vstack([np.zeros((1, 3)), np.cumsum(log.rate, axis=0)])
    c2 = np.vstack([np.zeros((1, 3)), np.cumsum(log.rate ** 2, axis=0)])
    mean = (c[n:] - c[:-n]) / n
    var = np.maximum((c2[n:] - c2[:-n]) / n - mean ** 2, 0.0).sum(axis=1)
    i = int(np.argmin(var))
    return mean[i] if np.sqrt(var[i]) < max_std else np.zeros(3)


def bias_from_footage(log: GyroLog, frame_times: np.ndarray, footage: CameraMotion, offset: float,
                      A_cam: np.ndarray) -> np.ndarray:
    """(3,) rad/s IMU-frame bias: the mean gap between the mapped gyro and the footage's rate."""
    from scipy.spatial.transform import Rotation

    times = np.asarray(frame_times, np.float64) + offset
    cum = _cumulative_integral(log.t, log.rate)
    pos = np.stack([np.interp(times, log.t, cum[:, k]) for k in range(3)], axis=-1)
    R = np.asarray(footage.cam_R, np.float64)
    f = Rotation.from_matrix(R[:-1] @ np.swapaxes(R[1:], 1, 2)).as_rotvec()
    duration = times[-1] - times[0]
    return (pos[-1] - pos[0] - A_cam.T @ f.sum(axis=0)) / duration


# ------------------------------------------------------------------------- entry point


def camera_from_gyro(log: GyroLog, video_info_or_timestamps, fps: float, orientation: str | None = None,
                     offset: float | None = None, footage_motion: CameraMotion | None = None,
                     intrinsics=None, remove_bias: bool = True,
                     sync: SyncSettings = SyncSettings(), start: int = 0,
                     stop: int | None = None) -> CameraMotion:
    """Per-frame camera rotation from ``log`` at the video's frame times.

    ``video_info_or_timestamps``: a ``video.VideoInfo`` (its ``timestamps``), an array (T,) of frame
    times in seconds, or an int frame count (times i / fps). ``orientation``: Gyroflow string,
    ``'auto'`` (fit against ``footage_motion``) or None (the log's own). ``offset``: gyro minus video
    clock in seconds; None syncs against ``footage_motion`` automatically (an embedded camera log
    without footage uses 0). A manual offset always wins. ``start``/``stop`` pick the frame range
    (as in ``estimate_camera``; row 0 is frame ``start``, and ``footage_motion`` covers the range).
    """
    if not fps or fps <= 0:
        raise InputError(f"fps must be positive, got {fps}")
    times = _frame_times(video_info_or_timestamps, fps)
    stop = len(times) if stop is None else min(int(stop), len(times))
    if not 0 <= int(start) < stop - 1:
        raise InputError(f"frame range {start}..{stop} needs at least two of the clip's {len(times)} frames")
    times = times[int(start):stop]
    if footage_motion is not None and footage_motion.n_frames != len(times):
        raise InputError(f"footage motion has {footage_motion.n_frames} frames but the video has {len(times)}")
    info: dict = {"log": Path(log.path).name, "format": log.source_format,
                  "sample_rate_hz": round(log.sample_rate, 2)}
    # 1. clock offset
    if offset is not None:
        offset, info["sync"] = float(offset), "manual"
    elif footage_motion is not None:
        window = 0.5 if log.embedded else sync.window_s
        offset, score = sync_offset(log, times, footage_motion, sync, window_s=window)
        info.update(sync="footage", sync_correlation=round(score, 4))
        if score < sync.min_correlation:
            raise InputError(f"automatic gyro sync failed (best correlation {score:.2f} < "
                                f"{sync.min_correlation}); check that the log belongs to this clip "
                                f"or give the offset by hand")
    elif log.embedded:
        offset, info["sync"] = 0.0, "embedded"
    else:
        raise InputError("the gyro log's time offset is unknown: give it (seconds, gyro minus "
                            "video) or pass the footage's camera motion for automatic sync")
    info["offset_s"] = offset
    _check_coverage(log, times + offset)
    # 2. axis mapping
    if orientation == "auto":
        if footage_motion is None:
            raise InputError("orientation 'auto' needs the footage's camera motion to compare with")
        orientation, err = estimate_orientation(log, times, footage_motion, offset)
        info["orientation_fit_deg"] = round(err, 3)
    orientation = orientation or log.orientation
    check_orientation(orientation)
    A_cam = imu_to_camera(orientation)
    info["orientation"] = orientation
    # 3. bias
    bias = np.zeros(3)
    if remove_bias:
        if footage_motion is not None:
            bias, info["bias_from"] = bias_from_footage(log, times, footage_motion, offset, A_cam), "footage"
        else:
            bias, info["bias_from"] = estimate_bias(log), "still_window"
    info["bias_rad_s"] = [float(b) for b in bias]
    # 4. integrate (only the part of the log the clip needs) and sample at the frames
    keep = (log.t >= times[0] + offset - 1.0) & (log.t <= times[-1] + offset + 1.0)
    t_used = log.t[keep] if keep.sum() >= 2 else log.t
    rate_used = log.rate[keep] if keep.sum() >= 2 else log.rate
    quats = integrate(t_used, (rate_used - bias) @ A_cam.T)
    cam_R = rotations_at(t_used, quats, times + offset)
    if intrinsics is not None:
        K = check_intrinsics(intrinsics)
    elif footage_motion is not None:
        K = np.asarray(footage_motion.intrinsics, np.float64)
    else:
        K = np.eye(3)
        info["intrinsics"] = "unknown (identity); pass intrinsics"
    if log.accel is not None and len(log.accel) == len(log.t):
        info["gravity_cam"] = gravity_in_camera(log, times + offset, A_cam).round(5).tolist()
    return CameraMotion(cam_R=cam_R, cam_angvel=angvel_from_rotations(cam_R, fps), source="gyro",
                        intrinsics=K, fps=float(fps), info=info, timestamps=times)


def gravity_in_camera(log: GyroLog, times: np.ndarray, A_cam: np.ndarray) -> np.ndarray:
    """(T, 3) unit "down" vectors in the OpenCV camera frame at ``times`` (log clock) from the
    accelerometer (which reads the specific force: up, at rest), smoothed over 0.5 s."""
    from scipy.ndimage import uniform_filter1d

    acc = np.asarray(log.accel, np.float64) @ A_cam.T
    rate = max(1, int(round(0.5 * log.sample_rate)))
    acc = uniform_filter1d(acc, rate, axis=0, mode="nearest")
    down = -np.stack([np.interp(times, log.t, acc[:, k]) for k in range(3)], axis=1)
    return down / np.maximum(np.linalg.norm(down, axis=1, keepdims=True), 1e-9)


def _frame_times(video_info_or_timestamps, fps: float) -> np.ndarray:
    value = video_info_or_timestamps
    if isinstance(value, (int, np.integer)):
        return np.arange(int(value)) / float(fps)
    stamps = getattr(value, "timestamps", value)
    n = getattr(value, "n_frames", None)
    stamps = None if stamps is None else np.asarray(stamps, np.float64).ravel()
    if stamps is None or (n is not None and len(stamps) != int(n)):
        if n is None:
            raise InputError("give the video's frame timestamps, a VideoInfo or a frame count")
        return np.arange(int(n)) / float(fps)
    if len(stamps) < 2 or np.any(np.diff(stamps) <= 0):
        raise InputError("frame timestamps must be at least two strictly increasing times")
    return stamps


def _check_coverage(log: GyroLog, needed: np.ndarray) -> None:
    """The log must cover (nearly) the whole clip on its own clock."""
    lo, hi = needed[0], needed[-1]
    covered = max(0.0, min(hi, log.t[-1]) - max(lo, log.t[0]))
    span = max(hi - lo, 1e-9)
    if covered < 0.95 * span:
        raise InputError(f"the gyro log covers {log.t[0]:.2f}–{log.t[-1]:.2f} s of its clock but "
                            f"the clip needs {lo:.2f}–{hi:.2f} s (offset included); the log is too "
                            f"short or the offset is wrong")
