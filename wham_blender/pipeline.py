"""The capture pipeline: clip → tracks → camera motion → solved motion → results file.

Each stage is a function that takes explicit settings and an optional progress sink and returns
a typed result, so the CLI, the Blender operators (in a worker thread or a subprocess) and the
tests call the same code. Stage modules are imported inside the functions: importing this module
is cheap and needs neither torch nor OpenCV.
"""
from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import progress as progress_mod
from .errors import InputError, MissingAssetError, WhamError
from .io.results import PersonResult, Results, software_versions, to_jsonable

CAMERA_MODES = ("auto", "static", "footage", "gyro", "colmap")
# WHAM's native world is the first camera frame (OpenCV, y down); the results world is y-up.
# Both differ by a rotation of π about x: p_yup = FLIP_YZ @ p_native.
FLIP_YZ = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class CaptureSettings:
    """Every choice a capture makes, with the defaults a user gets."""

    camera: str = "auto"            # auto: gyro if a log is given, else from footage (static detected)
    gyro_path: str = ""
    gyro_offset: float | None = None  # seconds added to the gyro clock; None = automatic sync
    gyro_orientation: str = ""      # Gyroflow IMU orientation string, e.g. "YxZ"; "" = from the log; "auto" = search
    gyro_units: str = ""            # "rad/s" or "deg/s" for CSV logs whose header does not say
    estimate_focal: bool | None = None  # self-calibrate the focal length: None = when clearly better (world/focal.py)
    refine: bool = True             # world stage: whole-clip refinement (world/refine.py); floor and gravity always
    segment_people: bool = False    # also mask people out of the background with MediaPipe segmentation
    person: str = "subject"         # "subject" (longest/largest track), "all", or ids "3" / "1,4"
    smpl_dir: str = ""              # folder with the SMPL neutral model and WHAM's regressors
    checkpoint: str = ""            # official WHAM checkpoint; "" = the open default model
    solver: str = ""                # without a checkpoint: "" = the default, "baseline" or "open_wham"
    hmr2_checkpoint: str = ""       # hmr2a.ckpt: image features + first-frame init (official path)
    vitpose_checkpoint: str = ""    # vitpose-h-multi-coco.pth: official 2D keypoints
    yolo_weights: str = ""          # yolov8x.pt: official person boxes (needs ultralytics)
    onnx_detector: str = ""         # a person detector exported to ONNX (see the front-end section)
    search_interval: int = 10       # look for new people every N frames (tracked people: every frame)
    hog_proposals: bool = True      # OpenCV's HOG people detector adds proposals to the search
    min_track_frames: int = 30      # WHAM drops shorter tracks
    device: str = "cpu"
    flip_test: bool | None = None   # None = on for the official checkpoint, off otherwise
    focal_px: float | None = None
    focal_mm: float | None = None
    sensor_mm: float | None = None
    fov_deg: float | None = None
    frame_start: int = 0
    frame_stop: int | None = None
    stride: int = 1
    cache_dir: str = ""

    def validated(self) -> "CaptureSettings":
        """Return self, or raise InputError naming the bad setting."""
        if self.camera not in CAMERA_MODES:
            raise InputError(f"camera mode '{self.camera}' is not one of {', '.join(CAMERA_MODES)}")
        if self.gyro_units not in ("", "rad/s", "deg/s"):
            raise InputError(f"gyro units must be 'rad/s' or 'deg/s', got '{self.gyro_units}'")
        if self.camera == "gyro" and not self.gyro_path:
            raise InputError("camera mode 'gyro' needs a gyro log (--gyro FILE)")
        if self.gyro_path and not Path(self.gyro_path).is_file():
            raise MissingAssetError(f"gyro log not found: {self.gyro_path}")
        if self.solver not in OPEN_SOLVERS:
            raise InputError(f"solver '{self.solver}' is not one of {', '.join(repr(x) for x in OPEN_SOLVERS)}")
        if self.solver == "open_wham" and not open_model_available():
            raise MissingAssetError("solver 'open_wham' needs wham_blender/models/open_wham.pt (shipped with the "
                                    "add-on; restore it from the repository)")
        if self.checkpoint and not Path(self.checkpoint).is_file():
            raise MissingAssetError(f"WHAM checkpoint not found: {self.checkpoint}")
        if self.checkpoint and not self.smpl_dir:
            raise InputError("the WHAM checkpoint needs the SMPL model folder (--smpl DIR)")
        self.official_models().check()
        if self.smpl_dir and not Path(self.smpl_dir).is_dir():
            raise MissingAssetError(f"SMPL model folder not found: {self.smpl_dir}")
        if self.onnx_detector and not Path(self.onnx_detector).is_file():
            raise MissingAssetError(f"ONNX detector not found: {self.onnx_detector}")
        if self.search_interval < 1 or self.min_track_frames < 1:
            raise InputError("search_interval and min_track_frames must be at least 1")
        if self.stride < 1 or self.frame_start < 0:
            raise InputError("frame_start must be ≥ 0 and stride ≥ 1")
        if self.frame_stop is not None and self.frame_stop <= self.frame_start:
            raise InputError(f"frame_stop ({self.frame_stop}) must be after frame_start ({self.frame_start})")
        parse_person(self.person)
        return self

    def official_models(self):
        """The user's official front-end files (see wham_blender/official_frontend.py)."""
        from .people.official import OfficialModels

        return OfficialModels(hmr2=self.hmr2_checkpoint, vitpose=self.vitpose_checkpoint, yolo=self.yolo_weights,
                              device=self.device)

    @property
    def official(self) -> bool:
        """True when the whole official path is configured (WHAM + HMR2.0 + ViTPose)."""
        return bool(self.checkpoint and self.hmr2_checkpoint and self.vitpose_checkpoint)


