"""The "Capture from Video" sidebar tab: sub-panels in workflow order, plus the status bar bar.

Each panel's ``draw`` calls a module-level ``draw_<step>(layout, props, ...)`` function so the
drawing logic can be exercised headless against a minimal layout stub.
"""
import bpy

from . import status, thumbnails
from .bake import VIEW3D_PT_wham_bake
from .camera import VIEW3D_PT_wham_camera
from .clip import VIEW3D_PT_wham_clip
from .export import VIEW3D_PT_wham_export
from .main import VIEW3D_PT_wham_capture
from .people import VIEW3D_PT_wham_people, WHAM_UL_seen, WHAM_UL_tracks
from .retarget import VIEW3D_PT_wham_retarget
from .review import VIEW3D_PT_wham_review
from .solve import VIEW3D_PT_wham_solve

CLASSES = (
    WHAM_UL_tracks, WHAM_UL_seen, VIEW3D_PT_wham_capture, VIEW3D_PT_wham_clip, VIEW3D_PT_wham_people,
    VIEW3D_PT_wham_camera, VIEW3D_PT_wham_solve, VIEW3D_PT_wham_bake, VIEW3D_PT_wham_review,
    VIEW3D_PT_wham_export, VIEW3D_PT_wham_retarget,
)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    status.register()


def unregister():
    status.unregister()
    thumbnails.clear()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
