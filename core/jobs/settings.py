"""Turn the sidebar's PropertyGroup and the preferences into frozen settings, in one place.

``settings_from_props(props, prefs)`` is the only code that reads ``Scene.wham_capture`` and the
add-on preferences field by field; everything after it (jobs, bake, export) takes the frozen
result. ``step_keys`` fingerprints the inputs of each step so the panel can say whether a step's
result is current or stale (its settings changed since it ran).
"""
from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from ...wham_blender.errors import InputError, WhamError
from ...wham_blender.io.cache import content_key
from ...wham_blender.settings import CaptureSettings, models_in_folder

STEPS = ("clip", "track", "camera", "solve", "bake")
ROOT_PACKAGE = __package__.rsplit(".", 2)[0]


@dataclass(frozen=True)
class EngineOptions:
    """Where and how the engine runs (from the preferences)."""

    engine_mode: str = "AUTO"     # AUTO | INTERNAL | EXTERNAL
    python_path: str = ""         # external Python for EXTERNAL (and AUTO when packages are missing)
    device: str = "cpu"
    smpl_dir: str = ""
    checkpoint: str = ""
    open_model: str = ""          # trained open WHAM weights (MODEL.pt of `train`); "" = the shipped ones
    detector_dir: str = ""
    cache_dir: str = ""
    engine_python: str = ""       # the Python of Install Engine's environment, when one is usable


@dataclass(frozen=True)
class StepSettings:
    """Everything one run needs: engine settings, bake settings, engine options, the clip."""

    clip_path: str
    capture: CaptureSettings
    bake: object                  # core.bake_file.BakeSettings
    engine: EngineOptions
    export_preset: str = "generic"
    export_path: str = ""


def default_cache_dir() -> str:
    """The extension's user folder (``extension_path_user``), or a temp folder outside Blender's repos."""
    import bpy

    try:
        return bpy.utils.extension_path_user(ROOT_PACKAGE, path="cache", create=True)
    except ValueError:  # loaded as a plain add-on or module, not from an extension repository
        path = Path(tempfile.gettempdir()) / "wham_capture_cache"
        path.mkdir(parents=True, exist_ok=True)
        return str(path)


def installed_engine_python() -> str:
    """The Python of Install Engine's environment when it is usable (and on ``sys.path``), else ''."""
    from . import engine_env

    env = engine_env.engine_env()
    return str(env.python) if engine_env.activate(env) else ""


def engine_options(prefs) -> EngineOptions:
    """Copy the preferences (or the defaults when the add-on has none) into EngineOptions."""
    installed = installed_engine_python()
    if prefs is None:
        return EngineOptions(cache_dir=default_cache_dir(), engine_python=installed)
    return EngineOptions(engine_mode=prefs.engine_mode, python_path=_abspath(prefs.python_path), engine_python=installed,
                         device=prefs.device or "cpu", smpl_dir=_abspath(prefs.smpl_dir),
                         checkpoint=_abspath(prefs.checkpoint), detector_dir=_abspath(prefs.detector_dir),
                         open_model=_abspath(getattr(prefs, "open_model", "")),
                         cache_dir=_abspath(prefs.cache_dir) or default_cache_dir())


