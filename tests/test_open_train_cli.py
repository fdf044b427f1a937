"""`python -m wham_blender train`: a tiny real training run on three CMU clips (files, resume,
the printed accuracy table, one-line errors) and `--model` picking the trained weights."""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from conftest import REPO, shared_path

from wham_blender import settings as settings_mod
from wham_blender.errors import MissingAssetError

CLIPS = ("002/002_02.bvh", "006/006_08.bvh", "006/006_09.bvh")  # the three shortest CMU clips
# Tiny network and schedule: a few seconds per run on the shared CPU.
TINY = {"steps": 4, "batch": 2, "lr": 0.002, "lr_final": 0.001, "log_every": 1, "save_every": 2,
        "model": {"d_embed": 16, "n_layers": 1, "d_refiner": 16, "refiner_layers": 1, "embed_dropout": 0.1,
                  "lstm_dropout": 0.0, "root_from_camera": True}}


def run_cli(*args, cwd=REPO):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "wham_blender", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=600)


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    root = tmp_path_factory.mktemp("bvh")
    for rel in CLIPS:
        shutil.copy(shared_path("data", "cmu", *rel.split("/")), root / Path(rel).name)
    config = root.parent / "tiny.json"
    config.write_text(json.dumps(TINY))
    return root, config


@pytest.fixture(scope="module")
def trained(library, tmp_path_factory):
    root, config = library
    out = tmp_path_factory.mktemp("model") / "studio.pt"
    proc = run_cli("train", "--bvh", root, "-o", out, "--config", config, "--progress", "json")
    return out, proc


def sha(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test_train_writes_weights_config_checkpoint_and_prints_the_table(trained):
    out, proc = trained
    assert proc.returncode == 0, proc.stderr
    assert out.is_file() and out.with_suffix(".json").is_file() and out.with_suffix(".ckpt").is_file()
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["steps_done"] == 4 and meta["network"]["d_embed"] == 16
    # held-out split: every 10th clip, at least one → the last of the three in name order
    assert meta["held_out_clips"] == ["006_09"] and sorted(meta["train_clips"]) == ["002_02", "006_08"]
    assert "| trained (studio.pt) |" in proc.stdout and "| start (open_wham.pt) |" in proc.stdout
    assert "PA-MPJPE (mm)" in proc.stdout
    rows = meta["accuracy"]["rows"]
    assert set(rows) == {"trained (studio.pt)", "start (open_wham.pt)"}
    assert all(v == v for v in rows["trained (studio.pt)"].values())  # no NaN
    events = [json.loads(line) for line in proc.stderr.splitlines() if line.startswith("{")]
    train_events = [e for e in events if e.get("stage") == "train"]
    # the sink writes at most one update per 0.1 s within a stage, and always the first and the last: steps
    # faster than that are not each reported (this test's 4 steps take 0.05-0.2 s each on the 2-core machine)
    done = [e["done"] for e in train_events]
    assert done[0] == 1 and done[-1] == 4 == train_events[-1]["total"] and done == sorted(set(done))
    assert f"--model {out}" in proc.stdout


def test_resume_continues_to_the_same_weights(library, trained, tmp_path):
    """Stop after 2 of 4 steps, resume: bit-identical to the uninterrupted run (same thread count)."""
    from wham_blender.training.library import train_library

    root, config = library
    out, _ = trained
    part = tmp_path / "part.pt"
    # an interrupted run: the same command stopped after its step-2 checkpoint
    train_library(root, part, config=config, stop_after=2, log=lambda *_: None)
    assert json.loads(part.with_suffix(".json").read_text())["steps_done"] == 2
    proc = run_cli("train", "--bvh", root, "-o", part, "--config", config, "--resume")
    assert proc.returncode == 0, proc.stderr
    assert "resuming at step 3" in proc.stdout
    assert json.loads(part.with_suffix(".json").read_text())["steps_done"] == 4
    a, b = torch.load(part, weights_only=True), torch.load(out, weights_only=True)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_fine_tune_from_init_keeps_its_architecture(library, trained, tmp_path):
    root, config = library
    out, _ = trained
    tuned = tmp_path / "tuned.pt"
    proc = run_cli("train", "--bvh", root, "-o", tuned, "--init", out, "--steps", 1, "--batch", 1)
    assert proc.returncode == 0, proc.stderr
    meta = json.loads(tuned.with_suffix(".json").read_text())
    assert meta["network"]["d_embed"] == 16 and meta["init"]["sha256"] == sha(out)
    assert "| start (studio.pt) |" in proc.stdout


def _one_error_line(proc) -> str:
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    return lines[0]


def test_bad_libraries_give_one_error_line(tmp_path):
    missing = _one_error_line(run_cli("train", "--bvh", tmp_path / "nope", "-o", tmp_path / "m.pt"))
    assert "BVH folder not found" in missing
    (tmp_path / "empty").mkdir()
    assert "no .bvh files" in _one_error_line(run_cli("train", "--bvh", tmp_path / "empty", "-o", tmp_path / "m.pt"))
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    line = _one_error_line(run_cli("train", "--bvh", bad, "-o", tmp_path / "m.pt"))
    assert "broken.bvh" in line


def test_resume_without_a_checkpoint_is_one_error_line(library, tmp_path):
    root, config = library
    line = _one_error_line(run_cli("train", "--bvh", root, "-o", tmp_path / "m.pt", "--config", config, "--resume"))
    assert "nothing to resume" in line


def test_model_flag_picks_the_trained_weights(trained, tmp_path):
    from wham_blender.cli import build_parser

    out, _ = trained
    args = build_parser().parse_args(["solve", "clip.mp4", "--tracks", "t.npz", "--camera-file", "c.npz", "-o", "r.npz",
                                      "--model", str(out)])
    s = settings_mod.settings_from_args(args)
    assert s.open_model == str(out)
    assert settings_mod.to_argv(s, ["solve"]) == ["--model", str(out)]
    with pytest.raises(MissingAssetError, match="not found"):
        settings_mod.CaptureSettings(open_model=str(tmp_path / "none.pt")).validated()
    lonely = tmp_path / "lonely.pt"
    shutil.copy(out, lonely)
    with pytest.raises(MissingAssetError, match="lonely.json"):
        settings_mod.CaptureSettings(open_model=str(lonely)).validated()
    clip = Path(__file__).resolve().parents[1] / "samples" / "sample.mp4"   # a real clip: the model is what is missing
    proc = run_cli("capture", clip, "-o", tmp_path / "r.npz", "--model", tmp_path / "none.pt")
    assert "open WHAM model not found" in _one_error_line(proc)


def test_the_open_solver_runs_the_model_it_is_given(trained):
    """The trained file (not the shipped one) solves: its SHA-256 is in the result."""
    from wham_blender.training import retarget, synthetic
    from wham_blender.solvers.open_solver import solve_track_open

    out, _ = trained
    seq = synthetic.benchmark_sequence(retarget.load_cmu_motion(shared_path("data", "cmu", "006", "006_09.bvh")), 0)
    person = solve_track_open(seq["track"], seq["cam_R_true"], seq["K"], 30.0, width=1920, height=1080, weights=out)
    assert person.weights_sha256 == sha(out)
