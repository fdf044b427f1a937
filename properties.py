"""Scene settings of the capture workflow: one PointerProperty, ``Scene.wham_capture``.

The group holds what the artist picks in the sidebar (clip, people, camera, solve, bake, export),
the list of tracked people, the outputs of each step (cache files, baked object names), the
"input key" each step ran with (so the panel can tell current from stale), and the status of
the running job (stage, progress, remaining time) that the modal timer writes and the panel
draws. Nothing here runs engine code.
"""
import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty,
                       PointerProperty, StringProperty)
from bpy.types import PropertyGroup


def _inputs_changed(self, context):
    """A step input changed: store each step's state (current / stale / not run) for the panels."""
    from .core.jobs.settings import refresh_scene_states
    from .preferences import get_preferences

    refresh_scene_states(context.scene, get_preferences(context))

CAMERA_ITEMS = (
    ("AUTO", "Auto", "Gyro log when one is given, otherwise estimated from the footage"),
    ("STATIC", "Static", "The camera did not move (tripod)"),
    ("FOOTAGE", "From Footage", "Estimate the camera rotation from the background of the clip"),
    ("GYRO", "Gyro File", "Camera rotation from a gyroscope log (Gyroflow .gcsv, CSV, camera file)"),
    ("COLMAP", "COLMAP", "Structure from motion with pycolmap (slow; for clips with parallax)"),
    ("SCENE", "From Scene Camera", "The scene's active camera as it is animated over the clip (e.g. solved with "
     "Blender's motion tracker): its rotation, path and lens"),
    ("FILE", "Camera File", "A camera solved elsewhere, as a Nuke-style .chan file (frame tx ty tz rx ry rz [vfov])"),
)
PERSON_ITEMS = (
    ("SUBJECT", "Subject", "The main person: the longest, largest track"),
    ("SELECTED", "Selected", "The people ticked in the list"),
    ("ALL", "All", "Every tracked person"),
)
MODEL_ITEMS = (
    ("DEFAULT", "Open Default", "The model that ships with the extension (no licensed files needed)"),
    ("CHECKPOINT", "WHAM Checkpoint", "The official WHAM checkpoint set in the Preferences (needs SMPL)"),
)
ROOT_ITEMS = (
    ("pelvis", "Pelvis", "World translation on the pelvis bone"),
    ("root_bone", "Root Bone", "A ground-level root bone carries the motion (game-engine root motion)"),
)
PRESET_ITEMS = (
    ("generic", "Generic", "Z-up, metres, identity nodes, camera included"),
    ("unity", "Unity", "Y-up, metres, one root per character, no leaf bones"),
    ("unreal", "Unreal", "Z-up, centimetres, ground root bone, node named Armature"),
)


class WHAMCaptureTrack(PropertyGroup):
    """One tracked person: id, frame span, and whether to solve it."""

    track_id: IntProperty(name="Track", description="Track id given by the tracker")
    frame_first: IntProperty(name="First Frame", description="First video frame the person is seen in")
    frame_last: IntProperty(name="Last Frame", description="Last video frame the person is seen in")
    n_frames: IntProperty(name="Frames", description="Number of frames the person was detected in")
    is_subject: BoolProperty(name="Subject", description="The tracker's choice of main person")
    use: BoolProperty(name="Use", description="Solve and bake this person when People is 'Selected'",
                      default=False, update=_inputs_changed)
    thumbnail: StringProperty(name="Thumbnail", subtype='FILE_PATH',
                              description="Crop of the person at the middle of the track")
    height: FloatProperty(name="Height", min=0.0, max=2.5, default=0.0, unit='LENGTH', update=_inputs_changed,
                          description="This person's standing height (0 = unknown: the Solve panel's height, or solved "
                          "from the clip, near 1.70 m); fixes the scale, hence the depth and the world path")


class WHAMCaptureSeen(PropertyGroup):
    """One person tracking saw only at box level (not followed in full), who can be followed afterwards."""

    seen_id: IntProperty(name="Seen", description="Id of the person among those seen at box level")
    frame_first: IntProperty(name="First Frame", description="First search frame the person was seen in")
    frame_last: IntProperty(name="Last Frame", description="Last search frame the person was seen in")
    sightings: IntProperty(name="Sightings", description="Searches that saw the person")


