"""The engine's own Python environment (Preferences → WHAM Capture → Install Engine).

A venv made from Blender's bundled Python (``sys.executable -m venv``, pip from ensurepip) under
the extension's user folder, holding the pinned engine set of ``requirements/`` (the same files
``scripts/setup.sh`` installs from: ``engine.txt`` in one resolver run under ``constraints.txt``,
then ``engine-nodeps.txt`` with ``--no-deps``). The engine runs as a subprocess of its Python;
its site-packages is also appended to Blender's ``sys.path`` (after Blender's own modules, so
Blender's numpy stays in charge) for the few packages the Blender side needs (scipy, trimesh).

A stamp of the pins (as ``setup.sh`` keeps) makes a second install a no-op, an interrupted one
resumes (pip skips what is there), and changed pins make the environment STALE (Update).
"""
from __future__ import annotations

import errno
import hashlib
import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from ...wham_blender.errors import BusyError, CancelledError, CaptureError, InputError
from .job import EXTENSION_ROOT, INSTALL_HINT, Job

ROOT_PACKAGE = __package__.rsplit(".", 2)[0]
REQUIREMENTS = EXTENSION_ROOT / "requirements"
PIN_FILES = ("engine.txt", "engine-nodeps.txt", "constraints.txt")
# What the Blender side itself imports from the engine's set (bake filters, body mesh).
BLENDER_SIDE = ("scipy", "trimesh")
# Import names checked after an install, with the distribution whose version Check Setup shows.
CHECKED = {"numpy": "numpy", "torch": "torch", "cv2": "opencv-contrib-python-headless", "mediapipe": "mediapipe",
           "pycolmap": "pycolmap", "scipy": "scipy", "trimesh": "trimesh", "onnxruntime": "onnxruntime",
           "av": "av", "supervision": "supervision"}
NEED_BYTES = int(2.5 * 2**30)      # a fresh environment (measured: about 1.9 GB) plus pip's unpacking
NEED_BYTES_RESUME = int(0.5 * 2**30)
HEADLESS_COMMAND = 'blender -b --python-expr "import bpy; bpy.ops.wham.install_engine()"'


def pins_hash() -> str:
    """The stamp of the pin files: a changed pin makes an installed environment STALE."""
    digest = hashlib.sha256()
    for name in PIN_FILES:
        digest.update((REQUIREMENTS / name).read_bytes())
    return digest.hexdigest()[:16]


@dataclass(frozen=True)
class EngineEnv:
    """Where the engine's environment lives and what is there."""

    root: Path

    @property
    def venv(self) -> Path:
        return self.root / "venv"

    @property
    def python(self) -> Path:
        return self.venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")

    @property
    def stamp(self) -> Path:
        return self.venv / ".wham_engine_pins"

    @property
    def log(self) -> Path:
        return self.root / "install.log"

    @property
    def versions_file(self) -> Path:
        return self.venv / ".wham_engine_versions.json"

    @property
    def lock(self) -> Path:
        return self.root / "install.lock"

    def site_packages(self) -> Path | None:
        if os.name == "nt":
            path = self.venv / "Lib" / "site-packages"
            return path if path.is_dir() else None
        found = sorted((self.venv / "lib").glob("python3*/site-packages"))
        return found[-1] if found else None

    def state(self) -> str:
        """'NONE' (not installed), 'INCOMPLETE' (an install stopped half way), 'STALE' (installed
        with other pins: Update), 'CURRENT'."""
        if not self.python.is_file():
            return "NONE" if not self.venv.exists() else "INCOMPLETE"
        if not self.stamp.is_file():
            return "INCOMPLETE"
        return "CURRENT" if self.stamp.read_text().strip() == pins_hash() else "STALE"

    def versions(self) -> dict[str, str]:
        try:
            return json.loads(self.versions_file.read_text())
        except (OSError, ValueError):
            return {}

    def usable(self) -> bool:
        return self.state() in ("CURRENT", "STALE")


def engine_root() -> Path:
    """``<extension user folder>/engine``; for a legacy add-on (not an extension) Blender's user
    data folder, ``<user>/datafiles/wham_capture/engine``."""
    import bpy

    try:
        return Path(bpy.utils.extension_path_user(ROOT_PACKAGE, path="engine", create=False))
    except ValueError:  # a plain add-on or module, not installed from an extension repository
        return Path(bpy.utils.user_resource('DATAFILES', path=f"{ROOT_PACKAGE.rpartition('.')[2]}/engine"))


