"""Batch capture: every clip in a folder → ``<stem>.npz/.blend/.fbx/.glb`` and ``summary.json``.

``python -m wham_blender batch CLIPS_DIR -o OUT_DIR [--engine local|ray] ...`` (see docs/batch.md).

- **One clip, one task.** A task runs ``python -m wham_blender capture`` and then ``... bake`` as
  child processes, so a clip that fails, or crashes its interpreter natively, is one failed clip
  and never a dead batch. ``--engine local`` runs the tasks on a thread pool of ``--workers``
  threads; ``--engine ray`` runs them as Ray tasks on a local cluster it starts (no ``--address``)
  or on an existing one (``--address``), at most ``--workers`` at a time.
- **Whole outputs only.** The children write to temporary names in OUT_DIR; the task moves them
  into place when all of them are written and then writes ``<stem>.batch.json`` (the content key
  and the outputs' sizes) last. A cancelled or failed clip leaves no temporary file behind.
- **Resume.** The key hashes the clip's content, its gyro log's content and every setting that
  changes the outputs; a clip whose key file matches and whose outputs are all there with the
  recorded sizes is skipped, so a rerun of an interrupted batch does only what is left.
- **Progress** per clip and overall on stderr (``--progress json``: JSON lines for the add-on).
- **Ctrl-C** stops the batch: running children are terminated, temporary files removed, the
  summary written with the unfinished clips as failed ("cancelled"); exit status 130.

No bpy here: the bake runs in its child process. Ray is imported only for ``--engine ray``.
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path

from . import progress as progress_mod
from .errors import CaptureError, InputError
from .io.cache import content_key
from .settings import STAGE_NAMES, settings_from_args, to_argv

ENGINE_ROOT = Path(__file__).resolve().parent.parent   # holds the ``wham_blender`` package
VIDEO_SUFFIXES = (".mp4", ".mov", ".m4v", ".avi", ".mkv", ".webm", ".mts")
GYRO_SUFFIXES = (".gcsv", ".csv", ".txt")              # looked up in --gyro-dir as <stem><suffix>
FORMATS = ("blend", "fbx", "glb")
KEY_VERSION = 1                                        # bump when the outputs' meaning changes
KEY_SUFFIX = ".batch.json"
SUMMARY = "summary.json"
TERMINATE_GRACE_S = 3.0    # a terminated child that has not exited by then is killed
# Capture flags that do not change the outputs (so they stay out of the content key).
NEUTRAL_FLAGS = {"--cache": 1, "--progress": 1}
# Capture flags naming a model file or folder: the key includes their size and modification time.
MODEL_FLAGS = ("--vitpose", "--yolo", "--onnx-detector", "--smpl", "--checkpoint", "--hmr2")


@dataclass(frozen=True)
class BatchOptions:
    """Everything a batch needs besides the clip list."""

    out_dir: str
    capture_args: tuple[str, ...] = ()     # capture flags forwarded to every clip (no --progress)
    preset: str = "generic"
    formats: tuple[str, ...] = FORMATS
    root_mode: str = "pelvis"
    no_mesh: bool = False
    smpl: str = ""
    gyro_dir: str = ""
    engine: str = "local"                  # local | ray
    address: str = ""                      # Ray cluster to connect to ("" starts a local one)
    workers: int = 2
    python: str = ""                       # engine Python for the children ("" = this one / the Ray worker's)
    blender: str = ""                      # Blender binary for the bake children ("" = bpy in ``python``)


@dataclass(frozen=True)
class ClipTask:
    """One clip's work, self-contained and picklable (it travels to Ray workers)."""

    clip: str
    stem: str
    out_dir: str
    key: str
    capture_argv: tuple[str, ...]          # after ``python -m wham_blender capture CLIP -o NPZ``
    bake_argv: tuple[str, ...]             # after ``python -m wham_blender bake NPZ --blend .. --fbx .. --glb ..``
    formats: tuple[str, ...]
    python: str = ""
    blender: str = ""

    def outputs(self) -> dict[str, Path]:
        out = Path(self.out_dir)
        return {ext: out / f"{self.stem}.{ext}" for ext in ("npz", *self.formats)}

    @property
    def key_file(self) -> Path:
        return Path(self.out_dir) / f"{self.stem}{KEY_SUFFIX}"


