"""Camera rotation per video frame from the footage.

Conventions (world-to-camera ``cam_R``, WHAM's ``cam_angvel``): see camera/motion.py.

Methods of :func:`estimate_camera`:

- ``static``: identity rotations (zero angular velocity) without looking at the pixels.
- ``footage`` (the default, fast): GFTT corners at keyframes, tracked frame to frame with
  pyramidal Lucas-Kanade and a forward-backward check, people masked out (track boxes and,
  optionally, MediaPipe selfie segmentation); pycolmap's LO-RANSAC homography picks inliers
  between the keyframe and the current frame, and a Kabsch fit on the inlier bearing vectors gives
  the rotation. Matching against the keyframe (not only the previous frame) keeps drift low; a new
  keyframe is taken when too few tracks survive or the view has turned far. Each keyframe link is
  also classified by pycolmap's two-view geometry (PANORAMIC = rotation only, CALIBRATED/PLANAR =
  parallax), reported in ``info``.
- ``colmap``: a full pycolmap reconstruction (SIFT, sequential matching, incremental mapping) for
  clips with real camera translation; also gives camera positions (arbitrary scale).
- ``auto``: ``footage``, switched to ``static`` when the whole clip turns by less than
  ``FootageSettings.static_max_deg``.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from .. import progress as progress_mod
from ..errors import CaptureError, InputError
from ..io.video import iter_frames, probe_video
from .intrinsics import check_intrinsics, default_focal_px, intrinsics_matrix
from .masks import PersonSegmenter, ignore_mask, person_boxes_by_frame, resize_mask
from ..body.rotations import rotation_angles_deg
from .motion import METHODS, CameraMotion, ColmapSettings, angvel_from_rotations, static_motion
from . import vertical
from .translation import BackgroundTracks, path_from_background

# --------------------------------------------------------------------------------------------
# Settings


@dataclass(frozen=True)
class FootageSettings:
    """Choices of the footage tracker (defaults tuned on the synthetic tests and bench/camera.py)."""

    process_width: int = 640          # frames wider than this are downscaled before tracking
    max_corners: int = 400            # GFTT corners per keyframe
    corner_quality: float = 0.005
    corner_min_distance: int = 8
    lk_window: int = 15
    lk_levels: int = 3
    lk_iterations: int = 15
    fb_max_px: float = 0.5            # forward-backward disagreement that rejects a track
    ransac_px: float = 1.0            # homography inlier threshold (pixels of the processed frame)
    ransac_min_trials: int = 100
    min_inliers: int = 30             # below this a frame is "lost" and holds the last rotation
    keyframe_min_tracks: float = 0.5  # new keyframe when fewer than this share of corners survive
    keyframe_max_deg: float = 8.0     # ... or when the view turned this far from the keyframe
    person_margin: float = 0.1        # person boxes are enlarged by this share of their side
    segment_people: bool = False      # also mask people with MediaPipe selfie segmentation
    classify_links: bool = True       # pycolmap two-view classification of each keyframe link
    parallax_check: bool = True       # use pycolmap's relative pose where rotation alone fits badly
    parallax_max_fit: float = 0.8     # ... i.e. where fewer than this share of tracks fit a rotation
    static_max_deg: float = 0.05      # auto: a clip turning less than this in total is static
    max_lost_share: float = 0.5       # more frames than this without a rotation fit is an error
    estimate_focal: bool = False      # self-calibrate the focal length from the rotation, re-solve
    focal_accept_ratio: float = 1.0   # ... using the estimate only when its fit cost is at most this
                                      # share of the given focal's (world.focal: 'clearly better')
    lines_focal_slack: float = 1.1    # ... and within the vanishing points' range (camera/vertical.py) widened
                                      # by this factor (pan15: 399 px in 397-405, the sample 535 in 519-535)
    record_tracks: int = 120          # background corners per keyframe kept for the camera's
                                      # translation (camera/translation.py); 0 = none
    vertical_lines: bool = True       # keep line segments of every few frames: gravity from the
                                      # vertical ones (camera/vertical.py, used by the world stage)

    def validated(self) -> "FootageSettings":
        if self.process_width < 64:
            raise InputError(f"process_width must be at least 64 pixels, got {self.process_width}")
        if self.max_corners < 8 or self.min_inliers < 4:
            raise InputError("max_corners must be ≥ 8 and min_inliers ≥ 4")
        if not 0.0 < self.keyframe_min_tracks < 1.0:
            raise InputError(f"keyframe_min_tracks must lie in (0, 1), got {self.keyframe_min_tracks}")
        if self.ransac_px <= 0 or self.fb_max_px <= 0 or self.keyframe_max_deg <= 0:
            raise InputError("ransac_px, fb_max_px and keyframe_max_deg must be positive")
        return self


# --------------------------------------------------------------------------------------------
# Entry point


def estimate_camera(video_path, intrinsics=None, tracks=None, method: str = "auto", progress=None,
                    start: int = 0, stop: int | None = None,
                    settings: FootageSettings | None = None,
                    colmap_settings: ColmapSettings | None = None, video_info=None,
                    frames=None, live_boxes: dict | None = None) -> CameraMotion:
    """Camera rotation of frames ``start``..``stop`` of ``video_path`` (see the module docstring).

    ``intrinsics`` (3, 3) pixels of the upright frame (default: WHAM's √(W²+H²) focal length);
    ``tracks``: people to mask out (``tracking.Tracks``, or a dict ``{frame: [(x0, y0, x1, y1), ...]}``).
    ``video_info``: the clip's ``io.video.VideoInfo`` when the caller has probed it already.
    ``frames``: ``(index, RGB)`` pairs decoded elsewhere (the capture's one decode) instead of
    reading the clip; ``live_boxes``: a ``{frame: [(x0, y0, x1, y1), ...]}`` dict that is filled
    while the frames arrive (each frame's boxes are in it before the frame is handed over).
    Returns a CameraMotion with one row per frame in the range (row 0 = frame ``start``).
    """
    if method not in METHODS:
        raise InputError(f"camera method '{method}' is not one of {', '.join(METHODS)}")
    path = Path(video_path)
    info = video_info if video_info is not None else probe_video(str(path))
    start, stop = _frame_range(start, stop, int(info.n_frames))
    K = (intrinsics_matrix(info.width, info.height) if intrinsics is None
         else check_intrinsics(intrinsics))
    stamps = getattr(info, "timestamps", None)
    stamps = None if stamps is None or len(stamps) != int(info.n_frames) else np.asarray(stamps, float)[start:stop]
    prog = progress_mod.ensure(progress)
    if method == "static":
        return static_motion(stop - start, info.fps, K, {"method": "static", "start": start},
                             timestamps=stamps)
    boxes = live_boxes if live_boxes is not None else person_boxes_by_frame(tracks)
    if frames is None:
        frames = prefetch(iter_frames(str(path), start, stop, 1))
    if method == "colmap":
        from .colmap import reconstruct_camera

        motion = reconstruct_camera(frames, stop - start, K, info.fps, boxes, start,
                                    colmap_settings or ColmapSettings(), prog)
    else:
        settings = settings or FootageSettings()
        focal_known = intrinsics is not None and not np.isclose(
            K[0, 0], default_focal_px(info.width, info.height), rtol=1e-6)
        if not focal_known and not settings.estimate_focal:
            # WHAM's default focal length is a guess: a rotation that fits badly then says more
            # about the focal length than about parallax, so the parallax check stays off.
            settings = replace(settings, parallax_check=False)
        motion = track_rotations(frames, stop - start, K, info.fps, boxes, settings, prog, start=start)
        motion.info["parallax_check"] = settings.parallax_check
        if motion.info.get("parallax_frames", 0) > 0.2 * motion.n_frames:
            motion.info["advice"] = ("the camera translates (parallax in "
                                     f"{motion.info['parallax_frames']} of {motion.n_frames} frames); "
                                     "method 'colmap' also recovers its path")
        if method == "auto" and motion.path_shape is None and is_static(motion.cam_R, settings.static_max_deg):
            lines = motion.line_segments   # the lines and a focal length they gave stay
            motion = static_motion(motion.n_frames, motion.fps, motion.intrinsics,
                                   dict(motion.info, method="auto", detected_static=True))
            motion.line_segments = lines
    motion.info["start"] = start
    motion.timestamps = stamps
    return motion


def is_static(cam_R: np.ndarray, max_deg: float) -> bool:
    """True when no frame of the clip is turned more than ``max_deg`` from the first one."""
    return bool(len(cam_R) == 0 or rotation_angles_deg(cam_R).max() < max_deg)


# --------------------------------------------------------------------------------------------
# Footage tracker


def track_rotations(frames: Iterable[tuple[int, np.ndarray]], n_frames: int, K: np.ndarray,
                    fps: float, boxes: dict | None = None, settings: FootageSettings = FootageSettings(),
                    progress=None, start: int = 0, masks: dict | None = None) -> CameraMotion:
    """Rotation per frame from ``(index, RGB uint8 (H, W, 3))`` pairs (the 'footage' method).

    ``boxes``: ``{frame index: [(x0, y0, x1, y1), ...]}`` of people to ignore; ``masks``: optional
    ``{frame index: bool (H, W)}`` with True where pixels must be ignored (e.g. a moving object).
    """
    import cv2

    settings = settings.validated()
    prog = progress_mod.ensure(progress)
    tracker = _KeyframeTracker(np.asarray(K, np.float64), settings)
    segmenter = PersonSegmenter() if settings.segment_people else None
    detector = vertical.line_detector() if settings.vertical_lines else None
    lines_cfg = vertical.VerticalSettings()
    rotations, count, lines = [], 0, []
    try:
        for index, rgb in frames:
            gray, scale = _prepare(rgb, settings.process_width, cv2)
            ignore = ignore_mask(gray.shape, (boxes or {}).get(index, ()), scale, settings.person_margin)
            if masks is not None and index in masks:
                ignore |= resize_mask(masks[index], gray.shape, cv2)
            if segmenter is not None:
                ignore |= resize_mask(segmenter.mask(rgb), gray.shape, cv2)
            if detector is not None and vertical.sampled(count, n_frames, lines_cfg):
                seg = vertical.frame_segments(detector, gray, ignore, lines_cfg.min_length * gray.shape[1],
                                              lines_cfg.per_frame)
                lines.append(np.column_stack([np.full(len(seg), count, np.float32), seg / np.float32(scale)]))
            rotations.append(tracker.step(gray, ignore, scale))
            count += 1
            prog.update("camera", count, n_frames)
    finally:
        if segmenter is not None:
            segmenter.close()
    if count == 0:
        raise CaptureError("the clip has no frames in the requested range")
    cam_R = np.stack(rotations)
    lost = len(tracker.info["lost_frames"])
    if count > 1 and lost > settings.max_lost_share * (count - 1):
        raise CaptureError(f"the background could not be tracked in {lost} of {count - 1} frames "
                                f"(too little texture, or people/masks cover the frame); use a gyro log, "
                                f"or method 'static' for a camera on a tripod")
    info = dict(tracker.info, method="footage", n_frames=count, start=start,
                lost_share=round(lost / max(count - 1, 1), 4))
    K = K_default = np.asarray(K, np.float64)
    scale_px = tracker.K[0, 0] / K[0, 0]   # pixels of the tracked (downscaled) frame per pixel of the clip
    # The focal length: the rotation's self-calibration where it fits clearly better and the
    # vanishing points of the footage's lines (camera/vertical.py) allow it; else theirs, where they
    # fix it (a camera that travels or hardly turns; a turning camera that also travels fits a wrong
    # focal length: 3193 px for the lines' 1304 on a real street view)
    segments = np.concatenate(lines).astype(np.float32) if lines else None
    f_lines, info["focal_lines"] = vertical.manhattan_focal(segments, K_default[:2, 2])
    f_small = estimate_focal(tracker.focal_links, tracker.K, tracker.key_gray.shape[1])
    if f_small is None:
        info["focal_estimate_px"] = None   # the clip turns too little to tell
    else:
        f_est = f_small / scale_px
        info["focal_estimate_px"] = round(float(f_est), 2)
        cost_est = focal_fit_cost(tracker.focal_links, tracker.K, f_small)
        cost_used = focal_fit_cost(tracker.focal_links, tracker.K, float(tracker.K[0, 0]))
        info["focal_fit_px2"] = {"estimate": round(cost_est, 4), "used": round(cost_used, 4)}
        accept = settings.estimate_focal and cost_est <= settings.focal_accept_ratio * cost_used
        if accept and f_lines is not None:
            lo, hi = info["focal_lines"]["range_px"]
            if not lo / settings.lines_focal_slack <= f_est <= hi * settings.lines_focal_slack:
                accept = False
                info["focal_rotation_overruled_px"] = round(float(f_est), 2)
        info["focal_estimate_used"] = bool(accept)
        if accept:
            info["focal_method"] = "rotation"
            cam_R = resolve_chain(tracker.records, _K_with_focal(tracker.K, f_small))
            K = _K_with_focal(K, f_est)
        elif abs(f_est / K[0, 0] - 1.0) > 0.15 and not settings.estimate_focal:
            info["advice_focal"] = (f"the footage fits a focal length near {f_est:.0f} px better than the "
                                    f"{K[0, 0]:.0f} px used; give the real focal length, or set "
                                    f"estimate_focal, for accurate rotation")
    if settings.estimate_focal and f_lines is not None and not info.get("focal_estimate_used"):
        f_small = f_lines * scale_px
        info.update(focal_estimate_used=True, focal_method="vanishing points")
        cam_R = resolve_chain(tracker.records, _K_with_focal(tracker.K, f_small))
        K = _K_with_focal(K_default, f_lines)
    # The camera as it turns (above) stands; a travelling alternative — its path up to a scale,
    # the rotations refined with it and the focal length it was found with — goes beside it, and
    # the capture takes it once the people confirm the travel and give it metres (pipeline).
    shape = path_R = path_K = None
    if settings.record_tracks > 0:
        if settings.estimate_focal:
            K_tracked = K_default.copy()
            K_tracked[:2] *= scale_px
            path, f_travel = _travel_with_focal(tracker, settings, K_tracked, f_small, info)
            if f_travel is not None:
                path_K = _K_with_focal(K_default, f_travel / scale_px)
                info["travel_focal"] = "estimated" if f_travel != K_tracked[0, 0] else "default"
        else:   # the tracker's rotations already take the relative pose where parallax shows
            path = path_from_background(tracker.tracks, cam_R, tracker.K)
            path_K = K
        info["translation"] = path.info
        if not path.still:   # rotations or focal the same as the turning camera's are not stored twice
            shape = path.centres
            path_R = None if np.array_equal(path.cam_R, cam_R) else path.cam_R
            path_K = None if np.array_equal(path_K, K) else path_K
    return CameraMotion(cam_R=cam_R, cam_angvel=angvel_from_rotations(cam_R, fps), source="footage",
                        intrinsics=K, fps=float(fps), info=info, path_shape=shape, path_cam_R=path_R,
                        path_intrinsics=path_K if shape is not None else None, background=tracker.tracks,
                        line_segments=segments)


def with_travel(motion: CameraMotion, seen: CameraMotion) -> CameraMotion:
    """``motion`` (e.g. from a gyro log: its rotations are kept as they are) with the travel its
    rotations give along the background tracks of ``seen`` (the footage method on the same frames),
    and ``seen``'s line segments (gravity from the vertical lines where the log has no accelerometer)."""
    if seen.n_frames == motion.n_frames and motion.line_segments is None:
        motion.line_segments = seen.line_segments   # the footage's vertical lines give gravity too
    tracks = getattr(seen, "background", None)
    if tracks is None or len(tracks) == 0 or seen.n_frames != motion.n_frames:
        return motion
    path = path_from_background(tracks, motion.cam_R, joint_steps=0)
    motion.info["translation"] = path.info
    if not path.still:
        motion.path_shape = path.centres
    return motion


def _travel_with_focal(tracker, settings: FootageSettings, K_default: np.ndarray, f_estimate: float | None,
                       info: dict):
    """(path, focal) of the camera's travel while the focal length is being estimated; focal is
    None when the camera is seen to travel with neither focal length.

    A camera that travels fits pure rotations about equally badly at any focal length, so the
    rotation test cannot judge the estimate; the background's tracks with the camera's travel
    can. The default and the estimated focal length are each tried with the parallax-aware
    rotations (the relative pose where a rotation alone fits badly, as the tracker does when the
    focal is known); the estimate is used when the camera is seen to travel with it and it
    explains the tracks clearly better than the default (``focal_accept_ratio``). An estimate the
    rotation test accepted is the only one tried (a wrong focal length makes a turning camera look
    as if it travelled). ``K_default`` and the focal lengths are in pixels of the tracked frame."""
    size = tracker.key_gray.shape[::-1]
    focals = {} if info.get("focal_estimate_used") else {"default": float(K_default[0, 0])}
    if f_estimate is not None:
        focals["estimate"] = float(f_estimate)
    paths = {}
    for name, f in focals.items():
        K_track = _K_with_focal(K_default, f)
        R = resolve_chain(tracker.records, K_track, settings, size)
        paths[name] = (path_from_background(tracker.tracks, R, K_track), R)
    info["focal_travel_fit"] = {name: p.info.get("robust_cost") for name, (p, _) in paths.items()}
    est, default = paths.get("estimate"), paths.get("default")
    if est is not None and not est[0].still and (default is None or default[0].still or (
            est[0].info["robust_cost"] <= settings.focal_accept_ratio * default[0].info["robust_cost"])):
        pick = "estimate"
    elif default is not None and not default[0].still:
        pick = "default"
    else:
        return (default or est)[0], None
    return paths[pick][0], focals[pick]


class _KeyframeTracker:
    """State of the keyframe tracker: corners of the keyframe and where they are now."""

    def __init__(self, K: np.ndarray, settings: FootageSettings):
        import cv2
        import pycolmap

        self.cv2, self.pycolmap, self.s = cv2, pycolmap, settings
        self.K_full = K
        self.K = None                      # intrinsics of the processed (downscaled) frame
        self.key_R = np.eye(3)             # world-to-camera rotation of the keyframe
        self.key_pts = None                # (N, 2) corners in the keyframe
        self.cur_pts = None                # (N, 2) the same corners tracked into the last frame
        self.key_gray = None
        self.prev_gray = None
        self.last_R = np.eye(3)
        self.n_key_corners = 0
        self.ransac = pycolmap.RANSACOptions(max_error=settings.ransac_px)
        self.ransac.min_num_trials = settings.ransac_min_trials
        self.ransac.random_seed = 0
        self.lk = dict(winSize=(settings.lk_window, settings.lk_window), maxLevel=settings.lk_levels,
                       criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, settings.lk_iterations, 0.01))
        self.info = {"keyframes": [], "inliers": [], "lost_frames": [], "link_config": {}, "parallax_frames": 0}
        self.frame = -1
        self.key_frame = 0
        self.records: list[tuple] = []
        self.key_ids = np.zeros(0, np.int64)   # each tracked corner's index in its keyframe
        self.track_keys = np.zeros(0, np.int64)  # ... and its background track (camera/translation.py)
        self.n_track_keys = 0
        self.prev_cur = None
        self.tracks = BackgroundTracks()
        self.focal_links: dict[int, tuple] = {}   # keyframe -> widest-turning link (angle, pk, pc)

    def step(self, gray: np.ndarray, ignore: np.ndarray, scale: float) -> np.ndarray:
        """Rotation (3, 3) of this frame; updates the keyframe when needed."""
        self.frame += 1
        if self.K is None:
            self.K = self.K_full.copy()
            self.K[:2] *= scale
            self.K_inv = np.linalg.inv(self.K)
        if self.key_pts is None:
            self._record(("hold",))
            self._new_keyframe(gray, ignore, self.last_R)
            self.prev_gray = gray
            return self.last_R.copy()
        self._track(gray, ignore)
        R, n_inliers = self._solve()
        if R is None:
            self._record(("hold",))
            self.info["lost_frames"].append(self.frame)
            self.info["inliers"].append(n_inliers)
            self._new_keyframe(gray, ignore, self.last_R)
            self.prev_gray = gray
            return self.last_R.copy()
        self.info["inliers"].append(n_inliers)
        self.last_R = R @ self.key_R
        turned = rotation_angles_deg(R[None])[0]
        if (len(self.key_pts) < self.s.keyframe_min_tracks * self.n_key_corners
                or turned > self.s.keyframe_max_deg):
            self._classify_link(R)
            self._new_keyframe(gray, ignore, self.last_R)
        self.prev_gray = gray
        return self.last_R.copy()

    def _new_keyframe(self, gray, ignore, R_world) -> None:
        mask = np.where(ignore, 0, 255).astype(np.uint8)
        corners = self.cv2.goodFeaturesToTrack(gray, self.s.max_corners, self.s.corner_quality,
                                               self.s.corner_min_distance, mask=mask, blockSize=7)
        pts = np.zeros((0, 2), np.float32) if corners is None else corners.reshape(-1, 2)
        if len(pts):
            pts = self.cv2.cornerSubPix(gray, pts.reshape(-1, 1, 2).copy(), (5, 5), (-1, -1),
                                        (self.cv2.TERM_CRITERIA_EPS | self.cv2.TERM_CRITERIA_COUNT, 20, 0.01)
                                        ).reshape(-1, 2)
        self.key_pts, self.cur_pts = pts.astype(np.float32), pts.astype(np.float32).copy()
        self.key_ids = np.arange(len(pts))
        self._link_tracks(pts)
        self.n_key_corners = max(len(pts), 1)
        self.key_R, self.key_gray = R_world.copy(), gray
        self.key_frame = self.frame
        self.info["keyframes"].append(self.frame)

    def _track(self, gray, ignore) -> None:
        """Move the tracked corners into ``gray`` (LK with forward-backward check, mask applied)."""
        if len(self.cur_pts) == 0:
            return
        p0 = self.cur_pts.reshape(-1, 1, 2)
        p1, st1, _ = self.cv2.calcOpticalFlowPyrLK(self.prev_gray, gray, p0, None, **self.lk)
        back, st2, _ = self.cv2.calcOpticalFlowPyrLK(gray, self.prev_gray, p1, None, **self.lk)
        p1, back = p1.reshape(-1, 2), back.reshape(-1, 2)
        h, w = gray.shape
        ok = (st1.ravel() == 1) & (st2.ravel() == 1)
        ok &= np.linalg.norm(back - self.cur_pts, axis=1) < self.s.fb_max_px
        ok &= (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
        xi = np.clip(np.round(p1[:, 0]).astype(int), 0, w - 1)
        yi = np.clip(np.round(p1[:, 1]).astype(int), 0, h - 1)
        ok &= ~ignore[yi, xi]
        self.key_pts, self.cur_pts, self.key_ids = self.key_pts[ok], p1[ok].astype(np.float32), self.key_ids[ok]
        self.track_keys = self.track_keys[ok]
        self._keep_tracks(np.ones(len(self.key_ids), bool))

    def _link_tracks(self, pts: np.ndarray) -> None:
        """Background tracks across keyframes: a new corner within a pixel of a corner tracked into
        this frame continues that corner's track (so the path's scale carries from one keyframe's
        corners to the next), the others start new tracks."""
        keys = self.n_track_keys + np.arange(len(pts))
        self.n_track_keys += len(pts)
        fresh = np.ones(len(pts), bool)
        if len(pts) and len(self.track_keys) and self.prev_cur is not None:
            d = np.linalg.norm(pts[:, None, :] - self.prev_cur[None, :, :], axis=-1)
            nearest = d.argmin(1)
            close = d[np.arange(len(pts)), nearest] < 1.0
            keys[close] = self.track_keys[nearest[close]]
            fresh = ~close
        self.track_keys = keys
        self._keep_tracks(fresh)

    def _keep_tracks(self, new: np.ndarray) -> None:
        """Where this frame sees the first ``record_tracks`` corners of the keyframe (all of the
        background's tracked corners, parallax included: the translation solve is robust itself);
        ``new``: the corners not recorded in this frame yet."""
        n = self.s.record_tracks
        self.prev_cur = self.cur_pts
        if n > 0:
            keep = (self.key_ids < n) & new
            self.tracks.add(self.frame, self.track_keys[keep], self.cur_pts[keep], self.K)

    def _solve(self) -> tuple[np.ndarray | None, int]:
        """Rotation keyframe → current frame from the tracked corners, and the inlier count."""

        if len(self.key_pts) < self.s.min_inliers:
            return None, int(len(self.key_pts))
        result = self.pycolmap.estimate_homography_matrix(self.key_pts.astype(np.float64),
                                                          self.cur_pts.astype(np.float64), self.ransac)
        if result is None or int(result["num_inliers"]) < self.s.min_inliers:
            return None, 0 if result is None else int(result["num_inliers"])
        inl = np.asarray(result["inlier_mask"], bool)
        R = kabsch_rotation(self.key_pts[inl], self.cur_pts[inl], self.K_inv)
        # With the focal length still to be estimated, a poor rotation fit says nothing about parallax.
        if self.s.parallax_check and not self.s.estimate_focal:
            R_parallax = self._parallax_rotation(R)
            if R_parallax is not None:
                self._record(("fixed", self.key_frame, R_parallax))
                return R_parallax, int(inl.sum())
        self._record(("rot", self.key_frame, self.key_pts.copy(), self.cur_pts.copy(), inl))
        angle = rotation_angles_deg(R[None])[0]
        if angle > self.focal_links.get(self.key_frame, (0.0,))[0] and inl.sum() >= 20:
            self.focal_links[self.key_frame] = (angle, self.key_pts[inl].copy(), self.cur_pts[inl].copy())
        return R, int(inl.sum())

    def _record(self, entry: tuple) -> None:
        """Keep what is needed to re-solve the chain with another focal length (estimate_focal)."""
        if self.s.estimate_focal:
            self.records.append(entry)

    def _parallax_rotation(self, R_rotation_only: np.ndarray) -> np.ndarray | None:
        """The relative-pose rotation when the camera also translates, else None (parallax_rotation)."""
        h, w = self.key_gray.shape
        R = parallax_rotation(R_rotation_only, self.key_pts, self.cur_pts, self.K, (w, h), self.s, self.ransac)
        if R is not None:
            self.info["parallax_frames"] = self.info.get("parallax_frames", 0) + 1
        return R

    def _bearings(self, pts: np.ndarray) -> np.ndarray:
        return _unit_rays(pts, self.K_inv)

    def _classify_link(self, R_rotation_fit: np.ndarray) -> None:
        """pycolmap's two-view classification of the keyframe link (rotation only vs parallax)."""
        if not self.s.classify_links or len(self.key_pts) < 15:
            return
        pc = self.pycolmap
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        h, w = self.key_gray.shape
        cam = pc.Camera(model="PINHOLE", width=w, height=h, params=[fx, fy, cx, cy])
        options = pc.TwoViewGeometryOptions()
        options.ransac.max_error = self.s.ransac_px * 2
        options.ransac.max_num_trials = 500
        options.ransac.random_seed = 0
        n = len(self.key_pts)
        matches = np.c_[np.arange(n), np.arange(n)].astype(np.uint32)
        geometry = pc.estimate_two_view_geometry(cam, self.key_pts.astype(np.float64), cam,
                                                 self.cur_pts.astype(np.float64), matches, options)
        name = _config_name(geometry.config, pc)
        counts = self.info["link_config"]
        counts[name] = counts.get(name, 0) + 1


def rotation_fit_share(R: np.ndarray, p_key: np.ndarray, p_cur: np.ndarray, K: np.ndarray, max_px: float) -> float:
    """Share of tracked corners that a pure rotation R moves to within ``max_px`` pixels."""
    rays = _unit_rays(p_key, np.linalg.inv(K)) @ R.T @ K.T
    pred = rays[:, :2] / rays[:, 2:3]
    return float(np.mean(np.linalg.norm(pred - p_cur, axis=1) < max_px))


def parallax_rotation(R_rotation_only: np.ndarray, p_key: np.ndarray, p_cur: np.ndarray, K: np.ndarray,
                      size: tuple[int, int], s: FootageSettings, ransac) -> np.ndarray | None:
    """The relative-pose rotation when the camera also translates, else None.

    A pure rotation explains nearly every static corner; when it explains fewer than
    ``parallax_max_fit`` of them and pycolmap's relative pose (LO-RANSAC, then refined)
    explains clearly more, the view has parallax and the relative pose's rotation is used.
    """
    import pycolmap as pc

    share = rotation_fit_share(R_rotation_only, p_key, p_cur, K, 2 * s.ransac_px)
    if share >= s.parallax_max_fit:
        return None
    camera = pc.Camera(model="PINHOLE", width=int(size[0]), height=int(size[1]),
                       params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    p1, p2 = np.asarray(p_key, np.float64), np.asarray(p_cur, np.float64)
    result = pc.estimate_relative_pose(camera, p1, camera, p2, ransac)
    if result is None or result["num_inliers"] < max(s.min_inliers, 1.25 * share * len(p1)):
        return None
    pose = result["cam2_from_cam1"]
    try:
        refined = pc.refine_relative_pose(pose, camera, p1, camera, p2,
                                          np.asarray(result["inlier_mask"], bool).reshape(-1, 1))
        if isinstance(refined, dict) and "cam2_from_cam1" in refined:
            pose = refined["cam2_from_cam1"]
    except (TypeError, RuntimeError, ValueError):
        pass  # keep the LO-RANSAC pose
    return np.asarray(pose.rotation.matrix())


def kabsch_rotation(p_key: np.ndarray, p_cur: np.ndarray, K_inv: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) taking the bearings of pixels ``p_key`` (N, 2) onto those of ``p_cur``."""
    from scipy.spatial.transform import Rotation

    rot, _ = Rotation.align_vectors(_unit_rays(p_cur, K_inv), _unit_rays(p_key, K_inv))
    return rot.as_matrix()


def _unit_rays(pts: np.ndarray, K_inv: np.ndarray) -> np.ndarray:
    rays = np.c_[np.asarray(pts, np.float64), np.ones(len(pts))] @ K_inv.T
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _K_with_focal(K: np.ndarray, f: float) -> np.ndarray:
    out = np.array(K, np.float64)
    out[0, 0] = out[1, 1] = f
    return out


def resolve_chain(records: list[tuple], K: np.ndarray, parallax: FootageSettings | None = None,
                  size: tuple[int, int] = (0, 0)) -> np.ndarray:
    """Rebuild the per-frame rotations (T, 3, 3) from the tracker's records with intrinsics K;
    with ``parallax`` (the tracker's settings) a frame whose corners a pure rotation does not
    explain takes the relative pose's rotation, as the tracker does when the focal is known
    (``size``: the tracked frame's width and height)."""
    K_inv = np.linalg.inv(K)
    ransac = None
    if parallax is not None:
        import pycolmap

        ransac = pycolmap.RANSACOptions(max_error=parallax.ransac_px)
        ransac.min_num_trials = parallax.ransac_min_trials
        ransac.random_seed = 0
    out = np.empty((len(records), 3, 3))
    for f, entry in enumerate(records):
        if entry[0] == "hold":
            out[f] = out[f - 1] if f else np.eye(3)
        elif entry[0] == "fixed":
            out[f] = entry[2] @ out[entry[1]]
        else:
            _, key, pk, pc, inl = entry
            R = kabsch_rotation(pk[inl], pc[inl], K_inv)
            if ransac is not None:
                R_parallax = parallax_rotation(R, pk, pc, K, size, parallax, ransac)
                R = R if R_parallax is None else R_parallax
            out[f] = R @ out[key]
    return out


def estimate_focal(links: dict, K: np.ndarray, width: int, max_links: int = 30) -> float | None:
    """Focal length (pixels of the tracked frame) that lets pure rotations explain the tracks best.

    ``links``: the tracker's widest-turning link of each keyframe ``{key: (angle°, pk, pc)}``,
    where perspective makes the focal length observable. Self-calibration of a rotating camera:
    only meaningful when the camera mostly turns. None when no link turns 2° or more.
    """
    from scipy.optimize import minimize_scalar

    chosen = _focal_links(links, max_links)
    if not chosen:
        return None

    def cost(log_f: float) -> float:
        return _links_cost(chosen, K, float(np.exp(log_f)))

    fit = minimize_scalar(cost, bounds=(np.log(0.25 * width), np.log(4.0 * width)), method="bounded",
                          options={"xatol": 1e-4})
    return float(np.exp(fit.x))


def _focal_links(links: dict, max_links: int = 30) -> list:
    return sorted((v for v in links.values() if v[0] >= 2.0), key=lambda v: -v[0])[:max_links]


def _links_cost(chosen: list, K: np.ndarray, f: float) -> float:
    Kf = _K_with_focal(K, f)
    Kf_inv = np.linalg.inv(Kf)
    total = 0.0
    for _, pk, pc in chosen:
        R = kabsch_rotation(pk, pc, Kf_inv)
        rays = _unit_rays(pk, Kf_inv) @ R.T @ Kf.T
        err = np.sum((rays[:, :2] / rays[:, 2:3] - pc) ** 2, axis=1)
        total += float(np.minimum(err, 4.0).mean())
    return total


def focal_fit_cost(links: dict, K: np.ndarray, f: float, max_links: int = 30) -> float:
    """Mean squared (clipped at 2 px) rotation-only reprojection error per turning link, summed,
    with focal length ``f`` (pixels of the tracked frame); 0 when no link turns 2° or more."""
    chosen = _focal_links(links, max_links)
    return _links_cost(chosen, K, f) / max(len(chosen), 1) if chosen else 0.0


def _config_name(config, pycolmap) -> str:
    """Name of a pycolmap TwoViewGeometryConfiguration (the binding may hand back a plain int)."""
    for name, member in pycolmap.TwoViewGeometryConfiguration.__members__.items():
        if int(member) == int(config):
            return name
    return str(config)


def parallax_share(info: dict) -> float:
    """Share of classified keyframe links that pycolmap found to have parallax (translation)."""
    counts = info.get("link_config", {})
    total = sum(counts.values())
    moving = sum(v for k, v in counts.items() if k in ("CALIBRATED", "UNCALIBRATED", "PLANAR"))
    return moving / total if total else 0.0


# --------------------------------------------------------------------------------------------
# Frames


def _prepare(rgb: np.ndarray, max_width: int, cv2) -> tuple[np.ndarray, float]:
    """Grey (H', W') uint8 frame no wider than ``max_width`` and the scale applied."""
    gray = cv2.cvtColor(np.asarray(rgb), cv2.COLOR_RGB2GRAY) if np.ndim(rgb) == 3 else np.asarray(rgb)
    h, w = gray.shape
    if w <= max_width:
        return gray, 1.0
    scale = max_width / w
    size = (max_width, max(1, int(round(h * scale))))
    return cv2.resize(gray, size, interpolation=cv2.INTER_AREA), size[0] / w


def prefetch(items: Iterable, depth: int = 4) -> Iterator:
    """Iterate ``items`` with a reader thread running ahead by up to ``depth`` items.

    Video decoding (OpenCV releases the GIL) then overlaps with tracking on the second core.
    Exceptions of the reader are re-raised in the caller; stopping early ends the reader.
    """
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def reader():
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        q.put(("item", item), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    break
            else:
                q.put(("end", done))
            if hasattr(items, "close"):
                items.close()
        except BaseException as exc:  # handed to the consumer, which re-raises it
            q.put(("error", exc))

    thread = threading.Thread(target=reader, name="wham-frame-reader", daemon=True)
    thread.start()
    try:
        while True:
            kind, value = q.get()
            if kind == "item":
                yield value
            elif kind == "error":
                raise value
            else:
                return
    finally:
        stop.set()
        while thread.is_alive():
            try:
                q.get_nowait()
            except queue.Empty:
                thread.join(timeout=0.05)


def _frame_range(start, stop, n_frames: int) -> tuple[int, int]:
    start = int(start or 0)
    stop = n_frames if stop is None else min(int(stop), n_frames)
    if start < 0 or start >= stop:
        raise InputError(f"frame range {start}..{stop} is empty (the clip has {n_frames} frames)")
    return start, stop
