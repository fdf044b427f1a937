"""VIEW3D_PT_wham_clip: the clip and its fps / size / frames / rotation."""
from bpy.types import Panel

from .common import WHAMCapturePanel, draw_step_state


def draw_clip(layout, props) -> None:
    row = layout.row(align=True)
    row.prop(props, "clip_path", text="")
    row.operator("wham.import_clip", text="", icon='FILEBROWSER')
    if props.key_clip:
        col = layout.column(align=True)
        col.label(text=f"{props.clip_width}×{props.clip_height}, {props.clip_fps:.3g} fps"
                       + (" (variable)" if props.clip_vfr else ""))
        col.label(text=f"{props.clip_frames} frames, rotation {props.clip_rotation}°")
        draw_step_state(layout, props, "clip")
    col = layout.column(align=True)
    col.prop(props, "frame_start")
    col.prop(props, "frame_stop")
    col.prop(props, "stride")


class VIEW3D_PT_wham_clip(WHAMCapturePanel, Panel):
    bl_label = "Clip"
    bl_parent_id = "VIEW3D_PT_wham_capture"

    def draw(self, context):
        props = context.scene.wham_capture
        draw_clip(self.layout, props)
