"""The capture pipeline: clip → tracks → camera motion → solved motion → results file.

Each stage is a function that takes explicit settings and an optional progress sink and returns
a typed result, so the CLI, the Blender operators (in a worker thread or a subprocess) and the
tests call the same code. Stage modules are imported inside the functions: importing this module
is cheap and needs neither torch nor OpenCV.
"""
from __future__ import annotations

import importlib.util
import sys
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import progress as progress_mod
from .preflight import SetupCheck, package_checks, setup_fix  # noqa: F401 (SetupCheck, setup_fix: API)
from .errors import CaptureError, InputError, WhamError
from .io.results import PersonResult, Results, software_versions, to_jsonable
from .settings import CaptureSettings, open_model_available, parse_person

# WHAM's native world is the first camera frame (OpenCV, y down); the results world is y-up.
# Both differ by a rotation of π about x: p_yup = FLIP_YZ @ p_native.
FLIP_YZ = np.diag([1.0, -1.0, -1.0])


def probe_clip(video_path):
    """The clip's VideoInfo (raises MissingAssetError / InputError for an unusable clip).

    A capture probes its clip once and hands the VideoInfo to every stage (``video=``)."""
    from .io.video import probe_video

    return probe_video(str(video_path))


def run_tracking(video_path, settings: CaptureSettings = CaptureSettings(), progress=None, video=None,
                 on_frame=None):
    """Stage 1: detect and track people, with 2D keypoints (cached per clip and settings).

    ``on_frame(index, rgb, people, ids, others)`` sees every decoded frame (see ``_track_and_camera``)."""
    from .people import tracking
    from .people.detection import DetectionSettings
    from .people.official import refine_keypoints_with_vitpose, yolo_proposer

    video = video or probe_clip(video_path)
    models = settings.official_models()
    detector = yolo_proposer(models)
    if detector is None and settings.onnx_detector:
        from .people.onnx_detector import OnnxPersonDetector

        detector = OnnxPersonDetector(settings.onnx_detector)
    detection = DetectionSettings(search_interval=settings.search_interval, hog_proposals=settings.hog_proposals,
                                  max_people=settings.followed_cap(), min_height=settings.min_person_height)
    tracks = tracking.track_people(
        str(video_path), progress=progress, cache_dir=settings.cache_dir or None, detector=detector, video_info=video,
        on_frame=on_frame,
        settings=tracking.TrackingSettings(start=settings.frame_start, stop=settings.frame_stop, stride=settings.stride,
                                           min_track_frames=settings.min_track_frames, detection=detection))
    if models.vitpose:
        tracks = refine_keypoints_with_vitpose(str(video_path), tracks, models, progress)
    return tracks


def _camera_choice(video_path, settings: CaptureSettings, video):
    """(camera mode, K, footage settings, focal source) of a capture.

    The focal length's source (world/focal.py): given › file metadata › self-calibrated when the
    camera turns and the estimate fits clearly better › WHAM's default."""
    from .camera import footage
    from .camera.intrinsics import intrinsics_matrix
    from .world.focal import camera_focal

    mode = "gyro" if settings.camera == "auto" and settings.gyro_path else settings.camera
    focal_kw, focal_source, estimate, accept = camera_focal(video_path, video.width, video.height, settings)
    K = intrinsics_matrix(video.width, video.height, **focal_kw)
    return mode, K, footage.FootageSettings(estimate_focal=estimate, focal_accept_ratio=accept,
                                            segment_people=settings.segment_people,
                                            record_tracks=footage.FootageSettings.record_tracks
                                            if settings.camera_travel else 0), focal_source