@dataclass
class ClipOutcome:
    status: str                            # done | failed | skipped
    error: str = ""
    seconds: float = 0.0
    cpu_seconds: float = 0.0               # the children's CPU time (user + system)
    max_rss_mb: float = 0.0                # the largest child's peak memory


@dataclass(frozen=True)
class ChildResult:
    code: int                              # exit status; -N: killed by signal N
    reason: str = ""                       # the child's "error: ..." line, or what ended it
    cpu_seconds: float = 0.0
    max_rss_mb: float = 0.0


@dataclass
class _Cancel:
    """Cancel flag shared by the tasks of one local batch, and the children they run."""

    event: threading.Event = field(default_factory=threading.Event)
    children: set = field(default_factory=set)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def terminate_children(self) -> None:
        with self.lock:
            children = list(self.children)
        for proc in children:
            _terminate(proc)


# ------------------------------------------------------------------------------- clips and keys

def find_clips(folder) -> list[Path]:
    """Video files directly in ``folder``, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"clip folder not found: {folder}")
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES
                  and not p.name.startswith("."))


def gyro_for(clip: Path, gyro_dir: str) -> str:
    """The gyro log for ``clip`` in ``gyro_dir`` (``<stem>.gcsv``/``.csv``/``.txt``), or ''."""
    if not gyro_dir:
        return ""
    for suffix in GYRO_SUFFIXES:
        path = Path(gyro_dir) / f"{clip.stem}{suffix}"
        if path.is_file():
            return str(path.resolve())
    return ""


def _stat_fingerprint(path: str) -> list:
    """Size and modification time of a model file, or of the files directly in a model folder."""
    p = Path(path)
    if p.is_file():
        st = p.stat()
        return [p.name, st.st_size, st.st_mtime_ns]
    if p.is_dir():
        return [[c.name, c.stat().st_size, c.stat().st_mtime_ns] for c in sorted(p.iterdir()) if c.is_file()]
    return [path, None]


def _engine_version() -> str:
    manifest = ENGINE_ROOT / "blender_manifest.toml"
    try:
        for line in manifest.read_text().splitlines():
            if line.startswith("version"):
                return line.split("=", 1)[1].strip().strip('"')
    except OSError:
        pass
    return "?"


def output_settings(options: BatchOptions, gyro: str) -> dict:
    """The settings that change a clip's outputs (the key's inputs besides the clip's content)."""
    args, neutral_skip = [], 0
    for a in options.capture_args:
        if neutral_skip:
            neutral_skip -= 1
            continue
        if a in NEUTRAL_FLAGS:
            neutral_skip = NEUTRAL_FLAGS[a]
            continue
        args.append(a)
    models = {flag: _stat_fingerprint(args[i + 1]) for i, flag in enumerate(args[:-1]) if flag in MODEL_FLAGS}
    if options.smpl:
        models["bake --smpl"] = _stat_fingerprint(options.smpl)
    return {"key_version": KEY_VERSION, "engine_version": _engine_version(), "capture_args": args,
            "models": models, "gyro": content_key(gyro) if gyro else "", "preset": options.preset,
            "formats": sorted(options.formats), "root_mode": options.root_mode, "no_mesh": options.no_mesh}


