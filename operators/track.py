"""wham.track: find and track the people in the clip, and list them in the People panel;
wham.follow_seen: follow in full a person tracking saw only at box level."""
from __future__ import annotations

import os

from bpy.props import EnumProperty, IntProperty
from bpy.types import Operator

from ..core.jobs import job as jobs
from ..core.jobs.settings import clip_cache_dir, mark_done, step_file
from .base import EngineStepMixin, capture_props, report_done


def thumbnail_dir(settings, keys) -> str:
    """Folder for the People list's crops of this tracking run."""
    return str(clip_cache_dir(settings) / f"thumbs-{keys['track']}")


def fill_track_list(props, tracks, thumbnails: dict[int, str] | None = None) -> None:
    """Replace the People list with ``tracks`` (frame spans, the subject ticked)."""
    keep = {t.track_id: t.use for t in props.tracks}
    heights = {t.track_id: t.height for t in props.tracks}
    subject = tracks.subject_id() if tracks.tracks else None
    props.tracks.clear()
    for tid in sorted(tracks.tracks):
        frames = tracks.tracks[tid].frame_ids
        item = props.tracks.add()
        item.name = f"Person {tid}"
        item.track_id = int(tid)
        item.frame_first, item.frame_last, item.n_frames = int(frames[0]), int(frames[-1]), len(frames)
        item.is_subject = tid == subject
        item.use = keep.get(tid, tid == subject)
        item.height = heights.get(tid, 0.0)
        item.thumbnail = (thumbnails or {}).get(tid, "")
    props.tracks_index = 0
    fill_seen_list(props, tracks)


def fill_seen_list(props, tracks) -> None:
    """Replace the list of people seen at box level only (candidates for wham.follow_seen)."""
    from ..wham_blender.people.tracking import unfollowed_seen

    props.seen.clear()
    for seen_id, first, last, sightings in unfollowed_seen(tracks):
        item = props.seen.add()
        item.name = f"Seen {seen_id}"
        item.seen_id, item.frame_first, item.frame_last, item.sightings = seen_id, first, last, sightings
    props.seen_index = 0


class WHAM_OT_track(EngineStepMixin, Operator):
    """Detect and track every person in the clip (runs in the background; Esc cancels)"""

    bl_idname = "wham.track"
    bl_label = "Track People"
    step = "track"

    def make_job(self, context, settings, keys):
        return jobs.track_job(settings.clip_path, settings.capture, step_file(settings, keys, "track"),
                              jobs.resolve_engine(settings.engine), thumbs_dir=thumbnail_dir(settings, keys))

    def apply(self, context, settings, keys, result):
        props = capture_props(context)
        fill_track_list(props, result.tracks, result.thumbnails)
        props.tracks_file = step_file(settings, keys, "track")
        mark_done(props, keys, "track")
        if not result.tracks.tracks:
            return 'WARNING', "Nobody was tracked in this clip (a person must be visible for a while)"
        ids = ", ".join(str(t.track_id) for t in props.tracks)
        subject = next((t.track_id for t in props.tracks if t.is_subject), None)
        return f"Tracked {len(props.tracks)} person(s): {ids} (subject {subject})"


class WHAM_OT_follow_seen(EngineStepMixin, Operator):
    """Follow in full a person tracking saw only by their box: a second pass over just their frames adds
    them to the People list (runs in the background; Esc cancels)"""

    bl_idname = "wham.follow_seen"
    bl_label = "Follow in Full"
    step = "track"

    seen_id: IntProperty(name="Seen Person", default=-1, description="Id of the seen person (-1: the one "
                                                                     "selected in the list)")

    def _chosen(self, props) -> int:
        if self.seen_id >= 0:
            return int(self.seen_id)
        if 0 <= props.seen_index < len(props.seen):
            return int(props.seen[props.seen_index].seen_id)
        from ..wham_blender.errors import InputError

        raise InputError("nobody is seen but not followed: Track People first (people beyond the "
                         "Follow at Most limit are listed under it)")

    def make_job(self, context, settings, keys):
        from ..wham_blender.errors import InputError

        props = capture_props(context)
        if not props.tracks_file or not os.path.isfile(props.tracks_file):
            raise InputError("no tracks yet: run Track People first")
        self._seen = self._chosen(props)
        self._out = props.tracks_file + ".follow.npz"   # the tracks file is replaced only on success
        return jobs.follow_job(settings.clip_path, props.tracks_file, self._seen, self._out,
                               jobs.resolve_engine(settings.engine), thumbs_dir=thumbnail_dir(settings, keys))

    def apply(self, context, settings, keys, result):
        props = capture_props(context)
        new_id = max(result.tracks.tracks)
        os.replace(self._out, props.tracks_file)
        fill_track_list(props, result.tracks, result.thumbnails)
        for item in props.tracks:
            if item.track_id == new_id:
                item.use = True
        props.person_mode = 'SELECTED'
        return f"Seen person {self._seen} is now person {new_id} ({len(result.tracks.tracks[new_id])} frames), ticked"


class WHAM_OT_select_tracks(Operator):
    """Tick people in the list: all of them, none, or only the subject"""

    bl_idname = "wham.select_tracks"
    bl_label = "Select People"
    bl_options = {'REGISTER', 'UNDO'}

    action: EnumProperty(items=(("ALL", "All", "Tick every person"), ("NONE", "None", "Untick everyone"),
                                ("SUBJECT", "Subject", "Tick only the main person")))

    def execute(self, context):
        props = capture_props(context)
        for item in props.tracks:
            item.use = self.action == 'ALL' or (self.action == 'SUBJECT' and item.is_subject)
        props.person_mode = 'SELECTED' if self.action != 'ALL' else 'ALL'
        return report_done(self, context, f"{sum(t.use for t in props.tracks)} person(s) ticked")