def run_camera(video_path, tracks=None, settings: CaptureSettings = CaptureSettings(), progress=None, video=None):
    """Stage 2: camera rotation per frame (static / footage / gyro / colmap)."""
    from .camera import footage
    from .world.focal import record_focal

    video = video or probe_clip(video_path)
    if settings.camera == "import":  # a camera solved elsewhere: rotation, centres and focal from its file
        from .camera.chan import read_chan
        from .camera.intrinsics import intrinsics_matrix

        explicit = bool(settings.focal_px or settings.focal_mm or settings.fov_deg)
        fallback = intrinsics_matrix(video.width, video.height, focal_px=settings.focal_px, focal_mm=settings.focal_mm,
                                     sensor_width_mm=settings.sensor_mm, fov_deg=settings.fov_deg)
        if Path(settings.camera_path).is_dir():  # a COLMAP model folder
            from .camera.colmap import read_model

            motion = read_model(settings.camera_path, video.n_frames, video.fps, video.width, video.height,
                                settings.camera_scale)
        else:
            motion = read_chan(settings.camera_path, video.n_frames, video.fps, video.width, video.height, fallback,
                               prefer_given=explicit)
        record_focal(motion, motion.info.get("focal_source", "given" if explicit else "default"))
        return motion
    mode, K, footage_settings, focal_source = _camera_choice(video_path, settings, video)
    if mode == "gyro":
        from .camera import gyro

        log = gyro.load_gyro_log(settings.gyro_path, units=settings.gyro_units or None)
        from_footage = None
        if settings.gyro_offset is None or settings.gyro_orientation == "auto":
            # automatic sync (and the axis-mapping search) compare with the footage's rotation rate
            from_footage = footage.estimate_camera(str(video_path), intrinsics=K, tracks=tracks, method="footage",
                                                   progress=progress, settings=footage_settings, video_info=video)
        motion = gyro.camera_from_gyro(log, video, video.fps, orientation=settings.gyro_orientation or None,
                                       offset=settings.gyro_offset, footage_motion=from_footage, intrinsics=K)
        if settings.camera_travel:   # the gyro turns the camera; the footage's background says where it went
            if from_footage is None:
                from_footage = footage.estimate_camera(str(video_path), intrinsics=K, tracks=tracks, method="footage",
                                                       progress=progress, settings=footage_settings, video_info=video)
            motion = footage.with_travel(motion, from_footage)
    else:
        motion = footage.estimate_camera(str(video_path), intrinsics=K, tracks=tracks, method=mode,
                                         progress=progress, settings=footage_settings, video_info=video)
    record_focal(motion, focal_source)
    return motion


def _shares_decode(stages, settings: CaptureSettings, done: dict, video) -> bool:
    """Tracking and the footage camera can run together on one decode of the whole clip."""
    names = [s.name for s in stages]
    if not ("track" in names and "camera" in names) or "tracks" in done or "camera" in done:
        return False
    whole_clip = settings.frame_start == 0 and settings.frame_stop is None and settings.stride == 1
    mode = "gyro" if settings.camera == "auto" and settings.gyro_path else settings.camera
    return whole_clip and mode in ("auto", "footage")


class _Worker:
    """A thread fed items through a bounded queue (``consume(iterator)`` runs in it); its error is
    re-raised in the caller's thread. Used by the one-decode pass for the camera and the hands.

    ``busy_seconds``: wall time the thread spent working (not waiting for items); ``blocked_seconds``:
    wall time :meth:`put` waited for room (the feeder was ahead of this worker)."""

    _END = object()

    def __init__(self, name: str, consume, depth: int = 16):
        self.items: queue.Queue = queue.Queue(maxsize=depth)
        self.error, self.fed, self._consume = None, 0, consume
        self.busy_seconds = self.blocked_seconds = 0.0
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.thread.start()

    def _iterate(self):
        while True:
            start = time.perf_counter()
            item = self.items.get()
            self._waited += time.perf_counter() - start
            if item is self._END:
                return
            self.fed += 1
            yield item

    def _run(self):
        self._waited, start = 0.0, time.perf_counter()
        try:
            self._consume(self._iterate())
        except BaseException as exc:  # re-raised in the caller's thread
            self.error = exc
        finally:
            self.busy_seconds = time.perf_counter() - start - self._waited

    def put(self, item) -> None:
        """Hand on one item (waits while the queue is full; raises the worker's error if it died)."""
        start = time.perf_counter()
        try:
            while self.thread.is_alive():
                try:
                    self.items.put(item, timeout=0.1)
                    return
                except queue.Full:
                    continue
            if self.error is not None:
                raise self.error
        finally:
            self.blocked_seconds += time.perf_counter() - start

    def finish(self) -> None:
        """No more items: wait for the worker (its error is raised by :meth:`check`)."""
        while self.thread.is_alive():
            try:
                self.items.put(self._END, timeout=0.1)
                break
            except queue.Full:
                continue
        self.thread.join()

    def check(self) -> None:
        if self.error is not None:
            raise self.error