def settings_from_props(props, prefs) -> StepSettings:
    """Frozen settings for every step from ``Scene.wham_capture`` and the add-on preferences.

    Raises:
        InputError: a choice cannot work (no clip, 'Selected' people with none ticked,
            the WHAM checkpoint chosen but none configured).
    """
    from ..capture.bake_file import BakeSettings

    engine = engine_options(prefs)
    clip = _abspath(props.clip_path)
    if props.model == 'CHECKPOINT' and not engine.checkpoint:
        raise InputError("Solve uses the WHAM checkpoint, but none is set: "
                         "Preferences → Add-ons → WHAM Capture → WHAM Checkpoint")
    person, person_ids = _person_choice(props)
    official = models_in_folder(engine.detector_dir) if props.model == 'CHECKPOINT' else {}
    camera_mode, camera_path = _camera_choice(props, engine)
    capture = CaptureSettings(
        camera=camera_mode, camera_path=camera_path, gyro_path=_abspath(props.gyro_path),
        camera_travel=bool(props.camera_travel),
        gyro_offset=None if props.gyro_auto_offset else float(props.gyro_offset),
        gyro_orientation=props.gyro_orientation.strip(), person=person,
        smpl_dir=engine.smpl_dir, checkpoint=engine.checkpoint if props.model == 'CHECKPOINT' else "",
        open_model=engine.open_model if props.model == 'DEFAULT' else "", device=engine.device,
        flip_test=bool(props.flip_test) if props.model == 'CHECKPOINT' else None,
        focal_mm=props.focal_mm or None, sensor_mm=props.sensor_mm if props.focal_mm else None,
        frame_start=int(props.frame_start), frame_stop=int(props.frame_stop) or None,
        stride=int(props.stride), cache_dir=engine.cache_dir, hmr2_checkpoint=official.get("hmr2", ""),
        vitpose_checkpoint=official.get("vitpose", ""), yolo_weights=official.get("yolo", ""),
        hands=bool(props.with_hands), max_people=int(props.max_people), height=height_text(props),
        foot_lock=bool(props.lock_feet))
    bake = BakeSettings(root_mode=props.root_mode, with_mesh=props.with_mesh,
                        with_contacts=props.with_contacts, with_camera=props.with_camera,
                        with_trajectory=props.with_trajectory, with_overlay=props.with_overlay,
                        interpolate_gaps=props.interpolate_gaps,
                        person_ids=person_ids, smpl_dir=engine.smpl_dir, clip_path=clip,
                        frame_start=int(props.scene_frame_start), with_hands=bool(props.with_hands))
    return StepSettings(clip_path=clip, capture=capture, bake=bake, engine=engine,
                        export_preset=props.export_preset, export_path=_abspath(props.export_path))


def _camera_choice(props, engine) -> tuple[str, str]:
    """The engine's camera mode and camera file: the scene's active camera is written as a .chan file
    next to the clip's step files (named by its animation's fingerprint, so it is written once)."""
    mode = props.camera_mode
    if mode == 'FILE':
        if not props.camera_file:
            raise InputError("Camera is 'Camera File' but no .chan file is chosen (Camera panel)")
        return "import", _abspath(props.camera_file)
    if mode != 'SCENE':
        return mode.lower(), ""
    from ..scene import camera as camera_mod
    from ...wham_blender.camera.chan import write_chan

    scene = props.id_data
    cam = scene.camera
    if not props.clip_frames or not props.clip_width:
        raise InputError("import the clip first (Clip panel): the scene camera is read over its frames")
    folder = Path(engine.cache_dir) / "scene-cameras"
    path = folder / f"{camera_mod.scene_camera_key(cam)}-{props.clip_frames}-{props.scene_frame_start}.chan"
    if not path.is_file():
        cam_R, centres, K = camera_mod.scene_camera_rows(scene, cam, int(props.clip_frames), int(props.scene_frame_start),
                                                         int(props.clip_width), int(props.clip_height))
        write_chan(path, cam_R, centres, K, int(props.clip_height), first_frame=int(props.scene_frame_start))
    return "import", str(path)


def height_text(props) -> str:
    """The engine's ``height`` ("1.62" or "0:1.62,3:1.85") from the Solve panel and the People list."""
    parts = [f"{t.track_id}:{t.height:.3f}" for t in props.tracks if t.height > 0]
    if props.actor_height > 0:
        parts.insert(0, f"{props.actor_height:.3f}")
    return ",".join(parts)


def _person_choice(props) -> tuple[str, tuple[int, ...] | None]:
    """The engine's ``person`` string and the bake's person ids for the People choice."""
    if props.person_mode == 'ALL':
        return "all", None
    if props.person_mode == 'SUBJECT':
        return "subject", None
    ids = tuple(t.track_id for t in props.tracks if t.use)
    if not ids:
        raise InputError("People is set to 'Selected' but no person is ticked in the list")
    return ",".join(map(str, ids)), ids


def _abspath(path: str) -> str:
    """Blender-relative ('//') and user paths made absolute; '' stays ''."""
    if not path:
        return ""
    import bpy

    return os.path.abspath(bpy.path.abspath(path))


def clip_cache_dir(settings: StepSettings) -> Path:
    """Per-clip folder under the cache for this add-on's step files (tracks, camera, results)."""
    if not settings.clip_path:
        raise InputError("no clip chosen: pick a video file in the Clip panel")
    digest = hashlib.sha1(settings.clip_path.encode()).hexdigest()[:10]
    folder = Path(settings.engine.cache_dir) / f"{Path(settings.clip_path).stem}-{digest}"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


