"""Batch capture from Blender: the sidebar's settings → ``python -m wham_blender batch``.

The README recipe (with the extension installed in the ``user_default`` repository)::

    blender -b --python-expr "import sys; from bl_ext.user_default.wham_capture.core import batch; sys.exit(batch.main(['clips/', '--out', 'out/']))"

This is the same command as ``python -m wham_blender batch CLIPS -o OUT`` (``wham_blender/batch.py``):
the scene's sidebar choices (camera, people, model, device, stride, bake options, FBX preset) and
the add-on preferences (SMPL folder, checkpoint, cache) become its flags, with the overrides
given here on top. Where Blender's own Python can run the engine (``resolve_engine``) the batch
runs in this process; otherwise it runs in the External Python set in the preferences. Either
way every clip's capture and bake run in child processes, so a failing or crashing clip is one
failed line and the batch moves on; a rerun skips the clips whose outputs are current.

One log line per clip (``ok``/``skip``/``FAIL``) on stdout, the engine's progress on stderr; the
exit status is 1 when any clip failed, 130 when the batch was interrupted, 0 otherwise.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import bpy

from ...wham_blender.settings import STAGE_NAMES, to_argv
from ...wham_blender import batch as engine_batch
from ...wham_blender.errors import WhamError
from . import job as job_mod
from .settings import settings_from_props

VIDEO_SUFFIXES = engine_batch.VIDEO_SUFFIXES
FORMATS = engine_batch.FORMATS
EXTENSION_ROOT = Path(__file__).resolve().parents[2]
ROOT_PACKAGE = __package__.rsplit(".", 2)[0]


@dataclass(frozen=True)
class BatchSettings:
    """Which outputs to write and the sidebar choices overridden for every clip."""

    out_dir: str
    formats: tuple[str, ...] = FORMATS
    overrides: dict = field(default_factory=dict)   # Scene.wham_capture property → value
    engine: str = "local"                           # local | ray
    address: str = ""
    workers: int = 1
    gyro_dir: str = ""


@dataclass(frozen=True)
class ClipOutcome:
    clip: str
    status: str            # done | skipped | failed
    seconds: float
    outputs: tuple[str, ...] = ()
    error: str = ""

    @property
    def ok(self) -> bool:
        return self.status in ("done", "skipped")

    def log_line(self) -> str:
        name = Path(self.clip).name
        if self.status == "done":
            return f"ok    {name}  {self.seconds:.1f} s  → {', '.join(self.outputs)}"
        if self.status == "skipped":
            return f"skip  {name}  outputs are current  → {', '.join(self.outputs)}"
        return f"FAIL  {name}  {self.seconds:.1f} s  {self.error}"


def find_clips(folder) -> list[Path]:
    """Video files directly in ``folder``, sorted by name (the engine's own rule)."""
    return engine_batch.find_clips(folder)


def _preferences():
    addon = bpy.context.preferences.addons.get(ROOT_PACKAGE)
    return addon.preferences if addon is not None else None


def engine_argv(folder, settings: BatchSettings, scene=None) -> tuple[list[str], str | None]:
    """(arguments after ``python -m wham_blender``, external Python or None) for this scene."""
    props = (scene or bpy.context.scene).wham_capture
    step = settings_from_props(props, _preferences())
    o = settings.overrides
    capture = replace(step.capture, camera=o.get("camera_mode", props.camera_mode).lower(),
                      person={"ALL": "all", "SUBJECT": "subject"}.get(o.get("person_mode", ""), step.capture.person),
                      gyro_path="", gyro_offset=None,        # gyro logs are per clip: --gyro-dir
                      frame_start=0, frame_stop=None)        # the sidebar's range belongs to its own clip
    flags = to_argv(capture, STAGE_NAMES)  # the engine's one flag table
    argv = ["batch", str(folder), "-o", str(settings.out_dir), *flags,
            "--preset", o.get("export_preset", step.export_preset),
            "--root-mode", o.get("root_mode", step.bake.root_mode),
            "--formats", ",".join(settings.formats), "--engine", settings.engine,
            "--workers", str(settings.workers)]
    if not o.get("with_mesh", step.bake.with_mesh):
        argv.append("--no-mesh")
    if settings.address:
        argv += ["--address", settings.address]
    if settings.gyro_dir:
        argv += ["--gyro-dir", settings.gyro_dir]
    python = job_mod.resolve_engine(step.engine)
    if python is None and bpy.app.binary_path:
        # Inside the Blender program (not the bpy module): its Python has no bpy for a child
        # process, so the bakes run in ``blender -b``.
        argv += ["--blender", bpy.app.binary_path]
    return argv, python


def _run_engine(argv: list[str], python: str | None) -> int:
    """Run the engine's batch here (bpy module / Blender Python with the engine) or in ``python``."""
    if python is None:
        from ...wham_blender import cli

        if not bpy.app.binary_path:
            return cli.main(argv)
        # Blender's Python finds the engine's packages through the paths Blender adds at start-up
        # (extension wheels, user modules); the capture children get the same ones.
        saved = os.environ.get("PYTHONPATH")
        os.environ["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p and os.path.isdir(p))
        try:
            return cli.main(argv)
        finally:
            if saved is None:
                os.environ.pop("PYTHONPATH", None)
            else:
                os.environ["PYTHONPATH"] = saved
    proc = subprocess.Popen([python, "-m", "wham_blender", *argv], cwd=str(EXTENSION_ROOT))
    try:
        return proc.wait()
    except KeyboardInterrupt:
        proc.send_signal(signal.SIGINT)    # the batch terminates its children and removes temporaries
        proc.wait()
        return 130


def run_batch(folder, settings: BatchSettings, log=print) -> list[ClipOutcome]:
    """Capture every clip in ``folder`` with the engine's batch; one log line per clip."""
    clips = find_clips(folder)
    if not clips:
        return []
    argv, python = engine_argv(folder, settings)
    status = _run_engine(argv, python)
    summary_path = Path(settings.out_dir) / engine_batch.SUMMARY
    try:
        summary = json.loads(summary_path.read_text())["clips"]
    except (OSError, ValueError, KeyError):
        summary = {}
    outcomes = []
    for clip in clips:
        entry = summary.get(clip.stem)
        if entry is None:
            entry = {"status": "failed", "error": f"no result (batch exit status {status})", "seconds": 0.0}
        outputs = tuple(str(Path(settings.out_dir) / f"{clip.stem}.{k}") for k in settings.formats)
        outcome = ClipOutcome(str(clip), entry["status"], float(entry.get("seconds", 0.0)),
                              outputs if entry["status"] != "failed" else (), entry.get("error", ""))
        log(outcome.log_line())
        outcomes.append(outcome)
    failed = sum(not o.ok for o in outcomes)
    log(f"{len(outcomes) - failed} of {len(outcomes)} clip(s) captured" + (f", {failed} failed" if failed else ""))
    if status == 130:
        raise KeyboardInterrupt
    return outcomes


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wham_capture.core.batch", description="Capture every clip in a folder.")
    p.add_argument("folder", help="folder with the clips")
    p.add_argument("--out", required=True, help="folder for the .npz/.blend/.fbx/.glb files and summary.json")
    p.add_argument("--formats", default=",".join(FORMATS), help="comma-separated subset of blend,fbx,glb")
    p.add_argument("--camera", choices=("AUTO", "STATIC", "FOOTAGE", "GYRO", "COLMAP"), help="camera mode")
    p.add_argument("--person", choices=("SUBJECT", "ALL"), help="whom to capture")
    p.add_argument("--root-mode", choices=("pelvis", "root_bone"))
    p.add_argument("--preset", choices=("generic", "unity", "unreal"), help="FBX preset")
    p.add_argument("--no-mesh", action="store_true", help="armatures only")
    p.add_argument("--engine", choices=("local", "ray"), default="local", help="where the clips run")
    p.add_argument("--address", default="", help="Ray cluster address (--engine ray; default: a local cluster)")
    p.add_argument("--workers", type=int, default=1, help="clips in flight at once (default 1)")
    p.add_argument("--gyro-dir", default="", help="folder with one gyro log per clip, named <stem>.gcsv/.csv")
    return p


def settings_from_args(args) -> BatchSettings:
    formats = tuple(f.strip() for f in args.formats.split(",") if f.strip())
    unknown = [f for f in formats if f not in FORMATS]
    if unknown or not formats:
        raise SystemExit(f"error: unknown output format(s) {', '.join(unknown) or '(none)'}; use blend, fbx, glb")
    overrides = {name: value for name, value in (("camera_mode", args.camera), ("person_mode", args.person),
                                                 ("root_mode", args.root_mode), ("export_preset", args.preset))
                 if value}
    if args.no_mesh:
        overrides["with_mesh"] = False
    return BatchSettings(out_dir=os.path.abspath(args.out), formats=formats, overrides=overrides,
                         engine=args.engine, address=args.address, workers=args.workers, gyro_dir=args.gyro_dir)


def main(argv=None) -> int:
    """Batch entry point; returns the exit status (1 when any clip failed or none was found)."""
    args = build_parser().parse_args(argv)
    settings = settings_from_args(args)
    try:
        outcomes = run_batch(args.folder, settings)
    except KeyboardInterrupt:
        print("error: cancelled", file=sys.stderr)
        return 130
    except WhamError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if not outcomes:
        print(f"error: no video clips ({', '.join(VIDEO_SUFFIXES)}) in {args.folder}", file=sys.stderr)
        return 1
    return 0 if all(o.ok for o in outcomes) else 1
