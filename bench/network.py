"""Benchmark the WHAM forward: frames per second and peak memory, keypoint-only and with features.

    .venv/bin/python bench/network.py                     # 100 / 1000 / 5000 frames, CPU
    .venv/bin/python bench/network.py --frames 200 --profile --threads 1
    .venv/bin/python bench/network.py --device cuda       # on a machine with a GPU

Weights come from the golden generator (salt 0), the body model from
../shared/golden/smpl_synthetic.npz when present (else a random model of the SMPL layout): the
timings do not depend on the values. The forward is the one ``solve_track_wham`` runs (no
vertex output); ``--vertices`` adds the full camera-frame mesh the official call returns.
Peak memory: the process's resident-set growth during the call (sampled every 2 ms) on CPU,
``torch.cuda.max_memory_allocated`` on CUDA.
"""
from __future__ import annotations

import argparse
import platform
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from wham_blender.body.lbs import BodyModel
from wham_blender.body.smpl import SMPLData, load_smpl  # noqa: E402
from wham_blender.solvers.network import Network  # noqa: E402
from wham_blender.training.weight_generator import generate_state_dict  # noqa: E402

SYNTHETIC_SMPL = REPO.parent / "shared" / "golden" / "smpl_synthetic.npz"


def body_model() -> BodyModel:
    if SYNTHETIC_SMPL.is_file():
        return BodyModel(load_smpl(SYNTHETIC_SMPL))
    rng = np.random.default_rng(0)
    n_v = 6890
    sparse = lambda rows: np.where(rng.random((rows, n_v)) < 0.003, rng.random((rows, n_v)), 0).astype(np.float32)
    weights = rng.random((n_v, 24)).astype(np.float32)
    data = SMPLData(v_template=rng.normal(size=(n_v, 3)).astype(np.float32),
                    shapedirs=rng.normal(scale=0.01, size=(n_v, 3, 10)).astype(np.float32),
                    posedirs=rng.normal(scale=0.01, size=(207, n_v * 3)).astype(np.float32),
                    J_regressor=sparse(24), weights=weights / weights.sum(1, keepdims=True),
                    faces=rng.integers(0, n_v, size=(13776, 3)), parents=np.array(
                        [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]),
                    regressors={"J_regressor_wham": sparse(31), "J_regressor_feet": sparse(4)})
    return BodyModel(data)


def network(device) -> Network:
    net = Network().eval()
    shapes = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    net.load_state_dict({k: torch.from_numpy(v) for k, v in generate_state_dict(shapes, 0).items()})
    return net.to(device)


def inputs(n_frames: int, device, with_features: bool, seed: int = 0) -> tuple:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(1, n_frames, 37, generator=g) * 0.5
    mask = torch.rand(1, n_frames, 17, generator=g) < 0.1
    init_kp = torch.randn(1, 1, 88, generator=g) * 0.1
    init_smpl = torch.tensor([1.0, 0, 0, 0, 1, 0]).expand(1, 1, 24, 6).clone()
    feats = torch.randn(1, n_frames, 1024, generator=g) * 0.5 if with_features else None
    bbox = torch.tensor([960.0, 540.0, 3.0]).expand(1, n_frames, 3).clone()
    kwargs = dict(mask=mask, init_root=init_smpl[:, :, 0], cam_angvel=torch.zeros(1, n_frames, 6),
                  cam_intrinsics=torch.tensor([[[[2202.9, 0, 960], [0, 2202.9, 540], [0, 0, 1.0]]]]),
                  bbox=bbox, res=torch.tensor([[1920.0, 1080.0]]), return_y_up=True)
    move = lambda v: v.to(device) if isinstance(v, torch.Tensor) else v
    return (move(x), (move(init_kp), move(init_smpl)), move(feats)), {k: move(v) for k, v in kwargs.items()}


