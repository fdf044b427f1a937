"""Diagnosis numbers of the open-WHAM training data (docs/training.md, "Diagnosis").

    python -m wham_blender.training.diagnose labels [--data DIR] [--windows N]

``labels`` prints, per training clip, the share of frames whose contact label says "planted"
(> 0.5) per heel/toe point, the share of frames with all four planted, and the share of
stationary frames (horizontal pelvis speed below 0.1 m/s), then the same over random training
windows of the sampler, with the label variance and the velocity term of predicting 0.
"""
from __future__ import annotations

import argparse
import json
import sys

from pathlib import Path

import numpy as np

from ..body.kinematics import contact_labels

STILL_SPEED = 0.1  # m/s: below this the pelvis counts as stationary
DEFAULT_DATA_DIR = Path(__file__).resolve().parents[3] / "shared" / "data" / "cmu"


def clip_label_stats(m) -> dict:
    """Label and motion shares of one clip (MotionArrays or SkeletonMotion)."""
    lab = contact_labels(np.asarray(m.sites), float(m.fps))
    planted = lab > 0.5
    speed = np.linalg.norm(np.diff(np.asarray(m.root_pos)[:, [0, 2]], axis=0), axis=-1) * float(m.fps)
    return {"clip": m.name, "frames": int(len(lab)), "planted": [round(float(v), 3) for v in planted.mean(0)],
            "all_planted": round(float(planted.all(1).mean()), 3),
            "none_planted": round(float((~planted).all(1).mean()), 3),
            "still": round(float((speed < STILL_SPEED).mean()), 3),
            "speed_mps": round(float(speed.mean()), 3)}


def window_stats(sampler, rng, n: int) -> dict:
    """What the loss sees over n random windows of a WindowSampler."""
    b = sampler.batch(rng, n)
    lab = b["contact"]
    planted = lab > 0.5
    vel = b["vel"]                                   # (n, F, 3) m/frame at 30 fps
    horiz = np.linalg.norm(vel[..., [0, 2]], axis=-1) * 30.0
    win_speed = horiz.mean(1)
    return {"windows": n, "label_mean": round(float(lab.mean()), 3), "label_var": round(float(lab.var()), 3),
            "planted": round(float(planted.mean()), 3), "all_planted": round(float(planted.all(-1).mean()), 3),
            "still_frames": round(float((horiz < STILL_SPEED).mean()), 3),
            "still_windows": round(float((win_speed < STILL_SPEED).mean()), 3),
            "vel_zero_l1": round(float(np.abs(vel).mean()), 5),
            "vel_zero_l2_cm2": round(float(((vel * 100) ** 2).mean()), 3),
            "speed_median_mps": round(float(np.median(win_speed)), 3)}


def window_metrics(out: dict, b: dict) -> dict:
    """Contact and velocity numbers of network outputs on a batch (torch tensors)."""
    c, lab = out["contact"].detach(), b["contact"]
    pred, true = c > 0.5, lab > 0.5
    tp = float((pred & true).sum())
    f1 = 2 * tp / max(float(pred.sum() + true.sum()), 1.0)
    zero = float(b["vel"].abs().mean())
    path_true = b["vel"][..., [0, 2]].norm(dim=-1).sum(1)
    path_pred = out["vel"].detach()[..., [0, 2]].norm(dim=-1).sum(1)
    moving = path_true > 0.1 * b["vel"].shape[1] / 30.0  # windows moving faster than 0.1 m/s
    return {"contact_mse": round(float(((c - lab) ** 2).mean()), 4), "contact_f1": round(f1, 3),
            "pred_planted": round(float(pred.float().mean()), 3), "true_planted": round(float(true.float().mean()), 3),
            "vel_l1": round(float((out["vel"].detach() - b["vel"]).abs().mean()), 5),
            "vel0_l1": round(float((out["vel0"].detach() - b["vel"]).abs().mean()), 5),
            "vel_reset_l1": round(float((out["vel_reset"].detach() - b["vel"]).abs().mean()), 5),
            "vel_zero_l1": round(zero, 5),
            "path_ratio_moving": round(float((path_pred[moving] / path_true[moving]).median()) if bool(moving.any())
                                       else float("nan"), 3)}


def reset_with_truth(sampler, rng, n: int) -> dict:
    """The velocity reset fed with the true pose, root and rough velocity 0, for several contacts:
    what the reset alone gives the refiner."""
    import torch

    from ..solvers.open_model import Kinematics, reset_velocity
    from .trainer import to_torch

    b = to_torch(sampler.batch(rng, n), "cpu")
    kin = Kinematics()
    root_cam = b["pose_cam"][:, :, 0]
    _, sites_cam, _ = kin(b["pose_cam"], offsets=b["offsets"][:, None])
    c2w = b["root_world"] @ root_cam.transpose(-1, -2)
    feet = (c2w[:, :, None] @ sites_cam[..., None])[..., 0]
    v0 = torch.zeros_like(b["vel"])
    rows = {"vel_zero_l1": round(float(b["vel"].abs().mean()), 5)}
    for name, c in (("true contacts", b["contact"]), ("all planted", torch.ones_like(b["contact"])),
                    ("label mean 0.67", torch.full_like(b["contact"], 0.67)),
                    ("true, swing foot wrongly planted 1 in 4 frames",
                     torch.where(torch.rand_like(b["contact"]) < 0.25, torch.ones_like(b["contact"]), b["contact"]))):
        r = reset_velocity(b["root_world"], v0, feet, c)
        rows[name] = round(float((r - b["vel"]).abs().mean()), 5)
    # gradient of the reset with respect to the rough velocity when every point is planted
    v = torch.zeros_like(b["vel"], requires_grad=True)
    reset_velocity(b["root_world"], v, feet, torch.ones_like(b["contact"])).sum().backward()
    rows["d_reset/d_v0 (all planted, frames 1..)"] = round(float(v.grad[:, 1:].abs().mean()), 6)
    return rows


