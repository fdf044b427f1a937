"""wham.bake: turn the results file into an armature (and mesh, markers, camera) in the scene."""
from __future__ import annotations

import os

import bpy
from bpy.app.handlers import persistent
from bpy.types import Operator

from ..core.jobs.settings import mark_done
from ..wham_blender.errors import InputError
from .base import InlineStepMixin, capture_props


def store_baked(props, baked) -> None:
    """Remember the names of what the bake created (export and preview find it by them)."""
    props.baked_collection = baked.collection_name
    props.baked_armatures = ",".join(baked.armature_names)
    props.baked_meshes = ",".join(getattr(baked, "mesh_names", ()) or ())
    props.baked_camera = baked.camera_name or ""
    props.baked_frame_start, props.baked_frame_end = (int(f) for f in baked.frame_range)


def baked_from_props(props):
    """The BakedCapture of the last bake, checked to still be in the file. When the scene's fields
    name none (a file baked by the CLI, batch or ``blender -b``, or opened after a re-bake), the
    capture records in the file stand in: the one holding the active object, else the newest;
    the fields are filled from it (``adopt_capture``)."""
    from ..core.capture.bake_file import BakedCapture

    names = tuple(n for n in props.baked_armatures.split(",") if n)
    if not _names_a_baked_capture(props):
        if adopt_capture(props):
            names = tuple(n for n in props.baked_armatures.split(",") if n)
        elif not names:
            raise InputError("nothing baked yet: run Bake in the Bake panel first")
        else:
            missing = [n for n in names if n not in bpy.data.objects]
            raise InputError(f"the baked armature '{missing[0]}' is no longer in the scene: bake again")
    camera = props.baked_camera if props.baked_camera in bpy.data.objects else None
    meshes = [n for n in props.baked_meshes.split(",") if n in bpy.data.objects]
    return BakedCapture(collection_name=props.baked_collection, armature_names=list(names), camera_name=camera,
                        frame_range=(props.baked_frame_start, props.baked_frame_end), mesh_names=meshes)


def baked_armatures(props) -> list:
    """The armature objects of the scene's capture (``baked_from_props``: raises when there is none)."""
    return [bpy.data.objects[n] for n in baked_from_props(props).armature_names if n in bpy.data.objects]


def _names_a_baked_capture(props) -> bool:
    """The scene's fields name baked armatures that are all in the file."""
    names = [n for n in props.baked_armatures.split(",") if n]
    return bool(names) and all(n in bpy.data.objects for n in names)


def results_file_of(props, context=None) -> str:
    """The absolute results file of the scene's capture; a file baked elsewhere names its own
    (``adopt_capture``). Raises InputError when there is none."""
    path = bpy.path.abspath(props.results_file)
    if not os.path.isfile(path):
        adopt_capture(props, context)
        path = bpy.path.abspath(props.results_file)
    if not os.path.isfile(path):
        raise InputError("no solved motion yet: run Solve Motion in the Solve panel first")
    return path


def adopt_capture(props, context=None) -> bool:
    """Fill the scene's capture fields from a capture record in the open file (see
    ``core.scene.scene.captures_in_file``); False when the file holds none."""
    from ..core.capture.bake_file import capture_from_record
    from ..core.scene.scene import captures_in_file

    found = captures_in_file()
    if not found:
        return False
    active = getattr(context or bpy.context, "object", None)
    chosen = next(((c, r) for c, r in found if active is not None and active.name in r["armatures"] + r["meshes"]),
                  found[0])
    coll, record = chosen
    store_baked(props, capture_from_record(coll, record))
    results_file = record.get("results_file", "")
    if results_file and os.path.isfile(results_file) and not os.path.isfile(bpy.path.abspath(props.results_file)):
        props.results_file = results_file
    if record.get("clip") and not props.clip_path and os.path.isfile(record["clip"]):
        props["clip_path"] = record["clip"]  # set without the update callback: nothing is stale
    return True


@persistent
def adopt_captures_on_load(_dummy=None) -> None:
    """After a .blend is opened, every scene whose fields name no baked capture learns the file's."""
    for scene in bpy.data.scenes:
        props = getattr(scene, "wham_capture", None)
        if props is None:
            continue
        if not _names_a_baked_capture(props):
            adopt_capture(props)


class WHAM_OT_bake(InlineStepMixin, Operator):
    """Bake the solved motion onto armatures, with body mesh, contact markers and camera as chosen"""

    bl_idname = "wham.bake"
    bl_label = "Bake"
    bl_options = {'REGISTER', 'UNDO'}
    step = "bake"

    def work(self, context, settings, keys, progress):
        from ..core.capture.bake_file import bake_results

        props = capture_props(context)
        if not os.path.isfile(props.results_file):
            raise InputError("no solved motion yet: run Solve Motion in the Solve panel first")
        baked = bake_results(props.results_file, settings.bake, context=context, progress=progress)
        progress.check_cancelled()
        store_baked(props, baked)
        mark_done(props, keys, "bake")
        first, last = baked.frame_range
        return f"Baked {len(baked.armature_names)} armature(s), frames {first}–{last}"
