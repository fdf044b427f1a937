"""Retargeting quality and baseline-solver accuracy, printed as Markdown tables.

    .venv/bin/python bench/retarget_baseline.py [--clips 007_01 002_03 ...] [--skip-real]

Table 1, **retargeting** (every CMU clip under ../shared/data/cmu, grouped by subject): time per
clip, limb-bone direction error against the CMU bones (max over frames), foot sliding of the
heel/toe points in frames labelled as contact, the share of frames with some foot in contact,
and the lowest heel/toe height (the floor is at 0).

Table 2, **baseline on synthetic tracks** of the held-out clips (``cmu_retarget.HELD_OUT``,
fixed seeds): tracks built like tests/test_baseline_synthetic.py does (static camera 8 m away,
2 px keypoint noise, 1.5 cm landmark noise, landmarks seen along the ray through the hips as a
crop-based estimator sees them), scored with the paper's metrics (``wham_blender.metrics``),
pooled over all frames; rows are the default settings and one change each.

Table 3, **baseline on real MediaPipe output**: BlazePose (tracking mode) on the rendered clip
tests/data/two_people_cross.mp4, person 0, against the render's truth.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from wham_blender.body import skeleton  # noqa: E402
from wham_blender.io import bvh  # noqa: E402
from wham_blender.solvers import baseline  # noqa: E402
from wham_blender.training import metrics, retarget as cr  # noqa: E402

CMU = REPO.parent / "shared" / "data" / "cmu"
LIMBS = [(1, 4), (4, 7), (7, 10), (2, 5), (5, 8), (8, 11), (16, 18), (18, 20), (20, 22),
         (17, 19), (19, 21), (21, 23), (13, 16), (14, 17), (12, 15)]


def angle_deg(a, b):
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def retarget_row(path: Path) -> dict:
    start = time.perf_counter()
    m = cr.load_cmu_motion(path)
    seconds = time.perf_counter() - start
    clip = bvh.read_bvh(path)
    cmu, _ = cr.cmu_positions(clip)
    cmu = cmu[np.round(np.arange(m.n_frames) / m.fps * clip.fps).astype(int)]
    bone_err = max(angle_deg(m.joints[:, c] - m.joints[:, p], cmu[:, c] - cmu[:, p]).max() for p, c in LIMBS)
    speed = np.linalg.norm(np.diff(m.sites, axis=0), axis=-1)
    planted = m.contacts[1:] > 0.5
    return {"frames": m.n_frames, "seconds": seconds, "bone_err": bone_err,
            "sliding": speed[planted].mean() * 100 if planted.any() else float("nan"),
            "contact": (m.contacts > 0.5).any(axis=1).mean() * 100, "lowest": m.sites[..., 1].min() * 100}


def table_retarget(paths) -> None:
    rows: dict[str, list] = {}
    for p in paths:
        rows.setdefault(p.parent.name, []).append(retarget_row(p))
    print("\n### Retargeting CMU → default skeleton (30 fps)\n")
    print("| subject | clips | frames | ms / clip | max limb-direction error (°) | sliding in contact (cm/frame) "
          "| frames with contact (%) | lowest heel/toe (cm) |")
    print("|---|---|---|---|---|---|---|---|")
    for subject, rs in sorted(rows.items()):
        print(f"| {subject} | {len(rs)} | {sum(r['frames'] for r in rs)} | {1000 * np.mean([r['seconds'] for r in rs]):.0f} "
              f"| {max(r['bone_err'] for r in rs):.2f} | {np.nanmean([r['sliding'] for r in rs]):.2f} "
              f"| {np.mean([r['contact'] for r in rs]):.0f} | {min(r['lowest'] for r in rs):.1f} |")


def score(res, truth) -> dict:
    rest = res.rest_joints.astype(np.float64)
    _, cam = skeleton.forward_kinematics(res.pose_cam, rest)
    glob, world = skeleton.forward_kinematics(res.pose_world, rest, res.trans_world)
    feet = cr.sites_from_joints(world, glob, rest)
    true_cam = truth["joints_cam"] - truth["joints_cam"][:, :1]
    out = metrics.sequence_metrics(cam, true_cam, world, truth["joints_world"], res.trans_world,
                                   truth["joints_world"][:, 0], feet, truth["sites_world"])
    out["trans"] = np.linalg.norm(res.trans_cam - truth["joints_cam"][:, 0], axis=1) * 1000
    out["contact"] = ((res.contact > 0.5) == (truth["contacts"] > 0.5)).mean(axis=1) * 100
    return out


def table_baseline(names) -> None:
    from test_baseline_synthetic import K, camera_path, synthesize

    variants = [("default", baseline.BaselineSettings()),
                ("no velocity reset", baseline.BaselineSettings(velocity_reset=False)),
                ("no smoothing", baseline.BaselineSettings(pose_smoothing_s=0, trans_window_s=0, depth_window_s=0)),
                ("no ray correction", baseline.BaselineSettings(ray_correction=False)),
                ("pure roll-out (anchor 0)", baseline.BaselineSettings(anchor_seconds=0.0))]
    pooled = {v: [] for v, _ in variants}
    frames, seconds = 0, 0.0
    for i, name in enumerate(names):
        m = cr.load_cmu_motion(CMU / name[:3] / f"{name}.bvh")
        cam_R = camera_path(m.n_frames, pan_deg=15.0 if i % 2 else 0.0)
        track, truth = synthesize(m, cam_R, seed=i)
        for label, settings in variants:
            start = time.perf_counter()
            res = baseline.solve_baseline(track, cam_R, K, 30.0, settings)
            if label == "default":
                seconds += time.perf_counter() - start
                frames += m.n_frames
            pooled[label].append(score(res, truth))
    keys = ("MPJPE", "PA-MPJPE", "W-MPJPE100", "WA-MPJPE100", "RTE", "Jitter", "FS", "trans", "contact")
    print(f"\n### Baseline on synthetic tracks of {len(names)} held-out clips "
          f"({frames} frames; {1000 * seconds / frames:.1f} ms per frame, default settings)\n")
    print("| settings | MPJPE mm | PA-MPJPE mm | W-MPJPE100 mm | WA-MPJPE100 mm | RTE % | Jitter 10 m/s³ "
          "| foot sliding mm | pelvis (camera) mm | contact agreement % |")
    print("|---" * 10 + "|")
    for label, _ in variants:
        vals = {k: float(np.concatenate([np.ravel(d[k]) for d in pooled[label]]).mean()) for k in keys}
        print(f"| {label} | " + " | ".join(f"{vals[k]:.1f}" for k in keys) + " |")


def table_real() -> None:
    import cv2

    from wham_blender.people import detection
    from wham_blender.people.tracking import Track

    clip = REPO / "tests" / "data" / "two_people_cross.mp4"
    truth = json.loads(clip.with_suffix(".json").read_text())
    n = truth["n_frames"]
    pose = detection.BlazePose(tracking=True)
    cap = cv2.VideoCapture(str(clip))
    ids, est = [], []
    for i in range(n):
        ok, bgr = cap.read()
        if not ok:
            break
        e = pose.estimate(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        if e is not None:
            ids.append(i)
            est.append(e)
    cap.release()
    pose.close()
    track = Track(0, np.array(ids), np.stack([e.keypoints for e in est]), np.zeros((len(ids), 3), np.float32),
                  np.stack([e.landmarks_world for e in est]), np.stack([e.landmarks_2d for e in est]))
    K = np.array(truth["intrinsics"])
    cam_R = np.tile(np.array(truth["cam_R"]), (n, 1, 1))
    centre = np.tile(np.array(truth["cam_position"]), (n, 1))
    kp = np.array(truth["persons"]["0"]["keypoints"])[ids]
    seen = kp[..., 2] == 2
    depth = np.array(truth["persons"]["0"]["depth"])[ids]
    t = np.array(ids) / truth["fps"]
    true_x = -1.95 + 3.86 * t / ((n - 1) / truth["fps"])
    print(f"\n### Baseline on real MediaPipe output (tests/data/two_people_cross.mp4, person 0, {len(ids)} frames)\n")
    print("| settings | reprojection px (median) | depth error % | path x error cm | path z error cm "
          "| heading error ° | frames with contact % |")
    print("|---|---|---|---|---|---|---|")
    for label, s in (("default", baseline.BaselineSettings()),
                     ("no ray correction", baseline.BaselineSettings(ray_correction=False)),
                     ("no velocity reset", baseline.BaselineSettings(velocity_reset=False))):
        res = baseline.solve_baseline(track, cam_R, K, float(truth["fps"]), s, cam_position=centre)
        glob, joints = skeleton.forward_kinematics(res.pose_cam, res.rest_joints, res.trans_cam)
        uv = np.einsum("ij,fkj->fki", K, cr.coco_from_joints(joints, glob))
        uv = uv[..., :2] / uv[..., 2:]
        front = res.pose_world[:, 0, :, 2]
        heading = np.degrees(np.arctan2(front[:, 0], front[:, 2]))
        print(f"| {label} | {np.median(np.linalg.norm(uv - kp[..., :2], axis=-1)[seen]):.1f} "
              f"| {100 * np.abs(res.trans_cam[:, 2] / depth - 1).mean():.1f} "
              f"| {100 * np.abs(res.trans_world[:, 0] - true_x).mean():.0f} "
              f"| {100 * np.abs(res.trans_world[:, 2] - 0.6).mean():.0f} | {np.abs(heading - 90).mean():.1f} "
              f"| {100 * (res.contact > 0.5).any(axis=1).mean():.0f} |")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", nargs="*", default=list(cr.HELD_OUT), help="held-out clips for table 2")
    parser.add_argument("--skip-retarget", action="store_true")
    parser.add_argument("--skip-real", action="store_true")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(2)
    if not CMU.is_dir():
        print(f"CMU data not found at {CMU}", file=sys.stderr)
        return 1
    if not args.skip_retarget:
        table_retarget(sorted(CMU.glob("*/*.bvh")))
    table_baseline(args.clips)
    if not args.skip_real:
        table_real()
    print(f"\n(baseline defaults: {replace(baseline.BaselineSettings())})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