class PeakRss:
    """Resident-set growth of this process while the block runs (Linux /proc sampling)."""

    def __init__(self, interval=0.002):
        self.interval, self.peak, self._stop = interval, 0, threading.Event()

    @staticmethod
    def rss() -> int:
        try:
            with open("/proc/self/statm") as fh:
                return int(fh.read().split()[1]) * 4096
        except OSError:
            return 0

    def _run(self):
        while not self._stop.is_set():
            self.peak = max(self.peak, self.rss())
            time.sleep(self.interval)

    def __enter__(self):
        self.base = self.peak = self.rss()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self.rss())

    @property
    def growth_mb(self) -> float:
        return (self.peak - self.base) / 2 ** 20


def timed_forward(net, bm, n_frames, device, with_features, vertices) -> tuple[float, float]:
    args, kwargs = inputs(n_frames, device, with_features)
    if device.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()
    with torch.inference_mode(), PeakRss() as mem:
        start = time.perf_counter()
        out = net(*args, **kwargs, body_model=bm, return_vertices=vertices)
        if device.type == "cuda":
            torch.cuda.synchronize()
        elapsed = time.perf_counter() - start
    assert torch.isfinite(out["trans_world"]).all()
    peak = (torch.cuda.max_memory_allocated() - base) / 2 ** 20 if device.type == "cuda" else mem.growth_mb
    return elapsed, peak


def profile(net, bm, n_frames, device, with_features):
    """Seconds per stage of one forward (the stages of Network.forward)."""
    (x, (init_kp, init_smpl), feats), kw = inputs(n_frames, device, with_features)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    times = {}
    with torch.inference_mode():
        def stage(name, fn):
            sync()
            start = time.perf_counter()
            value = fn()
            sync()
            times[name] = time.perf_counter() - start
            return value
        xm = net.mask_keypoints(x, kw["mask"])
        kp3d, ctx = stage("motion encoder (loop)", lambda: net.motion_encoder(xm, init_kp))
        root, vel = stage("trajectory decoder (loop)", lambda: net.trajectory_decoder(ctx, kw["init_root"], kw["cam_angvel"]))
        ctx_in = stage("integrator", lambda: net.integrator(ctx, feats) if feats is not None else ctx)
        pose, betas, cam, contact = stage("motion decoder (loop)", lambda: net.motion_decoder(ctx_in, init_smpl))
        stage("SMPL + reset + refiner", lambda: net.outputs(
            pose, betas, cam, contact, root, vel, ctx, bm, bbox=kw["bbox"], res=kw["res"],
            cam_intrinsics=kw["cam_intrinsics"], return_y_up=True, return_vertices=False))
    total = sum(times.values())
    print(f"\nprofile, {n_frames} frames, {'with features' if with_features else 'keypoint-only'}:")
    for name, sec in times.items():
        print(f"  {name:28s} {sec * 1e3:9.1f} ms  {sec / n_frames * 1e6:8.1f} µs/frame  {100 * sec / total:5.1f} %")


def recurrent_bytes_per_step(net) -> int:
    """Bytes of LSTM weights every autoregressive step must read (hidden-to-hidden, deeper
    layers' input weights, the fed-back columns of layer 0)."""
    total = 0
    for reg, n_fb in ((net.motion_encoder.regressor, 51), (net.trajectory_decoder.regressor, 6),
                      (net.motion_decoder.regressor, 144)):
        rnn = reg.rnn
        for k in range(rnn.num_layers):
            total += getattr(rnn, f"weight_hh_l{k}").numel()
            total += getattr(rnn, f"weight_ih_l{k}").numel() if k else rnn.weight_ih_l0.shape[0] * n_fb
    return total * 4