# File names the official releases use; a detector-models folder is searched for these.
MODEL_FILE_NAMES = {"hmr2": ("hmr2a.ckpt",), "vitpose": ("vitpose-h-multi-coco.pth", "vitpose-h-coco.pth"),
                    "yolo": ("yolov8x.pt", "yolov8l.pt", "yolov8m.pt")}


def models_in_folder(folder) -> dict[str, str]:
    """{'hmr2': path, 'vitpose': path, 'yolo': path} of the official files found in ``folder``."""
    found = {}
    if folder and Path(folder).is_dir():
        for role, names in MODEL_FILE_NAMES.items():
            for name in names:
                if (Path(folder) / name).is_file():
                    found[role] = str(Path(folder) / name)
                    break
    return found


def parse_person(person: str) -> str | tuple[int, ...]:
    """'subject' / 'all' stay as they are; '3' or '1,4' become a tuple of track ids."""
    person = str(person).strip()
    if person in ("subject", "all"):
        return person
    try:
        ids = tuple(int(p) for p in person.split(",") if p.strip())
    except ValueError:
        raise InputError(f"person must be 'subject', 'all' or track ids like '1,4', got '{person}'") from None
    if not ids:
        raise InputError("person: no track id given")
    return ids


def _check_clip(video_path) -> Path:
    path = Path(video_path)
    if not path.is_file():
        raise MissingAssetError(f"clip not found: {path}")
    return path


def run_tracking(video_path, settings: CaptureSettings = CaptureSettings(), progress=None):
    """Stage 1: detect and track people, with 2D keypoints (cached per clip and settings)."""
    _check_clip(video_path)
    from .people import tracking
    from .people.detection import DetectionSettings
    from .people.official import refine_keypoints_with_vitpose, yolo_proposer

    models = settings.official_models()
    detector = yolo_proposer(models)
    if detector is None and settings.onnx_detector:
        from .people.onnx_detector import OnnxPersonDetector

        detector = OnnxPersonDetector(settings.onnx_detector)
    detection = DetectionSettings(search_interval=settings.search_interval, hog_proposals=settings.hog_proposals)
    tracks = tracking.track_people(
        str(video_path), progress=progress, cache_dir=settings.cache_dir or None, detector=detector,
        settings=tracking.TrackingSettings(start=settings.frame_start, stop=settings.frame_stop, stride=settings.stride,
                                           min_track_frames=settings.min_track_frames, detection=detection))
    if models.vitpose:
        tracks = refine_keypoints_with_vitpose(str(video_path), tracks, models, progress)
    return tracks


