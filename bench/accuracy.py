"""Accuracy benchmark of the solvers on the held-out CMU clips (synthetic, fixed seeds).

    .venv/bin/python bench/accuracy.py [--seed 0] [--weights wham_blender/models/open_wham.pt]
                                       [--clips 007_01 007_02 ...] [--json out.json]

Every held-out clip (``cmu_retarget.HELD_OUT``: all of subject 007 plus four other motions)
becomes one synthetic sequence built as the training data is (``synthetic.benchmark_sequence``:
30 fps, random yaw, a virtual camera with the paper's distributions, realistic 2D keypoint
noise and masking, 1920×1080), with seed ``--seed`` and the clip's name, so the numbers are
reproducible. The solvers get the same tracks:

- ``baseline``: the per-frame IK solver (``baseline.solve_baseline``) on the BlazePose-style
  world landmarks synthesised from the truth (noise in ``synthetic.LANDMARK_*``);
- ``open WHAM``: the open network (``open_solver.solve_track_open``).

Each runs with the **estimated** camera rotation (the truth with a constant gyro-like bias and
white noise per frame, ``synthetic.estimated_rotations``) and with the **true** one (for the
network: ground-truth angular velocity). Metrics are the paper's (``wham_blender.metrics``),
pooled over all frames of all clips. A second table gives the camera rotation error: of the
estimate itself, and of the rotation the network implies (R = Γ_cam · Γ_worldᵀ, spec §2.3 step 7).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from wham_blender.training import metrics  # noqa: E402
from wham_blender.solvers.baseline import solve_baseline  # noqa: E402
from wham_blender.solvers.open_solver import DEFAULT_WEIGHTS, OpenSolverSettings, solve_track_open  # noqa: E402
from wham_blender.training.trainer import BENCH_SEED, DEFAULT_DATA, held_out_sequences  # noqa: E402

ROWS = (("baseline", "est"), ("baseline", "true"), ("open WHAM", "est"), ("open WHAM", "true"))
CAMERA_LABEL = {"est": "estimated camera rotation", "true": "true camera rotation / angular velocity"}


def solve(solver: str, seq: dict, camera: str, weights):
    R = seq["cam_R_est"] if camera == "est" else seq["cam_R_true"]
    if solver == "baseline":
        return solve_baseline(seq["track"], R, seq["K"], 30.0)
    return solve_track_open(seq["track"], R, seq["K"], 30.0, width=int(seq["res"][0]), height=int(seq["res"][1]),
                            weights=weights, settings=OpenSolverSettings())


def implied_camera(person) -> np.ndarray:
    """World-to-camera rotation implied by a solved person: Γ_cam · Γ_worldᵀ, (F, 3, 3)."""
    root_cam = np.asarray(person.pose_cam[:, 0], np.float64)
    root_world = np.asarray(person.pose_world[:, 0], np.float64)
    return root_cam @ np.swapaxes(root_world, -1, -2)


def run(seed: int = BENCH_SEED, weights=None, clips=None, data_dir=DEFAULT_DATA, log=print) -> dict:
    """Evaluate every row; returns {"rows": {label: metrics}, "camera": {...}, "clips": [...]}."""
    started = time.time()
    seqs = held_out_sequences(data_dir, seed, clips)
    scores = {row: [] for row in ROWS}
    cam_err = {"estimate (input)": [], "open WHAM implied, est": [], "open WHAM implied, true": []}
    seconds = {row: 0.0 for row in ROWS}
    for seq in seqs:
        cam_err["estimate (input)"].append(metrics.camera_rotation_error(seq["cam_R_est"], seq["cam_R_true"]))
        for row in ROWS:
            t = time.time()
            person = solve(row[0], seq, row[1], weights)
            seconds[row] += time.time() - t
            scores[row].append(metrics.score_person(person, seq))
            if row[0] == "open WHAM":
                cam_err[f"open WHAM implied, {row[1]}"].append(
                    metrics.camera_rotation_error(implied_camera(person), seq["cam_R_true"]))
        log(f"  {seq['name']}: {len(seq['x'])} frames")
    frames = sum(len(s["x"]) for s in seqs)
    result = {"seed": seed, "clips": [s["name"] for s in seqs], "frames": frames,
              "rows": {f"{s} ({c})": metrics.pool(scores[(s, c)]) for s, c in ROWS},
              "fps": {f"{s} ({c})": frames / max(seconds[(s, c)], 1e-9) for s, c in ROWS},
              "camera": {k: {"mean_deg": float(np.concatenate(v).mean()),
                             "final_deg": float(np.mean([e[-1] for e in v]))} for k, v in cam_err.items()},
              "minutes": (time.time() - started) / 60}
    return result


def table(result: dict) -> str:
    """Markdown tables of a :func:`run` result."""
    head = "| solver | " + " | ".join(f"{n} ({metrics.METRIC_UNITS[n]})" for n in metrics.METRIC_NAMES) + " | fps |"
    lines = [head, "|" + "---|" * (len(metrics.METRIC_NAMES) + 2)]
    for label, row in result["rows"].items():
        lines.append(f"| {label} | " + " | ".join(f"{row[n]:.1f}" for n in metrics.METRIC_NAMES)
                     + f" | {result['fps'][label]:.0f} |")
    lines += ["", "| camera rotation | mean error (°) | error at the last frame (°) |", "|---|---|---|"]
    for label, row in result["camera"].items():
        lines.append(f"| {label} | {row['mean_deg']:.2f} | {row['final_deg']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=BENCH_SEED)
    parser.add_argument("--weights", default=str(DEFAULT_WEIGHTS))
    parser.add_argument("--clips", nargs="*", default=None, help="subset of held-out clip names")
    parser.add_argument("--data", default=str(DEFAULT_DATA))
    parser.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    args = parser.parse_args(argv)
    result = run(args.seed, args.weights, args.clips, args.data)
    print(f"\nheld-out clips: {len(result['clips'])}, {result['frames']} frames, seed {result['seed']}, "
          f"{result['minutes']:.1f} min\n")
    print(table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