def _import_for_workers(hands: bool) -> None:
    """Import, in this thread, what the worker threads import lazily. Two threads importing packages
    that import each other can be handed a partially initialised module ("partially initialized
    module 'torch' has no attribute 'Tensor'", which a fresh clone's CI run hit while a warm-up thread
    imported torch), so no thread imports a package while the others run: the workers find theirs
    loaded, and torch and the solve stage are imported by the solve itself."""
    import importlib

    names = ["cv2", "pycolmap", "scipy.spatial.transform", "scipy.optimize", "scipy.ndimage"]
    if hands:
        names.append("mediapipe.python.solutions.hands")
    for name in names:
        importlib.import_module(name)


def _track_and_camera(video_path, settings: CaptureSettings, progress, video, solve: bool = False):
    """Stages 1 and 2 at once: the clip is decoded once; each frame goes to the tracker here and,
    with the people the tracker found in it, to the camera tracker and (``solve``: the solve stage
    follows, and finds hands) to the hand finder, each in a thread of its own with a bounded queue,
    so both cores work and no frame is decoded twice. The hands found are handed on in
    ``tracks.live["hands"]`` (``solvers.hands.attach_hands`` takes them). Tracks from the cache
    leave the workers with no frames: the camera then runs on its own, masking with the cached
    tracks, and the hands are found in the solve stage."""
    from .camera import footage
    from .people.keypoints import is_valid_detection
    from .people.tracking import camera_mask
    from .world.focal import record_focal

    mode, K, footage_settings, focal_source = _camera_choice(video_path, settings, video)
    live_boxes: dict[int, list] = {}
    state = {"motion": None}

    def camera(frames):
        state["motion"] = footage.estimate_camera(str(video_path), intrinsics=K, method=mode,
                                                  settings=footage_settings, video_info=video,
                                                  frames=frames, live_boxes=live_boxes)

    _import_for_workers(solve and settings.hands)
    workers = [_Worker("wham-camera", camera)]
    live = None
    if solve and settings.hands:
        from .people.hands import LiveHands
        from .solvers.hands import hand_settings

        live = LiveHands(hand_settings(settings))

        def find_hands(frames):
            try:
                for index, rgb, people in frames:
                    live.feed(index, rgb, people)
            finally:
                live.close()

        workers.append(_Worker("wham-hands", find_hands))

    def on_frame(index, rgb, people, ids, others):
        # the camera masks the followed people and everyone else seen at box level
        live_boxes[index] = camera_mask(people, others)
        workers[0].put((index, rgb))
        if live is not None:
            workers[1].put((index, rgb, [(int(t), p.landmarks_2d, p.box) for p, t in zip(people, ids)
                                         if t >= 0 and is_valid_detection(p.keypoints)]))

    started = time.perf_counter()
    try:
        tracks = run_tracking(video_path, settings, progress, video, on_frame=on_frame)
    finally:
        tracked = time.perf_counter()
        for worker in workers:
            worker.finish()
    # wall time each thread worked (bench/capture.py); the tracker's excludes waiting for the others
    tracks.live["busy_seconds"] = {
        "track": tracked - started - sum(w.blocked_seconds for w in workers),
        **{w.thread.name.removeprefix("wham-"): w.busy_seconds for w in workers}}
    if workers[0].fed == 0:  # the tracks came from the cache: nothing was decoded here
        return tracks, run_camera(video_path, tracks, settings, progress, video)
    for worker in workers:
        worker.check()
    if live is not None:
        tracks.live["hands"] = live
    record_focal(state["motion"], focal_source)
    return tracks, state["motion"]


def select_track_ids(tracks, person) -> list[int]:
    """Track ids to solve for the `person` setting; clear error for unknown ids."""
    choice = parse_person(person)
    available = sorted(tracks.tracks)
    if not available:
        raise CaptureError("no person was tracked in this clip (nobody visible for 30 frames or more)")
    if choice == "subject":
        return [tracks.subject_id()]
    if choice == "all":
        return available
    missing = [i for i in choice if i not in tracks.tracks]
    if missing:
        raise InputError(f"track id(s) {', '.join(map(str, missing))} not found; this clip has {', '.join(map(str, available))}")
    return list(choice)


# The accuracy benchmark (bench/accuracy.py, docs/benchmarks.md) decides the default: the baseline wins on
# PA-MPJPE, MPJPE and WA-MPJPE100 against the open WHAM weights shipped so far.
_OPEN_MODEL_IS_DEFAULT = False


