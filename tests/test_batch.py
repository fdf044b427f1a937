"""``python -m wham_blender batch``: a folder of clips on a local Ray cluster and on the local engine.

Two good clips (2 s cuts of samples/sample.mp4, written with OpenCV) and one broken file. The
batch runs as the user runs it, a ``python -m wham_blender batch`` process, so its children (the
real ``capture`` and ``bake`` commands) and its Ray cluster are real too. The Ray runs keep a
small footprint: two CPUs, no dashboard, a private temp folder, shut down when the batch ends.
"""
from __future__ import annotations

import glob
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

import conftest

pytest.importorskip("ray")
cv2 = pytest.importorskip("cv2")

SAMPLE = conftest.REPO / "samples" / "sample.mp4"
GOOD = ("a_walk", "c_walk")
OUTPUTS = ("npz", "blend", "fbx", "glb")
# Capture flags for every run here: a static camera keeps each clip's capture short.
CAPTURE = ["--camera", "static"]


def cut(path: Path, start_s: float, seconds: float) -> Path:
    """``seconds`` of samples/sample.mp4 from ``start_s``, re-encoded with OpenCV."""
    cap = cv2.VideoCapture(str(SAMPLE))
    fps = cap.get(cv2.CAP_PROP_FPS)
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    cap.set(cv2.CAP_PROP_POS_FRAMES, round(start_s * fps))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    for _ in range(round(seconds * fps)):
        ok, frame = cap.read()
        assert ok, f"{SAMPLE} ended early"
        writer.write(frame)
    writer.release()
    cap.release()
    return path


@pytest.fixture(scope="module")
def clips(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("clips")
    cut(folder / "a_walk.mp4", 0.0, 2.0)
    (folder / "b_broken.mp4").write_bytes(b"\x00" * 2048)
    cut(folder / "c_walk.mp4", 3.0, 2.0)
    (folder / "notes.txt").write_text("not a clip")
    return folder


def batch(*args, env=None, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "wham_blender", "batch", *map(str, args)], cwd=conftest.REPO,
                          capture_output=True, text=True, env=env, **kwargs)


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def statuses(out: Path) -> dict:
    return {stem: c["status"] for stem, c in summary(out)["clips"].items()}


def partials(out: Path) -> list[str]:
    return [p.name for p in out.iterdir() if ".partial" in p.name or p.name.startswith(".")]


def processes_naming(text: str) -> list[str]:
    """Command lines of live processes that mention ``text`` (children left behind)."""
    found = []
    for path in glob.glob("/proc/[0-9]*/cmdline"):
        if int(path.split("/")[2]) == os.getpid():
            continue
        try:
            cmdline = Path(path).read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmdline:
            found.append(cmdline)
    return found


def assert_outputs(out: Path, stem: str) -> None:
    from wham_blender.io.results import load

    results = load(out / f"{stem}.npz")
    assert results.persons and results.n_frames == 60
    blend = (out / f"{stem}.blend").read_bytes()[:64]     # Blender 5 writes zstd-compressed files
    assert blend.startswith(b"BLENDER") or (blend.startswith(b"\x28\xb5\x2f\xfd") and b"BLENDER" in blend)
    assert (out / f"{stem}.fbx").read_bytes()[:18] == b"Kaydara FBX Binary"
    assert (out / f"{stem}.glb").read_bytes()[:4] == b"glTF"


@pytest.fixture(scope="module")
def ray_run(clips, tmp_path_factory):
    """The three clips with two workers on a local Ray cluster the batch starts and stops itself."""
    out = tmp_path_factory.mktemp("out_ray")
    result = batch(clips, "-o", out, "--engine", "ray", "--workers", 2, "--preset", "unity", *CAPTURE, timeout=300)
    return out, result


def test_ray_batch_writes_the_good_clips_and_reports_the_broken_one(ray_run):
    out, result = ray_run
    assert result.returncode == 1, result.stderr[-3000:]
    errors = [ln for ln in result.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "b_broken" in errors[0] and "cannot open it as a video" in errors[0]
    assert summary(out)["engine"] == "ray"
    assert statuses(out) == {"a_walk": "done", "b_broken": "failed", "c_walk": "done"}
    clips = summary(out)["clips"]
    assert clips["b_broken"]["error"].startswith("capture: ") and clips["a_walk"]["error"] == ""
    assert all(clips[s]["seconds"] > 0 for s in clips)
    for stem in GOOD:
        assert_outputs(out, stem)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [f"{s}.{k}" for s in GOOD for k in (*OUTPUTS, "batch.json")] + ["summary.json"])
    # Progress per clip (its stages) and overall, on stderr.
    for stem in GOOD:
        assert f"{stem}: capture" in result.stderr and f"{stem}: bake" in result.stderr
        assert f"{stem}: done in" in result.stderr
    assert "batch: 3/3 finished (2 done, 0 skipped, 1 failed)" in result.stderr
    assert not processes_naming(str(out))


