"""wham.solve: run the motion model on the chosen people and write the results file."""
from __future__ import annotations

import os

from bpy.types import Operator

from ..core.jobs import job as jobs
from ..core.jobs.settings import mark_done, step_file
from ..wham_blender.errors import InputError
from .base import EngineStepMixin, capture_props


class WHAM_OT_solve(EngineStepMixin, Operator):
    """Solve the body motion of the chosen people in world space (runs in the background; Esc cancels)"""

    bl_idname = "wham.solve"
    bl_label = "Solve Motion"
    step = "solve"

    def make_job(self, context, settings, keys):
        props = capture_props(context)
        if not os.path.isfile(props.tracks_file):
            raise InputError("no tracked people yet: run Track People in the People panel first")
        if not os.path.isfile(props.camera_file):
            raise InputError("no camera motion yet: run Estimate Camera in the Camera panel first")
        return jobs.solve_job(settings.clip_path, props.tracks_file, props.camera_file,
                              settings.capture.validated(), step_file(settings, keys, "solve"),
                              jobs.resolve_engine(settings.engine))

    def apply(self, context, settings, keys, result):
        props = capture_props(context)
        props.results_file = step_file(settings, keys, "solve")
        mark_done(props, keys, "solve")
        solver = result.info.get("solver", "?")
        ids = ", ".join(str(i) for i in sorted(result.persons))
        return f"Solved {len(result.persons)} person(s) ({ids}) with the {solver} solver, {result.n_frames} frames"