class WHAMSetupCheck(PropertyGroup):
    """One line of "Check setup"."""

    ok: BoolProperty(name="OK")
    detail: StringProperty(name="Detail")
    fix: StringProperty(name="Fix")


class WHAMCaptureSettings(PropertyGroup):
    """Everything the "Capture from Video" sidebar edits, plus step outputs and job status."""

    # Clip
    clip_path: StringProperty(name="Clip", subtype='FILE_PATH', description="Video file to capture from", update=_inputs_changed)
    clip_fps: FloatProperty(name="FPS", precision=3)
    clip_width: IntProperty(name="Width")
    clip_height: IntProperty(name="Height")
    clip_frames: IntProperty(name="Frames")
    clip_rotation: IntProperty(name="Rotation", description="Clockwise rotation tag in degrees")
    clip_vfr: BoolProperty(name="Variable Frame Rate")
    frame_start: IntProperty(name="Start", min=0, description="First video frame to use", update=_inputs_changed)
    frame_stop: IntProperty(name="Stop", min=0, description="Stop before this video frame (0 = end of clip)", update=_inputs_changed)
    stride: IntProperty(name="Stride", min=1, default=1, description="Use every N-th frame", update=_inputs_changed)
    # People
    tracks: CollectionProperty(type=WHAMCaptureTrack)
    tracks_index: IntProperty(name="Active Track")
    person_mode: EnumProperty(name="People", items=PERSON_ITEMS, default='SUBJECT', update=_inputs_changed)
    max_people: IntProperty(name="Follow at Most", min=0, max=32, default=0, update=_inputs_changed,
                            description="People followed in full at once while tracking (0 = 3, or 8 when People is "
                            "All); everyone else is tracked by their box only, so crowds stay fast")
    seen: CollectionProperty(type=WHAMCaptureSeen)
    seen_index: IntProperty(name="Active Seen Person")
    # Camera
    camera_mode: EnumProperty(name="Camera", items=CAMERA_ITEMS, default='AUTO', update=_inputs_changed)
    gyro_path: StringProperty(name="Gyro Log", subtype='FILE_PATH', update=_inputs_changed)
    camera_file: StringProperty(name="Camera File", subtype='FILE_PATH', update=_inputs_changed,
                                description="Solved camera (.chan: y-up metres, degrees, ZXY, optional vertical FOV)")
    camera_travel: BoolProperty(name="Camera Travel", default=True, update=_inputs_changed,
                                description="Find where the camera went as well as how it turned (from the "
                                "background, in metres from the people's planted feet); off: it only turns")
    gyro_auto_offset: BoolProperty(name="Automatic Sync", default=True,
                                   description="Find the gyro time offset by matching the footage's rotation", update=_inputs_changed)
    gyro_offset: FloatProperty(name="Offset", unit='TIME_ABSOLUTE', precision=3,
                               description="Seconds added to the gyro clock", update=_inputs_changed)
    gyro_orientation: StringProperty(name="Axis Mapping", description="IMU-to-camera axes, Gyroflow style "
                                     "(e.g. YxZ; lower case flips an axis); empty = from the log", update=_inputs_changed)
    focal_mm: FloatProperty(name="Focal Length", min=0.0, unit='CAMERA', description="0 = WHAM's default guess", update=_inputs_changed)
    sensor_mm: FloatProperty(name="Sensor Width", min=1.0, default=36.0, unit='CAMERA', update=_inputs_changed)
    # Solve
    model: EnumProperty(name="Model", items=MODEL_ITEMS, default='DEFAULT', update=_inputs_changed)
    actor_height: FloatProperty(name="Height", min=0.0, max=2.5, default=0.0, unit='LENGTH', update=_inputs_changed,
                                description="Standing height of the people solved (0 = unknown: solved from the clip, which "
                                "keeps it near 1.70 m: give it for anyone far from that); a person's own Height "
                                "in the People list wins")
    lock_feet: BoolProperty(name="Lock Planted Feet", default=True, update=_inputs_changed,
                            description="Hold every planted heel and toe exactly still on its footprint by bending "
                            "the legs after the world stage (the pelvis path is kept)")
    flip_test: BoolProperty(name="Flip Test", default=True,
                            description="Average with the mirrored clip (WHAM checkpoint only; twice the time)", update=_inputs_changed)
    # Bake
    root_mode: EnumProperty(name="Root", items=ROOT_ITEMS, default='pelvis', update=_inputs_changed)
    with_mesh: BoolProperty(name="Body Mesh", default=True, update=_inputs_changed)
    with_contacts: BoolProperty(name="Contact Markers", default=False,
                                description="Timeline markers where a foot touches the ground", update=_inputs_changed)
    with_camera: BoolProperty(name="Camera", default=True, description="Animated camera with the clip as background", update=_inputs_changed)
    with_trajectory: BoolProperty(name="Trajectory", default=True, description="The pelvis path as a curve", update=_inputs_changed)
    with_overlay: BoolProperty(name="2D Keypoints", default=True, update=_inputs_changed,
                               description="Each person's 2D keypoints as small spheres riding with the camera: "
                               "through the camera they sit on the footage, so a body that strays is seen by scrubbing")
    with_hands: BoolProperty(name="Hands and Fingers", default=True,
                             description="Find the hands, solve the finger rotations and bake 30 finger bones "
                             "(off: rigid hands, and the solve skips the hands)", update=_inputs_changed)
    interpolate_gaps: BoolProperty(name="Interpolate Gaps", default=False,
                                   description="Blend across frames where the person was not tracked "
                                   "(off: hold the last pose and hide the body)", update=_inputs_changed)
    scene_frame_start: IntProperty(name="Scene Start", default=1, min=-1048574, max=1048574,
                                   description="Scene frame of the clip's first frame", update=_inputs_changed)
    # Export
    export_preset: EnumProperty(name="Preset", items=PRESET_ITEMS, default='generic')
    export_path: StringProperty(name="Export To", subtype='FILE_PATH',
                                description="FBX/GLB file to write (empty = next to the clip)")
    # Step outputs and the input key each step ran with (see core/jobs/settings.step_keys)
    tracks_file: StringProperty(name="Tracks File", subtype='FILE_PATH')
    camera_file: StringProperty(name="Camera File", subtype='FILE_PATH')
    results_file: StringProperty(name="Results File", subtype='FILE_PATH')
    key_clip: StringProperty()
    key_track: StringProperty()
    key_camera: StringProperty()
    key_solve: StringProperty()
    key_bake: StringProperty()
    # What the panels show per step, stored by operators and on every input change ('NONE' / 'CURRENT' / 'STALE')
    state_clip: StringProperty(default='NONE')
    state_track: StringProperty(default='NONE')
    state_camera: StringProperty(default='NONE')
    state_solve: StringProperty(default='NONE')
    state_bake: StringProperty(default='NONE')
    camera_source: StringProperty(name="Camera Source")
    baked_collection: StringProperty(name="Baked Collection")
    baked_armatures: StringProperty(name="Baked Armatures", description="Comma-separated object names")
    baked_meshes: StringProperty(name="Baked Meshes", description="Comma-separated object names")
    baked_camera: StringProperty(name="Baked Camera")
    baked_frame_start: IntProperty()
    baked_frame_end: IntProperty()
    # Job status (written by the modal timer)
    job_running: BoolProperty(name="Running")
    job_label: StringProperty(name="Job")
    job_stage: StringProperty(name="Stage")
    job_progress: FloatProperty(name="Progress", min=0.0, max=1.0, subtype='FACTOR')
    job_eta: FloatProperty(name="Remaining", description="Seconds left in this stage (-1 = unknown)", default=-1.0)
    job_message: StringProperty(name="Message")
    last_report: StringProperty(name="Last Report", description="The last step's result or error, in one line")
    # Setup check
    setup_checks: CollectionProperty(type=WHAMSetupCheck)


CLASSES = (WHAMCaptureTrack, WHAMCaptureSeen, WHAMSetupCheck, WHAMCaptureSettings)


@bpy.app.handlers.persistent
def _file_loaded(_dummy=None):
    """A .blend was opened: store the step states its scenes' results have now."""
    from .core.jobs.settings import refresh_scene_states
    from .preferences import get_preferences

    prefs = get_preferences()
    for scene in bpy.data.scenes:
        refresh_scene_states(scene, prefs)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.wham_capture = PointerProperty(type=WHAMCaptureSettings)
    bpy.app.handlers.load_post.append(_file_loaded)


def unregister():
    if _file_loaded in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_file_loaded)
    del bpy.types.Scene.wham_capture
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
