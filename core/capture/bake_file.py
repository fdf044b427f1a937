"""Bake a results file into the current scene, and the one-call file-to-files path of the CLI.

``bake_results`` is all-or-nothing: every input (results, SMPL folder, clip, settings) is
checked before the scene is touched, and the build runs inside ``scene.Transaction``, which
removes whatever it created if anything fails. A capture is one collection; re-baking the same
clip builds the new collection first and then replaces the old one.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import bpy
import numpy as np

from ...wham_blender import progress as progress_mod
from ...wham_blender.io import results as results_mod
from ...wham_blender.body import skeleton
from ...wham_blender.errors import InputError
from ..scene import armature, bake, camera, markers
from . import body_mesh
from ..scene import scene as scene_mod

ROOT_MODES = ("pelvis", "root_bone")
CONTACT_PROPS = tuple(f"contact_{n}" for n in skeleton.CONTACT_NAMES)


@dataclass(frozen=True)
class BakeSettings:
    """What to bake. Defaults give the full scene with the default skeleton and mesh."""

    root_mode: str = "pelvis"        # "pelvis" | "root_bone" (ground bone for engine root motion)
    with_mesh: bool = True           # skinned body mesh (SMPL with smpl_dir, else the mannequin)
    with_contacts: bool = True       # contact markers, properties and footprint empties
    with_camera: bool = True         # animated camera (+ clip background when a clip is known)
    with_trajectory: bool = True     # pelvis path as a curve
    interpolate_gaps: bool = False   # False: hold + hide during untracked frames
    person_ids: tuple[int, ...] | None = None   # None = all persons in the file
    smpl_dir: str = ""               # SMPL model folder; "" = default skeleton and mesh
    clip_path: str = ""              # override of results.video_path for the background
    frame_start: int = 1             # scene frame of video frame 0
    with_hands: bool = True          # 30 finger bones keyed from pose_hands (core/fingers.py)
    with_overlay: bool = True        # the 2D keypoints as small empties riding with the camera (camera.py)
    results_name: str = ""           # results file the capture's record names ("" = the one baked; batch
                                     # bakes a temporary file that it then moves to its final name)


@dataclass
class BakedCapture:
    """What a bake made: names, so callers can find the objects again after undo/reload."""

    collection_name: str
    armature_names: list[str]
    camera_name: str | None
    frame_range: tuple[int, int]
    mesh_names: list[str] = field(default_factory=list)
    ground_height: float = 0.0       # results-world y that became z = 0


def bake_results(results_or_path, settings: BakeSettings = BakeSettings(), context=None,
                 progress=None) -> BakedCapture:
    """Bake a Results (or a results/WHAM/GVHMR file path) into ``context.scene``.

    Raises:
        InputError, InputError, MissingAssetError: before the scene is touched.
    """
    progress = progress_mod.ensure(progress)
    results = load_any(results_or_path, settings)
    persons = select_persons(results, settings)
    smpl = armature.validate_smpl_dir(settings.smpl_dir)
    clip = camera.resolve_clip(results, settings.clip_path) if settings.with_camera else None
    scene = (context or bpy.context).scene
    name = capture_name(results, results_or_path)
    progress.update("bake", 0, len(persons) + 1, "preparing")
    with scene_mod.Transaction(scene):
        if bpy.context.object is not None and bpy.context.object.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        old = scene_mod.find_capture(name)
        old_markers = scene_mod.capture_markers(scene, old) if old is not None else []
        coll = scene_mod.new_capture_collection(scene, f"{name} (baking)")
        frame_range = scene_mod.set_frame_timing(scene, results.fps, settings.frame_start, results.n_frames)
        rests = {tid: armature.rest_skeleton(p, smpl) for tid, p in persons.items()}
        geometry = {tid: markers.foot_sites(p.pose_world, p.trans_world, rests[tid].canonical,
                                            rests[tid].site_offsets) for tid, p in persons.items()}
        ground = markers.ground_height([g[0] for g in geometry.values()],
                                       [p.contact for p in persons.values()]) if persons else 0.0
        capture = BakedCapture(name, [], None, frame_range, ground_height=ground)
        for n, (tid, person) in enumerate(persons.items()):
            progress.update("bake", n, len(persons) + 1, f"person {tid}")
            _bake_person(scene, coll, name, results, person, rests[tid], geometry[tid], ground,
                         smpl, settings, capture)
        if settings.with_camera:
            cam = camera.create_camera(scene, coll, f"{name} camera", results, ground, settings.frame_start, clip)
            capture.camera_name = cam.name
            if settings.with_overlay:
                for tid, person in persons.items():
                    if person.keypoints_2d is not None:
                        camera.create_keypoint_overlay(coll, cam, f"{name} P{tid} keypoints", person, results,
                                                       settings.frame_start)
        if old is not None:
            scene_mod.remove_capture(scene, old, old_markers)
        coll.name = name
        renamed = scene_mod.settle_names(coll)
        capture.armature_names = [renamed.get(n, n) for n in capture.armature_names]
        capture.mesh_names = [renamed.get(n, n) for n in capture.mesh_names]
        if capture.camera_name:
            capture.camera_name = renamed.get(capture.camera_name, capture.camera_name)
        capture.collection_name = coll.name
        coll["wham_fps"] = float(results.fps)
        coll["wham_ground_height"] = ground
        scene_mod.write_record(coll, capture_record(capture, results, results_or_path, persons, settings, clip))
        scene.frame_set(frame_range[0])
    progress.update("bake", len(persons) + 1, len(persons) + 1, "done")
    return capture


def _bake_person(scene, coll, name, results, person, rest, geometry, ground, smpl, settings, capture):
    label = f"P{person.track_id}"
    sites, joints = geometry
    pelvis = markers.sites_to_blender(person.trans_world, ground)          # (F, 3)
    frames = (settings.frame_start + person.frame_ids).astype(np.float64)
    interp = bake.key_interpolation(person.frame_ids, settings.interpolate_gaps)
    root_bone = settings.root_mode == "root_bone"
    arm = armature.create_armature(f"{name} {label}", rest, coll, with_root_bone=root_bone)
    arm["wham_person"] = int(person.track_id)
    arm["wham_root_mode"] = settings.root_mode
    rest_mats = armature.bone_rest_matrices(arm, skeleton.JOINT_NAMES)
    root_rest = np.array(arm.data.bones[armature.ROOT_BONE].matrix_local) if root_bone else None
    channels = bake.bone_channels(person.pose_world, pelvis, rest_mats, root_rest, results.fps)
    writer = bake.keyframe_channels(arm, channels, frames, interp, f"{arm.name} motion")
    shown = markers.tracked_mask(person.frame_ids, results.n_frames, settings.interpolate_gaps)
    all_frames = np.arange(results.n_frames, dtype=np.float64) + settings.frame_start
    constant = bake.key_interpolation(np.arange(0, 2 * results.n_frames, 2), False)
    arm["tracked"] = 1.0
    bake.keyframe_property(writer, '["tracked"]', all_frames, shown.astype(np.float64), constant, group="Capture")
    unsure = _key_confidence(arm, writer, results, person, all_frames)
    if settings.with_contacts:
        for k, prop in enumerate(CONTACT_PROPS):
            arm[prop] = 0.0
            bake.keyframe_property(writer, f'["{prop}"]', frames, person.contact[:, k], interp, group="Capture")
    capture.armature_names.append(arm.name)
    if settings.with_mesh:
        mesh = _body_mesh(coll, arm, rest, person, smpl)
        _key_visibility(bake.ChannelWriter(mesh, f"{mesh.name} visibility"), all_frames, shown, constant)
        capture.mesh_names.append(mesh.name)
    else:
        _key_visibility(writer, all_frames, shown, constant)
    if settings.with_hands and person.pose_hands is not None:  # finger bones, keys and capsules
        from ..scene import fingers
        hands = fingers.bake_fingers(arm, person, frames, interp, writer, coll, settings.with_mesh)
        if hands is not None:
            _key_visibility(bake.ChannelWriter(hands, f"{hands.name} visibility"), all_frames, shown, constant)
            capture.mesh_names.append(hands.name)
    if settings.with_contacts:
        intervals = markers.contact_intervals(person.contact, person.frame_ids)
        names = markers.add_markers(scene, label, settings.frame_start, person.frame_ids,
                                    results.n_frames, intervals)
        names += markers.add_unsure_markers(scene, label, settings.frame_start, person.frame_ids, unsure)
        scene_mod.remember_markers(coll, names)
        sites_bl = markers.sites_to_blender(sites, ground)
        joints_bl = markers.sites_to_blender(joints, ground)
        markers.add_footprints(coll, f"{name} {label}", f"{arm.name} footprints", settings.frame_start,
                                       person.frame_ids, intervals, sites_bl, joints_bl)
        arm["wham_footprints"] = f"{arm.name} footprints"
    if settings.with_trajectory:
        markers.add_trajectory(coll, f"{arm.name} trajectory", person.frame_ids, pelvis)


CONFIDENCE_PROPS = {"wham_confidence": "confidence", "wham_keypoint_score": "keypoint_score",
                    "wham_visible_joints": "visible", "wham_reprojection": "reprojection"}


def _key_confidence(arm, writer, results, person, all_frames) -> list[tuple[int, int]]:
    """Key the per-frame confidence (``world/confidence.py``) as custom properties on the armature
    (F-curves an animator sees in the Graph Editor and the sidebar reads); returns the unsure stretches
    (video frame indices)."""
    from ...wham_blender.world.confidence import LOW, low_stretches, person_confidence

    values = person_confidence(results, person)
    linear = bake.key_interpolation(np.arange(len(all_frames)), True)
    for prop, key in CONFIDENCE_PROPS.items():
        curve = np.nan_to_num(values[key], nan=-1.0).astype(np.float64)   # reprojection: −1 where untracked
        arm[prop] = float(curve[0]) if len(curve) else 0.0
        bake.keyframe_property(writer, f'["{prop}"]', all_frames, curve, linear, group="Confidence")
    arm["wham_confidence_low"] = LOW
    return low_stretches(values["confidence"])


def _body_mesh(coll, arm, rest, person, smpl):
    name = f"{arm.name} body"
    if smpl is None:
        verts, faces, weights = body_mesh.default_body(rest)
        return body_mesh.create_mesh_object(name, coll, arm, verts, faces, weights)
    betas = np.asarray(person.betas, dtype=np.float64).mean(axis=0)
    basis, deltas, faces, weights = body_mesh.smpl_body(smpl, rest, betas)
    obj = body_mesh.create_mesh_object(name, coll, arm, basis, faces, weights)
    body_mesh.add_beta_shape_keys(obj, basis, deltas, betas)
    return obj


def _key_visibility(writer, frames, shown, interp) -> None:
    """Hide the writer's object in viewport and render on frames where the person is not shown."""
    hidden = (~shown).astype(np.float64)
    bake.keyframe_property(writer, "hide_viewport", frames, hidden, interp, group="Capture")
    bake.keyframe_property(writer, "hide_render", frames, hidden, interp, group="Capture")