def clip_key(clip: Path, options: BatchOptions, gyro: str = "") -> str:
    """Content key of one clip's outputs: its bytes plus the settings that change the outputs."""
    blob = json.dumps({"clip": content_key(clip), "settings": output_settings(options, gyro)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def is_current(task: ClipTask) -> bool:
    """True when the key file matches ``task.key`` and every output is there with its recorded size."""
    try:
        record = json.loads(task.key_file.read_text())
    except (OSError, ValueError):
        return False
    if not isinstance(record, dict) or record.get("key") != task.key:
        return False
    sizes = record.get("outputs", {})
    for ext, path in task.outputs().items():
        if not path.is_file() or sizes.get(path.name) != path.stat().st_size:
            return False
    return True


def make_tasks(clips, options: BatchOptions) -> list[ClipTask]:
    """One ClipTask per clip (keys computed here, on the machine that sees the clips)."""
    out = Path(options.out_dir).resolve()
    tasks = []
    for clip in clips:
        clip = Path(clip).absolute()   # not resolve(): a symlinked clip keeps its own name (the stem)
        gyro = gyro_for(clip, options.gyro_dir)
        capture = list(options.capture_args) + (["--gyro", gyro] if gyro else [])
        bake = ["--preset", options.preset, "--root-mode", options.root_mode]
        if options.no_mesh:
            bake.append("--no-mesh")
        if options.smpl:
            bake += ["--smpl", options.smpl]
        tasks.append(ClipTask(clip=str(clip), stem=clip.stem, out_dir=str(out), key=clip_key(clip, options, gyro),
                              capture_argv=tuple(capture), bake_argv=tuple(bake), formats=tuple(options.formats),
                              python=options.python, blender=options.blender))
    stems = [t.stem for t in tasks]
    twins = sorted({s for s in stems if stems.count(s) > 1})
    if twins:
        raise InputError(f"clips share a name and would overwrite each other's outputs: {', '.join(twins)}")
    return tasks


# ------------------------------------------------------------------------------- one clip

def _terminate(proc: subprocess.Popen) -> None:
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(TERMINATE_GRACE_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _signal_name(code: int) -> str:
    try:
        return signal.Signals(-code).name
    except ValueError:
        return f"signal {-code}"


def run_child(argv: list[str], on_line=None, cancel: _Cancel | None = None, cwd=ENGINE_ROOT) -> ChildResult:
    """Run one engine child (``--progress json``), report its progress lines, return how it ended.

    The child gets its own session, so a terminal's Ctrl-C reaches the batch only and the batch
    decides how its children stop. A KeyboardInterrupt here (Ray's cancel) terminates the child.
    """
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(cwd), os.environ.get("PYTHONPATH", "")) if p))
    proc = subprocess.Popen(argv, cwd=str(cwd), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            bufsize=1, env=env, start_new_session=True)
    if cancel is not None:
        with cancel.lock:
            cancel.children.add(proc)
        if cancel.event.is_set():      # cancelled between the check and the start
            _terminate(proc)
    error_line = last_line = ""
    try:
        for raw in proc.stderr:
            kind, value = progress_mod.read_line(raw)
            if kind == "progress":
                if on_line is not None:
                    on_line(value)
                continue
            if kind in ("", "error_event"):
                continue
            if kind == "error":
                error_line = value
            last_line = raw.strip()
        try:
            _, wait_status, usage = os.wait4(proc.pid, 0)     # like proc.wait(), plus the child's usage
            proc.returncode = os.waitstatus_to_exitcode(wait_status)
        except ChildProcessError:     # a cancel reaped it first (its usage is gone with it)
            proc.wait()
            usage = None
    except BaseException:
        _terminate(proc)
        raise
    finally:
        proc.stderr.close()
        if cancel is not None:
            with cancel.lock:
                cancel.children.discard(proc)
    code = proc.returncode
    cost = ({"cpu_seconds": round(usage.ru_utime + usage.ru_stime, 2), "max_rss_mb": round(usage.ru_maxrss / 1024, 1)}
            if usage is not None else {})
    if code == 0:
        return ChildResult(0, "", **cost)
    if code < 0:
        reason = f"crashed ({_signal_name(code)})" + (f": {last_line}" if last_line and not error_line else "")
        return ChildResult(code, reason, **cost)
    return ChildResult(code, error_line or last_line or f"exit status {code}", **cost)


