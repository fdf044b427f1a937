"""Camera invariance on real footage: one walker seen through a still and a turning virtual camera.

The street clip of ``../shared/data/real/`` (1280×720, 50 fps, a handheld camera in a busy
street) is seen twice through an 880×600 virtual camera at the real one's place: once held
still, once turning 8° about the vertical over the clip (yaw −4° → +4°; each frame warped by the
rotation's homography K R K⁻¹ with a focal length of FOCAL_PX, near the clip's self-calibrated
1800–1900 px). Both views see the same walker, so one world path should come out of both, up to
the rigid transform between their worlds (each world starts at its first camera). The table gives, per setting, the RMS distance
of the two pelvis paths after the best rigid alignment (yaw about the up axis + shift), the path's
span, and each crop's estimated camera travel.

Usage: ``.venv/bin/python -m bench.real_crop [--work DIR]`` (issue 27: goal ≤ 0.3 m RMS).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
STREET = REPO.parent / "shared" / "data" / "real" / "street.avi"
CROP_W, CROP_H = 880, 600
CENTRE = (640.0, 330.0)     # where the virtual camera's axis meets the source frame
FOCAL_PX = 1800.0
STILL_DEG, TURN_DEG = (0.0, 0.0), (-4.0, 4.0)   # yaw of the first and the last frame


def write_view(src: Path, out: Path, yaw_first: float, yaw_last: float) -> Path:
    """``src`` seen by a CROP_W × CROP_H camera at the same centre, turned about its vertical axis
    from ``yaw_first`` to ``yaw_last`` degrees over the clip (still when equal); MJPEG, the
    source's rate."""
    import cv2
    from scipy.spatial.transform import Rotation

    K_src = np.array([[FOCAL_PX, 0, CENTRE[0]], [0, FOCAL_PX, CENTRE[1]], [0, 0, 1.0]])
    K_out = np.array([[FOCAL_PX, 0, CROP_W / 2], [0, FOCAL_PX, CROP_H / 2], [0, 0, 1.0]])
    cap = cv2.VideoCapture(str(src))
    n, fps = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), cap.get(cv2.CAP_PROP_FPS)
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"MJPG"), fps, (CROP_W, CROP_H))
    try:
        for i in range(n):
            ok, frame = cap.read()
            if not ok:
                break
            yaw = yaw_first + (yaw_last - yaw_first) * i / max(n - 1, 1)
            R = Rotation.from_euler("y", yaw, degrees=True).as_matrix()   # source camera → view
            H = K_out @ R @ np.linalg.inv(K_src)
            writer.write(cv2.warpPerspective(frame, H, (CROP_W, CROP_H), flags=cv2.INTER_LINEAR))
    finally:
        cap.release()
        writer.release()
    return out


def aligned_rms(a: np.ndarray, b: np.ndarray) -> float:
    """RMS distance (m) of y-up paths a, b (N, 3) after turning b about y and shifting it onto a."""
    ca, cb = a.mean(0), b.mean(0)
    pa, pb = a - ca, b - cb
    h = pb[:, [0, 2]].T @ pa[:, [0, 2]]
    u, _, vt = np.linalg.svd(h)
    r2 = (u @ vt).T
    if np.linalg.det(r2) < 0:
        r2 = (u @ np.diag([1, -1]) @ vt).T
    pb = pb.copy()
    pb[:, [0, 2]] = pb[:, [0, 2]] @ r2.T
    return float(np.sqrt(np.mean(np.sum((pa - pb) ** 2, axis=1))))


def capture_pair(work: Path, **overrides) -> dict:
    """Capture both crops with the README defaults (plus ``overrides``); the paths' disagreement."""
    from wham_blender import pipeline
    from wham_blender.settings import CaptureSettings

    work.mkdir(parents=True, exist_ok=True)
    clips = {}
    for name, yaws in (("still", STILL_DEG), ("turning", TURN_DEG)):
        clip = work / f"{name}.avi"
        clips[name] = clip if clip.is_file() else write_view(STREET, clip, *yaws)
    out = {}
    for name, clip in clips.items():
        settings = CaptureSettings(cache_dir=str(work / "cache"), hands=False, **overrides)
        tag = "-".join(f"{k}={v}" for k, v in sorted(overrides.items())) or "default"
        results = pipeline.capture(str(clip), work / f"{name}-{tag}.npz", settings)
        person = results.persons[max(results.persons, key=lambda k: results.persons[k].n_frames)]
        out[name] = (results, person)
    a, b = out["still"][1], out["turning"][1]
    shared, ia, ib = np.intersect1d(a.frame_ids, b.frame_ids, return_indices=True)
    pa, pb = np.asarray(a.trans_world, np.float64)[ia], np.asarray(b.trans_world, np.float64)[ib]
    span = float(np.ptp(pa[:, [0, 2]], axis=0).max())
    travel = {k: r.info["camera"].get("translation", {}).get("travel_m", 0.0) or 0.0 for k, (r, _) in out.items()}
    return {"frames": int(len(shared)), "rms_m": aligned_rms(pa, pb), "span_m": span, "travel": travel,
            "source": {k: r.info["camera"].get("translation", {}).get("source") for k, (r, _) in out.items()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.real_crop", description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", default="/tmp/real_crop", help="crops and caches go here")
    args = ap.parse_args(argv)
    if not STREET.is_file():
        print(f"error: {STREET} is missing (../shared/data/real/street.avi)", file=sys.stderr)
        return 2
    rows = [("camera travel on (default)", capture_pair(Path(args.work))),
            ("camera travel off", capture_pair(Path(args.work), camera_travel=False))]
    print("| setting | frames | paths RMS apart (m) | path span (m) | travel still / turning (m) | translation |")
    print("|---|---|---|---|---|---|")
    for name, r in rows:
        print(f"| {name} | {r['frames']} | {r['rms_m']:.3f} | {r['span_m']:.2f} | {r['travel']['still']:.2f} / "
              f"{r['travel']['turning']:.2f} | {r['source']['still']} / {r['source']['turning']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
