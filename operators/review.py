"""wham.jump_unsure: move the playhead to the next (or previous) stretch where the bake is unsure."""
from __future__ import annotations

import bpy
from bpy.props import EnumProperty
from bpy.types import Operator

from .bake import baked_from_props
from .base import capture_props, report_done, report_error


class WHAM_OT_jump_unsure(Operator):
    """Jump to the next (or previous) frame where the capture is unsure: low keypoint scores, hidden joints,
    or a body that does not lie on its keypoints (the armatures' "wham_confidence" curves)"""

    bl_idname = "wham.jump_unsure"
    bl_label = "Jump to Unsure Frame"

    direction: EnumProperty(items=(("NEXT", "Next", "The next unsure stretch after the current frame"),
                                   ("PREVIOUS", "Previous", "The unsure stretch before the current frame")),
                            default='NEXT')

    def execute(self, context):
        from ..core.review import jump_target

        props = capture_props(context)
        try:
            capture = baked_from_props(props)
        except Exception as exc:  # nothing baked: one line
            return report_error(self, context, exc)
        arms = [bpy.data.objects[n] for n in capture.armature_names if n in bpy.data.objects]
        scene = context.scene
        target = jump_target(arms, scene.frame_current, forward=self.direction == 'NEXT')
        if target is None:
            return report_done(self, context, f"No unsure frame {'after' if self.direction == 'NEXT' else 'before'} "
                                              f"frame {scene.frame_current}", 'INFO')
        scene.frame_set(target)
        return report_done(self, context, f"Unsure from frame {target}")
