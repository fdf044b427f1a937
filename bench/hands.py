"""Hand benchmark: detection rate, finger joint angle error and cost on rendered clips with truth.

Clips (bench.render_hands): the CC0 body playing the finger program (curl cycle, spread cycle,
fist, wave), seen from the front at 480p and 1080p and from the side at 720p. For each clip the
real capture front end runs (people.tracking with BlazePose, then people.hands with MediaPipe
Hands on the pose-found crops), then the finger solve (body.fingers). Measured per clip and hand:

- detection rate: frames where the hand was found (confidence ≥ the solve's gate), among frames
  where the truth hand is unoccluded and at least 60 px tall (extent of its 21 projected points);
- mean finger joint angle error: geodesic angle between solved and true local rotations of the
  15 joints, averaged over those frames (degrees);
- cost: seconds in people.hands per person-frame (both hands), and the solve's.

Usage::

    python -m bench.hands --out /tmp/hands_bench [--quick]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CLIPS = (  # name, view, width, height, frames, distance
    ("front_480p", "front", 854, 480, 48, 1.6),
    ("side_720p", "side", 1280, 720, 48, 2.2),
    ("front_1080p", "front", 1920, 1080, 32, 2.4),
)
MIN_HAND_PX = 60.0


def render(out_dir: Path, name: str, view: str, width: int, height: int, frames: int, distance: float) -> Path:
    """The clip's MP4 (rendered in a fresh process, once per out_dir)."""
    video = out_dir / f"{name}.mp4"
    if not (video.is_file() and video.with_name(video.stem + "_hands.npz").is_file()):
        subprocess.run([sys.executable, "-m", "bench.render_hands", "--view", view, "--width", str(width),
                        "--height", str(height), "--frames", str(frames), "--distance", str(distance),
                        "--out", str(video)], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                       cwd=Path(__file__).resolve().parent.parent)
    return video


def evaluate(video: Path, settings=None) -> dict:
    """Run tracking, hands and the finger solve on one rendered clip; metrics against its truth."""
    from wham_blender.body import fingers as fg
    from wham_blender.people import hands as hands_mod
    from wham_blender.people import tracking

    truth = np.load(video.with_name(video.stem + "_hands.npz"))
    fps = float(truth["fps"])
    t0, c0 = time.perf_counter(), time.process_time()
    tracks = tracking.track_people(str(video), settings=tracking.TrackingSettings(min_track_frames=8))
    track_s, track_cpu = time.perf_counter() - t0, time.process_time() - c0
    if not tracks.tracks:
        return {"clip": video.stem, "error": "nobody tracked"}
    tid = max(tracks.tracks, key=lambda i: len(tracks.tracks[i]))
    found = hands_mod.detect_hands(str(video), tracks, settings or hands_mod.HandSettings(), track_ids=[tid])
    h = found.hands[tid]
    t1 = time.perf_counter()
    pose_hands, _, weight = fg.solve_hands(h.world, h.confidence, fps)
    solve_s = time.perf_counter() - t1
    n_video = len(truth["visible"])
    frames = np.arange(n_video)  # every frame of the clip: untracked frames count as misses, at rest
    full = np.tile(np.eye(3), (n_video, 30, 1, 1))
    full[h.frame_ids] = pose_hands
    conf = np.zeros((n_video, 2))
    conf[h.frame_ids] = h.confidence
    pose_hands = full
    pts = truth["points_2d"]                                           # (F, 2, 21, 2)
    extent = np.max(pts.max(2) - pts.min(2), axis=-1)                  # (F, 2) px
    eligible = truth["visible"] & (extent >= MIN_HAND_PX)
    detected = conf >= fg.HandSolveSettings().min_confidence
    err = fg.angle_errors_deg(pose_hands.reshape(n_video, 2, 15, 3, 3),
                              truth["pose_hands"].reshape(n_video, 2, 15, 3, 3))  # (F, 2, 15)
    rest_err = fg.angle_errors_deg(np.eye(3), truth["pose_hands"].reshape(n_video, 2, 15, 3, 3))
    tracked = np.zeros(n_video, bool)
    tracked[h.frame_ids] = True
    out = {"clip": video.stem, "view": str(truth["view"]), "frames": n_video, "tracked_frames": int(tracked.sum()),
           "track_s_per_frame": track_s / n_video,
           "track_cpu_s_per_frame": track_cpu / n_video,
           "hands_s_per_person_frame": found.seconds / max(found.person_frames, 1),
           "hands_cpu_s_per_person_frame": found.cpu_seconds / max(found.person_frames, 1),
           "solve_s_per_person_frame": solve_s / max(len(frames), 1), "hands": {}}
    for s, side in enumerate(fg.SIDES):
        e = eligible[:, s]
        if not e.any():
            out["hands"][side] = {"eligible": 0, "extent_px": float(np.median(extent[:, s]))}
            continue
        per_joint = err[e, s].mean(0)
        out["hands"][side] = {
            "eligible": int(e.sum()), "extent_px": float(np.median(extent[e, s])),
            "detection_rate": float(detected[e, s].mean()),
            "detection_rate_tracked": float(detected[e & tracked, s].mean()) if (e & tracked).any() else None,
            "angle_error_deg": float(err[e, s].mean()),
            "angle_error_detected_deg": float(err[e & detected[:, s], s].mean()) if (e & detected[:, s]).any() else None,
            "rest_pose_error_deg": float(rest_err[e, s].mean()),
            "per_finger_deg": {f: float(per_joint[i * 3:(i + 1) * 3].mean()) for i, f in enumerate(fg.FINGERS)},
        }
    out["wrist"] = wrist_errors(video, tracks, tid, truth)
    return out