def engine_env() -> EngineEnv:
    return EngineEnv(engine_root())


def activate(env: EngineEnv | None = None) -> bool:
    """Append the environment's site-packages to ``sys.path`` (once) when it is usable."""
    env = env or engine_env()
    site = env.site_packages() if env.usable() else None
    if site is None:
        return False
    if str(site) not in sys.path:
        sys.path.append(str(site))
        importlib.invalidate_caches()
    return True


def deactivate(env: EngineEnv) -> None:
    site = env.site_packages()
    if site is not None and str(site) in sys.path:
        sys.path.remove(str(site))
        importlib.invalidate_caches()


def status_line(env: EngineEnv) -> str:
    state = env.state()
    if state == "NONE":
        return f"Engine not installed (it goes to {env.root})"
    if state == "INCOMPLETE":
        return f"Engine install incomplete in {env.root}: Install Engine resumes it"
    versions = env.versions()
    summary = ", ".join(f"{k} {versions[k]}" for k in ("torch", "mediapipe", "pycolmap") if k in versions)
    if state == "STALE":
        return f"Engine in {env.venv} was installed with other pins: Update Engine ({summary})"
    return f"Engine installed in {env.venv} ({summary})"


def blender_side_missing() -> list[str]:
    """Packages the Blender side needs that do not import in Blender's Python."""
    return [name for name in BLENDER_SIDE if importlib.util.find_spec(name) is None]


def not_installed_message(missing: list[str]) -> str:
    return (f"WHAM Capture's engine is not installed (Blender's Python lacks {', '.join(missing)}): "
            f"run {INSTALL_HINT}")


# --- the install ---------------------------------------------------------------------------

def _pip(env: EngineEnv, wheels_dir: str) -> list[str]:
    argv = [str(env.python), "-m", "pip", "install", "--disable-pip-version-check", "--no-input",
            "--progress-bar", "off", "--only-binary", ":all:"]
    if wheels_dir:
        argv += ["--no-index", "--find-links", wheels_dir]
    return argv


def install_steps(env: EngineEnv, wheels_dir: str = "") -> list[tuple[str, list[str]]]:
    """(stage, argv) of an install: the venv when it is missing, the pinned set, mediapipe, the check."""
    steps = []
    if not env.python.is_file():
        steps.append(("environment", [sys.executable, "-m", "venv", str(env.venv)]))
    steps.append(("packages", _pip(env, wheels_dir) + ["-c", str(REQUIREMENTS / "constraints.txt"),
                                                      "-r", str(REQUIREMENTS / "engine.txt")]))
    steps.append(("mediapipe", _pip(env, wheels_dir) + ["--no-deps", "-r", str(REQUIREMENTS / "engine-nodeps.txt")]))
    code = ("import json, importlib, importlib.metadata as m\n"
            f"names = {CHECKED!r}\n"
            "for mod in names: importlib.import_module(mod)\n"
            "print('versions ' + json.dumps({d: m.version(d) for d in names.values()}))\n")
    steps.append(("checking", [str(env.python), "-c", code]))
    return steps


def check_wheels_dir(wheels_dir: str) -> None:
    if not wheels_dir:
        return
    if not os.path.isdir(wheels_dir):
        raise InputError(f"wheel folder not found: {wheels_dir} (Preferences → WHAM Capture → Offline Wheels)")
    if not any(name.endswith(".whl") for name in os.listdir(wheels_dir)):
        raise InputError(f"the wheel folder {wheels_dir} holds no .whl files: fill it with "
                         f"`pip download -d {wheels_dir} -c {REQUIREMENTS / 'constraints.txt'} -r "
                         f"{REQUIREMENTS / 'engine.txt'}` (and engine-nodeps.txt with --no-deps)")