def _partial_name(stem: str, token: str, ext: str) -> str:
    return f".{stem}.{token}.partial.{ext}"


def _remove_partials(out_dir: str, stem: str, token: str = "") -> None:
    """Remove the temporary files of ``stem`` (of one run's ``token``, or of any run), the
    children's own temporaries (``.<our name>.<random>.tmp.<ext>``) included.

    Exact names, not a glob: clip ``a``'s cleanup must not touch clip ``a.b``'s files.
    """
    pattern = re.compile(r"\.{1,2}" + re.escape(stem) + r"\." + (re.escape(token) if token else r"\d+-[0-9a-f]{8}")
                         + r"\.partial\.")
    try:
        names = os.listdir(out_dir)
    except OSError:
        return
    for name in names:
        if pattern.match(name):
            try:
                os.remove(os.path.join(out_dir, name))
            except OSError:
                pass


def _write_json_atomically(path: Path, data: dict) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=2, sort_keys=True)
            f.write("\n")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


# Runs ``python -m wham_blender ARGS`` inside a background Blender (whose Python has bpy but ignores
# PYTHONPATH): the engine package is imported from the working folder, the engine root.
_BLENDER_BOOT = ("import os, runpy, sys; sys.path.insert(0, os.getcwd()); "
                 "sys.argv = ['wham_blender'] + sys.argv[sys.argv.index('--') + 1:]; "
                 "runpy.run_module('wham_blender', run_name='__main__')")


def blender_engine(blender: str) -> list[str]:
    """Command prefix that runs an engine subcommand in ``blender -b`` (for a Python without bpy)."""
    return [blender, "-b", "--factory-startup", "--python-exit-code", "1", "--python-expr", _BLENDER_BOOT, "--"]


def run_clip(task: ClipTask, report=None, cancel: _Cancel | None = None) -> ClipOutcome:
    """Capture and bake one clip; never raises for the clip's own failures.

    ``report(stem, phase, msg)`` gets the children's progress (phase: capture | bake).
    """
    started = time.monotonic()
    python = task.python or sys.executable
    token = f"{os.getpid()}-{secrets.token_hex(4)}"
    tmp = {ext: Path(task.out_dir) / _partial_name(task.stem, token, ext) for ext in ("npz", *task.formats)}

    cost = {"cpu_seconds": 0.0, "max_rss_mb": 0.0}

    def failed(reason: str) -> ClipOutcome:
        return ClipOutcome("failed", reason, round(time.monotonic() - started, 2), **cost)

    def cancelled() -> bool:
        return cancel is not None and cancel.event.is_set()

    try:
        if not os.path.isfile(task.clip):
            return failed(f"clip not found on {os.uname().nodename}: {task.clip} "
                          "(on a cluster, every node must see the clip folder at the same path)")
        Path(task.out_dir).mkdir(parents=True, exist_ok=True)
        task.key_file.unlink(missing_ok=True)   # outputs being replaced are not current any more
        _remove_partials(task.out_dir, task.stem)
        engine = [python, "-m", "wham_blender"]
        baker = blender_engine(task.blender) if task.blender else engine
        phases = [("capture", engine + ["capture", task.clip, "-o", str(tmp["npz"]), *task.capture_argv]),
                  ("bake", baker + ["bake", str(tmp["npz"]), "--record-results", str(task.outputs()["npz"]),
                                     *task.bake_argv,
                                     *(a for ext in task.formats for a in (f"--{ext}", str(tmp[ext])))])]
        for phase, argv in phases:
            if cancelled():
                return failed("cancelled")
            on_line = (lambda msg, phase=phase: report(task.stem, phase, msg)) if report else None
            child = run_child(argv + ["--progress", "json"], on_line, cancel)
            cost["cpu_seconds"] = round(cost["cpu_seconds"] + child.cpu_seconds, 2)
            cost["max_rss_mb"] = max(cost["max_rss_mb"], child.max_rss_mb)
            if cancelled():
                return failed("cancelled")
            if child.code != 0:
                return failed(f"{phase}: {child.reason}")
        missing = [ext for ext, p in tmp.items() if not p.is_file() or p.stat().st_size == 0]
        if missing:
            return failed(f"no {', '.join(missing)} was written")
        sizes = {}
        for ext, final in task.outputs().items():
            sizes[final.name] = tmp[ext].stat().st_size
            os.replace(tmp[ext], final)
        seconds = round(time.monotonic() - started, 2)
        _write_json_atomically(task.key_file, {"key": task.key, "clip": task.clip, "outputs": sizes,
                                               "seconds": seconds, **cost})
        return ClipOutcome("done", "", seconds, **cost)
    except OSError as exc:     # a Python that cannot start, a full disk: this clip fails, the batch goes on
        return failed(f"file error: {exc}")
    except Exception as exc:   # never let one clip's surprise end the others
        return failed(f"internal error ({type(exc).__name__}: {exc})")
    finally:
        _remove_partials(task.out_dir, task.stem, token)


