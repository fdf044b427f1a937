"""Scene-level bookkeeping of a capture: its collection, timing, and all-or-nothing baking.

A capture lives in one collection, named after the clip. Everything the bake creates is linked
there (or is data used only by those objects), and scene-level changes are limited to the frame
rate, frame range, render size, active camera/clip and the capture's own timeline markers.

``Transaction`` makes a bake all-or-nothing: it records the scene settings and the set of
datablocks before the bake, and on failure removes every datablock created since and restores
the settings. Re-baking builds the new collection first and only then removes the old one, so a
failed re-bake leaves the previous capture in place.
"""
from __future__ import annotations

import json
import re

import bpy

CAPTURE_TAG = "wham_capture"     # collection custom property marking a capture collection
MARKERS_KEY = "wham_markers"     # collection custom property: JSON list of its [name, frame] markers
RECORD_KEY = "wham_record"       # collection custom property: JSON record of the capture (capture_record)
_DATA_BY_TYPE = {"MESH": "meshes", "ARMATURE": "armatures", "CAMERA": "cameras", "CURVE": "curves"}
_DATA_KINDS = ("objects", "collections", "meshes", "armatures", "actions", "cameras", "materials",
               "images", "movieclips", "curves", "node_groups", "texts", "worlds", "lights")


def set_frame_timing(scene, fps: float, frame_start: int, n_frames: int) -> tuple[int, int]:
    """Set scene fps (as fps/fps_base, exact for 29.97-style rates) and frame range."""
    rounded = max(1, int(round(fps)))
    scene.render.fps = rounded
    scene.render.fps_base = rounded / fps
    scene.frame_start = frame_start
    scene.frame_end = frame_start + max(n_frames, 1) - 1
    scene.frame_current = frame_start
    return scene.frame_start, scene.frame_end


