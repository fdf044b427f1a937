"""End-to-end accuracy table on rendered held-out clips (longer than the CI tests; minutes).

For each held-out CMU clip and camera variant: render (bench.render_footage), run the whole
pipeline (wham_blender.pipeline.capture) with the render's focal length and with the default
focal guess, and print the camera, 2D-keypoint and motion errors against the truth.

    python -m bench.render_accuracy --clips 007_01 007_03 --variants pan_tilt moving --duration 3 --out out/acc
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from wham_blender import pipeline
from wham_blender.settings import CaptureSettings

from wham_blender.io import results
from wham_blender.training.retarget import HELD_OUT, load_cmu_motion

from . import footage_metrics as fm
from .render_footage import cached_render

COLUMNS = ("camera_median_deg", "camera_drift_deg", "kp2d_median_px", "MPJPE", "PA-MPJPE",
           "W-MPJPE100", "WA-MPJPE100", "RTE")


def evaluate(mp4: Path, truth_path: Path, out_dir: Path, known_focal: bool) -> dict:
    """Capture one rendered clip and score it; returns footage_metrics.footage_report plus timing."""
    truth = results.load(truth_path)
    settings = CaptureSettings(focal_px=float(truth.intrinsics[0, 0]) if known_focal else None)
    t0 = time.monotonic()
    solved = pipeline.capture(mp4, out_dir / f"{mp4.stem}_{'K' if known_focal else 'guess'}.npz", settings)
    report = fm.footage_report(solved, truth)
    report["capture_s"] = time.monotonic() - t0
    report["solver"] = solved.info.get("solver", "?")
    return report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.render_accuracy", description=__doc__.split("\n\n")[0])
    ap.add_argument("--cmu", default=str(Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu"))
    ap.add_argument("--clips", nargs="+", default=["007_01", "007_03", "007_08"])
    ap.add_argument("--variants", nargs="+", default=["pan_tilt", "moving"])
    ap.add_argument("--start", type=float, default=0.0)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--out", default="out/render_accuracy")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for stem in args.clips:
        if stem not in HELD_OUT:
            print(f"skipping {stem}: not a held-out clip (training clips do not measure accuracy)", file=sys.stderr)
            continue
        bvh = Path(args.cmu) / stem[:3] / f"{stem}.bvh"
        length = load_cmu_motion(bvh).n_frames / 30.0
        duration = min(args.duration, length - args.start - 1 / 30.0)  # short clips: use all of them
        for variant in args.variants:
            mp4, truth = cached_render(out, bvh, args.start, duration, variant)
            for known in (True, False):
                report = evaluate(mp4, truth, out, known)
                rows.append({"clip": stem, "variant": variant, "focal": "known" if known else "guessed", **report})
                print(json.dumps(rows[-1]), file=sys.stderr)
    header = "| clip | camera | focal | solver | " + " | ".join(COLUMNS) + " |"
    print(header)
    print("|" + "---|" * (4 + len(COLUMNS)))
    for r in rows:
        print(f"| {r['clip']} | {r['variant']} | {r['focal']} | {r['solver']} | "
              + " | ".join(f"{r[c]:.3g}" for c in COLUMNS) + " |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