def _ray_run_clip(task: ClipTask, queue=None) -> dict:
    """The Ray task: ``run_clip`` on a worker, progress through a Ray queue."""
    def report(stem, phase, msg):
        try:
            queue.put_nowait((stem, phase, msg))
        except Exception:   # a full or gone queue must not fail the clip
            pass

    return asdict(run_clip(task, _Throttle(report) if queue is not None else None))


# ------------------------------------------------------------------------------- progress

class _Throttle:
    """Passes a clip's progress on at each new stage and each 25 % step (fewer lines, fewer Ray calls)."""

    def __init__(self, report):
        self.report, self.last = report, {}
        self.lock = threading.Lock()

    def __call__(self, stem, phase, msg):
        total = float(msg.get("total") or 0)
        step = int(4 * float(msg.get("done") or 0) / total) if total > 0 else 0
        mark = (phase, msg.get("stage"), step)
        with self.lock:
            if self.last.get(stem) == mark:
                return
            self.last[stem] = mark
        self.report(stem, phase, msg)


class Reporter:
    """Progress of the batch on stderr: human lines, or JSON lines for the add-on (``json=True``)."""

    def __init__(self, total: int, stream=None, json_lines: bool = False):
        self.total, self.stream, self.json = total, stream or sys.stderr, json_lines
        self.finished = 0
        self.counts = {"done": 0, "skipped": 0, "failed": 0}
        self.index: dict[str, int] = {}
        self.lock = threading.Lock()

    def _write(self, text: str) -> None:
        with self.lock:
            self.stream.write(text + "\n")
            self.stream.flush()

    def _json(self, **msg) -> None:
        self._write(json.dumps(msg))

    def start(self, stem: str, n: int) -> None:
        self.index[stem] = n

    def clip_progress(self, stem: str, phase: str, msg: dict) -> None:
        total = float(msg.get("total") or 0)
        pct = f" {100 * float(msg.get('done') or 0) / total:.0f}%" if total > 0 else ""
        text = f"{stem}: {phase} {msg.get('stage', '')}{pct}" + (f" {msg['message']}" if msg.get("message") else "")
        if self.json:
            self._json(stage="batch", done=self.finished, total=self.total, message=text, eta=None)
        else:
            self._write(f"[{self.index.get(stem, 0)}/{self.total}] {text}")

    def clip_finished(self, stem: str, outcome: ClipOutcome) -> None:
        with self.lock:
            self.finished += 1
            self.counts[outcome.status] = self.counts.get(outcome.status, 0) + 1
        overall = (f"{self.finished}/{self.total} finished ({self.counts['done']} done, "
                   f"{self.counts['skipped']} skipped, {self.counts['failed']} failed)")
        if self.json:
            self._json(event="clip", clip=stem, status=outcome.status, error=outcome.error, seconds=outcome.seconds)
            self._json(stage="batch", done=self.finished, total=self.total, message=f"{stem}: {outcome.status}",
                       eta=None)
            return
        detail = {"done": f"done in {outcome.seconds:.1f} s", "skipped": "skipped (outputs are current)",
                  "failed": f"FAILED: {outcome.error}"}[outcome.status]
        self._write(f"[{self.index.get(stem, 0)}/{self.total}] {stem}: {detail}")
        self._write(f"batch: {overall}")


