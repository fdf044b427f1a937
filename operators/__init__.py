"""Thin operators under ``wham.``: validate, call core/engine, report in one line.

One module per concern: clip, track, camera (and gyro), solve, bake, export, capture (all
steps), preview, cancel, setup_check, retarget, train, engine (Install / Remove Engine); ``base`` holds the modal-timer/background job runner they
share.
"""
import bpy

from .bake import WHAM_OT_bake, adopt_captures_on_load
from .camera import WHAM_OT_estimate_camera, WHAM_OT_import_gyro
from .base import needs_engine
from .cancel import WHAM_OT_cancel
from .capture import WHAM_OT_capture
from .clip import WHAM_OT_import_clip
from .engine import WHAM_OT_install_engine, WHAM_OT_remove_engine
from .export import WHAM_OT_export_camera, WHAM_OT_export_fbx, WHAM_OT_export_glb
from .preview import WHAM_OT_render_preview
from .review import WHAM_OT_apply_contact_edits, WHAM_OT_jump_unsure, WHAM_OT_resolve_range
from .retarget import WHAM_OT_retarget, WHAMRetargetSettings, register_settings, unregister_settings
from .setup_check import WHAM_OT_check_setup
from .solve import WHAM_OT_solve
from .track import WHAM_OT_follow_seen, WHAM_OT_select_tracks, WHAM_OT_track
from .train import WHAM_OT_train_library

CLASSES = (
    WHAM_OT_import_clip, WHAM_OT_track, WHAM_OT_select_tracks, WHAM_OT_follow_seen, WHAM_OT_estimate_camera,
    WHAM_OT_import_gyro, WHAM_OT_solve, WHAM_OT_bake, WHAM_OT_export_fbx, WHAM_OT_export_glb, WHAM_OT_export_camera,
    WHAM_OT_capture, WHAM_OT_render_preview, WHAM_OT_cancel, WHAM_OT_check_setup,
    WHAMRetargetSettings, WHAM_OT_retarget,
    WHAM_OT_train_library, WHAM_OT_jump_unsure, WHAM_OT_resolve_range, WHAM_OT_apply_contact_edits,
    WHAM_OT_install_engine, WHAM_OT_remove_engine,
)


def register():
    from ..core.jobs import engine_env

    engine_env.activate()   # an engine installed in an earlier session: its packages import here
    for cls in CLASSES:
        if issubclass(cls, bpy.types.Operator):
            needs_engine(cls)
        bpy.utils.register_class(cls)
    register_settings()
    if adopt_captures_on_load not in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.append(adopt_captures_on_load)  # files baked elsewhere are known


def unregister():
    if adopt_captures_on_load in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(adopt_captures_on_load)
    unregister_settings()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
