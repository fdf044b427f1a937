"""wham.cancel: stop the running capture step."""
from bpy.types import Operator

from ..core.jobs import job as jobs
from .base import report_done


class WHAM_OT_cancel(Operator):
    """Stop the running capture step; the scene stays as it was before the step"""

    bl_idname = "wham.cancel"
    bl_label = "Cancel"

    def execute(self, context):
        job = jobs.active_job()
        if not jobs.cancel_active():
            self.report({'INFO'}, "Nothing is running")
            return {'CANCELLED'}
        return report_done(self, context, f"Stopping {job.label}…")