def test_rerun_skips_current_clips_and_retries_the_failed_one(clips, ray_run):
    out, _ = ray_run
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.name != "summary.json"}
    result = batch(clips, "-o", out, "--engine", "local", "--preset", "unity", *CAPTURE, timeout=120)
    assert result.returncode == 1
    assert statuses(out) == {"a_walk": "skipped", "b_broken": "failed", "c_walk": "skipped"}
    assert summary(out)["engine"] == "local"
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.name != "summary.json"} == before
    assert "a_walk: skipped (outputs are current)" in result.stderr
    # --progress json: the add-on's JSON lines (a "batch" stage with done/total, one event per clip).
    result = batch(clips, "-o", out, "--preset", "unity", "--progress", "json", *CAPTURE, timeout=120)
    messages = [json.loads(ln) for ln in result.stderr.splitlines() if ln.startswith("{")]
    events = {m["clip"]: m["status"] for m in messages if m.get("event") == "clip"}
    assert events == {"a_walk": "skipped", "b_broken": "failed", "c_walk": "skipped"}
    stages = [m for m in messages if m.get("stage") == "batch"]
    assert stages[-1]["done"] == stages[-1]["total"] == 3
    errors = [ln for ln in result.stderr.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 1 and errors[0].startswith("error: 1 of 3 clip(s) failed (b_broken: ")
    assert messages[-1]["event"] == "error" and messages[-1]["message"] == errors[0].removeprefix("error: ")


def test_the_key_follows_clip_content_and_output_settings_not_names_or_cache(clips, ray_run, tmp_path):
    from wham_blender import batch as engine

    out, _ = ray_run
    base = engine.BatchOptions(out_dir=str(out), capture_args=tuple(CAPTURE), preset="unity")
    current = {t.stem: engine.is_current(t) for t in engine.make_tasks(engine.find_clips(clips), base)}
    assert current == {"a_walk": True, "b_broken": False, "c_walk": True}
    # A cache folder and the progress format do not change the outputs; the preset and flags do.
    same = engine.BatchOptions(out_dir=str(out), capture_args=(*CAPTURE, "--cache", str(tmp_path), "--progress",
                                                               "json"), preset="unity")
    a = clips / "a_walk.mp4"
    assert engine.clip_key(a, same) == engine.clip_key(a, base)
    for changed in (engine.BatchOptions(out_dir=str(out), capture_args=tuple(CAPTURE), preset="unreal"),
                    engine.BatchOptions(out_dir=str(out), capture_args=(*CAPTURE, "--stride", "2"), preset="unity"),
                    engine.BatchOptions(out_dir=str(out), capture_args=tuple(CAPTURE), preset="unity", no_mesh=True)):
        assert engine.clip_key(a, changed) != engine.clip_key(a, base)
    # The same bytes under another name have the same key; one changed byte does not.
    (tmp_path / "renamed.mp4").write_bytes(a.read_bytes())
    assert engine.clip_key(tmp_path / "renamed.mp4", base) == engine.clip_key(a, base)
    (tmp_path / "edited.mp4").write_bytes(a.read_bytes() + b"\x00")
    assert engine.clip_key(tmp_path / "edited.mp4", base) != engine.clip_key(a, base)
    # A gyro log in --gyro-dir is part of its clip's key.
    gyro_dir = tmp_path / "gyro"
    gyro_dir.mkdir()
    (gyro_dir / "a_walk.gcsv").write_text("GYROFLOW IMU LOG\nversion,1.3\n")
    with_gyro = engine.BatchOptions(out_dir=str(out), capture_args=tuple(CAPTURE), preset="unity",
                                    gyro_dir=str(gyro_dir))
    tasks = {t.stem: t for t in engine.make_tasks(engine.find_clips(clips), with_gyro)}
    assert tasks["a_walk"].capture_argv[-2:] == ("--gyro", str(gyro_dir / "a_walk.gcsv"))
    assert tasks["a_walk"].key != engine.clip_key(a, base) and "--gyro" not in tasks["c_walk"].capture_argv
    assert not engine.is_current(tasks["a_walk"]) and engine.is_current(tasks["c_walk"])
    # An output that went missing or changed size makes its clip due again.
    task = next(t for t in engine.make_tasks([a], base))
    glb = out / "a_walk.glb"
    data = glb.read_bytes()
    glb.write_bytes(data + b"\x00")
    assert not engine.is_current(task)
    glb.write_bytes(data)
    assert engine.is_current(task)


def interrupt_when(argv: list[str], marker: str, sig: int) -> tuple[int, str, str]:
    """Run a batch, send ``sig`` when a stderr line contains ``marker``; (status, stderr before, after).

    The batch starts with SIGINT at its default, as from a terminal: a suite launched in the
    background of a non-interactive shell inherits SIGINT ignored, and Python keeps that."""
    proc = subprocess.Popen(argv, cwd=conftest.REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if marker in line:
            proc.send_signal(sig)
            break
    rest = proc.stderr.read()
    return proc.wait(timeout=60), "".join(seen), rest


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_interrupting_the_local_engine_stops_cleanly_and_a_rerun_resumes(clips, ray_run, tmp_path, sig):
    """a_walk's outputs are current (copied from the Ray run); c_walk is interrupted mid-capture
    (Ctrl-C, or SIGTERM as the add-on's Cancel and job schedulers send), then the rerun resumes."""
    source, _ = ray_run
    out = tmp_path / "out"
    out.mkdir()
    for k in (*OUTPUTS, "batch.json"):
        (out / f"a_walk.{k}").write_bytes((source / f"a_walk.{k}").read_bytes())
    good = tmp_path / "clips"
    good.mkdir()
    for stem in GOOD:
        (good / f"{stem}.mp4").symlink_to(clips / f"{stem}.mp4")
    argv = [sys.executable, "-m", "wham_blender", "batch", str(good), "-o", str(out), "--workers", "1",
            "--preset", "unity", *CAPTURE]
    status, before, after = interrupt_when(argv, "c_walk: capture", sig)
    assert before.count("a_walk: skipped") == 1
    assert status == 130, after
    assert after.strip().splitlines()[-1] == "error: cancelled"
    assert statuses(out) == {"a_walk": "skipped", "c_walk": "failed"}
    assert summary(out)["clips"]["c_walk"]["error"] == "cancelled"
    assert not partials(out), partials(out)
    assert not list(out.glob("c_walk.*"))
    assert not processes_naming(str(out))

    result = batch(good, "-o", out, "--workers", "1", "--preset", "unity", *CAPTURE, timeout=180)
    assert result.returncode == 0, result.stderr[-3000:]
    assert statuses(out) == {"a_walk": "skipped", "c_walk": "done"}
    assert_outputs(out, "c_walk")
    assert result.stdout.startswith("1 done, 1 skipped, 0 failed of 2 clip(s)")


def test_cleanup_removes_only_its_own_clips_temporaries(tmp_path):
    from wham_blender import batch as engine

    names = [".a.12-0123abcd.partial.npz", "..a.12-0123abcd.partial.npz.x1y2.tmp.npz", ".a.99-89abcdef.partial.glb",
             ".a.b.12-0123abcd.partial.npz", "a.npz", ".a.npz.partial"]
    for name in names:
        (tmp_path / name).write_bytes(b"")
    engine._remove_partials(str(tmp_path), "a", "12-0123abcd")       # one run's own temporaries
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names[2:])
    engine._remove_partials(str(tmp_path), "a")                      # any run's, before a clip starts
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names[3:])


