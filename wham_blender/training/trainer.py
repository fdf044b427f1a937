"""Train the open WHAM network on synthetic CMU sequences (reproducible; CPU or a GPU).

Usage::

    python -m wham_blender.training.trainer --seed 0 --config wham_blender/models/open_wham_train.json \\
        --out /tmp/open_wham_run [--data ../shared/data/cmu] [--device auto]

(a studio's own BVH folder: ``python -m wham_blender train``, ``training/library.py``, which
calls :func:`fit` here).

writes ``<out>/open_wham.pt`` (state dict, float32) and ``<out>/open_wham.json`` (network
config, training config, seed, data hash, per-step loss log, held-out metrics at the end).
Copy both into ``wham_blender/models/`` to ship them. Held-out clips
(``cmu_retarget.HELD_OUT``) never enter training.

Everything random comes from ``--seed``: the window sampler uses ``numpy.random.default_rng(seed)``
and torch is seeded with it, so a rerun on the same machine type gives the same weights
(bit-identity across CPU/GPU kinds is not promised; the held-out metrics agree within noise).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from . import retarget as cmu_retarget
from ..errors import InputError, MissingAssetError
from ..io.jsonfile import read_json
from ..solvers.open_model import OpenWham, OpenWhamConfig, full_to_weak_camera, parameter_count
from .synthetic import MotionArrays, SyntheticSettings, WindowSampler

DEFAULT_DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "cmu"
TRAIN_FPS = 60.0  # clips are kept at the source rate; windows are resampled to 30 fps


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters of one training run (the JSON ``--config`` file holds these keys)."""

    steps: int = 1500
    batch: int = 64
    lr: float = 1e-3
    lr_final: float = 2e-5
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    log_every: int = 25
    save_every: int = 250
    # probability per window that the velocity reset and the refiner use the true contacts
    # instead of the predicted ones (teacher forcing of the reset; docs/training.md, Diagnosis)
    contact_teacher: float = 0.0
    # held-out split of the CMU corpus: "clips" (retarget.HELD_OUT, 45 training clips) or
    # "subject" (only subject 007 held out, 49 training clips)
    held_out: str = "clips"
    model: dict = field(default_factory=dict)
    synthetic: dict = field(default_factory=dict)
    loss_weights: dict = field(default_factory=dict)

    @classmethod
    def load(cls, path: str | Path | None) -> "TrainConfig":
        if path is None:
            return cls()
        path = Path(path)
        data = read_json(path, "training config")
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise InputError(f"training config {path}: unknown keys {sorted(unknown)}")
        return cls(**data)


LOSS_WEIGHTS = {"kp3d": 10.0, "pose": 2.0, "joints": 10.0, "cam": 1.0, "contact": 1.0,
                "root": 2.0, "vel": 30.0, "traj": 1.0, "vel_l2": 0.0}


# ------------------------------------------------------------------------------------ data
def load_corpus(data_dir: str | Path, held_out: bool = False, fps: float = TRAIN_FPS, names=None,
                rule: str = "clips") -> list:
    """Retargeted CMU clips of the training split (or the held-out split) as SkeletonMotion;
    ``names`` keeps only those clip stems (for quick tests)."""
    data_dir = Path(data_dir)
    paths = sorted(data_dir.glob("*/*.bvh"))
    if not paths:
        raise MissingAssetError(f"no CMU BVH clips under {data_dir} (expected <subject>/<clip>.bvh, "
                                f"see ../shared/data/cmu/README.md)")
    train, test = cmu_retarget.split_clips(paths, rule)
    chosen = [p for p in (test if held_out else train) if names is None or p.stem in set(names)]
    return [cmu_retarget.load_cmu_motion(p, fps=fps) for p in chosen]


