"""Retarget a results file onto the user's rig and write the asked files: the CLI's and
``headless.retarget``'s path (above ``retarget`` and ``export``, which it only calls)."""
from __future__ import annotations

import bpy

from ..export import export
from ..retarget import retarget
from . import bake_file


def retarget_file(results_path, rig_path, armature_name: str = "", bone_map: str = "auto",
                  person_id: int | None = None, blend=None, fbx=None, glb=None, preset: str = "generic",
                  save_map=None) -> tuple[retarget.RetargetResult, list[str]]:
    """The CLI's path: fresh scene, load results and rig, retarget, write the asked files."""
    export.check_preset(preset)
    for out in (blend, fbx, glb):
        if out:
            export.check_writable(out)
    if bone_map not in ("auto",) + retarget.BUILTIN_MAPS:
        retarget.load_map(bone_map)
    results = bake_file.load_any(results_path, bake_file.BakeSettings())
    name = bake_file.capture_name(results, results_path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    arm = retarget.load_rig(rig_path, armature_name)
    result = retarget.retarget(results, arm, bone_map, person_id, capture_name=name)
    written = []
    target = retarget.rig_export(arm, result)
    if fbx:
        written.append(export.export_fbx(fbx, target, preset))
    if glb:
        written.append(export.export_glb(glb, target, preset))
    if blend:
        written.append(export.save_blend(blend))
    if save_map:
        written.append(result.bone_map.save(save_map))
    return result, written