def check_space(env: EngineEnv) -> None:
    probe = env.root
    while not probe.exists():
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    need = NEED_BYTES_RESUME if env.python.is_file() else NEED_BYTES
    if free < need:
        raise InputError(f"not enough free disk space for the engine in {env.root}: {free / 2**30:.2f} GB free, "
                         f"about {need / 2**30:.1f} GB needed; free some space and run Install Engine again")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def take_lock(env: EngineEnv) -> None:
    """One install per environment, also across Blender processes (a stale lock is taken over)."""
    env.root.mkdir(parents=True, exist_ok=True)
    for _ in range(2):
        try:
            fd = os.open(env.lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                pid = int(env.lock.read_text().strip() or 0)
            except (OSError, ValueError):
                pid = 0
            if pid and pid != os.getpid() and _pid_alive(pid):
                raise BusyError(f"another Blender (process {pid}) is installing the engine into {env.root}: "
                                "wait for it to finish") from None
            env.lock.unlink(missing_ok=True)
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(str(os.getpid()))
        return
    raise BusyError(f"cannot take the install lock {env.lock}")


DISK_FULL = "the disk is full (No space left on device); free some space and run Install Engine again (it resumes)"


class _Log:
    """The install log; a full disk must not stop the reading of pip's output (pip says so itself)."""

    def __init__(self, path: Path):
        try:
            self._fh = open(path, "a", encoding="utf-8")
        except OSError:
            self._fh = None

    def write(self, text: str) -> None:
        if self._fh is not None:
            try:
                self._fh.write(text)
                self._fh.flush()
            except OSError:
                self._fh = None

    def close(self) -> None:
        if self._fh is not None:
            try:
                self._fh.close()
            except OSError:
                pass


_COLLECT = re.compile(r"^(?:Collecting|Processing|Requirement already satisfied:|Looking in links)\s*(\S*)")
_INSTALLING = re.compile(r"^Installing collected packages: (.+)$")


def _pip_reason(lines: list[str], wheels_dir: str) -> str:
    """One line from pip's output: what went wrong and what to do."""
    text = "\n".join(lines)
    if "No space left on device" in text or "Errno 28" in text:
        return DISK_FULL
    bad = re.search(r"(?:Wheel '([^']+)' located at (\S+) is invalid|BadZipFile|is not a valid wheel filename"
                    r"|has an invalid wheel)", text)
    if bad:
        where = bad.group(2) if bad.group(2) else (wheels_dir or "the download")
        return (f"a broken wheel in {where} (pip: {_last_error(lines)}); replace it "
                f"and run Install Engine again")
    missing = re.search(r"No matching distribution found for (\S+)", text)
    if missing:
        src = f"the wheel folder {wheels_dir}" if wheels_dir else "the package index"
        return f"{src} has no wheel for {missing.group(1)}; add it and run Install Engine again"
    return f"pip failed: {_last_error(lines)}; see {INSTALL_HINT} → the install log"


def _last_error(lines: list[str]) -> str:
    for line in reversed(lines):
        if line.startswith("ERROR:") or "Error:" in line:
            return line.removeprefix("ERROR:").strip()
    return lines[-1].strip() if lines else "no output"


class EngineInstallJob(Job):
    """Create or complete the engine's environment; progress per package; cancel kills pip."""

    def __init__(self, env: EngineEnv, wheels_dir: str = "", force: bool = False):
        super().__init__("Install Engine")
        self.env, self.wheels_dir, self.force = env, wheels_dir, force
        self.process: subprocess.Popen | None = None
        self._lock = threading.Lock()
        self.nothing_to_do = False
        self.versions: dict[str, str] = {}

    def start(self) -> "Job":
        take_lock(self.env)           # BusyError before anything starts when another Blender installs
        return super().start()

    # the work, in the job's thread
    def _run(self):
        # the lock goes before the job reports its end (Job._main sets it finished after _run): an
        # operator that sees the install cancelled or done must find the environment free
        try:
            return self._install()
        finally:
            self.env.lock.unlink(missing_ok=True)

    def _install(self):
        env = self.env
        if not self.force and env.state() == "CURRENT" and env.versions():
            self.progress.stage, self.progress.done, self.progress.total = "checking", 0, 1
            try:
                self._step("checking", install_steps(env)[-1][1])
                self.nothing_to_do = True
                return self.versions
            except CaptureError:
                pass  # the stamp is there but the environment does not import: install again
        env.stamp.unlink(missing_ok=True)
        try:
            for stage, argv in install_steps(env, self.wheels_dir):
                self._step(stage, argv)
            env.versions_file.write_text(json.dumps(self.versions, indent=1))
            env.stamp.write_text(pins_hash())
        except OSError as exc:
            if exc.errno == errno.ENOSPC:
                env.stamp.unlink(missing_ok=True)
                raise CaptureError(DISK_FULL) from None
            raise
        return self.versions

    def _step(self, stage: str, argv: list[str]) -> None:
        p = self.progress
        p.stage, p.done, p.total, p.message = stage, 0, 1, ""
        lines: list[str] = []
        child_env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
        child_env.update(PYTHONNOUSERSITE="1", PYTHONUNBUFFERED="1")
        with self._lock:
            if p.cancelled:
                raise CancelledError("cancelled by the user")
            self.env.root.mkdir(parents=True, exist_ok=True)
            log = _Log(self.env.log)
            log.write(f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} {stage}: {' '.join(argv)}\n")
            self.process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                            bufsize=1, env=child_env, cwd=str(self.env.root),
                                            **({"start_new_session": True} if os.name != "nt" else {}))
        try:
            for raw in self.process.stdout:
                line = raw.rstrip()
                log.write(line + "\n")
                lines.append(line)
                self._read_line(stage, line)
            self.process.wait()
        finally:
            self.process.stdout.close()
            log.close()
        if p.cancelled:
            raise CancelledError("cancelled by the user")
        if self.process.returncode != 0:
            if stage == "environment":
                raise CaptureError(f"could not create the engine's environment in {self.env.venv}: "
                                   f"{_last_error(lines)}")
            if stage == "checking":
                raise CaptureError(f"the engine's environment does not import: {_last_error(lines)}; "
                                   "run Install Engine again (Update) or Remove it and install")
            raise CaptureError(_pip_reason(lines, self.wheels_dir))
        p.done = p.total

    def _read_line(self, stage: str, line: str):
        p = self.progress
        if line.startswith("versions "):
            self.versions = json.loads(line[len("versions "):])
            return
        m = _INSTALLING.match(line)
        if m:
            names = [n.strip() for n in m.group(1).split(",") if n.strip()]
            p.stage, p.done, p.total, p.message = f"{stage}: installing", 0, max(len(names), 1), names[0]
            threading.Thread(target=self._watch_installs, args=(names, time.time()), daemon=True).start()
            return
        m = _COLLECT.match(line)
        if m:
            name = Path(m.group(1)).name.split("-")[0] if m.group(1) else ""
            p.done += 1
            p.total = max(p.total, self._expected(), p.done + 1)
            p.stage, p.message = f"{stage}: resolving", name

    def _expected(self) -> int:
        if self.wheels_dir and os.path.isdir(self.wheels_dir):
            return sum(1 for n in os.listdir(self.wheels_dir) if n.endswith(".whl"))
        return 48

    def _watch_installs(self, names: list[str], since: float) -> None:
        """pip prints nothing while it installs: count the packages whose metadata has landed."""
        p = self.progress
        while self.process is not None and self.process.poll() is None:
            site = self.env.site_packages()
            if site is not None:
                try:
                    landed = [d for d in os.scandir(site) if d.name.endswith(".dist-info") and
                              d.stat().st_mtime >= since - 1]
                except OSError:
                    landed = []
                p.done = min(len(landed), len(names))
                p.message = f"{p.done} of {len(names)} packages"
            time.sleep(0.5)

    def _cancel_hook(self) -> None:
        with self._lock:
            process = self.process
        if process is None or process.poll() is not None:
            return
        # pip rolls back a half-done package on Ctrl-C; terminate after that, kill last
        try:
            if os.name == "nt":
                process.terminate()
            else:
                os.killpg(process.pid, signal.SIGINT)   # pip and anything it started
            process.wait(5)
        except (subprocess.TimeoutExpired, ValueError, OSError):
            process.terminate()
            try:
                process.wait(2)
            except subprocess.TimeoutExpired:
                process.kill()

    @property
    def abandoned(self) -> bool:  # pip is stopped by a signal; wait for its rollback, not 1 s
        return False


def remove(env: EngineEnv) -> bool:
    """Delete the environment (the log stays); False when there was none."""
    if env.lock.exists():
        try:
            pid = int(env.lock.read_text().strip() or 0)
        except (OSError, ValueError):
            pid = 0
        if pid and pid != os.getpid() and _pid_alive(pid):
            raise BusyError(f"another Blender (process {pid}) is installing the engine: wait for it, then Remove")
        env.lock.unlink(missing_ok=True)
    if not env.venv.exists():
        return False
    deactivate(env)
    shutil.rmtree(env.venv)
    return True