def data_hash(data_dir: str | Path, names: list[str]) -> str:
    """SHA-256 over the sorted training clips' names and BVH bytes."""
    digest = hashlib.sha256()
    for name in sorted(names):
        path = Path(data_dir) / name[:3] / f"{name}.bvh"
        digest.update(name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def to_torch(batch: dict, device) -> dict:
    """Numpy batch → float32 / bool tensors on ``device``."""
    out = {}
    for k, v in batch.items():
        t = torch.from_numpy(np.ascontiguousarray(v))
        out[k] = (t if t.dtype == torch.bool else t.float()).to(device)
    return out


# ------------------------------------------------------------------------------------ loss
def losses(model: OpenWham, out: dict, b: dict) -> dict[str, torch.Tensor]:
    """Per-term training losses (unweighted) of one batch; see LOSS_WEIGHTS."""
    joints_fk, _, _ = model.kinematics(b["pose_cam"], offsets=b["offsets"][:, None])
    joints_pred, _, _ = model.kinematics(out["pose"], offsets=b["offsets"][:, None])
    cam_gt = full_to_weak_camera(b["trans_cam"], b["bbox"], b["focal"], b["res"])
    cam_err = (out["cam"] - cam_gt).abs()
    root_err = ((out["root_world"] - b["root_world"]) ** 2).mean() + ((out["root_world0"] - b["root_world"]) ** 2).mean()
    vel_diffs = (out["vel"] - b["vel"], out["vel0"] - b["vel"])  # refined and rough, m/frame
    vel_err = sum(d.abs().mean() for d in vel_diffs)
    # the same in squared centimetres per frame: L1 alone lets an uninformed head settle on the
    # median velocity (≈ 0 on a corpus with many near-still windows), L2 on the mean
    vel_l2 = sum(((d * 100.0) ** 2).mean() for d in vel_diffs)
    return {
        "kp3d": (out["kp3d"] - b["kp3d"]).norm(dim=-1).mean(),
        "pose": ((out["pose"] - b["pose_cam"]) ** 2).mean(),
        "joints": (joints_pred - joints_fk).norm(dim=-1).mean(),
        "cam": cam_err[..., 0].mean() + cam_err[..., 1:].mean(),
        "contact": ((out["contact"] - b["contact"]) ** 2).mean(),
        "root": root_err,
        "vel": vel_err,
        "traj": (out["trans_world"] - b["trans_world"]).norm(dim=-1).mean(),
        "vel_l2": vel_l2,
    }


def forward_batch(model: OpenWham, b: dict, teacher: torch.Tensor | None = None) -> dict:
    """Run the network on a synthetic batch (tensors from :func:`to_torch`); ``teacher`` (B,) bool
    marks the windows whose velocity reset uses the true contacts."""
    reset_contact = None
    if teacher is not None and bool(teacher.any()):
        nan = torch.full_like(b["contact"], float("nan"))
        reset_contact = torch.where(teacher[:, None, None], b["contact"], nan)
    return model(b["x"], b["mask"], b["init_kp"], b["init_pose"], b["init_root"], b["cam_angvel"],
                 b["bbox"], b["focal"], b["res"], reset_contact=reset_contact)


# --------------------------------------------------------------------------------- training
def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def train(seed: int, config: TrainConfig, out_dir: str | Path, data_dir: str | Path = DEFAULT_DATA,
          device: str = "auto", threads: int = 1, log=print, evaluate: bool = True, clips=None,
          stop_after: int | None = None) -> dict:
    """Run one training on the CMU corpus; returns the metadata written next to the weights
    (``<out_dir>/open_wham.pt`` and ``.json``).

    ``clips`` restricts the training clips to these stems (for tests); ``stop_after`` ends the
    run after that many steps of the ``config.steps`` schedule (the learning-rate decay still
    follows ``config.steps``), which is how a checkpoint of a longer schedule is reproduced.
    """
    motions = load_corpus(data_dir, names=clips, rule=config.held_out)
    names = [m.name for m in motions]
    meta = fit(motions, config, Path(out_dir) / "open_wham.pt", seed=seed, device=device, threads=threads,
               log=log, stop_after=stop_after, data_hash_value=data_hash(data_dir, names))
    if evaluate:
        meta["metrics_held_out"] = held_out_metrics(Path(out_dir) / "open_wham.pt", data_dir=data_dir,
                                                    rule=config.held_out)
        (Path(out_dir) / "open_wham.json").write_text(json.dumps(meta, indent=1))
        log(json.dumps(meta["metrics_held_out"]))
    return meta


def checkpoint_path(weights_path: str | Path) -> Path:
    """The resume checkpoint kept next to the weights: MODEL.pt → MODEL.ckpt."""
    return Path(weights_path).with_suffix(".ckpt")


def fit(motions: list, config: TrainConfig, weights_path: str | Path, seed: int = 0, device: str = "auto",
        threads: int = 1, log=print, stop_after: int | None = None, data_hash_value: str = "",
        init: str | Path | None = None, resume: bool = False, progress=None, held_out_names=()) -> dict:
    """Train (or fine-tune from ``init`` weights) on retargeted motions; write ``weights_path``,
    its ``.json`` and a resume checkpoint (``checkpoint_path``) every ``config.save_every`` steps.

    ``resume`` continues from the checkpoint (same config and data, else InputError) with the
    optimiser, schedule and random states it saved, so a resumed run ends with the same weights
    as an uninterrupted one. ``progress``: an engine progress sink (stage "train").
    """
    started = time.time()
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    dev = pick_device(device)
    weights_path = Path(weights_path)
    weights_path.parent.mkdir(parents=True, exist_ok=True)
    names = [m.name for m in motions]
    settings = SyntheticSettings.from_dict(config.synthetic)
    sampler = WindowSampler([MotionArrays.from_motion(m) for m in motions], settings)
    init_meta = {}
    if init is not None:
        from ..solvers.open_solver import load_open_model

        init_model, init_meta, init_sha = load_open_model(init)
        net_cfg = OpenWhamConfig.from_dict(init_meta.get("network", {}))  # the init's architecture
        model = OpenWham(net_cfg)
        model.load_state_dict(init_model.state_dict())
        model.to(dev)
        init_meta = {"path": str(init), "sha256": init_sha}
    else:
        net_cfg = OpenWhamConfig.from_dict(config.model)
        model = OpenWham(net_cfg).to(dev)
    weights = {**LOSS_WEIGHTS, **config.loss_weights}
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    gamma = (config.lr_final / config.lr) ** (1.0 / max(config.steps, 1))
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma)
    rng = np.random.default_rng(seed)
    history: list = []
    first = 1
    ckpt = checkpoint_path(weights_path)
    if resume:
        if not ckpt.is_file():
            raise MissingAssetError(f"nothing to resume: no checkpoint {ckpt} (it is written every "
                                    f"{config.save_every} steps of a run)")
        try:
            state = torch.load(ckpt, map_location=dev, weights_only=False)
        except Exception as exc:  # a truncated or foreign file
            raise InputError(f"cannot read the checkpoint {ckpt}: {exc}") from exc
        if state.get("train") != asdict(config) or state.get("data_hash") != data_hash_value or state.get("seed") != seed:
            raise InputError(f"checkpoint {ckpt} was made with another config, seed or data; "
                             f"start again without --resume")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])
        history, first = state["history"], state["step"] + 1
        init_meta = state.get("init", init_meta)
        log(f"resuming at step {first} from {ckpt}")
    log(f"open WHAM: {parameter_count(model)} parameters, {len(motions)} clips ({sum(m.n_frames for m in motions)} "
        f"frames at {motions[0].fps:g} fps), data {data_hash_value[:12]}, device {dev}, {config.steps} steps × "
        f"{config.batch}" + (f", from {init_meta['path']}" if init_meta.get("path") else ""))
    meta: dict = {}
    model.train()
    last = config.steps if stop_after is None else min(stop_after, config.steps)
    for step in range(first, last + 1):
        b = to_torch(sampler.batch(rng, config.batch), dev)
        teacher = None
        if config.contact_teacher > 0:
            teacher = torch.from_numpy(rng.uniform(size=config.batch) < config.contact_teacher).to(dev)
        out = forward_batch(model, b, teacher)
        terms = losses(model, out, b)
        total = sum(weights[k] * v for k, v in terms.items())
        if not torch.isfinite(total):
            log(json.dumps({"step": step, "skipped": "non-finite loss"}))
            sched.step()
            continue
        opt.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        opt.step()
        sched.step()
        if step % config.log_every == 0 or step == 1:
            row = {"step": step, "loss": float(total.detach()), **{k: round(float(v.detach()), 5) for k, v in terms.items()},
                   "vel_zero": round(float(2 * b["vel"].abs().mean()), 5),  # the vel term of predicting 0
                   "minutes": round((time.time() - started) / 60, 2)}
            history.append(row)
            log(json.dumps(row))
        if progress is not None:
            progress.update("train", step, last, f"step {step}/{last}, loss {float(total.detach()):.3f}")
        if step % config.save_every == 0 or step == last:
            meta = _save(model, weights_path, seed, config, net_cfg, data_hash_value, names, history, started, step,
                         dev, init_meta, held_out_names)
            torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                        "numpy_rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                        "history": history, "step": step, "train": asdict(config), "seed": seed,
                        "data_hash": data_hash_value, "init": init_meta}, ckpt.with_suffix(".ckpt.tmp"))
            ckpt.with_suffix(".ckpt.tmp").replace(ckpt)
    if not meta:  # resumed at the end: nothing left to run
        meta = json.loads(weights_path.with_suffix(".json").read_text())
    return meta


