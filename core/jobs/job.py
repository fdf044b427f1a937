"""Run engine work off Blender's main thread, poll it from a modal timer, cancel it on request.

Two kinds of job, one interface (``start``, ``poll``, ``cancel``, ``wait``, ``outcome``):

- ``ThreadJob`` runs a function ``work(progress) -> result`` of the engine in a worker thread of
  Blender's own Python. Cancelling sets the progress sink's flag; the engine raises
  ``CancelledError`` at its next ``progress.update`` (every frame in the long loops).
- ``SubprocessJob`` runs ``python -m wham_blender <command> ... --progress json`` in an external
  Python (e.g. the project's ``.venv``) with the extension folder as working directory, reads the
  JSON progress lines from stderr and loads the file the command wrote. Cancelling terminates
  the process (then kills it after a second).

A modal operator calls ``poll()`` on each timer tick (bl_pkg's ``CommandHandle`` pattern); in
background mode (``bpy.app.background``) the operator calls ``wait()`` instead, which blocks
until the job ends and turns Ctrl-C into a cancel. Only one job runs at a time
(``begin``/``end``/``cancel_active``), so ``wham.cancel`` can reach it.

Engine work never touches bpy; a failed or cancelled step's scene changes are rolled back by
``core.scene.Transaction`` on the main thread.
"""
from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import threading
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

from ...wham_blender.errors import BusyError, CancelledError, CaptureError, MissingAssetError, WhamError
from ...wham_blender import progress as progress_mod
from ...wham_blender.progress import Progress

EXTENSION_ROOT = Path(__file__).resolve().parents[2]


INSTALL_HINT = "Preferences → Add-ons → WHAM Capture → Install Engine"


def engine_setup_hint() -> str:
    """How to give the engine its packages, true for an installed extension and a checkout alike."""
    return f"run {INSTALL_HINT} (it sets up the engine's own Python; nothing else to do)"


def training_available(root: Path = EXTENSION_ROOT) -> bool:
    """Whether this copy of the add-on ships the open-WHAM trainer (the extension zip leaves it out)."""
    return (Path(root) / "wham_blender" / "training" / "trainer.py").is_file()
ENGINE_PACKAGES = ("numpy", "torch", "cv2", "mediapipe", "scipy")
KILL_AFTER_S = 1.0  # a terminated engine process that has not exited by then is killed
# A cancelled worker thread that has not stopped by then is abandoned: the step ends at once as
# cancelled, and whatever the thread still returns is thrown away (threads cannot be killed).
CANCEL_GRACE_S = 1.0


@dataclass(frozen=True)
class JobStatus:
    """A snapshot of a job for the panel and the status bar."""

    label: str
    stage: str = ""
    fraction: float = 0.0
    eta: float | None = None      # seconds left in the current stage
    message: str = ""
    finished: bool = False
    cancelled: bool = False
    error: str = ""               # one line a user understands; '' when there is none

    def text(self) -> str:
        """'Tracking: 40% (about 12 s left)' style line."""
        stage = self.stage or "starting"
        text = f"{self.label} – {stage}: {self.fraction * 100:.0f}%"
        if self.eta is not None:
            text += f" (about {format_seconds(self.eta)} left)"
        return text