def load_any(results_or_path, settings: BakeSettings) -> results_mod.Results:
    """A Results as is, or loaded from .npz (contract), .pkl (WHAM demo) or .pt (GVHMR)."""
    if _is_results(results_or_path):
        results_mod.validate(results_or_path)
        return results_or_path
    path = Path(results_or_path)
    if path.suffix.lower() in (".pkl", ".pt", ".pth"):
        from ...wham_blender.solvers import foreign_results
        smpl = armature.validate_smpl_dir(settings.smpl_dir)
        return foreign_results.load_foreign(path, video_path=settings.clip_path, smpl=smpl)
    results = results_mod.load(path)
    clip = Path(results.video_path) if results.video_path else None
    if clip is not None and not clip.is_absolute() and (path.parent / clip).is_file():
        results.video_path = str(path.parent / clip)   # clip named relative to the results file
    return results


def _is_results(value) -> bool:
    return isinstance(value, results_mod.Results)


def select_persons(results, settings: BakeSettings) -> dict:
    """The persons to bake, validated against the settings."""
    if settings.root_mode not in ROOT_MODES:
        raise InputError(f"root_mode must be one of {', '.join(ROOT_MODES)}, got {settings.root_mode!r}")
    if not isinstance(settings.frame_start, int) or not -1048574 <= settings.frame_start <= 1048574:
        raise InputError(f"frame_start must be an integer scene frame, got {settings.frame_start!r}")
    ids = sorted(results.persons) if settings.person_ids is None else list(settings.person_ids)
    missing = [i for i in ids if i not in results.persons]
    if missing:
        raise InputError(f"person id(s) {missing} not in the results (it has {sorted(results.persons)})")
    return {i: results.persons[i] for i in ids if results.persons[i].n_frames > 0}