# ------------------------------------------------------------------------------- engines

def _run_local(tasks: list[ClipTask], workers: int, reporter: Reporter, results: dict, on_result) -> None:
    cancel = _Cancel()
    throttle = _Throttle(reporter.clip_progress)
    pool = ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="wham-batch")
    futures = {pool.submit(run_clip, t, throttle, cancel): t for t in tasks}
    try:
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                on_result(futures[fut], fut.result())
    except BaseException:
        cancel.event.set()
        for fut in futures:
            fut.cancel()
        cancel.terminate_children()
        pool.shutdown(wait=True)
        for fut, task in futures.items():   # clips that were written before the cancel reached them
            if fut.done() and not fut.cancelled() and fut.exception() is None and fut.result().status == "done":
                if task.stem not in results:
                    on_result(task, fut.result())
        raise
    pool.shutdown(wait=True)


def _ray_init(address: str, workers: int):
    try:
        import ray
    except ImportError:
        raise InputError("--engine ray needs Ray: python -m pip install -c "
                         f"{Path(__file__).resolve().parents[1] / 'requirements' / 'constraints.txt'} ray==2.60.0 "
                         "into the Python that runs the engine") from None

    if ray.is_initialized():      # a caller (a notebook, a test) already connected: use its cluster
        return ray, None
    # The workers import this package from where this driver has it (same install path on every node).
    env = {"env_vars": {"PYTHONPATH": str(ENGINE_ROOT)}}
    if address:
        ray.init(address=address, runtime_env=env, log_to_driver=False)
        return ray, ""
    # A small private cluster: as many CPUs as workers, no dashboard, its own temp folder (removed after).
    temp_dir = tempfile.mkdtemp(prefix="wham_ray_")
    ray.init(num_cpus=max(1, workers), include_dashboard=False, runtime_env=env, log_to_driver=False,
             _temp_dir=temp_dir)
    return ray, temp_dir


def _run_ray(tasks: list[ClipTask], workers: int, address: str, reporter: Reporter, on_result) -> None:
    ray, started = _ray_init(address, workers)
    from ray.util.queue import Queue

    try:
        queue = Queue(maxsize=1000)
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_run_clip)
        todo = list(tasks)
        running: dict = {}
        try:
            while todo or running:
                while todo and len(running) < max(1, workers):
                    task = todo.pop(0)
                    running[remote.remote(task, queue)] = task
                ready, _ = ray.wait(list(running), num_returns=1, timeout=0.5)
                for stem, phase, msg in queue.get_nowait_batch(queue.qsize()) if queue.qsize() else ():
                    reporter.clip_progress(stem, phase, msg)
                for ref in ready:
                    task = running.pop(ref)
                    try:
                        outcome = ClipOutcome(**ray.get(ref))
                    except Exception as exc:   # the worker died (out of memory, node lost, ...)
                        _remove_partials(task.out_dir, task.stem)
                        outcome = ClipOutcome("failed", f"Ray task failed: {_one_line(exc)}")
                    on_result(task, outcome)
        except BaseException:
            for ref in running:
                ray.cancel(ref)   # KeyboardInterrupt in the task: it terminates its child, removes temporaries
            ray.wait(list(running), num_returns=len(running), timeout=4 * TERMINATE_GRACE_S + 10)
            for task in running.values():
                _remove_partials(task.out_dir, task.stem)
            raise
    finally:
        if started is not None:
            ray.shutdown()
        if started:
            shutil.rmtree(started, ignore_errors=True)