def default_solver() -> str:
    """Name of the solver used when no WHAM checkpoint is configured."""
    return "open_wham" if open_model_available() and _OPEN_MODEL_IS_DEFAULT else "baseline"


def run_solve(video_path, tracks, camera, settings: CaptureSettings = CaptureSettings(), progress=None,
              video=None) -> Results:
    """Stage 3: solve every selected track and assemble the results contract."""
    sink = progress_mod.ensure(progress)
    ids = select_track_ids(tracks, settings.person)
    info = tracks.video
    solver = "wham" if settings.checkpoint else (settings.solver or ("open_wham" if settings.open_model
                                                                      else default_solver()))
    wham = features = None
    if solver == "wham":  # load the checkpoint and body model once per capture
        from .solvers.wham_solver import build_wham

        sink.update("solve", 0, len(ids), "loading the WHAM checkpoint")
        wham = build_wham(settings.checkpoint, settings.smpl_dir, settings.device)
        if settings.hmr2_checkpoint:  # one streamed pass over the clip for every selected person
            from .people.official import extract_features

            features = extract_features(str(video_path), tracks.select(ids), settings.official_models(), progress,
                                        cache_dir=settings.cache_dir or None)
    def solve_people(cam) -> tuple[dict, np.ndarray]:
        R = np.einsum("tij,jk->tik", np.asarray(cam.cam_R, dtype=np.float64), FLIP_YZ)
        out = {}
        for n, tid in enumerate(ids):
            sink.update("solve", n, len(ids), f"person {tid} ({solver})")
            track = tracks.tracks[tid]
            if wham is not None:
                out[tid] = _solve_wham(track, cam, R, info, settings, wham, None if features is None else features[tid])
            else:
                out[tid] = _solve_one(solver, track, cam, R, tracks.fps, info, settings)
        return out, R

    # issue 27: a camera that may travel is solved along its travel first; the people's feet then
    # confirm it and give it metres, or the capture goes back to the camera as it only turns
    travelling = _travelling_camera(camera, settings)
    persons, cam_R = solve_people(travelling or camera)
    if travelling is not None:
        own_turn = camera.path_cam_R is None and camera.path_intrinsics is None   # the same rotations and lens
        camera, confirmed = _camera_in_metres(travelling, camera, persons, cam_R, tracks)
        if (confirmed and solver == "baseline") or not (confirmed or own_turn):
            persons, cam_R = solve_people(camera)   # the baseline's world path follows its cameras' centres
    else:
        camera = _translation_noted(camera, "imported" if camera.cam_position is not None else "none")
    if settings.hands:
        from .solvers.hands import attach_hands

        attach_hands(video_path, tracks, persons, settings, progress)
    sink.update("solve", len(ids), len(ids), "done")
    cam_position = _world_cam_position(camera)
    # issue 15: every solver's output goes through the world stage (gravity, one floor at y = 0,
    # whole-clip refinement); it turns the cameras with the world.
    from .world import WorldSettings, run_world
    from .world.footlock import FootLockSettings
    # the baseline's body is MediaPipe's, which leans away from a side camera (world/lean.py)
    world = run_world(persons, cam_R, cam_position, tracks, camera,
                      WorldSettings(refine=settings.refine, side_lean=_baseline_side_lean() if solver == "baseline" else None,
                                    foot_lock=FootLockSettings() if settings.foot_lock else None),
                      progress)
    persons, cam_R, cam_position = world.persons, world.cam_R, world.cam_position
    timestamps = getattr(info, "timestamps", None)
    if timestamps is not None and len(timestamps) != len(cam_R):
        timestamps = None  # unknown or partial timing: the contract's timestamps are optional
    return Results(fps=float(info.fps), n_frames=int(len(cam_R)), width=int(info.width), height=int(info.height),
                   intrinsics=np.asarray(camera.intrinsics, dtype=np.float32), cam_R=cam_R.astype(np.float32),
                   cam_angvel=np.asarray(camera.cam_angvel, dtype=np.float32), camera_source=camera.source,
                   cam_position=cam_position, timestamps=timestamps,
                   persons=persons, video_path=str(Path(video_path).resolve()),
                   start_frame=int(settings.frame_start), software=software_versions(),
                   info={"solver": solver, "settings": to_jsonable(settings.to_dict()),
                         "people": to_jsonable(_people_info(tracks, ids)),
                         "camera": to_jsonable(getattr(camera, "info", {}), 64),
                         "world": to_jsonable(world.info, 64)})


