"""The README's batch recipe through the bpy module: a folder of clips → files, log, exit status.

``core.jobs.batch`` turns the scene's sidebar choices into ``python -m wham_blender batch`` flags and
runs the engine's batch (in this process here, since the bpy module's Python has the engine), so
these tests run the real captures and bakes in child processes.
"""
from __future__ import annotations

import sys

import json
import shutil

import pytest

import test_ui_support as support

bpy = pytest.importorskip("bpy")


@pytest.fixture
def batch():
    clip, cache = support.shared_people_run()
    support.fresh_scene(cache)
    from wham_capture.core.jobs import batch

    return batch, clip


def _log(capsys) -> list[str]:
    return [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith(("ok ", "skip ", "FAIL"))]


def test_batch_writes_each_clip_logs_each_clip_fails_when_one_fails_and_a_rerun_skips(tmp_path, batch, capsys):
    batch_mod, clip = batch
    clips = tmp_path / "clips"
    clips.mkdir()
    shutil.copy(clip, clips / "a_walk.mp4")
    (clips / "b_broken.mp4").write_bytes(b"\x00" * 2048)
    shutil.copy(clip, clips / "c_walk.mov")
    (clips / "notes.txt").write_text("not a clip")
    out = tmp_path / "out"
    argv = [str(clips), "--out", str(out), "--camera", "STATIC", "--no-mesh", "--preset", "unity"]
    status = batch_mod.main(argv)
    lines = _log(capsys)
    assert status == 1
    assert [ln.split()[:2] for ln in lines] == [["ok", "a_walk.mp4"], ["FAIL", "b_broken.mp4"], ["ok", "c_walk.mov"]]
    assert "b_broken.mp4" in lines[1] and "cannot open it as a video" in lines[1]        # with its reason
    outputs = {f"{s}.{k}" for s in ("a_walk", "c_walk") for k in ("npz", "blend", "fbx", "glb", "batch.json")}
    assert {p.name for p in out.iterdir()} == outputs | {"summary.json"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["engine"] == "local"
    assert {s: c["status"] for s, c in summary["clips"].items()} == {"a_walk": "done", "b_broken": "failed",
                                                                      "c_walk": "done"}

    # The same command again: the captured clips are current and skipped, the broken one is retried.
    assert batch_mod.main(argv) == 1
    assert [ln.split()[:2] for ln in _log(capsys)] == [["skip", "a_walk.mp4"], ["FAIL", "b_broken.mp4"],
                                                       ["skip", "c_walk.mov"]]


def test_batch_exit_status_is_zero_when_every_clip_worked(tmp_path, batch, capsys):
    batch_mod, clip = batch
    clips = tmp_path / "clips"
    clips.mkdir()
    shutil.copy(clip, clips / "walk.mp4")
    status = batch_mod.main([str(clips), "--out", str(tmp_path / "out"), "--formats", "glb", "--camera", "STATIC"])
    assert status == 0
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["summary.json", "walk.batch.json", "walk.glb",
                                                                     "walk.npz"]
    assert "1 of 1 clip(s) captured" in capsys.readouterr().out


def test_sidebar_choices_and_overrides_become_the_engine_batch_flags(tmp_path, batch):
    batch_mod, _ = batch
    props = bpy.context.scene.wham_capture
    props.camera_mode = 'FOOTAGE'
    props.stride = 2
    props.root_mode = 'root_bone'
    settings = batch_mod.BatchSettings(out_dir=str(tmp_path / "out"), formats=("fbx",),
                                       overrides={"export_preset": "unreal", "person_mode": "ALL"},
                                       engine="ray", workers=2, gyro_dir=str(tmp_path))
    argv, python = batch_mod.engine_argv(tmp_path, settings)
    assert python == sys.executable             # the engine runs in a worker process of this Python
    pairs = dict(zip(argv[3::1], argv[4::1]))
    assert argv[:4] == ["batch", str(tmp_path), "-o", str(tmp_path / "out")]
    for flag, value in (("--camera", "footage"), ("--stride", "2"), ("--person", "all"), ("--preset", "unreal"),
                        ("--root-mode", "root_bone"), ("--formats", "fbx"), ("--engine", "ray"), ("--workers", "2"),
                        ("--gyro-dir", str(tmp_path))):
        assert pairs[flag] == value, flag
    assert "--progress" not in argv and "--no-mesh" not in argv
    # The engine's own parser accepts exactly these flags.
    from wham_capture.wham_blender import cli

    args = cli.build_parser().parse_args(argv)
    assert args.command == "batch" and args.camera == "footage" and args.engine == "ray"


def test_batch_with_no_clips_or_no_folder_fails(tmp_path, batch, capsys):
    batch_mod, _ = batch
    (tmp_path / "empty").mkdir()
    assert batch_mod.main([str(tmp_path / "empty"), "--out", str(tmp_path / "out")]) == 1
    assert batch_mod.main([str(tmp_path / "missing"), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "no video clips" in err and "clip folder not found" in err
    with pytest.raises(SystemExit):
        batch_mod.main([str(tmp_path / "empty"), "--out", str(tmp_path / "out"), "--formats", "obj"])