def capture_record(capture: BakedCapture, results, source, persons: dict, settings: BakeSettings, clip) -> dict:
    """What a baked capture is, stored on its collection (``scene.write_record``): found again in any
    .blend, whether the sidebar, the CLI, batch or ``blender -b`` baked it."""
    import time
    from dataclasses import asdict

    from ...wham_blender.io.results import software_versions

    results_file = settings.results_name or (str(source) if isinstance(source, (str, Path)) else "")
    results_file = str(Path(results_file).resolve()) if results_file else ""
    return {"version": 1, "results_file": results_file, "clip": str(clip or results.video_path or ""),
            "persons": [int(t) for t in persons], "frame_range": [int(f) for f in capture.frame_range],
            "fps": float(results.fps), "n_frames": int(results.n_frames), "camera_source": results.camera_source,
            "armatures": list(capture.armature_names), "meshes": list(capture.mesh_names),
            "camera": capture.camera_name, "ground_height": float(capture.ground_height),
            "settings": {k: v for k, v in asdict(settings).items() if isinstance(v, (str, int, float, bool, type(None)))},
            "baked_at": time.time(), "software": software_versions().get("wham_capture", "")}


def capture_from_record(coll, record: dict) -> BakedCapture:
    """The BakedCapture a record describes (object names as in the open file)."""
    return BakedCapture(collection_name=coll.name, armature_names=list(record["armatures"]),
                        camera_name=record.get("camera"), frame_range=tuple(record["frame_range"]),
                        mesh_names=list(record.get("meshes", [])), ground_height=float(record.get("ground_height", 0.0)))


