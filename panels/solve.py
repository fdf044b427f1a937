"""VIEW3D_PT_wham_solve: model (open default or WHAM checkpoint), flip test, device."""
from bpy.types import Panel

from ..preferences import get_preferences
from .common import WHAMCapturePanel, draw_step_state


def draw_solve(layout, props, prefs) -> None:
    layout.prop(props, "model", text="")
    if props.model == 'CHECKPOINT':
        if prefs is not None and prefs.checkpoint:
            layout.label(text=prefs.checkpoint, icon='FILE')
        else:
            layout.label(text="Set the checkpoint in the Preferences", icon='ERROR')
        layout.prop(props, "flip_test")
    layout.prop(props, "lock_feet")
    layout.prop(props, "actor_height")
    if 0 <= props.tracks_index < len(props.tracks):
        item = props.tracks[props.tracks_index]
        layout.prop(item, "height", text=f"Height of Person {item.track_id}")
    if prefs is not None:
        layout.prop(prefs, "device")
    layout.operator("wham.solve", icon='ARMATURE_DATA')
    draw_step_state(layout, props, "solve")


class VIEW3D_PT_wham_solve(WHAMCapturePanel, Panel):
    bl_label = "Solve"
    bl_parent_id = "VIEW3D_PT_wham_capture"

    def draw(self, context):
        props, prefs = context.scene.wham_capture, get_preferences(context)
        draw_solve(self.layout, props, prefs)
