"""VIEW3D_PT_wham_review: where the bake is unsure — a strip per person and jumps between the stretches."""
import bpy
from bpy.types import Panel

from .common import WHAMCapturePanel

STRIP_BINS = 24


def _icon(value: float, low: float) -> str:
    if value < low:
        return 'COLLECTION_COLOR_01'   # red: unsure (or not tracked)
    if value < low + 0.15:
        return 'COLLECTION_COLOR_03'   # yellow
    return 'COLLECTION_COLOR_04'       # green


def draw_review(layout, context, props) -> None:
    from ..core.scene.review import low_threshold, strip, value_at

    names = [n for n in props.baked_armatures.split(",") if n in bpy.data.objects]
    if not names:
        layout.label(text="Bake first: the confidence is keyed on the armatures")
        return
    frame = context.scene.frame_current
    for name in names:
        arm = bpy.data.objects[name]
        bins = strip(arm, STRIP_BINS)
        if not bins:
            layout.label(text=f"{name}: no confidence keyed (baked before it was)")
            continue
        low, now = low_threshold(arm), value_at(arm, frame)
        layout.label(text=f"Person {arm.get('wham_person', '?')}: {now:.2f} at frame {frame}",
                     icon='ERROR' if now is not None and now < low else 'CHECKMARK')
        row = layout.row(align=True)
        row.scale_x = 0.5
        for value in bins:
            row.label(text="", icon=_icon(value, low))
    row = layout.row(align=True)
    row.operator("wham.jump_unsure", text="Previous Unsure", icon='TRIA_LEFT').direction = 'PREVIOUS'
    row.operator("wham.jump_unsure", text="Next Unsure", icon='TRIA_RIGHT').direction = 'NEXT'
    scene = context.scene
    span = (f"frames {scene.frame_preview_start}–{scene.frame_preview_end}" if scene.use_preview_range
            else "set a preview range (Ctrl P) or select two markers")
    layout.operator("wham.resolve_range", text=f"Re-solve Range ({span})", icon='FILE_REFRESH')
    layout.operator("wham.apply_contact_edits", icon='CON_KINEMATIC')
    if props.baked_camera:   # the body and the 2D keypoints over the footage, as the camera saw it
        layout.operator("view3d.view_camera", text="Look Through the Capture Camera", icon='VIEW_CAMERA')


class VIEW3D_PT_wham_review(WHAMCapturePanel, Panel):
    bl_label = "Review"
    bl_parent_id = "VIEW3D_PT_wham_capture"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        draw_review(self.layout, context, context.scene.wham_capture)