# ------------------------------------------------------------------------------- evaluation
BENCH_SEED = 0


def held_out_sequences(data_dir: str | Path = DEFAULT_DATA, seed: int = BENCH_SEED, names=None,
                       rule: str = "clips") -> list[dict]:
    """Fixed-seed synthetic sequences of the held-out clips (``synthetic.benchmark_sequence``)."""
    from .synthetic import benchmark_sequence

    motions = load_corpus(data_dir, held_out=True, fps=30.0, names=names, rule=rule)
    return [benchmark_sequence(m, seed) for m in motions]


def evaluate_open(weights, sequences: list[dict], camera: str = "true") -> dict[str, float]:
    """Pooled paper metrics of the open solver over benchmark sequences.

    ``camera``: "true" (ground-truth angular velocity), "est" (the drifting estimate) or
    "none" (angular velocity 0).
    """
    from .metrics import pool, score_person
    from ..solvers.open_solver import OpenSolverSettings, solve_track_open

    scores = []
    for seq in sequences:
        R = seq["cam_R_est"] if camera == "est" else seq["cam_R_true"]
        person = solve_track_open(seq["track"], R, seq["K"], 30.0, width=int(seq["res"][0]),
                                  height=int(seq["res"][1]), weights=weights,
                                  settings=OpenSolverSettings(use_angvel=camera != "none"))
        scores.append(score_person(person, seq))
    return pool(scores)


