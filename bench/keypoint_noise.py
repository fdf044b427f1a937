"""MediaPipe's 2D keypoint noise on the held-out renders, beside the synthetic training noise.

The open WHAM trains on synthetic 2D keypoints (``training/synthetic.keypoint_noise``, metres in
the camera frame before projection). This measures what the front end really gives: the tracked
COCO-17 keypoints of the motion-quality renders (``bench/motion_quality.py``'s clips, rendered
and tracked into ``--cache``) against their exact truth, each pixel error turned into metres at
the person's depth (× depth / focal); and the same quantities of the generator's noise, drawn with
the shipped settings and with the library config's, on the held-out walks of subject 007:

- ``bias``: per clip and joint, the mean error (std over joints, clips and both axes);
- ``rest``: the error minus its bias (std), for the legs (knees, ankles) and the other points;
- ``step``: the frame-to-frame change of the error (std), legs and others: what looks like motion;
- ``lag-1``: the error's correlation with itself one frame later (0 for white noise);
- ``peaks``: share of joint-frames whose error, minus its 9-frame running mean, exceeds 3 × the
  clip's robust (1.4826 MAD) jitter;
- ``swaps``: share of frames (ankles ≥ 10 cm apart) whose left ankle is nearer the true right one;
- ``masked``: share of truth-visible joint-frames scored < 0.3; ``lost``: truth frames without the track.

Usage: ``.venv/bin/python -m bench.keypoint_noise [--cache /tmp/motion_quality] [--seeds 4]``
(renders and tracks are made on first use). Prints one Markdown row per clip, the pooled row and
the synthetic rows.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

LEGS = [13, 14, 15, 16]
OTHERS = [j for j in range(17) if j not in LEGS]
HEADER = ("| source | frames | bias (cm) | rest legs / other (cm) | step legs / other (cm) | lag-1 | peaks "
          "| swaps | masked | lost |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")


def stats(err: np.ndarray, seen: np.ndarray, truth_xy: np.ndarray) -> dict:
    """Noise quantities (module docstring) of one clip: err (F, 17, 2) metres, seen (F, 17) bool,
    truth_xy (F, 17, 2) true positions (metres, the same frame as err)."""
    from scipy.ndimage import uniform_filter1d

    err = np.where(seen[..., None], err, np.nan)
    bias = np.nanmean(err, axis=0)                                              # (17, 2)
    rest = err - bias
    step = np.diff(rest, axis=0)
    a, b = rest[1:], rest[:-1]
    both = ~np.isnan(a) & ~np.isnan(b)
    filled = np.where(np.isnan(rest), 0.0, rest)
    weight = uniform_filter1d(seen.astype(float), 9, axis=0, mode="nearest")
    smooth = uniform_filter1d(filled, 9, axis=0, mode="nearest") / np.maximum(weight, 1e-6)[..., None]
    jitter = rest - smooth
    norm = np.linalg.norm(jitter, axis=-1)
    robust = 1.4826 * np.nanmedian(np.abs(jitter))
    peak = norm > 3 * np.sqrt(2) * robust
    seen_xy = truth_xy + np.where(np.isnan(err), 0.0, err)
    apart = np.linalg.norm(truth_xy[:, 15] - truth_xy[:, 16], axis=-1) >= 0.10
    swapped = (np.linalg.norm(seen_xy[:, 15] - truth_xy[:, 16], axis=-1)
               < np.linalg.norm(seen_xy[:, 15] - truth_xy[:, 15], axis=-1))
    usable = apart & seen[:, 15] & seen[:, 16]
    return {"frames": int(len(err)), "bias": bias,
            "rest_legs": rest[:, LEGS], "rest_other": rest[:, OTHERS],
            "step_legs": step[:, LEGS], "step_other": step[:, OTHERS],
            "lag1": float(np.corrcoef(a[both], b[both])[0, 1]),
            "peak_share": float(np.nanmean(np.where(seen, peak, np.nan))),
            "swap_share": float(swapped[usable].mean()) if usable.any() else 0.0}


def row(name: str, parts: list[dict], masked: float, lost: float) -> str:
    """One Markdown row pooling the clips' ``stats``."""
    cat = lambda key: np.concatenate([p[key].ravel() for p in parts])  # noqa: E731
    cm = lambda key: 100 * np.nanstd(cat(key))  # noqa: E731
    return (f"| {name} | {sum(p['frames'] for p in parts)} | {cm('bias'):.2f} | {cm('rest_legs'):.2f} / {cm('rest_other'):.2f} | "
            f"{cm('step_legs'):.2f} / {cm('step_other'):.2f} | {np.mean([p['lag1'] for p in parts]):.2f} | "
            f"{100 * np.mean([p['peak_share'] for p in parts]):.1f} % | {100 * np.mean([p['swap_share'] for p in parts]):.1f} % | "
            f"{100 * masked:.1f} % | {100 * lost:.1f} % |")