def matvec_ceiling_fps(net, device, repeats: int = 3) -> float:
    """Frames/s if a frame cost nothing but one vector product with every recurrent weight
    matrix it must read (the memory-bandwidth ceiling of any exact float32 implementation)."""
    mats = []
    for reg, n_fb in ((net.motion_encoder.regressor, 51), (net.trajectory_decoder.regressor, 6),
                      (net.motion_decoder.regressor, 144)):
        rnn = reg.rnn
        mats.append(rnn.weight_ih_l0[:, -n_fb:].contiguous())
        for k in range(rnn.num_layers):
            mats.append(getattr(rnn, f"weight_hh_l{k}"))
            if k:
                mats.append(getattr(rnn, f"weight_ih_l{k}"))
    vecs = [torch.ones(1, m.shape[1], device=device) for m in mats]
    best = float("inf")
    with torch.inference_mode():
        for _ in range(repeats):
            if device.type == "cuda":
                torch.cuda.synchronize()
            start = time.perf_counter()
            for _ in range(10):
                for m, v in zip(mats, vecs):
                    v @ m.t()
            if device.type == "cuda":
                torch.cuda.synchronize()
            best = min(best, (time.perf_counter() - start) / 10)
    return 1.0 / best


def batched_tracks(net, bm, n_tracks: int, n_frames: int, device) -> None:
    """Person-frames/s of solve_tracks_wham with the flip test (2 rows per person)."""
    from wham_blender.solvers.wham_solver import TrackInputs, WhamSettings, solve_tracks_wham

    rng = np.random.default_rng(1)
    tracks = [TrackInputs(x=(rng.normal(size=(n_frames, 37)) * 0.5).astype(np.float32),
                          mask=rng.random((n_frames, 17)) < 0.1,
                          bbox=np.tile(np.float32([960, 540, 3]), (n_frames, 1)), frame_ids=np.arange(n_frames),
                          init_pose=np.tile(np.eye(3, dtype=np.float32), (24, 1, 1)),
                          init_betas=np.zeros(10, np.float32), track_id=i) for i in range(n_tracks)]
    K = np.float32([[2202.9, 0, 960], [0, 2202.9, 540], [0, 0, 1]])
    settings = WhamSettings(flip_test=True, device=str(device))
    print(f"\n| people × frames (flip test on, keypoint-only) | seconds | person-frames/s |\n|---|---:|---:|")
    for count in sorted({1, n_tracks}):
        start = time.perf_counter()
        solve_tracks_wham(net, bm, tracks[:count], np.zeros((n_frames, 6), np.float32), K, (1920, 1080),
                          settings=settings)
        sec = time.perf_counter() - start
        print(f"| {count} × {n_frames} | {sec:.2f} | {count * n_frames / sec:.0f} |", flush=True)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, nargs="+", default=[100, 1000, 5000])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--vertices", action="store_true", help="also return the camera-frame mesh")
    parser.add_argument("--no-features", action="store_true", help="keypoint-only runs only")
    parser.add_argument("--profile", action="store_true", help="print a per-stage breakdown")
    parser.add_argument("--tracks", type=int, default=0,
                        help="also time solve_tracks_wham with this many people (first --frames value)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    net, bm = network(device), body_model().to(device)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or platform.machine()
    print(f"device {device} ({name}), torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"vertices {'on' if args.vertices else 'off'}")
    print(f"recurrent weights read per frame: {recurrent_bytes_per_step(net) / 2 ** 20:.1f} MiB")
    print(f"matvec ceiling (one product per recurrent matrix per frame): {matvec_ceiling_fps(net, device):.0f} frames/s")
    timed_forward(net, bm, 16, device, True, args.vertices)  # warm-up
    modes = [False] if args.no_features else [False, True]
    print(f"\n| frames | mode | seconds | frames/s | peak memory (MiB) |\n|---:|---|---:|---:|---:|")
    for n in args.frames:
        for feats in modes:
            sec, peak = timed_forward(net, bm, n, device, feats, args.vertices)
            print(f"| {n} | {'with features' if feats else 'keypoint-only'} | {sec:.2f} | {n / sec:.0f} | {peak:.0f} |",
                  flush=True)
    if args.tracks:
        batched_tracks(net, bm, args.tracks, args.frames[0], device)
    if args.profile:
        for feats in modes:
            profile(net, bm, args.frames[0], device, feats)


if __name__ == "__main__":
    main()
