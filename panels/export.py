"""VIEW3D_PT_wham_export: FBX (preset) and GLB export of the baked capture."""
from bpy.types import Panel

from .common import WHAMCapturePanel


def draw_export(layout, props) -> None:
    layout.prop(props, "export_preset")
    layout.prop(props, "export_path", text="")
    row = layout.row(align=True)
    row.enabled = bool(props.baked_armatures)
    row.operator("wham.export_fbx", icon='EXPORT')
    row.operator("wham.export_glb", icon='EXPORT')
    row = layout.row()
    row.enabled = bool(props.results_file)
    row.operator("wham.export_camera", icon='CAMERA_DATA')


class VIEW3D_PT_wham_export(WHAMCapturePanel, Panel):
    bl_label = "Export"
    bl_parent_id = "VIEW3D_PT_wham_capture"

    def draw(self, context):
        props = context.scene.wham_capture
        draw_export(self.layout, props)