def scene_fps(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def find_capture(name: str):
    """The capture collection called ``name``, or None."""
    coll = bpy.data.collections.get(name)
    return coll if coll is not None and coll.get(CAPTURE_TAG) else None


def write_record(coll, record: dict) -> None:
    """Store a capture's record (results file, clip, people, frames, objects, settings) on its
    collection, so it travels with the objects in the .blend whoever baked it."""
    coll[RECORD_KEY] = json.dumps(record)


def captures_in_file() -> list[tuple[object, dict]]:
    """Every capture collection of the open file with its record, the most recently baked first;
    the record's object names are checked against the file (missing ones are dropped)."""
    found = []
    for coll in bpy.data.collections:
        if not coll.get(CAPTURE_TAG) or RECORD_KEY not in coll:
            continue
        try:
            record = json.loads(coll[RECORD_KEY])
        except (TypeError, ValueError):
            continue
        record["armatures"] = [n for n in record.get("armatures", []) if n in bpy.data.objects]
        record["meshes"] = [n for n in record.get("meshes", []) if n in bpy.data.objects]
        if record.get("camera") not in bpy.data.objects:
            record["camera"] = None
        if record["armatures"]:
            found.append((coll, record))
    return sorted(found, key=lambda cr: -float(cr[1].get("baked_at", 0.0)))


def new_capture_collection(scene, name: str):
    """Create and link a fresh capture collection (Blender may suffix the name if taken)."""
    coll = bpy.data.collections.new(name)
    coll[CAPTURE_TAG] = True
    coll[MARKERS_KEY] = "[]"
    scene.collection.children.link(coll)
    return coll


def remember_markers(coll, markers: list[tuple[str, int]]) -> None:
    """Record (name, frame) of timeline markers that belong to the capture."""
    known = {tuple(m) for m in json.loads(coll.get(MARKERS_KEY, "[]"))}
    coll[MARKERS_KEY] = json.dumps(sorted(known | {(str(n), int(f)) for n, f in markers}))


def capture_markers(scene, coll) -> list:
    """The timeline markers that belong to a capture collection (take them before re-baking)."""
    ours = {tuple(m) for m in json.loads(coll.get(MARKERS_KEY, "[]"))}
    return [m for m in scene.timeline_markers if (m.name, m.frame) in ours]


def remove_capture(scene, coll, markers=None) -> None:
    """Delete a capture collection, its objects, their data and actions, and its markers.

    ``markers`` defaults to ``capture_markers``; pass the list taken before a re-bake added
    markers of the same name and frame.
    """
    for marker in capture_markers(scene, coll) if markers is None else markers:
        scene.timeline_markers.remove(marker)
    for child in list(coll.children_recursive):
        _remove_collection_objects(child)
        bpy.data.collections.remove(child)
    _remove_collection_objects(coll)
    bpy.data.collections.remove(coll)


def _remove_collection_objects(coll) -> None:
    for obj in list(coll.objects):
        data, kind = obj.data, _DATA_BY_TYPE.get(obj.type)
        actions = _actions_of(obj)
        bpy.data.objects.remove(obj)
        if data is not None and kind is not None and data.users == 0:
            getattr(bpy.data, kind).remove(data)
        for action in actions:
            if action.users == 0:
                bpy.data.actions.remove(action)


def _actions_of(obj) -> list:
    """Actions on an object, its data and its shape keys."""
    owners = (obj, obj.data, getattr(obj.data, "shape_keys", None))
    return [o.animation_data.action for o in owners
            if o is not None and getattr(o, "animation_data", None) is not None and o.animation_data.action]


class Transaction:
    """The one scene rollback: undo every datablock and scene setting made since it began.

    ``with Transaction(scene):`` restores on an exception; ``Transaction(scene)`` + ``restore()``
    serves callers that decide themselves (an operator whose job was cancelled). Transactions do
    not nest: one begun while another is open does nothing, the outer one covers both.
    """

    _open = 0

    def __init__(self, scene):
        self.scene_name = scene.name
        self.active = Transaction._open == 0
        if not self.active:
            return
        self._before = {kind: {b.session_uid for b in getattr(bpy.data, kind)} for kind in _DATA_KINDS}
        self._markers = {m.as_pointer() for m in scene.timeline_markers}
        self._settings = (scene.render.fps, scene.render.fps_base, scene.frame_start, scene.frame_end,
                          scene.frame_current, scene.render.resolution_x, scene.render.resolution_y,
                          scene.render.resolution_percentage, scene.camera, scene.active_clip)
        self._active = bpy.context.view_layer.objects.active if bpy.context.view_layer else None

    def __enter__(self):
        if self.active:
            Transaction._open += 1
        return self

    def __exit__(self, exc_type, exc, tb):
        if self.active:
            Transaction._open -= 1
            if exc_type is not None:
                self.restore()
        return False

    def restore(self) -> None:
        """Remove what was created since the transaction began and put back the scene settings."""
        if not self.active:
            return
        if bpy.context.object is not None and bpy.context.object.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        scene = bpy.data.scenes.get(self.scene_name)
        if scene is not None:
            for marker in [m for m in scene.timeline_markers if m.as_pointer() not in self._markers]:
                scene.timeline_markers.remove(marker)
        for kind in _DATA_KINDS:  # objects first, so their data lose their users before removal
            coll = getattr(bpy.data, kind)
            for block in [b for b in coll if b.session_uid not in self._before[kind]]:
                coll.remove(block)
        if scene is None:
            return
        camera, clip = self._settings[8], self._settings[9]
        (scene.render.fps, scene.render.fps_base, scene.frame_start, scene.frame_end, scene.frame_current,
         scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage) = self._settings[:8]
        scene.camera = camera if camera is not None and camera.name in bpy.data.objects else None
        scene.active_clip = clip if clip is not None and clip.name in bpy.data.movieclips else None
        if self._active is not None and self._active.name in bpy.data.objects and bpy.context.view_layer:
            bpy.context.view_layer.objects.active = self._active


def settle_names(collection) -> dict[str, str]:
    """Give a re-baked capture the names of the one it replaced: Blender named the new datablocks
    ``<name>.001`` (and names built from them, ``<name>.001 footprints``) while the old ones still
    existed; once those are gone, the suffix is dropped everywhere, custom-property links included.
    Returns {old name: new name}."""
    blocks = [(c, bpy.data.collections) for c in [collection, *collection.children_recursive]]
    for obj in collection.all_objects:
        blocks.append((obj, bpy.data.objects))
        data_kind = _DATA_BY_TYPE.get(obj.type)
        if obj.data is not None and data_kind:
            blocks.append((obj.data, getattr(bpy.data, data_kind)))
        blocks.extend((action, bpy.data.actions) for action in _actions_of(obj))
    renamed = {}
    for block, pool in blocks:
        match = re.fullmatch(r"(.+)\.\d{3}", block.name)
        if match and match.group(1) not in pool:
            renamed[block.name] = match.group(1)
            block.name = match.group(1)

    def settled(name: str) -> str:
        for old, new in renamed.items():
            if name.startswith(old + " "):
                return new + name[len(old):]
        return name

    for block, pool in blocks:
        name = settled(block.name)
        if name != block.name and name not in pool:
            renamed[block.name] = name
            block.name = name
    for obj in collection.all_objects:
        for key in [k for k in obj.keys() if isinstance(obj[k], str)]:
            obj[key] = settled(obj[key])
    return {old: settled(new) for old, new in renamed.items()}