def measure(tracks, truth) -> dict:
    """``stats`` of one tracked render against its truth, plus its masked and lost shares."""
    true = truth.persons[min(truth.persons)]
    track = tracks.tracks[tracks.subject_id()]
    frames, ip, it = np.intersect1d(track.frame_ids, true.frame_ids, return_indices=True)
    kp, gt = track.keypoints[ip].astype(np.float64), np.asarray(true.keypoints_2d, np.float64)[it]
    scale = (np.asarray(true.trans_cam, np.float64)[it, 2] / float(truth.intrinsics[0, 0]))[:, None, None]
    visible = gt[..., 2] > 0.5
    seen = visible & (kp[..., 2] >= 0.3)
    out = stats((kp[..., :2] - gt[..., :2]) * scale, seen, gt[..., :2] * scale)
    out.update(masked=float(1 - seen[visible].mean()), lost=float(1 - len(frames) / max(len(true.frame_ids), 1)))
    return out


def synthetic(settings, seeds: int, clips=("007_01", "007_03", "007_05", "007_08")) -> tuple[list[dict], float]:
    """``stats`` of the generator's keypoint noise and its masked share on held-out walks, seen from
    the side (x right, y down in metres; swaps and noise act on the camera-frame points)."""
    from bench.motion_quality import SHARED_CMU
    from wham_blender.training import retarget
    from wham_blender.training.synthetic import keypoint_mask, keypoint_noise

    parts, masked = [], []
    for name in clips:
        coco = retarget.load_cmu_motion(str(SHARED_CMU / "007" / f"{name}.bvh"), fps=30.0).coco[:150]
        cam = coco * np.array([1.0, -1.0, 1.0]) + np.array([0.0, 0.0, 6.0])
        for seed in range(seeds):
            rng = np.random.default_rng(seed)
            noisy = keypoint_noise(rng, cam, settings)
            mask = keypoint_mask(rng, len(cam), settings.mask_prob)
            parts.append(stats((noisy - cam)[..., :2], ~mask, cam[..., :2]))
            masked.append(mask.mean())
    return parts, float(np.mean(masked))


def main(argv=None) -> int:
    from bench.motion_quality import CLIPS, render
    from wham_blender import pipeline
    from wham_blender.io import results as results_mod
    from wham_blender.settings import CaptureSettings
    from wham_blender.training.library import DEFAULT_CONFIG
    from wham_blender.training.synthetic import SyntheticSettings
    from wham_blender.training.trainer import TrainConfig

    ap = argparse.ArgumentParser(prog="python -m bench.keypoint_noise", description=__doc__.splitlines()[0])
    ap.add_argument("--cache", default="/tmp/motion_quality")
    ap.add_argument("--seeds", type=int, default=4, help="noise draws per walk for the synthetic rows")
    args = ap.parse_args(argv)
    cache = Path(args.cache)
    real = []
    print(HEADER)
    for clip in CLIPS:
        mp4, truth_path = render(clip, cache)
        tracks = pipeline.run_tracking(mp4, CaptureSettings(cache_dir=str(cache / "cache")))
        real.append(measure(tracks, results_mod.load(truth_path)))
        print(row(clip.name, real[-1:], real[-1]["masked"], real[-1]["lost"]))
    print(row("**MediaPipe, all**", real, np.mean([r["masked"] for r in real]), np.mean([r["lost"] for r in real])))
    library = SyntheticSettings.from_dict(TrainConfig.load(DEFAULT_CONFIG).synthetic)
    for name, settings in (("synthetic, shipped settings", SyntheticSettings()), ("synthetic, library config", library)):
        parts, masked = synthetic(settings, args.seeds)
        print(row(name, parts, masked, 0.0))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