def short_run(steps: int, batch: int, overrides: dict, seed: int = 0, eval_windows: int = 64, log=print,
              save: str | None = None) -> dict:
    """A short training from scratch with config overrides, then window_metrics on fixed held-out
    windows (clips of retarget.HELD_OUT, seed 1)."""
    import time

    import torch

    from .synthetic import MotionArrays, SyntheticSettings, WindowSampler
    from .trainer import LOSS_WEIGHTS, TrainConfig, forward_batch, load_corpus, losses, to_torch
    from ..solvers.open_model import OpenWham, OpenWhamConfig

    base = json.loads((Path(__file__).resolve().parents[1] / "models" / "open_wham_train.json").read_text())
    cfg = {**base, "steps": steps, "batch": batch}
    for k, v in overrides.items():
        if isinstance(v, dict):
            cfg[k] = {**cfg.get(k, {}), **v}
        else:
            cfg[k] = v
    config = TrainConfig(**cfg)
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    settings = SyntheticSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in config.synthetic.items()})
    sampler = WindowSampler([MotionArrays.from_motion(m) for m in
                             load_corpus(DEFAULT_DATA_DIR, rule=config.held_out)], settings)
    # validation: windows of the 12 held-out subject-007 walks only (the 16-clip HELD_OUT set is
    # dominated by 002_06, a 19 s bend-and-lift with 94 % of its frames fully planted)
    held = WindowSampler([MotionArrays.from_motion(m) for m in
                          load_corpus(DEFAULT_DATA_DIR, held_out=True, rule="subject")], SyntheticSettings())
    vb = to_torch(held.batch(np.random.default_rng(1), eval_windows), "cpu")
    model = OpenWham(OpenWhamConfig.from_dict(config.model))
    weights = {**LOSS_WEIGHTS, **config.loss_weights}
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, (config.lr_final / config.lr) ** (1.0 / steps))
    rng = np.random.default_rng(seed)
    t0 = time.time()
    for step in range(1, steps + 1):
        b = to_torch(sampler.batch(rng, config.batch), "cpu")
        teacher = (torch.from_numpy(rng.uniform(size=config.batch) < config.contact_teacher)
                   if config.contact_teacher > 0 else None)
        terms = losses(model, forward_batch(model, b, teacher), b)
        total = sum(weights[k] * v for k, v in terms.items())
        opt.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        opt.step()
        sched.step()
        if step % 50 == 0:
            log(json.dumps({"step": step, "loss": round(float(total.detach()), 3), "s_per_step": round((time.time() - t0) / step, 2)}))
    if save:
        torch.save(model.state_dict(), save)
    model.eval()
    with torch.no_grad():
        metrics = window_metrics(forward_batch(model, vb), vb)
    return {"steps": steps, "batch": batch, "seed": seed, "overrides": overrides, **metrics,
            "minutes": round((time.time() - t0) / 60, 1)}


def main(argv=None) -> int:
    from .synthetic import MotionArrays, SyntheticSettings, WindowSampler
    from .trainer import DEFAULT_DATA, load_corpus

    p = argparse.ArgumentParser(prog="python -m wham_blender.training.diagnose")
    p.add_argument("what", choices=["labels", "reset", "short"])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--set", default="{}", help="JSON config overrides for `short`")
    p.add_argument("--save", default=None, help="`short`: also save the trained state dict here")
    p.add_argument("--data", default=str(DEFAULT_DATA))
    p.add_argument("--windows", type=int, default=256)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.what == "short":
        print(json.dumps(short_run(args.steps, args.batch, json.loads(args.set), args.seed, save=args.save)), flush=True)
        return 0
    motions = load_corpus(args.data)
    if args.what == "reset":
        sampler = WindowSampler([MotionArrays.from_motion(m) for m in motions], SyntheticSettings())
        print(json.dumps(reset_with_truth(sampler, np.random.default_rng(args.seed), args.windows)))
        return 0
    rows = [clip_label_stats(m) for m in motions]
    for r in rows:
        print(json.dumps(r))
    w = np.array([r["frames"] for r in rows], float)
    pooled = {k: round(float(np.average([r[k] for r in rows], weights=w)), 3)
              for k in ("all_planted", "none_planted", "still")}
    pooled["planted"] = [round(float(v), 3) for v in np.average([r["planted"] for r in rows], axis=0, weights=w)]
    print(json.dumps({"pooled_clips": len(rows), **pooled}))
    sampler = WindowSampler([MotionArrays.from_motion(m) for m in motions], SyntheticSettings())
    print(json.dumps(window_stats(sampler, np.random.default_rng(args.seed), args.windows)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