def _baseline_side_lean():
    """The world stage's lean correction for the baseline's body, its path rebuilt as the solver does."""
    from .solvers.baseline import BaselineSettings
    from .world.lean import SideLean

    return SideLean(path=BaselineSettings())


def _people_info(tracks, ids) -> dict:
    """What tracking saw and followed, and the bounds it worked within (results ``meta.info.people``)."""
    seen = dict(tracks.settings.get("people", {}))
    return {**seen, "solved": [int(i) for i in ids]}


def _translation_noted(camera, source: str, **found):
    """The camera with ``meta.info.camera.translation.source`` (and what else was found) set."""
    from dataclasses import replace

    info = dict(getattr(camera, "info", {}) or {})
    return replace(camera, info={**info, "translation": {**dict(info.get("translation") or {}), **found,
                                                         "source": source}})


def _travelling_camera(camera, settings: CaptureSettings):
    """The camera along its travelling alternative — the path's rotations and focal length, the
    path itself still without metres — or None (no alternative, an imported camera, travel off)."""
    from dataclasses import replace

    if camera.cam_position is not None or getattr(camera, "path_shape", None) is None or not settings.camera_travel:
        return None
    from .camera.motion import angvel_from_rotations

    R = camera.cam_R if camera.path_cam_R is None else np.asarray(camera.path_cam_R, np.float64)
    K = camera.intrinsics if camera.path_intrinsics is None else np.asarray(camera.path_intrinsics, np.float64)
    info = dict(camera.info)
    if not np.allclose(K, camera.intrinsics):   # the travel confirmed an estimate the rotation test could not
        info.update(focal_px=round(float(K[0, 0]), 2), focal_estimate_used=True, focal_source="estimated")
    return replace(camera, cam_R=R, cam_angvel=angvel_from_rotations(R, camera.fps), intrinsics=K, info=info)


def _camera_in_metres(travelling, turning, persons: dict, cam_R: np.ndarray, tracks):
    """(camera, confirmed): ``travelling`` with its path in metres when the people's planted feet
    confirm it (world/travel.py), else ``turning`` (the camera as it only turns)."""
    from dataclasses import replace

    from .world.travel import metric_scale

    shape = np.asarray(travelling.path_shape, np.float64)
    scale, found = metric_scale(persons, cam_R, shape @ FLIP_YZ.T, float(tracks.fps))
    if scale is None:
        return _translation_noted(turning, "none", **found), False
    source = ("colmap" if travelling.source == "colmap" else "footage") + "+people"
    return _translation_noted(replace(travelling, cam_position=scale * shape), source, **found), True


def _world_cam_position(camera) -> np.ndarray | None:
    """Camera centres in the results' y-up world, when the camera source knows them."""
    if getattr(camera, "cam_position", None) is None:
        return None
    return np.asarray(camera.cam_position, dtype=np.float64) @ FLIP_YZ.T


def _solve_one(solver: str, track, camera, cam_R, fps: float, info,
               settings: CaptureSettings = CaptureSettings()) -> PersonResult:
    """An open solver on one track (the open model — ``settings.open_model`` or the shipped one — or
    the baseline)."""
    height = settings.height_of(track.track_id)
    if solver == "open_wham":
        from .solvers.open_solver import OpenSolverSettings, scaled_to_height, solve_track_open

        person = solve_track_open(track, cam_R, camera.intrinsics, fps,
                                  cam_angvel=camera.cam_angvel, width=info.width, height=info.height,
                                  weights=settings.open_model or None,
                                  settings=OpenSolverSettings(device=settings.device))
        return person if height is None else scaled_to_height(person, height)
    from .solvers.baseline import BaselineSettings, solve_baseline

    baseline = BaselineSettings() if height is None else BaselineSettings(height=height)
    person = solve_baseline(track, cam_R, camera.intrinsics, fps, baseline, cam_position=_world_cam_position(camera))
    person.info.setdefault("height_source", "default" if height is None else "given")  # the solver says "estimated"
    return person