def camera_intrinsics(width: int, height: int, settings: CaptureSettings) -> np.ndarray:
    """K from the user's focal length / FOV, or WHAM's default √(W²+H²)."""
    from .camera.intrinsics import intrinsics_matrix

    return intrinsics_matrix(width, height, focal_px=settings.focal_px, focal_mm=settings.focal_mm,
                             sensor_width_mm=settings.sensor_mm, fov_deg=settings.fov_deg)


def run_camera(video_path, tracks=None, settings: CaptureSettings = CaptureSettings(), progress=None):
    """Stage 2: camera rotation per frame (static / footage / gyro / colmap)."""
    _check_clip(video_path)
    from .camera import footage as camera_motion
    from .camera.intrinsics import intrinsics_matrix
    from .io.video import probe_video
    from .world.focal import camera_focal, record_focal

    info = probe_video(str(video_path))
    # issue 15: the focal length's source (given / file metadata / self-calibrated / default)
    focal_kw, focal_source, estimate, accept = camera_focal(video_path, info.width, info.height, settings)
    K = intrinsics_matrix(info.width, info.height, **focal_kw)
    footage_settings = camera_motion.FootageSettings(estimate_focal=estimate, focal_accept_ratio=accept,
                                                     segment_people=settings.segment_people)
    mode = settings.camera
    if mode == "auto" and settings.gyro_path:
        mode = "gyro"
    if mode == "gyro":
        from .camera import gyro

        log = gyro.load_gyro_log(settings.gyro_path, units=settings.gyro_units or None)
        footage = None
        if settings.gyro_offset is None or settings.gyro_orientation == "auto":
            # automatic sync (and the axis-mapping search) compare with the footage's rotation rate
            footage = camera_motion.estimate_camera(str(video_path), intrinsics=K, tracks=tracks, method="footage",
                                                    progress=progress, settings=footage_settings)
        motion = gyro.camera_from_gyro(log, info, info.fps, orientation=settings.gyro_orientation or None,
                                       offset=settings.gyro_offset, footage_motion=footage, intrinsics=K)
        record_focal(motion, focal_source)
        return motion
    motion = camera_motion.estimate_camera(str(video_path), intrinsics=K, tracks=tracks, method=mode,
                                           progress=progress, settings=footage_settings)
    record_focal(motion, focal_source)
    return motion


def select_track_ids(tracks, person) -> list[int]:
    """Track ids to solve for the `person` setting; clear error for unknown ids."""
    choice = parse_person(person)
    available = sorted(tracks.tracks)
    if not available:
        raise WhamError("no person was tracked in this clip (nobody visible for 30 frames or more)")
    if choice == "subject":
        return [tracks.subject_id()]
    if choice == "all":
        return available
    missing = [i for i in choice if i not in tracks.tracks]
    if missing:
        raise InputError(f"track id(s) {', '.join(map(str, missing))} not found; this clip has {', '.join(map(str, available))}")
    return list(choice)


def open_model_available() -> bool:
    """True when the shipped open WHAM weights and their solver are present."""
    return (importlib.util.find_spec(f"{__package__}.solvers.open_solver") is not None
            and (Path(__file__).parent / "models" / "open_wham.pt").is_file())


OPEN_SOLVERS = ("", "baseline", "open_wham")  # "" = default_solver()

# The accuracy benchmark (bench/accuracy.py, README) decides the default: the baseline wins on
# PA-MPJPE, MPJPE and WA-MPJPE100 against the open WHAM weights shipped so far.
_OPEN_MODEL_IS_DEFAULT = False


def default_solver() -> str:
    """Name of the solver used when no WHAM checkpoint is configured."""
    return "open_wham" if open_model_available() and _OPEN_MODEL_IS_DEFAULT else "baseline"


