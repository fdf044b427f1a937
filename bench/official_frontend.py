"""Crops per second of the official image models on this machine: HMR2.0 features, ViTPose-H.

Weights are random (timing does not depend on their values), so the bench runs without the
licensed files. Usage: ``.venv/bin/python bench/official_frontend.py [--crops 8] [--device cpu]``.
The paper (A100, batch 64): 237 fps image features, 88 fps keypoints.
"""
from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wham_blender.people.hmr2 import HMR2  # noqa: E402
from wham_blender.people.vitpose import ViTPose  # noqa: E402


def time_model(fn, batch: int, n: int, shape, device: str) -> float:
    x = torch.randn(batch, *shape, device=device)
    with torch.inference_mode():
        fn(x[:1])  # warm-up
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        start = time.perf_counter()
        for _ in range(max(1, n // batch)):
            fn(x)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
    return max(1, n // batch) * batch / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--crops", type=int, default=8)
    parser.add_argument("--batches", default="1,4")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"device {args.device}, {args.threads} threads, torch {torch.__version__}")
    print("| model | batch | crops/s |")
    print("|---|---|---|")
    hmr2 = HMR2().eval().to(args.device)
    for batch in map(int, args.batches.split(",")):
        print(f"| HMR2.0 features (ViT-H + decoder) | {batch} | {time_model(hmr2.encode, batch, args.crops, (3, 256, 256), args.device):.2f} |")
    del hmr2
    vitpose = ViTPose().eval().to(args.device)
    for batch in map(int, args.batches.split(",")):
        fps = time_model(vitpose, batch, args.crops, (3, 256, 192), args.device)
        print(f"| ViTPose-H heatmaps (no flip) | {batch} | {fps:.2f} |")
    print(f"peak resident memory {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
