"""The preferences' "Train on my BVH library" button: the operator, its job and its one-line errors."""
from __future__ import annotations

import json
import shutil
import sys

import pytest

import conftest
import test_ui_support as support

bpy = pytest.importorskip("bpy")
pkg = conftest.load_extension()
from wham_capture.core.jobs import job as jobs  # noqa: E402

TINY = {"steps": 2, "batch": 1, "log_every": 1, "save_every": 1,
        "model": {"d_embed": 8, "n_layers": 1, "d_refiner": 8, "refiner_layers": 1, "lstm_dropout": 0.0,
                  "root_from_camera": True}}


def test_train_job_runs_the_train_command_and_resumes_from_its_checkpoint(tmp_path):
    lib = tmp_path / "lib"
    lib.mkdir()
    for rel in ("006/006_08.bvh", "006/006_09.bvh"):
        shutil.copy(conftest.shared_path("data", "cmu", *rel.split("/")), lib)
    out = tmp_path / "studio.pt"
    argv = jobs.train_argv(sys.executable, str(lib), str(out))
    assert argv[1:5] == ["-m", "wham_blender", "train", "--bvh"] and "--resume" not in argv
    config = tmp_path / "tiny.json"
    config.write_text(json.dumps(TINY))
    job = jobs.train_job(sys.executable, str(lib), str(out))
    job.argv[-2:-2] = ["--config", str(config)]     # the button's command with a tiny schedule
    status = job.start().wait(timeout=600)
    assert not status.error, status.error
    assert job.outcome() == str(out) and out.is_file() and out.with_suffix(".ckpt").is_file()
    assert "--resume" in jobs.train_argv(sys.executable, str(lib), str(out))   # a later click resumes


def test_the_button_without_a_library_reports_one_line():
    support.extension()
    prefs = pkg.preferences.get_preferences()
    prefs.train_bvh_dir = ""
    with pytest.raises(RuntimeError, match="BVH Library"):   # an operator's error report
        bpy.ops.wham.train_library()
    assert "\n" not in bpy.context.scene.wham_capture.last_report.strip()