def _solve_wham(track, camera, cam_R, info, settings: CaptureSettings, wham, feats=None) -> PersonResult:
    """The official network: with HMR2.0 features and initialisation (``feats``, a
    TrackFeatures) when configured, otherwise keypoint-only with the baseline's first frame as
    the initial pose. ``wham`` = build_wham(...)."""
    import torch

    from .people.keypoints import network_inputs
    from .solvers.wham_solver import WhamSettings, solve_track_wham

    net, model, loaded = wham
    inputs = network_inputs(track, info.width, info.height)
    flip = True if settings.flip_test is None else settings.flip_test
    features = flipped = None
    models = settings.official_models()
    if feats is not None:
        features, init_pose, init_betas = feats.features, feats.init_pose, feats.init_betas
        flipped = {"img_features": feats.flipped_features}
        source = "hmr2"  # first-frame SMPL of HMR2.0, as the demo
    else:
        from .solvers.baseline import first_frame_pose

        init_pose = first_frame_pose(track, cam_R, camera.intrinsics, info.fps)
        init_betas = np.zeros(10, np.float32)
        source = "baseline first frame"
    with torch.inference_mode():
        person = solve_track_wham(net, model, inputs["x"], inputs["mask"], inputs["bbox"], track.frame_ids,
                                  camera.cam_angvel, camera.intrinsics, (info.width, info.height), init_pose,
                                  init_betas, img_features=features, flipped_inputs=flipped,
                                  settings=WhamSettings(flip_test=flip, device=settings.device),
                                  model_name=f"wham:{Path(settings.checkpoint).name}",
                                  weights_sha256=loaded.get("sha256", ""), track_id=track.track_id)
    person.info.update({"init": source, "keypoints": "vitpose-h" if models.vitpose else "mediapipe",
                        "features": "hmr2" if features is not None else "none",
                        "detector": "yolo" if models.yolo else "mediapipe+hog"})
    return person



@dataclass(frozen=True)
class Stage:
    """One stage of the capture: its name (also the CLI command), what it reads and what it makes.

    ``run(clip, *inputs, settings, progress, video)`` returns the stage's result object, which has
    ``save(path)``; ``load(path)`` reads such a file back. ``inputs`` name earlier stages' results.
    """

    name: str
    result: str                 # the name later stages and the capture's outputs use
    inputs: tuple[str, ...]
    run: object
    load: object


def _load_tracks(path):
    from .people.tracking import Tracks

    return Tracks.load(path)


def _load_camera(path):
    from .camera.motion import CameraMotion

    return CameraMotion.load(path)


def _load_results(path):
    from .io.results import load

    return load(path)


# The capture, in order: the CLI commands, the add-on's steps and batch are all built from this.
STAGES: tuple[Stage, ...] = (
    Stage("track", "tracks", (), run_tracking, _load_tracks),
    Stage("camera", "camera", ("tracks",), run_camera, _load_camera),
    Stage("solve", "results", ("tracks", "camera"), run_solve, _load_results),
)
STAGE_BY_NAME = {s.name: s for s in STAGES}


def run_stages(video_path, settings: CaptureSettings = CaptureSettings(), progress=None, stages=STAGES,
               done: dict | None = None) -> dict:
    """Run ``stages`` in order on one clip (probed once); returns {result name: object}.

    ``done`` holds results of earlier stages already at hand (e.g. loaded from their files)."""
    settings = settings.validated()
    video = probe_clip(video_path)
    out = dict(done or {})
    if _shares_decode(stages, settings, out, video):
        solve = any(s.name == "solve" for s in stages)
        out["tracks"], out["camera"] = _track_and_camera(video_path, settings, progress, video, solve=solve)
        stages = [s for s in stages if s.name not in ("track", "camera")]
    for stage in stages:
        out[stage.result] = stage.run(video_path, *(out.get(n) for n in stage.inputs), settings=settings,
                                      progress=progress, video=video)
    return out


RESOLVE_MARGIN = 15   # frames captured again on each side of a re-solved range (the world fit uses them)
RESOLVE_BLEND = 12     # frames over which the new pose blends in at each end (its path: 3× that)