_STEP_FILES = {"track": "tracks", "camera": "camera", "solve": "results"}


def step_file(settings: StepSettings, keys: dict[str, str], step: str) -> str:
    """The cache file a step writes: ``<clip folder>/<tracks|camera|results>-<step key>.npz``."""
    return str(clip_cache_dir(settings) / f"{_STEP_FILES[step]}-{keys[step]}.npz")


def step_keys(props, prefs, clip_path: str | None = None) -> dict[str, str]:
    """Fingerprint of each step's inputs, chained, so a change upstream makes downstream stale.

    ``clip_path`` stands in for the panel's clip (``wham.capture(filepath=...)``).
    """
    engine = engine_options(prefs) if prefs is not None else EngineOptions()
    clip = _abspath(clip_path if clip_path is not None else props.clip_path)
    try:
        clip_id = content_key(clip)  # memoised per file version: a clip is hashed once per session
    except (WhamError, OSError):
        clip_id = f"{clip}|missing"
    parts = {
        "clip": (clip_id,),
        # tracking follows 8 people for 'All', 3 otherwise (CaptureSettings.followed_cap): ticking
        # people after tracking must not re-track (their ids would change)
        "track": (props.frame_start, props.frame_stop, props.stride, props.person_mode == 'ALL', props.max_people),
        "camera": (props.camera_mode, props.gyro_path, props.gyro_auto_offset, round(props.gyro_offset, 4),
                   props.camera_file if props.camera_mode == 'FILE' else "", _scene_camera_key(props),
                   props.gyro_orientation, round(props.focal_mm, 3), round(props.sensor_mm, 3), props.camera_travel),
        "solve": (props.model, engine.checkpoint if props.model == 'CHECKPOINT' else engine.open_model, engine.smpl_dir,
                  props.flip_test, engine.device, props.person_mode,
                  tuple(t.track_id for t in props.tracks if t.use) if props.person_mode == 'SELECTED' else (),
                  props.with_hands, height_text(props), props.lock_feet),
        "bake": (props.root_mode, props.with_mesh, props.with_contacts, props.with_camera,
                 props.with_trajectory, props.with_overlay, props.interpolate_gaps, props.scene_frame_start),
    }
    keys, chain = {}, ""
    for step in STEPS:
        chain = hashlib.sha1(repr((chain, parts[step])).encode()).hexdigest()[:12]
        keys[step] = chain
    return keys


def _scene_camera_key(props) -> str:
    if props.camera_mode != 'SCENE':
        return ""
    from ..scene.camera import scene_camera_key

    return scene_camera_key(props.id_data.camera)


def step_state(props, keys: dict[str, str], step: str) -> str:
    """'NONE' (never ran, or its result is gone), 'CURRENT' (ran with today's inputs) or 'STALE'."""
    stored = getattr(props, f"key_{step}")
    if not stored or not _result_exists(props, step):
        return 'NONE'
    return 'CURRENT' if stored == keys[step] else 'STALE'


def _result_exists(props, step: str) -> bool:
    """The step's output is still there: its cache file, or the baked armatures in the file."""
    if step == "bake":
        import bpy

        names = [n for n in props.baked_armatures.split(",") if n]
        return bool(names) and all(n in bpy.data.objects for n in names)
    path = {"track": props.tracks_file, "camera": props.camera_file, "solve": props.results_file}.get(step)
    return path is None or os.path.isfile(path)


def mark_done(props, keys: dict[str, str], step: str) -> None:
    """Record that ``step`` ran with ``keys[step]`` and store every step's state for the panels."""
    setattr(props, f"key_{step}", keys[step])
    store_step_states(props, keys)


def store_step_states(props, keys: dict[str, str]) -> None:
    """Write ``state_<step>`` for every step: what the panels draw (they compute nothing)."""
    for step in STEPS:
        state = step_state(props, keys, step)
        if getattr(props, f"state_{step}") != state:
            setattr(props, f"state_{step}", state)


def refresh_states(props, prefs) -> None:
    """Recompute and store the step states of one ``Scene.wham_capture`` (``prefs``: the add-on's
    preferences, passed in: core never looks them up)."""
    store_step_states(props, step_keys(props, prefs))


def refresh_scene_states(scene, prefs) -> None:
    """Recompute the step states of ``scene`` (after an input changed, a file loaded, a bake undone)."""
    props = getattr(scene, "wham_capture", None)
    if props is not None:
        refresh_states(props, prefs)
