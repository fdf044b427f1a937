"""VIEW3D_PT_wham_people, WHAM_UL_tracks and WHAM_UL_seen: run tracking, list people, choose whom to solve, follow people seen only by their box."""
import os

from bpy.types import Panel, UIList

from .common import WHAMCapturePanel, draw_step_state
from .thumbnails import thumbnail_icon


class WHAM_UL_tracks(UIList):
    """Tracked people: tick box, id, frame span, subject star."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        row.prop(item, "use", text="")
        icon_id = thumbnail_icon(item.thumbnail) if item.thumbnail and os.path.isfile(item.thumbnail) else 0
        if icon_id:
            row.label(text=f"Person {item.track_id}", icon_value=icon_id)
        else:
            row.label(text=f"Person {item.track_id}", icon='SOLO_ON' if item.is_subject else 'USER')
        row.label(text=f"{item.frame_first}–{item.frame_last} ({item.n_frames})")


class WHAM_UL_seen(UIList):
    """People seen only by their box (tracking followed others in full): id, search frames."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        row.label(text=f"Seen {item.seen_id}", icon='HIDE_OFF')
        row.label(text=f"{item.frame_first}–{item.frame_last} ({item.sightings}×)")


def draw_people(layout, props) -> None:
    layout.operator("wham.track", icon='VIEWZOOM')
    draw_step_state(layout, props, "track")
    layout.prop(props, "person_mode", expand=True)
    layout.prop(props, "max_people")
    layout.template_list("WHAM_UL_tracks", "", props, "tracks", props, "tracks_index", rows=3)
    row = layout.row(align=True)
    for action, text in (("ALL", "All"), ("SUBJECT", "Subject"), ("NONE", "None")):
        row.operator("wham.select_tracks", text=text).action = action
    if 0 <= props.tracks_index < len(props.tracks):
        item = props.tracks[props.tracks_index]
        icon_id = thumbnail_icon(item.thumbnail) if item.thumbnail and os.path.isfile(item.thumbnail) else 0
        if icon_id:
            layout.template_icon(icon_value=icon_id, scale=5.0)
    if len(props.seen):
        layout.label(text="Seen, not followed:")
        layout.template_list("WHAM_UL_seen", "", props, "seen", props, "seen_index", rows=2)
        layout.operator("wham.follow_seen", icon='ADD')


class VIEW3D_PT_wham_people(WHAMCapturePanel, Panel):
    bl_label = "People"
    bl_parent_id = "VIEW3D_PT_wham_capture"

    def draw(self, context):
        props = context.scene.wham_capture
        draw_people(self.layout, props)
