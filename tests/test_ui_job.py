"""core/jobs/job.py: engine work in a worker thread or a subprocess, progress, errors, cancel."""
from __future__ import annotations

import os
import sys
import time

import pytest

import conftest

pkg = conftest.load_extension()
from wham_capture.core.jobs import job as jobs  # noqa: E402
from wham_capture.core.jobs.settings import EngineOptions  # noqa: E402
from wham_capture.wham_blender.errors import CancelledError, InputError, MissingAssetError  # noqa: E402
from wham_capture.wham_blender.settings import CaptureSettings  # noqa: E402


def _wait_for(condition, timeout: float = 30.0) -> None:
    """Wait until ``condition()`` holds (an event the job reports), polling; fail on timeout."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "the job never reported the awaited event"
        time.sleep(0.005)


def _counting(n, delay=0.02):
    def work(progress):
        for i in range(n):
            progress.update("count", i, n, f"step {i}")
            time.sleep(delay)
        progress.update("count", n, n)
        return n
    return work


def test_thread_job_reports_progress_and_result():
    job = jobs.ThreadJob("Count", _counting(10)).start()
    seen = set()
    while not job.finished:
        seen.add(job.poll().stage)
        time.sleep(0.01)
    status = job.poll()
    assert status.finished and not status.cancelled and not status.error
    assert status.fraction == 1.0 and job.outcome() == 10 and "count" in seen | {status.stage}
    assert status.text().startswith("Count – count: 100%")


def test_thread_job_error_is_one_line_and_reraised():
    def work(progress):
        raise InputError("clip has no frames\nsecond line")
    status = jobs.ThreadJob("Broken", work).start().wait()
    assert status.error == "clip has no frames" and not status.cancelled
    assert jobs.describe_error(ZeroDivisionError("x")).startswith("internal error (ZeroDivisionError")


def test_cancel_stops_a_thread_job_within_a_second():
    job = jobs.begin(jobs.ThreadJob("Slow", _counting(1000, delay=0.05)))
    try:
        _wait_for(lambda: job.poll().stage == "count")    # the work has started
        with pytest.raises(jobs.BusyError, match="still running"):
            jobs.begin(jobs.ThreadJob("Other", _counting(1)))
        started = time.monotonic()
        assert jobs.cancel_active()
        status = job.wait(timeout=5)
        assert time.monotonic() - started < 1.0
        assert status.finished and status.cancelled and not status.error
        with pytest.raises(CancelledError):
            job.outcome()
    finally:
        jobs.end(job)
    assert jobs.active_job() is None and not jobs.cancel_active()


def test_a_worker_that_ignores_the_cancel_is_abandoned_after_a_second():
    release = __import__("threading").Event()

    def stubborn(progress):
        progress.update("solve", 0, 1)
        release.wait(10)                     # a long network call with no progress updates
        return "late"
    job = jobs.begin(jobs.ThreadJob("Solve", stubborn))
    try:
        _wait_for(lambda: job.poll().stage == "solve")    # the worker is inside its long call
        started = time.monotonic()
        job.cancel()
        status = job.wait(timeout=5)
        assert status.finished and status.cancelled
        assert jobs.CANCEL_GRACE_S <= time.monotonic() - started < jobs.CANCEL_GRACE_S + 0.5
        with pytest.raises(CancelledError):
            job.outcome()
        other = jobs.begin(jobs.ThreadJob("Next", _counting(1)))   # the next step is not blocked
        assert other.wait(5).finished
        jobs.end(other)
    finally:
        release.set()
        jobs.end(job)
    assert jobs.active_job() is None


def _engine(*args):
    return [sys.executable, "-m", "wham_blender", *args]


def test_subprocess_job_turns_the_engine_cli_failure_into_its_one_line_reason(tmp_path):
    out = tmp_path / "tracks.npz"
    argv = _engine("track", str(tmp_path / "missing.mp4"), "-o", str(out), "--progress", "json")
    status = jobs.SubprocessJob("Track", argv, load=lambda: None, output=str(out)).start().wait(timeout=120)
    assert status.finished and not status.cancelled
    assert "not found" in status.error and "missing.mp4" in status.error and "\n" not in status.error
    assert not out.exists()


def test_subprocess_job_streams_engine_progress_and_is_killed_on_cancel(tmp_path):
    import test_ui_support as support

    clip = support.write_clip(tmp_path / "long.mp4", n_frames=400)
    out = tmp_path / "tracks.npz"
    argv = _engine("track", str(clip), "-o", str(out), "--cache", str(tmp_path / "cache"),
                   "--progress", "json")
    job = jobs.SubprocessJob("Track", argv, load=lambda: None, output=str(out)).start()
    deadline = time.monotonic() + 120
    while not job.poll().stage and not job.finished and time.monotonic() < deadline:
        time.sleep(0.05)
    status = job.poll()
    assert status.stage and not status.finished, status.error   # a JSON progress line came through
    started = time.monotonic()
    job.cancel()
    status = job.wait(timeout=10)
    assert time.monotonic() - started < 1.5
    assert status.cancelled and job.process.returncode != 0 and not out.exists()


def test_where_the_engine_runs(tmp_path):
    assert jobs.resolve_engine(EngineOptions(engine_mode="INTERNAL")) is None   # the .venv has every package
    assert jobs.resolve_engine(EngineOptions(engine_mode="AUTO")) == sys.executable   # a worker process
    with pytest.raises(MissingAssetError, match="Install Engine"):
        jobs.resolve_engine(EngineOptions(engine_mode="EXTERNAL"))
    # Install Engine's environment, when there is one, is where AUTO and an empty External Python run
    assert jobs.resolve_engine(EngineOptions(engine_mode="AUTO", engine_python="/env/python")) == "/env/python"
    assert jobs.resolve_engine(EngineOptions(engine_mode="EXTERNAL", engine_python=sys.executable)) == sys.executable
    with pytest.raises(MissingAssetError, match="not found"):
        jobs.resolve_engine(EngineOptions(engine_mode="EXTERNAL", python_path=str(tmp_path / "python")))
    assert jobs.resolve_engine(EngineOptions(engine_mode="EXTERNAL", python_path=sys.executable)) == sys.executable


def test_track_job_runs_in_a_subprocess_and_loads_its_output(tmp_path):
    import test_ui_support as support

    clip = support.write_clip(tmp_path / "clip.mp4", n_frames=6)
    out = tmp_path / "tracks.npz"
    settings = CaptureSettings(cache_dir=str(tmp_path / "cache"))
    status = (job := jobs.track_job(str(clip), settings, str(out), sys.executable)).start().wait(timeout=180)
    assert isinstance(job, jobs.SubprocessJob) and not status.error, status.error
    outcome = job.outcome()
    assert out.exists() and outcome.tracks.tracks == {} and outcome.thumbnails == {} and os.path.getsize(out) > 0


def test_a_native_crash_of_the_engine_process_becomes_one_report_line(tmp_path):
    """The engine runs in a worker process by default: a segfault there is a report, not a lost session."""
    crash = [sys.executable, "-c", "import ctypes, sys; print('{\"stage\": \"track people\", \"done\": 1, \"total\": 9}', "
             "file=sys.stderr, flush=True); ctypes.string_at(0)"]
    job = jobs.SubprocessJob("Track", crash, load=lambda: None, output=str(tmp_path / "out.npz")).start()
    status = job.wait(timeout=60)
    assert status.finished and not status.cancelled
    assert "crashed (SIGSEGV) during track people" in status.error and "Blender is unaffected" in status.error
    assert "\n" not in status.error