def run_solve(video_path, tracks, camera, settings: CaptureSettings = CaptureSettings(), progress=None) -> Results:
    """Stage 3: solve every selected track and assemble the results contract."""
    sink = progress_mod.ensure(progress)
    ids = select_track_ids(tracks, settings.person)
    info = tracks.video
    cam_R = np.einsum("tij,jk->tik", np.asarray(camera.cam_R, dtype=np.float64), FLIP_YZ)
    solver = "wham" if settings.checkpoint else (settings.solver or default_solver())
    persons: dict[int, PersonResult] = {}
    wham = features = None
    if solver == "wham":  # load the checkpoint and body model once per capture
        from .solvers.wham_solver import build_wham

        sink.update("solve", 0, len(ids), "loading the WHAM checkpoint")
        wham = build_wham(settings.checkpoint, settings.smpl_dir, settings.device)
        if settings.hmr2_checkpoint:  # one streamed pass over the clip for every selected person
            from .people.official import extract_features

            features = extract_features(str(video_path), tracks.select(ids), settings.official_models(), progress,
                                        cache_dir=settings.cache_dir or None)
    for n, tid in enumerate(ids):
        sink.update("solve", n, len(ids), f"person {tid} ({solver})")
        track = tracks.tracks[tid]
        if wham is not None:
            persons[tid] = _solve_wham(track, camera, cam_R, info, settings, wham,
                                       None if features is None else features[tid])
        else:
            persons[tid] = _solve_one(solver, track, camera, cam_R, tracks.fps, info)
    sink.update("solve", len(ids), len(ids), "done")
    cam_position = _world_cam_position(camera)
    # issue 15: every solver's output goes through the world stage (gravity, one floor at y = 0,
    # whole-clip refinement); it turns the cameras with the world.
    from .world import WorldSettings, run_world

    world = run_world(persons, cam_R, cam_position, tracks, camera, WorldSettings(refine=settings.refine), progress)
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
                   info={"solver": solver, "settings": _settings_dict(settings),
                         "camera": to_jsonable(getattr(camera, "info", {}), 64), "world": to_jsonable(world.info, 64)})


def _world_cam_position(camera) -> np.ndarray | None:
    """Camera centres in the results' y-up world, when the camera source knows them."""
    if getattr(camera, "cam_position", None) is None:
        return None
    return np.asarray(camera.cam_position, dtype=np.float64) @ FLIP_YZ.T


def _solve_one(solver: str, track, camera, cam_R, fps: float, info) -> PersonResult:
    """An open solver on one track (the default model or the baseline)."""
    if solver == "open_wham":
        from .solvers.open_solver import solve_track_open

        return solve_track_open(track, cam_R, camera.intrinsics, fps,
                                cam_angvel=camera.cam_angvel, width=info.width, height=info.height)
    from .solvers.baseline import solve_baseline

    return solve_baseline(track, cam_R, camera.intrinsics, fps, cam_position=_world_cam_position(camera))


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
        from .solvers.baseline import solve_baseline

        init_pose = solve_baseline(track, cam_R, camera.intrinsics, info.fps).pose_cam[0]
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


def _settings_dict(settings: CaptureSettings) -> dict:
    return to_jsonable({k: getattr(settings, k) for k in settings.__dataclass_fields__})


def capture(video_path, output_path, settings: CaptureSettings = CaptureSettings(), progress=None) -> Results:
    """Run every stage on one clip and write the results file (nothing is written on failure)."""
    settings = settings.validated()
    _check_clip(video_path)
    tracks = run_tracking(video_path, settings, progress)
    camera = run_camera(video_path, tracks, settings, progress)
    results = run_solve(video_path, tracks, camera, settings, progress)
    results.save(output_path)
    return results


@dataclass
class SetupCheck:
    """One line of "Check setup": what was looked for, whether it is there, and the fix."""

    name: str
    ok: bool
    detail: str
    fix: str = ""


def check_setup(settings: CaptureSettings = CaptureSettings()) -> list[SetupCheck]:
    """List what the engine finds and what is missing, with the fix for each."""
    checks = []
    for module, why in (("numpy", "arrays"), ("cv2", "video decoding (opencv-contrib-python-headless)"),
                        ("mediapipe", "people detection and keypoints"), ("torch", "the motion networks"),
                        ("pycolmap", "camera motion estimation"), ("scipy", "rotations and filters")):
        found = importlib.util.find_spec(module) is not None
        checks.append(SetupCheck(module, found, why if found else f"{module} is not importable here",
                                 "" if found else "run scripts/setup.sh and point Preferences → Engine Python at .venv/bin/python"))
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


def with_overrides(settings: CaptureSettings, **changes) -> CaptureSettings:
    """Copy of settings with some fields changed (unknown names raise TypeError)."""
    return replace(settings, **changes)
