"""wham.jump_unsure: move the playhead to the next (or previous) stretch where the bake is unsure;
wham.resolve_range: solve a stretch again and put it into the bake, keeping every key outside it."""
from __future__ import annotations

import bpy
from bpy.props import EnumProperty
from bpy.types import Operator

from ..core.jobs import job as jobs
from .bake import baked_armatures, baked_from_props, results_file_of
from .base import EngineStepMixin, capture_props, report_done, report_error


class WHAM_OT_jump_unsure(Operator):
    """Jump to the next (or previous) frame where the capture is unsure: low keypoint scores, hidden joints,
    or a body that does not lie on its keypoints (the armatures' "wham_confidence" curves)"""

    bl_idname = "wham.jump_unsure"
    bl_label = "Jump to Unsure Frame"

    direction: EnumProperty(items=(("NEXT", "Next", "The next unsure stretch after the current frame"),
                                   ("PREVIOUS", "Previous", "The unsure stretch before the current frame")),
                            default='NEXT')

    def execute(self, context):
        from ..core.scene.review import jump_target

        try:
            arms = baked_armatures(capture_props(context))
        except Exception as exc:  # nothing baked: one line
            return report_error(self, context, exc)
        scene = context.scene
        target = jump_target(arms, scene.frame_current, forward=self.direction == 'NEXT')
        if target is None:
            return report_done(self, context, f"No unsure frame {'after' if self.direction == 'NEXT' else 'before'} "
                                              f"frame {scene.frame_current}", 'INFO')
        scene.frame_set(target)
        return report_done(self, context, f"Unsure from frame {target}")


def chosen_range(scene, props) -> tuple[int, int]:
    """Video frames (A, B) to re-solve: the scene's preview range, else the span between the two
    selected timeline markers (scene frames minus the bake's start)."""
    from ..wham_blender.errors import InputError

    if scene.use_preview_range:
        first, last = scene.frame_preview_start, scene.frame_preview_end
    else:
        chosen = sorted(m.frame for m in scene.timeline_markers if m.select)
        if len(chosen) != 2:
            raise InputError("choose the frames to solve again: set a preview range on the timeline (Ctrl P), "
                             "or select two markers")
        first, last = chosen
    offset = int(props.baked_frame_start)
    return int(first) - offset, int(last) - offset


class WHAM_OT_resolve_range(EngineStepMixin, Operator):
    """Solve the preview range (or the span between two selected markers) again with the panels' current
    settings and put it into the bake: keys outside the range, your edits included, stay as they are"""

    bl_idname = "wham.resolve_range"
    bl_label = "Re-solve Range"
    bl_options = {'REGISTER', 'UNDO'}
    step = "solve"

    def make_job(self, context, settings, keys):
        import os

        props = capture_props(context)
        baked_from_props(props)
        source = results_file_of(props, context)
        a, b = chosen_range(context.scene, props)
        stem = os.path.splitext(source)[0].split("-resolved-")[0]
        self._range, self._out = (a, b), f"{stem}-resolved-{a}-{b}.npz"
        pins = self._pins_file(context, source, a, b, f"{stem}-resolved-{a}-{b}-pins.json")
        return jobs.resolve_job(source, f"{a}-{b}", settings.capture, self._out,
                                jobs.resolve_engine(settings.engine), settings.clip_path, pins)

    def _pins_file(self, context, source: str, a: int, b: int, path: str) -> str:
        """The animator's keys inside the range (``core.scene.resplice.find_pins``) written as the engine's
        pins file; "" when there are none."""
        import json

        from ..core.scene.resplice import find_pins
        from ..wham_blender.io.results import load

        capture = baked_from_props(capture_props(context))
        old = load(source)
        coll = bpy.data.collections.get(capture.collection_name)
        ground = float(coll.get("wham_ground_height", 0.0)) if coll is not None else 0.0
        pins = {}
        for name in capture.armature_names:
            arm = bpy.data.objects[name]
            person = old.persons.get(int(arm.get("wham_person", -1)))
            if person is not None:
                mine = find_pins(arm, person, ground, capture.frame_range[0], a, b, old.fps)
                if mine:
                    pins[str(person.track_id)] = {str(f): v for f, v in sorted(mine.items())}
        self._pinned = sum(len(v) for v in pins.values())
        if not pins:
            return ""
        with open(path, "w") as fh:
            json.dump(pins, fh, indent=1)
        return path

    def apply(self, context, settings, keys, result):
        from ..core.scene.resplice import splice_person_keys

        props = capture_props(context)
        capture = baked_from_props(props)
        coll = bpy.data.collections.get(capture.collection_name)
        ground = float(coll.get("wham_ground_height", 0.0)) if coll is not None else 0.0
        a, b = self._range
        written = 0
        for name in capture.armature_names:
            arm = bpy.data.objects[name]
            person = result.persons.get(int(arm.get("wham_person", -1)))
            if person is not None:
                written += splice_person_keys(arm, person, result, ground, capture.frame_range[0], a, b, result.fps)
        props.results_file = self._out
        kept = f", {self._pinned} pinned frame(s) kept" if getattr(self, "_pinned", 0) else ""
        return f"Frames {a}–{b} solved again: {written} keys replaced{kept}, every key outside the range kept"


class WHAM_OT_apply_contact_edits(Operator):
    """Pin the planted feet to the footprints as they are now: move, delete or duplicate footprint empties
    (and change their frame_start / frame_end), then apply; a deleted footprint frees its foot, an added one
    holds it still (core/scene/foot_lock.py)"""

    bl_idname = "wham.apply_contact_edits"
    bl_label = "Apply Contact Edits"
    bl_options = {'REGISTER', 'UNDO'}

    mode: EnumProperty(items=(("ik", "Leg IK", "An IK constraint per leg pins each planted ankle; the baked keys stay"),
                              ("root", "Root Shift", "The root is shifted so planted ankles sit on their footprints")),
                       default='ik')

    def execute(self, context):
        from ..core.scene.foot_lock import apply_foot_lock

        try:
            counts = [apply_foot_lock(arm, self.mode) for arm in baked_armatures(capture_props(context))]
        except Exception as exc:  # no footprints (baked without contacts) and the like: one line
            return report_error(self, context, exc)
        return report_done(self, context, f"Feet pinned to {sum(counts)} footprint(s) ({self.mode})")