def capture_name(results, source) -> str:
    """Collection name of a capture: "WHAM <clip or file stem>"."""
    stem = Path(results.video_path).stem if results.video_path else ""
    if not stem and not _is_results(source):
        stem = Path(source).stem
    return f"WHAM {stem or 'capture'}"


def bake_file(results_path, blend=None, fbx=None, glb=None, preset="generic",
              settings: BakeSettings = BakeSettings(), progress=None, keep_backup: bool = False) -> BakedCapture:
    """Bake ``results_path`` into a fresh scene and write the asked .blend / FBX / GLB files.

    Output paths and the preset are checked before anything is baked; each file is written to a
    temporary name and moved into place, so an existing file survives a failed export.
    """
    from ..export import export
    export.check_preset(preset)
    outputs = [p for p in (blend, fbx, glb) if p]
    for path in outputs:
        export.check_writable(path)
    progress = progress_mod.ensure(progress)
    capture = bake_results(results_path, settings, progress=progress)
    if fbx:
        progress.update("export", 0, 3, "FBX")
        export.export_fbx_files(fbx, capture, preset)
    if glb:
        progress.update("export", 1, 3, "GLB")
        export.export_glb(glb, capture, preset)
    if blend:
        progress.update("export", 2, 3, ".blend")
        export.save_blend(blend, keep_backup=keep_backup)
    progress.update("export", 3, 3, "done")
    return capture
