"""VIEW3D_PT_wham_camera: static / from footage / gyro file (offset, axis mapping), camera travel, lens."""
from bpy.types import Panel

from .common import WHAMCapturePanel, draw_step_state


def draw_camera(layout, props) -> None:
    layout.prop(props, "camera_mode", text="")
    if props.camera_mode in {'GYRO', 'AUTO'}:
        row = layout.row(align=True)
        row.prop(props, "gyro_path", text="Gyro")
        row.operator("wham.import_gyro", text="", icon='FILEBROWSER')
        if props.camera_mode == 'GYRO' or props.gyro_path:
            col = layout.column(align=True)
            col.prop(props, "gyro_auto_offset")
            sub = col.row()
            sub.enabled = not props.gyro_auto_offset
            sub.prop(props, "gyro_offset")
            col.prop(props, "gyro_orientation")
    if props.camera_mode == 'FILE':
        layout.prop(props, "camera_file", text="File")
    if props.camera_mode == 'SCENE':
        cam = props.id_data.camera
        layout.label(text=f"Scene camera: {cam.name}" if cam else "The scene has no active camera",
                     icon='CAMERA_DATA' if cam else 'ERROR')
    if props.camera_mode in {'AUTO', 'FOOTAGE', 'GYRO'}:
        layout.prop(props, "camera_travel")
    col = layout.column(align=True)
    col.prop(props, "focal_mm")
    sub = col.row()
    sub.enabled = props.focal_mm > 0
    sub.prop(props, "sensor_mm")
    layout.operator("wham.estimate_camera", icon='CAMERA_DATA')
    draw_step_state(layout, props, "camera")
    if props.camera_source:
        layout.label(text=f"Source: {props.camera_source}")


class VIEW3D_PT_wham_camera(WHAMCapturePanel, Panel):
    bl_label = "Camera"
    bl_parent_id = "VIEW3D_PT_wham_capture"

    def draw(self, context):
        props = context.scene.wham_capture
        draw_camera(self.layout, props)
