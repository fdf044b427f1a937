"""VIEW3D_PT_wham_retarget: put the solved motion on an armature of the user's."""
from bpy.types import Panel

from .common import WHAMCapturePanel


def draw_retarget(layout, props, rprops) -> None:
    layout.prop(rprops, "target")
    layout.prop(rprops, "bone_map")
    if rprops.bone_map == 'FILE':
        layout.prop(rprops, "map_file", text="")
    row = layout.row(align=True)
    row.prop(rprops, "person")
    row.prop(rprops, "feet", text="")
    row = layout.row()
    row.enabled = bool(props.results_file) and rprops.target is not None
    row.operator("wham.retarget", icon='ARMATURE_DATA')


class VIEW3D_PT_wham_retarget(WHAMCapturePanel, Panel):
    bl_label = "Retarget"
    bl_parent_id = "VIEW3D_PT_wham_capture"

    def draw(self, context):
        props = context.scene.wham_capture
        draw_retarget(self.layout, props, context.scene.wham_retarget)