def held_out_metrics(weights, data_dir: str | Path = DEFAULT_DATA, seed: int = BENCH_SEED,
                     rule: str = "clips") -> dict:
    """The numbers stored in ``open_wham.json``: held-out metrics with true and estimated camera
    (``rule`` "subject": subject 007 only, the clips a "subject" run never saw)."""
    seqs = held_out_sequences(data_dir, seed, rule=rule)
    return {"seed": seed, "clips": [s["name"] for s in seqs],
            "true_angvel": {k: round(v, 2) for k, v in evaluate_open(weights, seqs, "true").items()},
            "estimated_angvel": {k: round(v, 2) for k, v in evaluate_open(weights, seqs, "est").items()}}


def _save(model, weights_path, seed, config, net_cfg, dhash, names, history, started, step, dev,
          init_meta=None, held_out_names=()) -> dict:
    weights_path = Path(weights_path)
    state = {k: v.detach().float().cpu() for k, v in model.state_dict().items()}
    tmp = weights_path.with_suffix(".pt.tmp")
    torch.save(state, tmp)
    tmp.replace(weights_path)
    meta = {"format": "wham_capture.open_wham", "version": 1, "network": net_cfg.to_dict(),
            "train": asdict(config), "seed": seed, "data_hash": dhash, "train_clips": sorted(names),
            "held_out_clips": list(held_out_names) or list(cmu_retarget.HELD_OUT), "steps_done": step,
            "device": str(dev), "torch": torch.__version__, "minutes": round((time.time() - started) / 60, 2),
            "history": history, "init": init_meta or {},
            "command": "python -m " + ("wham_blender " if sys.argv[1:2] == ["train"] else
                                       "wham_blender.training.trainer ") + " ".join(sys.argv[1:])}
    weights_path.with_suffix(".json").write_text(json.dumps(meta, indent=1))
    return meta


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m wham_blender.training.trainer", description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--config", default=None, help="JSON file with TrainConfig keys")
    parser.add_argument("--out", required=True, help="output folder for open_wham.pt/.json")
    parser.add_argument("--data", default=str(DEFAULT_DATA), help="CMU BVH folder (../shared/data/cmu)")
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest on a busy shared CPU)")
    parser.add_argument("--steps", type=int, default=None, help="override the config's step count")
    parser.add_argument("--stop-after", type=int, default=None,
                        help="stop after this many steps of the schedule (reproduces a checkpoint)")
    parser.add_argument("--no-eval", action="store_true", help="skip the held-out evaluation at the end")
    args = parser.parse_args(argv)
    config = TrainConfig.load(args.config)
    if args.steps is not None:
        config = TrainConfig(**{**asdict(config), "steps": args.steps})
    train(args.seed, config, args.out, args.data, args.device, args.threads, evaluate=not args.no_eval,
          stop_after=args.stop_after)
    return 0


if __name__ == "__main__":
    sys.exit(main())
