"""MediaPipe's 2D keypoint noise on the held-out renders, in the terms of the synthetic training noise.

The open WHAM trains on synthetic 2D keypoints (``training/synthetic.keypoint_noise``: per-clip
bias N(0, 1.5 cm), per-frame jitter N(0, 0.8 cm), peaks with p = 0.005 of N(0, 8 cm), metres in the
camera frame before projection; masking p = 0.15). This measures the same quantities on what the
front end really gives: the tracked COCO-17 keypoints of the motion-quality renders
(``bench/motion_quality.py``'s clips, rendered and tracked into ``--cache``) against their exact
truth, each pixel error turned into metres at the person's depth (× depth / focal):

- ``bias``: per clip and joint, the mean error (std over joints, clips and both axes);
- ``jitter``: the error minus its 9-frame running mean (std);
- ``peaks``: share of joint-frames whose error exceeds 3 × the clip's robust jitter (and their size);
- ``masked``: share of truth-visible joint-frames scored < 0.3; ``lost``: truth frames without the track.

Usage: ``.venv/bin/python -m bench.keypoint_noise [--cache /tmp/motion_quality]`` (renders and
tracks are made on first use). Prints one Markdown row per clip and the pooled row.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def measure(tracks, truth) -> dict:
    """The noise quantities (module docstring) of one tracked render against its truth."""
    from scipy.ndimage import uniform_filter1d

    true = truth.persons[min(truth.persons)]
    track = tracks.tracks[tracks.subject_id()]
    frames, ip, it = np.intersect1d(track.frame_ids, true.frame_ids, return_indices=True)
    kp, gt = track.keypoints[ip].astype(np.float64), np.asarray(true.keypoints_2d, np.float64)[it]
    depth = np.asarray(true.trans_cam, np.float64)[it, 2]
    focal = float(truth.intrinsics[0, 0])
    visible = gt[..., 2] > 0.5
    seen = visible & (kp[..., 2] >= 0.3)
    err = (kp[..., :2] - gt[..., :2]) * (depth / focal)[:, None, None]           # metres, (F, 17, 2)
    err = np.where(seen[..., None], err, np.nan)
    bias = np.nanmean(err, axis=0)                                              # (17, 2)
    rest = err - bias
    filled = np.where(np.isnan(rest), 0.0, rest)
    weight = uniform_filter1d(seen.astype(float), 9, axis=0, mode="nearest")
    smooth = uniform_filter1d(filled, 9, axis=0, mode="nearest") / np.maximum(weight, 1e-6)[..., None]
    jitter = rest - smooth
    norm = np.linalg.norm(jitter, axis=-1)
    robust = 1.4826 * np.nanmedian(np.abs(jitter))
    peak = norm > 3 * np.sqrt(2) * robust
    return {"frames": int(len(frames)), "bias": bias, "jitter": jitter[seen], "robust_jitter": robust,
            "peak_share": float(np.nanmean(peak[seen])), "peak_size": float(np.nanmedian(norm[peak])) if peak.any() else 0.0,
            "masked": float(1 - seen[visible].mean()), "lost": float(1 - len(frames) / max(len(true.frame_ids), 1))}


def main(argv=None) -> int:
    from bench.motion_quality import CLIPS, render
    from wham_blender import pipeline
    from wham_blender.io import results as results_mod
    from wham_blender.settings import CaptureSettings

    ap = argparse.ArgumentParser(prog="python -m bench.keypoint_noise", description=__doc__.splitlines()[0])
    ap.add_argument("--cache", default="/tmp/motion_quality")
    args = ap.parse_args(argv)
    cache = Path(args.cache)
    rows = []
    print("| clip | frames | bias std (cm) | jitter std (cm) | robust jitter (cm) | peaks | peak size (cm) | masked | lost |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for clip in CLIPS:
        mp4, truth_path = render(clip, cache)
        truth = results_mod.load(truth_path)
        tracks = pipeline.run_tracking(mp4, CaptureSettings(cache_dir=str(cache / "cache")))
        m = measure(tracks, truth)
        rows.append(m)
        print(f"| {clip.name} | {m['frames']} | {100 * np.nanstd(m['bias']):.2f} | {100 * np.nanstd(m['jitter']):.2f} | "
              f"{100 * m['robust_jitter']:.2f} | {100 * m['peak_share']:.1f} % | {100 * m['peak_size']:.1f} | "
              f"{100 * m['masked']:.1f} % | {100 * m['lost']:.1f} % |")
    bias = np.concatenate([r["bias"].ravel() for r in rows])
    jit = np.concatenate([r["jitter"].ravel() for r in rows])
    print(f"| **all** | {sum(r['frames'] for r in rows)} | {100 * np.nanstd(bias):.2f} | {100 * np.nanstd(jit):.2f} | "
          f"{100 * np.median([r['robust_jitter'] for r in rows]):.2f} | {100 * np.mean([r['peak_share'] for r in rows]):.1f} % | "
          f"{100 * np.median([r['peak_size'] for r in rows]):.1f} | {100 * np.mean([r['masked'] for r in rows]):.1f} % | "
          f"{100 * np.mean([r['lost'] for r in rows]):.1f} % |")
    print("| synthetic training noise | | 1.50 | 0.80 | 0.80 | 0.5 % | 8 (σ) | 15 % (+ limb chains) | 20 % of windows, 1–15 frames |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