def format_seconds(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    return f"{seconds // 60} min {seconds % 60:02d} s" if seconds >= 60 else f"{seconds} s"


class Job:
    """Base of both job kinds; subclasses implement ``_run``/``_cancel_hook``."""

    def __init__(self, label: str):
        self.label = label
        self.progress = Progress()
        self._done = threading.Event()
        self._result = None
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._cancel_time: float | None = None

    def start(self) -> "Job":
        self._thread = threading.Thread(target=self._main, name=f"wham-{self.label}", daemon=True)
        self._thread.start()
        return self

    def _main(self) -> None:
        try:
            self._result = self._run()
        except BaseException as exc:  # every outcome is reported through poll(); nothing escapes a thread
            self._error = exc
            if not isinstance(exc, WhamError):
                traceback.print_exc()
        finally:
            self._done.set()

    def _run(self):
        raise NotImplementedError

    def cancel(self) -> None:
        """Ask the job to stop (returns at once; poll() reports it once it has)."""
        if self._cancel_time is None:
            self._cancel_time = time.monotonic()
        self.progress.cancel()
        self._cancel_hook()

    def _cancel_hook(self) -> None:
        """Subclass hook: stop the work harder than the progress flag can."""

    @property
    def finished(self) -> bool:
        return self._done.is_set()

    @property
    def abandoned(self) -> bool:
        """Cancelled more than CANCEL_GRACE_S ago and still running: treated as stopped."""
        return (not self.finished and self._cancel_time is not None
                and time.monotonic() - self._cancel_time > CANCEL_GRACE_S)

    def poll(self) -> JobStatus:
        p = self.progress
        finished = self.finished
        if not finished and self.abandoned:
            return JobStatus(label=self.label, stage=p.stage, fraction=p.fraction, message=p.message,
                             finished=True, cancelled=True)
        cancelled = finished and (isinstance(self._error, CancelledError) or
                                  (p.cancelled and self._error is not None))
        error = ""
        if finished and self._error is not None and not cancelled:
            error = describe_error(self._error)
        return JobStatus(label=self.label, stage=p.stage, fraction=p.fraction, eta=p.eta_seconds,
                         message=p.message, finished=finished, cancelled=cancelled, error=error)

    def wait(self, timeout: float | None = None) -> JobStatus:
        """Block until the job ends (Ctrl-C cancels it); used in background mode."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                if self._done.wait(0.1) or self.abandoned:
                    break
            except KeyboardInterrupt:  # Ctrl-C in a terminal: stop the work (within CANCEL_GRACE_S)
                self.cancel()
                continue
            if deadline is not None and time.monotonic() > deadline:
                break
        return self.poll()

    def outcome(self):
        """The work's result; raises its error (CancelledError when it was cancelled)."""
        if self.abandoned:
            raise CancelledError("cancelled by the user")
        if not self.finished:
            raise WhamError(f"{self.label} is still running")
        if self._error is not None:
            raise self._error
        return self._result


class ThreadJob(Job):
    """Run ``work(progress)`` in a worker thread of this Python."""

    def __init__(self, label: str, work: Callable[[Progress], object]):
        super().__init__(label)
        self.work = work

    def _run(self):
        result = self.work(self.progress)
        self.progress.check_cancelled()  # a cancel that came after the last update still counts
        return result


class InlineJob(Job):
    """A job whose work runs on the calling (main) thread between ``begin`` and ``end``.

    It exists so ``cancel_active`` can reach bpy work (baking, rendering) that cannot leave the
    main thread: that work polls ``job.progress`` like the engine does.
    """

    def start(self) -> "Job":
        return self

    def finish(self) -> None:
        self._done.set()


class SubprocessJob(Job):
    """Run the engine CLI in another Python and load the file it writes.

    Args:
        argv: full command, e.g. ``[python, "-m", "wham_blender", "track", clip, "-o", out, ...]``.
        load: called after a zero exit status to read the output (e.g. ``Tracks.load(out)``).
        output: file the command writes; removed when the job fails or is cancelled.
    """

    def __init__(self, label: str, argv: list[str], load: Callable[[], object], output: str = "",
                 cwd: str | os.PathLike = EXTENSION_ROOT):
        super().__init__(label)
        self.argv, self.load, self.output, self.cwd = list(argv), load, output, str(cwd)
        self.process: subprocess.Popen | None = None
        self._lock = threading.Lock()
        self.last_line = ""      # last line that was not progress (library warnings included)
        self.error_line = ""     # the CLI's own "error: <reason>" line
        self.remote_eta: float | None = None   # the engine's own estimate of the stage's time left

    def _run(self):
        with self._lock:
            if self.progress.cancelled:
                raise CancelledError("cancelled by the user")
            # stdout is not read (the CLI prints only a summary there), so it must not be a pipe
            # that could fill up and stall the engine.
            # The child sees the same import path as this Python (an add-on may have extended it).
            env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
            self.process = subprocess.Popen(self.argv, cwd=self.cwd, stdout=subprocess.DEVNULL,
                                            stderr=subprocess.PIPE, text=True, bufsize=1, env=env)
        try:
            for line in self.process.stderr:
                self._read_line(line.strip())
            self.process.wait()
        finally:
            self.process.stderr.close()
        if self.progress.cancelled:
            self._remove_output()
            raise CancelledError("cancelled by the user")
        if self.process.returncode != 0:
            self._remove_output()
            if self.error_line:
                raise CaptureError(self.error_line.removeprefix("error: "))
            raise CaptureError(crash_reason(self.process.returncode, self.progress.stage or self.label.lower(),
                                            self.last_line))
        return self.load()

    def _read_line(self, line: str) -> None:
        kind, value = progress_mod.read_line(line)
        if kind == "progress":
            p = self.progress  # plain field writes: update() would raise in this reader thread
            p.stage, p.done, p.total = value["stage"], float(value["done"]), float(value["total"])
            p.message = value.get("message", "")
            self.remote_eta = value.get("eta")
            return
        if kind in ("", "error_event"):
            return
        if kind == "error":
            self.error_line = line.strip()
        self.last_line = line.strip()

    def poll(self) -> JobStatus:
        status = super().poll()
        return status if status.finished else replace(status, eta=self.remote_eta)

    def _cancel_hook(self) -> None:
        with self._lock:
            process = self.process
        if process is None or process.poll() is not None:
            return
        process.terminate()
        try:
            process.wait(KILL_AFTER_S)
        except subprocess.TimeoutExpired:
            process.kill()

    def _remove_output(self) -> None:
        if self.output and os.path.exists(self.output):
            os.remove(self.output)


def describe_error(exc: BaseException) -> str:
    """One line for ``self.report``: the engine's own message, or the exception type and text."""
    if isinstance(exc, WhamError):
        return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    if isinstance(exc, OSError):
        return f"file error: {exc}"
    return f"internal error ({type(exc).__name__}: {exc}); see the system console for details"


# --- one job at a time --------------------------------------------------------------------

_active: Job | None = None


def begin(job: Job) -> Job:
    """Register and start ``job``; BusyError when another one still runs."""
    global _active
    if _active is not None and not _active.finished and not _active.abandoned:
        raise BusyError(f"'{_active.label}' is still running: wait for it or press Cancel")
    _active = job
    return job.start()


def end(job: Job) -> None:
    """Forget ``job`` once its operator has finished with it (applying its result included)."""
    global _active
    if isinstance(job, InlineJob):
        job.finish()
    if _active is job:
        _active = None


def active_job() -> Job | None:
    return _active


def cancel_active() -> bool:
    """Ask the running job to stop; False when nothing runs."""
    job = _active
    if job is None or job.progress.cancelled:
        return False
    job.cancel()  # also reaches a job whose result is being applied on the main thread
    return True


# --- where the engine runs ----------------------------------------------------------------

def engine_importable() -> list[str]:
    """Engine packages that do not import in this Python (empty when all of them do)."""
    return [name for name in ENGINE_PACKAGES if importlib.util.find_spec(name) is None]


def resolve_engine(engine) -> str | None:
    """None to run in a worker thread of this Python, or the path of the Python to launch the engine in.

    AUTO (the default) runs the engine in a worker *process*: this Python when it has the engine's
    packages, else the external Python. A native crash there (a codec, OpenCV, a driver) becomes a
    report, never a lost Blender session. INTERNAL runs it in a worker thread of Blender's own
    Python (no such protection; for debugging).

    Raises:
        MissingAssetError: the engine cannot run here and no usable external Python is set.
    """
    missing = engine_importable()
    if engine.engine_mode == "INTERNAL":
        if missing:
            raise MissingAssetError(f"the engine needs {', '.join(missing)}, which Blender's Python cannot import: "
                                    f"{engine_setup_hint()}, or set Run Engine to Automatic")
        return None
    if engine.engine_mode == "AUTO":
        if engine.engine_python:          # Install Engine's environment
            return engine.engine_python
        if not missing:
            return sys.executable
    python = engine.python_path or engine.engine_python
    if not python:
        raise MissingAssetError(f"WHAM Capture's engine is not installed (Blender's Python lacks "
                                f"{', '.join(missing) or 'nothing'}): {engine_setup_hint()}")
    if not os.path.isfile(python):
        raise MissingAssetError(f"External Python not found: {python} (Preferences → WHAM Capture → External Python)")
    return python


def crash_reason(returncode: int, stage: str, last_line: str = "") -> str:
    """One line for an engine process that died without its own error line."""
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        return (f"the engine process crashed ({name}) during {stage}; Blender is unaffected. "
                "The clip may be damaged or in a format the decoder cannot take: try re-encoding it (e.g. H.264 MP4)")
    return f"the engine process stopped with exit status {returncode} during {stage}" + (f": {last_line}" if last_line else "")


def engine_argv(python: str, stage: str, clip: str, inputs: dict, output: str, settings) -> list[str]:
    """``python -m wham_blender <stage> CLIP [input files] -o OUTPUT <flags>`` for a CaptureSettings.

    The flags come from the engine's one flag table (``settings.to_argv``), so the subprocess
    rebuilds exactly the same settings."""
    from ...wham_blender.cli import INPUT_FLAGS
    from ...wham_blender.settings import STAGE_NAMES, to_argv

    argv = [python, "-m", "wham_blender", stage, clip, "-o", output]
    for name, path in inputs.items():
        if path:
            argv += [INPUT_FLAGS[name][0], path]
    stages = STAGE_NAMES if stage == "capture" else (stage,)
    return argv + to_argv(settings, stages) + ["--progress", "json"]


def train_argv(python: str, bvh_dir: str, output: str, init: str = "", device: str = "auto") -> list[str]:
    """``python -m wham_blender train`` for the preferences' "Train on my BVH library" button;
    resumes when the output's checkpoint (MODEL.ckpt) is already there."""
    argv = [python, "-m", "wham_blender", "train", "--bvh", bvh_dir, "-o", output, "--device", device]
    if init:
        argv += ["--init", init]
    if Path(output).with_suffix(".ckpt").is_file():
        argv.append("--resume")
    return argv + ["--progress", "json"]


def train_job(python: str, bvh_dir: str, output: str, init: str = "", device: str = "auto") -> Job:
    """Train the open WHAM on a BVH folder in a subprocess; the result is the weights' path. A failed
    or cancelled run keeps its files (the checkpoint resumes it next time)."""
    return SubprocessJob("Train", train_argv(python, bvh_dir, output, init, device), lambda: output)


# --- the engine steps as jobs ---------------------------------------------------------------

def _engine(module: str):
    return importlib.import_module(f"{__package__.rsplit('.', 2)[0]}.wham_blender.{module}")


@dataclass(frozen=True)
class TrackOutcome:
    """Result of ``track_job``: the Tracks and {track id: thumbnail PNG} made in the worker."""

    tracks: object
    thumbnails: dict


def _thumbnails(clip: str, tracks, thumbs_dir: str) -> dict:
    """People crops for the list, made off the main thread ({} without OpenCV or a folder)."""
    if not thumbs_dir:
        return {}
    from ..scene.preview import track_thumbnails

    return track_thumbnails(clip, tracks, thumbs_dir)


def stage_job(stage_name: str, clip: str, inputs: dict, settings, output: str, python: str | None,
              thumbs_dir: str = "") -> Job:
    """One stage of ``pipeline.STAGES`` → ``output``; ``inputs`` = {result name: file} of earlier stages.

    The result is the stage's object (a TrackOutcome with thumbnails for tracking)."""
    pipeline = _engine("pipeline")
    stage = pipeline.STAGE_BY_NAME[stage_name]
    label = stage_name.capitalize()

    def finish(result):  # runs in the job's thread
        if stage_name == "track":
            return TrackOutcome(result, _thumbnails(clip, result, thumbs_dir))
        return result

    if python:
        argv = engine_argv(python, stage_name, clip, inputs, output, settings)
        return SubprocessJob(label, argv, lambda: finish(stage.load(output)), output)

    def work(progress):
        done = {name: _load_result(pipeline, name, path) for name, path in inputs.items()}
        result = pipeline.run_stages(clip, settings, progress, (stage,), done)[stage.result]
        progress.check_cancelled()
        outcome = finish(result)
        progress.check_cancelled()
        result.save(output)
        return outcome
    return ThreadJob(label, work)


def _load_result(pipeline, name: str, path: str):
    producer = next(s for s in pipeline.STAGES if s.result == name)
    return producer.load(path) if path else None


def track_job(clip: str, settings, output: str, python: str | None, thumbs_dir: str = "") -> Job:
    """Tracking → ``output`` (Tracks file) and thumbnails in ``thumbs_dir``; result is a TrackOutcome."""
    return stage_job("track", clip, {}, settings, output, python, thumbs_dir)


def follow_job(clip: str, tracks_file: str, seen_id: int, output: str, python: str | None, thumbs_dir: str = "") -> Job:
    """A person seen at box level followed in full (``python -m wham_blender follow``) → ``output``, a
    tracks file with the new track; result is a TrackOutcome (thumbnails for the new list)."""
    tracking = _engine("people.tracking")

    def finish(tracks):
        return TrackOutcome(tracks, _thumbnails(clip, tracks, thumbs_dir))

    if python:
        argv = [python, "-m", "wham_blender", "follow", clip, "--tracks", tracks_file, "--seen", str(int(seen_id)),
                "-o", output, "--progress", "json"]
        return SubprocessJob("Follow", argv, lambda: finish(tracking.Tracks.load(output)), output)

    def work(progress):
        tracks, _ = tracking.follow_seen(clip, tracking.Tracks.load(tracks_file), int(seen_id), progress=progress)
        progress.check_cancelled()
        outcome = finish(tracks)
        tracks.save(output)
        return outcome
    return ThreadJob("Follow", work)


def resolve_job(results_file: str, frames: str, settings, output: str, python: str | None, clip: str = "",
                pins: str = "") -> Job:
    """Frames 'A-B' of a results file solved again with ``settings`` and spliced in → ``output``
    (``python -m wham_blender resolve``), pulled onto the poses of the ``pins`` file if one is given;
    the result is the new Results."""
    results_mod = _engine("io.results")

    if python:
        from ...wham_blender.settings import STAGE_NAMES, to_argv

        argv = [python, "-m", "wham_blender", "resolve", results_file, "--frames", frames, "-o", output]
        argv += (["--clip", clip] if clip else []) + (["--pins", pins] if pins else [])
        argv += to_argv(settings, STAGE_NAMES) + ["--progress", "json"]
        return SubprocessJob("Re-solve", argv, lambda: results_mod.load(output), output)

    def work(progress):
        pipeline = _engine("pipeline")
        settings_mod = _engine("settings")
        old = results_mod.load(results_file)
        merged = settings_mod.merged_settings(old.info.get("settings", {}), settings)
        chosen = _engine("world.pins").load_pins(pins) if pins else None
        new, _ = pipeline.resolve(old, frames, merged, progress, video_path=clip or None, pins=chosen)
        progress.check_cancelled()
        new.save(output)
        return new
    return ThreadJob("Re-solve", work)


def camera_job(clip: str, tracks_file: str, settings, output: str, python: str | None) -> Job:
    """Camera motion → ``output`` (CameraMotion file); result is the CameraMotion."""
    return stage_job("camera", clip, {"tracks": tracks_file}, settings, output, python)


def solve_job(clip: str, tracks_file: str, camera_file: str, settings, output: str, python: str | None) -> Job:
    """Solve → ``output`` (results file); result is the Results."""
    return stage_job("solve", clip, {"tracks": tracks_file, "camera": camera_file}, settings, output, python)


@dataclass(frozen=True)
class CaptureFiles:
    """Where a whole-clip capture writes each stage's result (the same names the single steps use)."""

    tracks: str
    camera: str
    results: str
    thumbnails: str = ""          # folder for the people crops ("" = none)


@dataclass(frozen=True)
class CaptureOutcome:
    """Result of ``capture_job``: every stage's object (their files are in CaptureFiles)."""

    tracks: object
    camera: object
    results: object
    thumbnails: dict


class SequenceJob(Job):
    """Run several subprocess jobs one after another as one job (one progress, one cancel)."""

    def __init__(self, label: str, steps: list[SubprocessJob], combine: Callable[[list], object]):
        super().__init__(label)
        self.steps, self.combine = steps, combine
        self._current: SubprocessJob | None = None
        for step in steps:
            step.progress = self.progress

    def _run(self):
        outputs = []
        for step in self.steps:
            self._current = step
            self.progress.check_cancelled()
            outputs.append(step._run())
        self.progress.check_cancelled()
        return self.combine(outputs)

    def poll(self) -> JobStatus:
        status = super().poll()
        current = self._current
        return status if status.finished or current is None else replace(status, eta=current.remote_eta)

    def _cancel_hook(self) -> None:
        if self._current is not None:
            self._current._cancel_hook()


def capture_job(clip: str, settings, files: CaptureFiles, python: str | None) -> Job:
    """Every stage of ``pipeline.STAGES``, each written to its file; the result is a CaptureOutcome."""
    if python:
        steps = [track_job(clip, settings, files.tracks, python, files.thumbnails),
                 camera_job(clip, files.tracks, settings, files.camera, python),
                 solve_job(clip, files.tracks, files.camera, settings, files.results, python)]
        return SequenceJob("Capture", steps, lambda outs: CaptureOutcome(outs[0].tracks, outs[1], outs[2],
                                                                         outs[0].thumbnails))

    def work(progress):
        out = _engine("pipeline").run_stages(clip, settings, progress)
        progress.check_cancelled()
        thumbnails = _thumbnails(clip, out["tracks"], files.thumbnails)
        progress.check_cancelled()
        for name, path in (("tracks", files.tracks), ("camera", files.camera), ("results", files.results)):
            out[name].save(path)
        return CaptureOutcome(out["tracks"], out["camera"], out["results"], thumbnails)
    return ThreadJob("Capture", work)