def parse_frames(text: str, n_frames: int) -> tuple[int, int]:
    """'A-B' (video frames, inclusive) → (A, B), checked against the clip."""
    try:
        a, b = (int(v) for v in str(text).split("-", 1))
    except ValueError:
        raise InputError(f"frames must be a range like 60-120 (video frames, inclusive), got '{text}'") from None
    if not 0 <= a <= b < n_frames:
        raise InputError(f"frames {a}-{b} are not inside the clip's 0-{n_frames - 1}")
    if b - a + 1 < 2 * RESOLVE_BLEND + 1:
        raise InputError(f"a re-solved range needs at least {2 * RESOLVE_BLEND + 1} frames (it blends in over "
                         f"{RESOLVE_BLEND} at each end); {a}-{b} has {b - a + 1}")
    return a, b


def resolve(results, frames: str, settings: CaptureSettings, progress=None, video_path: str | None = None,
            pins=None):
    """Re-solve the video frames ``frames`` ('A-B') of a results object with ``settings`` and splice them
    in (``world/splice.py``): rows outside the range are the original's, bit for bit. ``pins`` (the
    pins file's JSON, ``world/pins.py``) are poses the new motion is pulled onto, checked before any
    work starts. Returns (new Results, info)."""
    from dataclasses import replace

    from .world.pins import check_pins, pin_person
    from .world.splice import splice

    clip = video_path or results.video_path
    if not clip:
        raise InputError("the results do not name their clip: give it (--clip)")
    a, b = parse_frames(frames, results.n_frames)
    pins = check_pins(pins, results, a, b)
    start, stop = max(0, a - RESOLVE_MARGIN), min(results.n_frames, b + RESOLVE_MARGIN + 1)
    window = replace(settings, frame_start=start, frame_stop=stop, person="all",
                     min_track_frames=min(settings.min_track_frames, max(5, (b - a + 1) // 2)))
    sub = run_stages(clip, window.validated(), progress)["results"]
    spliced, info = splice(results, sub, a, b, RESOLVE_MARGIN, RESOLVE_BLEND)
    if pins:
        centres = np.zeros((results.n_frames, 3)) if results.cam_position is None else results.cam_position
        persons = dict(spliced.persons)
        for tid, mine in pins.items():
            persons[tid], pinned = pin_person(persons[tid], mine, results.cam_R, centres, a, b)
            info.setdefault(str(tid), {"rows_replaced": 0})["pins"] = pinned
        spliced = replace(spliced, persons=persons)
    record = {"frames": [a, b], "margin": RESOLVE_MARGIN, "blend": RESOLVE_BLEND, "persons": info,
              "settings": to_jsonable(settings.to_dict())}
    spliced.info = dict(results.info, resolves=list(results.info.get("resolves", [])) + [record])
    return spliced, record


def capture(video_path, output_path, settings: CaptureSettings = CaptureSettings(), progress=None) -> Results:
    """Run every stage on one clip and write the results file (nothing is written on failure)."""
    results = run_stages(video_path, settings, progress)["results"]
    results.save(output_path)
    return results


def check_setup(settings: CaptureSettings = CaptureSettings()) -> list[SetupCheck]:
    """List what the engine finds and what is missing, with the fix for each."""
    checks = package_checks()
    if settings.smpl_dir:
        try:
            from .body import smpl as body_model

            path = body_model.find_smpl_model(settings.smpl_dir)
            body_model.load_regressors(settings.smpl_dir)
            checks.append(SetupCheck("SMPL model", True, str(path)))
        except WhamError as exc:
            checks.append(SetupCheck("SMPL model", False, str(exc),
                                     "put SMPL_NEUTRAL.pkl and J_regressor_wham.npy, J_regressor_feet.npy in the SMPL folder"))
    else:
        checks.append(SetupCheck("SMPL model", True, "not configured: the default skeleton and body are used"))
    if settings.checkpoint:
        ok = Path(settings.checkpoint).is_file()
        checks.append(SetupCheck("WHAM checkpoint", ok, settings.checkpoint if ok else f"not found: {settings.checkpoint}",
                                 "" if ok else "download wham_vit_w_3dpw.pth.tar from the WHAM authors and set its path"))
    checks.append(SetupCheck("default solver", True, default_solver()))
    if settings.device.startswith("cuda"):
        ok = False
        if importlib.util.find_spec("torch") is not None:
            import torch

            ok = torch.cuda.is_available()
        checks.append(SetupCheck("CUDA", ok, "available" if ok else "torch sees no CUDA device",
                                 "" if ok else "choose device CPU, or install a CUDA build of torch"))
    return checks
