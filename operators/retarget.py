"""wham.retarget: bake the solved motion onto an armature of the user's (Mixamo, Rigify, UE5, CMU, …).

The settings live in ``Scene.wham_retarget`` (registered here with the operator): the target
armature (picked from the scene), the bone map (auto, a built-in one, or a JSON file), the person
and the planted-feet mode. The motion comes from the Solve step's results file.
"""
from __future__ import annotations

import bpy
from bpy.props import EnumProperty, IntProperty, PointerProperty, StringProperty
from bpy.types import Operator, PropertyGroup

from ..wham_blender.errors import InputError
from .bake import results_file_of
from .base import capture_props, report_done, report_error

MAP_ITEMS = (
    ("auto", "Auto", "Pick the built-in map that finds most bones, else match names and body side"),
    ("mixamo", "Mixamo", "mixamorig: names, T-pose"),
    ("rigify", "Rigify Metarig", "Blender's human metarig (A-pose)"),
    ("rigify_generated", "Rigify Rig", "A generated Rigify rig's FK controls (set IK/FK to FK)"),
    ("unreal", "UE5 Mannequin", "Manny/Quinn names"),
    ("cmu", "CMU / BVH", "CMU BVH names (also MakeHuman's cmu_mb rig)"),
    ("FILE", "JSON File", "A bone map saved as JSON"),
)
FEET_ITEMS = (
    ("follow", "Follow", "Planted feet follow the source's, scaled by leg length"),
    ("pin", "Pin", "Planted feet hold still at each contact's mean position"),
    ("free", "Free", "No foot correction"),
)


def _is_armature(_self, obj) -> bool:
    return obj.type == 'ARMATURE'


class WHAMRetargetSettings(PropertyGroup):
    target: PointerProperty(name="Armature", type=bpy.types.Object, poll=_is_armature,
                            description="Your armature that receives the motion")
    bone_map: EnumProperty(name="Bone Map", items=MAP_ITEMS, default='auto')
    map_file: StringProperty(name="Map File", subtype='FILE_PATH', description="Bone map JSON (Bone Map: JSON File)")
    person: IntProperty(name="Person", default=-1, min=-1, description="Track id; -1 = the longest track")
    feet: EnumProperty(name="Feet", items=FEET_ITEMS, default='follow')


class WHAM_OT_retarget(Operator):
    """Retarget the solved motion onto the chosen armature as a new Action"""

    bl_idname = "wham.retarget"
    bl_label = "Retarget"
    bl_options = {'REGISTER', 'UNDO'}

    save_map: StringProperty(name="Save Map", subtype='FILE_PATH', description="Also write the map used as JSON")

    def execute(self, context):
        from ..core.capture import bake_file
        from ..core.retarget import retarget

        props, rprops = capture_props(context), context.scene.wham_retarget
        try:
            if rprops.target is None:
                raise InputError("pick an armature to retarget onto")
            results_file = results_file_of(props, context)   # a file baked elsewhere names its own
            spec = bpy.path.abspath(rprops.map_file) if rprops.bone_map == 'FILE' else rprops.bone_map
            results = bake_file.load_any(results_file, bake_file.BakeSettings())
            name = bake_file.capture_name(results, props.results_file)
            result = retarget.retarget(results, rprops.target, spec, None if rprops.person < 0 else rprops.person,
                                       capture_name=name, feet=rprops.feet, scene=context.scene)
            if self.save_map:
                result.bone_map.save(bpy.path.abspath(self.save_map))
        except Exception as exc:  # any failure becomes one report line; the armature is unchanged
            return report_error(self, context, exc)
        return report_done(self, context, f"Retargeted person {result.person_id} onto {result.armature_name} "
                                          f"({result.bone_map.name} map, {len(result.bone_map.bones)} bones): "
                                          f"action {result.action_name}")


def register_settings():
    bpy.types.Scene.wham_retarget = PointerProperty(type=WHAMRetargetSettings)


def unregister_settings():
    if hasattr(bpy.types.Scene, "wham_retarget"):
        del bpy.types.Scene.wham_retarget