def test_connecting_to_an_existing_ray_cluster_by_address(clips, tmp_path):
    """A cluster started by another process (as ``ray start --head`` would be); the batch connects to it."""
    broken = tmp_path / "clips"
    broken.mkdir()
    (broken / "b_broken.mp4").symlink_to(clips / "b_broken.mp4")
    ray_tmp = tempfile.mkdtemp(prefix="wham_ray_head_")   # short: Ray's socket paths must stay < 108 bytes
    head = subprocess.Popen([sys.executable, "-c",
                             "import sys, ray\n"
                             f"ray.init(num_cpus=2, include_dashboard=False, _temp_dir={ray_tmp!r})\n"
                             "print(ray.get_runtime_context().gcs_address, flush=True)\n"
                             "sys.stdin.read()\n"
                             "ray.shutdown()\n"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        address = head.stdout.readline().strip()
        assert address, "the head process did not start a cluster"
        env = dict(os.environ, RAY_AUTH_MODE="token")   # a new Ray cluster uses the token in ~/.ray/auth_token
        result = batch(broken, "-o", tmp_path / "out", "--engine", "ray", "--address", address, env=env, timeout=120)
    finally:
        head.stdin.close()
        head.wait(timeout=60)
        shutil.rmtree(ray_tmp, ignore_errors=True)
    assert result.returncode == 1, result.stderr[-3000:]
    assert summary(tmp_path / "out")["engine"] == "ray"
    assert statuses(tmp_path / "out") == {"b_broken": "failed"}
    assert "cannot open it as a video" in summary(tmp_path / "out")["clips"]["b_broken"]["error"]


def test_a_child_that_crashes_natively_is_one_failed_clip_with_the_signal(tmp_path):
    from wham_blender import batch as engine

    crash = engine.run_child([sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGSEGV)"])
    assert crash.code == -signal.SIGSEGV and crash.reason.startswith("crashed (SIGSEGV)")
    failed = engine.run_child([sys.executable, "-c", "import sys; print('error: bad clip', file=sys.stderr); "
                                                     "sys.exit(1)"])
    assert (failed.code, failed.reason) == (1, "bad clip")
    # The children's CPU time and peak memory are measured (the bench's per-clip costs).
    busy = engine.run_child([sys.executable, "-c", "import time\nt = time.process_time()\n"
                                                   "while time.process_time() - t < 0.3: pass"])
    assert busy.code == 0 and busy.cpu_seconds >= 0.3 and busy.max_rss_mb > 1


@pytest.mark.parametrize("args, message", [
    (["{missing}"], "clip folder not found"),
    (["{empty}"], "no video clips"),
    (["{clips}", "--workers", "0"], "--workers must be at least 1"),
    (["{clips}", "--formats", "obj"], "unknown output format"),
    (["{clips}", "--gyro", "log.gcsv"], "--gyro-dir"),
    (["{clips}", "--gyro-dir", "{missing}"], "gyro folder not found"),
    (["{clips}", "--checkpoint", "{missing}"], "WHAM checkpoint not found"),
    (["{clips}", "--camera", "gyro"], "needs a gyro log"),
    (["{clips}", "--python", "{missing}"], "engine Python not found"),
    (["{clips}", "--blender", "{missing}"], "Blender not found"),
])
def test_bad_inputs_give_one_error_line(clips, tmp_path, args, message):
    (tmp_path / "empty").mkdir()
    names = {"missing": tmp_path / "missing", "empty": tmp_path / "empty", "clips": clips}
    result = batch(*(a.format(**names) for a in args), "-o", tmp_path / "out", timeout=60)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], result.stderr
    assert not (tmp_path / "out" / "summary.json").exists()


def test_the_blender_boot_runs_an_engine_subcommand_from_the_working_folder(tmp_path):
    """``--blender``: the bakes run as ``blender -b ... --python-expr BOOT -- bake ...``; the same
    BOOT line, run by this Python (Blender is not on the test machines), finds the engine in the
    working folder, reads the subcommand after ``--`` and exits with the subcommand's status."""
    from wham_blender import batch as engine

    assert engine.blender_engine("/opt/blender/blender")[:2] == ["/opt/blender/blender", "-b"]
    boot = engine.blender_engine("x")[engine.blender_engine("x").index("--python-expr") + 1]
    missing = tmp_path / "missing.npz"
    child = engine.run_child([sys.executable, "-I", "-c", boot, "--", "bake", str(missing), "--blend", "x.blend"])
    assert child.code == 1 and "not found" in child.reason and str(missing) in child.reason


def test_a_clip_whose_outputs_cannot_be_written_fails_alone(clips, tmp_path):
    """A file error in one clip's task (here its key file's name is taken by a folder) is that
    clip's failure; the next clip still runs."""
    folder = tmp_path / "clips"
    folder.mkdir()
    for stem in ("b_broken", "z_blocked"):
        (folder / f"{stem}.mp4").symlink_to(clips / "b_broken.mp4")
    out = tmp_path / "out"
    (out / "z_blocked.batch.json").mkdir(parents=True)
    result = batch(folder, "-o", out, "--workers", "1", timeout=120)
    assert result.returncode == 1
    clips_out = summary(out)["clips"]
    assert clips_out["z_blocked"]["status"] == "failed" and clips_out["z_blocked"]["error"].startswith("file error: ")
    assert clips_out["b_broken"]["status"] == "failed" and "cannot open it as a video" in clips_out["b_broken"]["error"]


def test_ctrl_c_on_ray_cancels_the_running_task_and_its_child(clips, tmp_path):
    folder = tmp_path / "clips"
    folder.mkdir()
    (folder / "c_walk.mp4").symlink_to(clips / "c_walk.mp4")
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "wham_blender", "batch", str(folder), "-o", str(out), "--engine", "ray",
            "--workers", "1", *CAPTURE]
    status, _, after = interrupt_when(argv, "c_walk: capture", signal.SIGINT)
    assert status == 130, after
    assert [ln for ln in after.splitlines() if ln.startswith("error: ")] == ["error: cancelled"]
    assert statuses(out) == {"c_walk": "failed"} and summary(out)["clips"]["c_walk"]["error"] == "cancelled"
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    assert not processes_naming(str(out))
