"""VIEW3D_PT_wham_bake: root mode, mesh, contact markers, camera; preview render."""
from bpy.types import Panel

from .common import WHAMCapturePanel, draw_step_state


def draw_bake(layout, props) -> None:
    layout.prop(props, "root_mode")
    col = layout.column(align=True)
    col.prop(props, "with_mesh")
    col.prop(props, "with_contacts")
    col.prop(props, "with_camera")
    col.prop(props, "with_trajectory")
    sub = col.row()
    sub.enabled = props.with_camera
    sub.prop(props, "with_overlay")
    col.prop(props, "with_hands")
    col.prop(props, "interpolate_gaps")
    layout.prop(props, "scene_frame_start")
    layout.operator("wham.bake", icon='ACTION')
    draw_step_state(layout, props, "bake")
    if props.baked_armatures:
        layout.label(text=f"{props.baked_collection}: frames {props.baked_frame_start}–{props.baked_frame_end}")
        row = layout.row()
        row.enabled = bool(props.baked_camera)
        row.operator("wham.render_preview", icon='RENDER_ANIMATION')


class VIEW3D_PT_wham_bake(WHAMCapturePanel, Panel):
    bl_label = "Bake"
    bl_parent_id = "VIEW3D_PT_wham_capture"

    def draw(self, context):
        props = context.scene.wham_capture
        draw_bake(self.layout, props)
