"""Shared by the sidebar panels: the mixin with space/region/category, and the step badge."""
from ..core.jobs.job import format_seconds

CATEGORY = "Capture from Video"
STATE_TEXT = {'NONE': ("not run", 'RADIOBUT_OFF'), 'CURRENT': ("current", 'CHECKMARK'),
              'STALE': ("stale: settings changed", 'ERROR')}


class WHAMCapturePanel:
    """Mixin: a sub-panel of the "Capture from Video" tab in the 3D Viewport sidebar."""

    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = CATEGORY

    @classmethod
    def poll(cls, context):
        return context.scene is not None and hasattr(context.scene, "wham_capture")


def draw_step_state(layout, props, step: str) -> None:
    """One line saying whether this step's result is current, stale or missing (as operators stored it)."""
    text, icon = STATE_TEXT.get(getattr(props, f"state_{step}"), STATE_TEXT['NONE'])
    layout.label(text=f"Result: {text}", icon=icon)


def draw_job(layout, props) -> None:
    """Progress bar with stage and remaining time, and the Cancel button, while a job runs."""
    if not props.job_running:
        if props.last_report:
            layout.label(text=props.last_report, icon='INFO')
        return
    text = f"{props.job_label} – {props.job_stage or 'starting'}"
    if props.job_eta >= 0:
        text += f" ({format_seconds(props.job_eta)} left)"
    row = layout.row(align=True)
    row.progress(factor=props.job_progress, type='BAR', text=text)
    row.operator("wham.cancel", text="", icon='CANCEL')
