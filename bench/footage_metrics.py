"""Accuracy of the pipeline on rendered footage, measured against the render's truth file.

- :func:`mediapipe_keypoints`: MediaPipe Pose (bundled model, complexity 1) on every frame of a
  clip, as COCO-17 pixels — an independent detector that checks the footage looks human and the
  truth projects where the body is drawn.
- :func:`keypoint_errors`: pixel distance of 2D keypoints to the projected truth.
- :func:`camera_errors`: per-frame camera rotation error (first frames aligned), its median and
  drift (error at the last frame).
- :func:`motion_errors`: MPJPE / PA-MPJPE on camera-frame joints, W-/WA-MPJPE and RTE on world
  joints (wham_blender.metrics definitions) of a solved person against the truth person.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from wham_blender.training import metrics

from wham_blender.body import skeleton
from wham_blender.errors import InputError
from wham_blender.io.results import PersonResult, Results

# MediaPipe Pose landmark index of each COCO-17 keypoint (nose, eyes, ears, shoulders ... ankles).
MEDIAPIPE_TO_COCO = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)
# COCO body keypoints whose definition matches a skeleton joint centre (shoulders ... ankles)
COCO_BODY = tuple(range(5, 17))


def mediapipe_keypoints(video_path: str | Path, static_image_mode: bool = True) -> np.ndarray:
    """COCO-17 keypoints (F, 17, 3) from MediaPipe Pose: x, y pixels and visibility; NaN where no person."""
    import cv2
    import mediapipe as mp

    cap = cv2.VideoCapture(str(video_path))
    if not cap.isOpened():
        raise InputError(f"cannot open video {video_path}")
    out = []
    with mp.solutions.pose.Pose(static_image_mode=static_image_mode, model_complexity=1) as pose:
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            h, w = bgr.shape[:2]
            res = pose.process(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            kp = np.full((17, 3), np.nan)
            if res.pose_landmarks is not None:
                lm = res.pose_landmarks.landmark
                kp = np.array([[lm[i].x * w, lm[i].y * h, lm[i].visibility] for i in MEDIAPIPE_TO_COCO])
            out.append(kp)
    cap.release()
    return np.asarray(out).reshape(-1, 17, 3)


def detection_rate(keypoints: np.ndarray) -> float:
    """Share of frames with a detected person in (F, 17, 3) keypoints (NaN rows = none)."""
    return float(np.mean(np.isfinite(keypoints[:, 0, 0])))


def keypoint_errors(pred: np.ndarray, truth: np.ndarray, joints=COCO_BODY) -> np.ndarray:
    """Pixel errors (F, J) of ``pred`` (F, 17, ≥2) against ``truth`` (F, 17, ≥2); NaN where not detected."""
    if pred.shape[0] != truth.shape[0]:
        raise InputError(f"keypoints: {pred.shape[0]} predicted frames vs {truth.shape[0]} true frames")
    j = list(joints)
    return np.linalg.norm(pred[:, j, :2] - truth[:, j, :2], axis=-1)


def camera_errors(cam_R_pred: np.ndarray, cam_R_true: np.ndarray) -> dict[str, float]:
    """Camera rotation error in degrees: median over frames, drift (last frame), max."""
    err = metrics.camera_rotation_error(cam_R_pred, cam_R_true)
    return {"median_deg": float(np.median(err)), "drift_deg": float(err[-1]), "max_deg": float(err.max())}


def camera_frame_joints(person: PersonResult) -> np.ndarray:
    """Joints (F, 24, 3) in the camera frame from pose_cam, trans_cam and rest_joints."""
    if person.rest_joints is None:
        rest = skeleton.default_rest_joints()
    else:
        rest = np.asarray(person.rest_joints, np.float64)
    return skeleton.forward_kinematics(person.pose_cam, rest, person.trans_cam)[1]


def world_joints(person: PersonResult) -> np.ndarray:
    """World joints (F, 24, 3): joints_world if present, else FK of pose_world at trans_world."""
    if person.joints_world is not None:
        return np.asarray(person.joints_world, np.float64)
    rest = skeleton.default_rest_joints() if person.rest_joints is None else np.asarray(person.rest_joints, np.float64)
    return skeleton.forward_kinematics(person.pose_world, rest, person.trans_world)[1]


def motion_errors(pred: PersonResult, truth: PersonResult) -> dict[str, float]:
    """MPJPE, PA-MPJPE (mm), W-MPJPE100, WA-MPJPE100, W-MPJPE100s (mm; over start frames) and RTE
    (%) over the frames both have."""
    frames, ip, it = np.intersect1d(pred.frame_ids, truth.frame_ids, return_indices=True)
    if len(frames) < 3:
        raise InputError(f"motion errors need ≥ 3 common frames, got {len(frames)}")
    pc, tc = camera_frame_joints(pred)[ip], camera_frame_joints(truth)[it]
    pw, tw = world_joints(pred)[ip], world_joints(truth)[it]
    w, wa = metrics.world_mpjpe(pw, tw)
    return {"frames": int(len(frames)), "MPJPE": float(metrics.mpjpe(pc, tc).mean()),
            "PA-MPJPE": float(metrics.pa_mpjpe(pc, tc).mean()), "W-MPJPE100": float(w.mean()),
            "WA-MPJPE100": float(wa.mean()), "W-MPJPE100s": metrics.world_mpjpe_starts(pw, tw),
            "RTE": float(metrics.rte(np.asarray(pred.trans_world)[ip], np.asarray(truth.trans_world)[it]).mean())}


def footage_report(solved: Results, truth: Results, track_id: int | None = None) -> dict[str, float]:
    """Every end-to-end number for one clip: camera, 2D keypoints of the solved track, motion."""
    if solved.n_frames != truth.n_frames:
        raise InputError(f"solved results have {solved.n_frames} frames, the truth {truth.n_frames}")
    if not solved.persons:
        raise InputError("the solved results hold no person")
    tid = track_id if track_id is not None else max(solved.persons, key=lambda k: solved.persons[k].n_frames)
    pred, true = solved.persons[tid], truth.persons[0]
    report = {f"camera_{k}": v for k, v in camera_errors(solved.cam_R, truth.cam_R).items()}
    if pred.keypoints_2d is not None:
        kp_true = np.asarray(true.keypoints_2d)[pred.frame_ids]
        err = keypoint_errors(np.asarray(pred.keypoints_2d), kp_true)
        report["kp2d_median_px"] = float(np.nanmedian(err))
    report.update(motion_errors(pred, true))
    return report
