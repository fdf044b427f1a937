"""wham.train_library: train the open WHAM on the BVH folder set in the preferences.

The same command as ``python -m wham_blender train --bvh DIR -o MODEL.pt`` runs as a subprocess job
(progress in the status bar, Esc or wham.cancel stops it, a later click resumes from MODEL.ckpt);
when it ends the trained file becomes the preferences' Trained Open Model.
"""
from __future__ import annotations

import os
import sys

from bpy.types import Operator

from ..core.jobs import job as jobs
from ..core.jobs.settings import engine_options
from ..preferences import get_preferences
from ..wham_blender.errors import InputError
from .base import EngineStepMixin, capture_props, write_status

DEFAULT_NAME = "open_wham_trained.pt"


def train_paths(prefs) -> tuple[str, str]:
    """(BVH folder, output MODEL.pt) from the preferences; InputError when no folder is set."""
    import bpy

    folder = bpy.path.abspath(prefs.train_bvh_dir) if prefs is not None and prefs.train_bvh_dir else ""
    if not folder:
        raise InputError("set Preferences → WHAM Capture → BVH Library first")
    output = bpy.path.abspath(prefs.train_output) if prefs.train_output else os.path.join(folder, DEFAULT_NAME)
    return folder, output


class WHAM_OT_train_library(EngineStepMixin, Operator):
    """Train the open WHAM on your BVH library (a subprocess; minutes to hours on a CPU, resumable)"""

    bl_idname = "wham.train_library"
    bl_label = "Train on my BVH library"

    def _start(self, context) -> None:
        if not jobs.training_available():
            from ..wham_blender.errors import MissingAssetError

            raise MissingAssetError("this copy of WHAM Capture has no trainer (the extension zip leaves it out): "
                                    "train from a source checkout with `python -m wham_blender train`")
        prefs = get_preferences(context)
        folder, output = train_paths(prefs)
        engine = engine_options(prefs)
        python = jobs.resolve_engine(engine) or sys.executable
        self._settings, self._keys = output, None
        self._job = jobs.begin(jobs.train_job(python, folder, output, device="cuda" if engine.device == "cuda" else "auto"))
        write_status(capture_props(context), self._job.poll())

    def apply(self, context, settings, keys, result) -> str:
        prefs = get_preferences(context)
        if prefs is not None:
            prefs.open_model = result
        return f"trained open model → {result} (now the Trained Open Model in the Preferences)"
