"""wham.check_setup: list what the engine finds and what is missing, with the fix for each."""
from __future__ import annotations

import os
import subprocess
import tempfile

from bpy.types import Operator

from ..core.jobs import engine_env
from ..core.jobs import job as jobs
from ..core.jobs.settings import engine_options
from ..preferences import get_preferences
from ..wham_blender.errors import WhamError
from ..wham_blender.pipeline import SetupCheck, check_setup
from ..wham_blender.settings import CaptureSettings
from .base import capture_props


def blender_side_checks(engine) -> tuple[list[SetupCheck], str | None]:
    """Where the engine will run, and whether the cache folder is writable."""
    checks = []
    python = None
    env = engine_env.engine_env()
    try:
        python = jobs.resolve_engine(engine)
        if python and python == engine.engine_python:
            where = f"the engine's own environment, {python}"
        elif python:
            where = f"external Python {python}"
        else:
            where = "inside Blender's Python (worker thread)"
        checks.append(SetupCheck("engine", True, where))
    except WhamError as exc:
        fix = (f"run {jobs.INSTALL_HINT}" if "Install Engine" in str(exc) else
               "fix the External Python path, or clear it to use Install Engine's environment")
        checks.append(SetupCheck("engine", False, str(exc), fix))
    state = env.state()
    # the environment matters when the engine runs there or nowhere; a checkout's .venv needs none
    ok = state == "CURRENT" or (checks[0].ok and state == "NONE")
    checks.append(SetupCheck("engine environment", ok, engine_env.status_line(env),
                             "" if ok else f"run {jobs.INSTALL_HINT}"))
    try:
        os.makedirs(engine.cache_dir, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=engine.cache_dir):
            pass
        checks.append(SetupCheck("cache folder", True, engine.cache_dir))
    except OSError as exc:
        checks.append(SetupCheck("cache folder", False, f"{engine.cache_dir}: {exc.strerror}",
                                 "choose a writable Cache Folder in the Preferences"))
    if engine.detector_dir and not os.path.isdir(engine.detector_dir):
        checks.append(SetupCheck("detector models", False, f"folder not found: {engine.detector_dir}",
                                 "fix the Detector Models path or clear it (the bundled detector is used)"))
    return checks, python


def external_checks(python: str, settings: CaptureSettings) -> list[SetupCheck]:
    """Run ``python -m wham_blender check`` in the external Python and read its lines."""
    argv = [python, "-m", "wham_blender", "check", "--device", settings.device]
    if settings.smpl_dir:
        argv += ["--smpl", settings.smpl_dir]
    if settings.checkpoint:
        argv += ["--checkpoint", settings.checkpoint]
    try:
        proc = subprocess.run(argv, cwd=jobs.EXTENSION_ROOT, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return [SetupCheck("external Python", False, str(exc), "check the External Python path")]
    checks = []
    for line in proc.stdout.splitlines():
        if not line.startswith(("ok ", "MISSING")):
            continue   # the closing "setup complete" line is not a check
        ok = line.startswith("ok")
        body = line[3:] if ok else line.removeprefix("MISSING").strip()
        name, _, rest = body.partition(":")
        detail, _, fix = rest.partition("  → ")
        checks.append(SetupCheck(name.strip(), ok, detail.strip(), fix.strip()))
    if not checks:
        reason = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        checks.append(SetupCheck("external Python", False, reason, jobs.engine_setup_hint()))
    return checks


class WHAM_OT_check_setup(Operator):
    """List what WHAM Capture finds (packages, models, device, cache) and how to fix what is missing"""

    bl_idname = "wham.check_setup"
    bl_label = "Check Setup"

    def execute(self, context):
        prefs = get_preferences(context)
        engine = engine_options(prefs)
        settings = CaptureSettings(smpl_dir=engine.smpl_dir, checkpoint=engine.checkpoint, device=engine.device)
        checks, python = blender_side_checks(engine)
        engine_ok = checks[0].ok
        if engine_ok:
            checks += external_checks(python, settings) if python else check_setup(settings)
        props = capture_props(context)
        props.setup_checks.clear()
        for check in checks:
            item = props.setup_checks.add()
            item.name, item.ok, item.detail, item.fix = check.name, check.ok, check.detail, check.fix
            if not check.ok:
                self.report({'WARNING'}, f"{check.name}: {check.detail}" + (f" — fix: {check.fix}" if check.fix else ""))
        missing = [c.name for c in checks if not c.ok]
        summary = "Setup complete" if not missing else f"Missing: {', '.join(missing)}"
        self.report({'INFO'}, summary)
        props.last_report = summary
        return {'FINISHED'}