def _one_line(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).strip().splitlines() if ln.strip()]
    return lines[-1] if lines else type(exc).__name__


def run_batch(clips_dir, options: BatchOptions, stream=None, json_lines: bool = False) -> dict:
    """Run the batch; returns the summary (also written to OUT_DIR/summary.json).

    Raises KeyboardInterrupt after writing the summary when the batch was interrupted.
    """
    if options.engine not in ("local", "ray"):
        raise InputError(f"unknown engine {options.engine!r}: use local or ray")
    if options.workers < 1:
        raise InputError("--workers must be at least 1")
    unknown = [f for f in options.formats if f not in FORMATS]
    if unknown or not options.formats:
        raise InputError(f"unknown output format(s) {', '.join(unknown) or '(none)'}: use blend, fbx, glb")
    if options.gyro_dir and not Path(options.gyro_dir).is_dir():
        raise InputError(f"gyro folder not found: {options.gyro_dir}")
    if options.engine == "local":   # on Ray these paths are the nodes' own
        for what, path in (("engine Python", options.python), ("Blender", options.blender)):
            if path and not os.access(path, os.X_OK):
                raise InputError(f"{what} not found (or not executable): {path}")
    clips = find_clips(clips_dir)
    if not clips:
        raise InputError(f"no video clips ({', '.join(VIDEO_SUFFIXES)}) in {clips_dir}")
    out = Path(options.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tasks = make_tasks(clips, options)
    reporter = Reporter(len(tasks), stream, json_lines)
    started = time.monotonic()
    results: dict[str, ClipOutcome] = {}
    lock = threading.Lock()

    def write_summary(cancelled: bool = False) -> dict:
        with lock:
            clips_out = {t.stem: asdict(results[t.stem]) for t in tasks if t.stem in results}
            if cancelled:
                clips_out.update({t.stem: asdict(ClipOutcome("failed", "cancelled")) for t in tasks
                                  if t.stem not in results})
            summary = {"engine": options.engine, "workers": options.workers,
                       "seconds": round(time.monotonic() - started, 2), "clips": clips_out}
            _write_json_atomically(out / SUMMARY, summary)
        return summary

    def on_result(task: ClipTask, outcome: ClipOutcome) -> None:
        with lock:
            results[task.stem] = outcome
        reporter.clip_finished(task.stem, outcome)
        write_summary()

    todo = []
    for n, task in enumerate(tasks, 1):
        reporter.start(task.stem, n)
        if is_current(task):
            on_result(task, ClipOutcome("skipped", "", 0.0))
        else:
            todo.append(task)
    try:
        if todo:
            if options.engine == "ray":
                _run_ray(todo, options.workers, options.address, reporter, on_result)
            else:
                _run_local(todo, options.workers, reporter, results, on_result)
    except KeyboardInterrupt:
        write_summary(cancelled=True)
        raise
    return write_summary()


# ------------------------------------------------------------------------------- command line

def add_batch_options(p: argparse.ArgumentParser) -> None:
    """The batch's own flags (the capture flags come from the CLI's capture option table)."""
    p.add_argument("clips_dir", help="folder with the clips (video files directly in it)")
    p.add_argument("-o", "--output", required=True, help="folder for <stem>.npz/.blend/.fbx/.glb and summary.json")
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local: a pool of worker threads here; ray: Ray tasks on a local or existing cluster")
    p.add_argument("--address", default="", help="Ray cluster to connect to (e.g. 10.0.0.5:6379 or auto); "
                   "default: start a local one (--engine ray)")
    p.add_argument("--workers", type=int, default=2, help="clips in flight at once (default 2)")
    p.add_argument("--preset", default="generic", choices=("unity", "unreal", "generic"), help="FBX export preset")
    p.add_argument("--formats", default=",".join(FORMATS), help="comma-separated subset of blend,fbx,glb")
    p.add_argument("--root-mode", default="pelvis", choices=("pelvis", "root_bone"), help="bake: root motion mode")
    p.add_argument("--no-mesh", action="store_true", help="bake armatures without a body mesh")
    p.add_argument("--gyro-dir", default="", help="folder with a gyro log per clip, named <stem>.gcsv/.csv/.txt")
    p.add_argument("--python", default="", help="engine Python for the children (default: this one; "
                   "on Ray: each worker's own)")
    p.add_argument("--blender", default="", help="bake in this Blender binary (blender -b) instead of the "
                   "engine Python's bpy module")


def _capture_settings(args):
    """The capture settings of the batch command line, checked once before any clip runs: a bad
    flag (a missing checkpoint, a person choice that cannot parse) is one error line, not the same
    failure for every clip."""
    checked = dict(vars(args))
    if checked.get("camera") == "gyro" and args.gyro_dir:
        checked["camera"] = "auto"       # the logs are per clip (--gyro-dir); a clip without one fails alone
    return settings_from_args(argparse.Namespace(**checked))


def capture_argv(args) -> list[str]:
    """The capture flags of the batch command line as argv for ``capture`` (from the one flag table)."""
    argv = to_argv(_capture_settings(args), STAGE_NAMES)
    if getattr(args, "camera", "auto") == "gyro":  # _capture_settings checked it as auto (logs are per clip)
        argv += ["--camera", "gyro"]
    return argv


def options_from_args(args) -> BatchOptions:
    if getattr(args, "gyro", ""):
        raise InputError("--gyro names one log; for a batch put one log per clip in --gyro-dir")
    if getattr(args, "camera", "") == "gyro" and not args.gyro_dir:
        raise InputError("--camera gyro needs a gyro log per clip: --gyro-dir DIR with <stem>.gcsv/.csv/.txt")
    return BatchOptions(out_dir=args.output, capture_args=tuple(capture_argv(args)), preset=args.preset,
                        formats=tuple(f.strip() for f in args.formats.split(",") if f.strip()),
                        root_mode=args.root_mode, no_mesh=args.no_mesh, smpl=getattr(args, "smpl", ""),
                        gyro_dir=args.gyro_dir, engine=args.engine, address=args.address,
                        workers=args.workers, python=args.python, blender=args.blender)


def command(args) -> str:
    """``batch`` subcommand body: raises WhamError for bad inputs and when any clip failed."""
    options = options_from_args(args)
    with _terminate_as_interrupt():
        summary = run_batch(args.clips_dir, options, json_lines=getattr(args, "progress", "none") == "json")
    clips = summary["clips"]
    failed = {s: c["error"] for s, c in clips.items() if c["status"] == "failed"}
    counts = {k: sum(c["status"] == k for c in clips.values()) for k in ("done", "skipped", "failed")}
    line = (f"{counts['done']} done, {counts['skipped']} skipped, {counts['failed']} failed of {len(clips)} clip(s) "
            f"in {summary['seconds']:.1f} s → {Path(options.out_dir) / SUMMARY}")
    if failed:
        raise CaptureError(f"{len(failed)} of {len(clips)} clip(s) failed ("
                               + "; ".join(f"{s}: {e}" for s, e in failed.items()) + f"); see {Path(options.out_dir) / SUMMARY}")
    return line


@contextlib.contextmanager
def _terminate_as_interrupt():
    """SIGTERM (the add-on's Cancel, a job scheduler) stops the batch as Ctrl-C does: children
    terminated, temporaries removed, summary written. Only in the main thread, where signals land."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