def wrist_errors(video: Path, tracks, tid: int, truth) -> dict:
    """Hand orientation in the camera (wrist global rotation) of the baseline solve, without and with
    the hands' wrist refinement, against the render's truth: mean geodesic error per side, degrees."""
    from bench.render_hands import HandClip, camera_for, load_hand_body
    from wham_blender import pipeline
    from wham_blender.body import fingers as fg
    from wham_blender.body import skeleton
    from wham_blender.settings import CaptureSettings

    settings = CaptureSettings(camera="static", hands=False, min_track_frames=8)
    camera = pipeline.run_camera(str(video), tracks, settings)
    n = len(truth["visible"])
    cam_R = camera_for(HandClip(str(truth["view"]), 0, 0, n, _DISTANCE[video.stem]), load_hand_body())[1]
    local = truth["local24"]
    glob = np.zeros_like(local)
    for j in range(24):
        glob[:, j] = local[:, j] if skeleton.PARENTS[j] < 0 else glob[:, skeleton.PARENTS[j]] @ local[:, j]
    res = {}
    for refine in (False, True):
        results = pipeline.run_solve(str(video), tracks.select([tid]), camera,
                                     CaptureSettings(camera="static", hands=refine, person=str(tid)))
        p = results.persons[tid]
        g = np.zeros_like(p.pose_cam, dtype=np.float64)
        for j in range(24):
            g[:, j] = p.pose_cam[:, j] if skeleton.PARENTS[j] < 0 else g[:, skeleton.PARENTS[j]] @ p.pose_cam[:, j]
        f = p.frame_ids
        vis = truth["visible"][f]
        errs = []
        for s, side in enumerate(fg.SIDES):
            j = fg.WRIST_OF_SIDE[side]
            e = fg.angle_errors_deg(g[:, j], cam_R[f] @ glob[f, j])
            errs.append(float(e[vis[:, s]].mean()) if vis[:, s].any() else None)
        res["refined" if refine else "body_only"] = errs
    return res


_DISTANCE = {name: dist for name, _, _, _, _, dist in CLIPS}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="folder for the clips and results.json")
    ap.add_argument("--quick", action="store_true", help="only the 480p front clip")
    ap.add_argument("--full", action="store_true", help="MediaPipe's full hand models (model_complexity 1)")
    ap.add_argument("--stride", type=int, default=1, help="run each hand on every N-th frame (HandSettings.stride)")
    a = ap.parse_args(argv)
    from wham_blender.people.hands import HandSettings
    settings = HandSettings(model_complexity=1 if a.full else 0, stride=a.stride)
    out_dir = Path(a.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for clip in CLIPS[:1] if a.quick else CLIPS:
        video = render(out_dir, *clip)
        rows.append(evaluate(video, settings))
        rows[-1]["model_complexity"] = settings.model_complexity
        rows[-1]["stride"] = settings.stride
        print(json.dumps(rows[-1]), flush=True)
    (out_dir / f"results_c{settings.model_complexity}_s{settings.stride}.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
