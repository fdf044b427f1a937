"""One settings object for a capture and ONE flag table that builds both the CLI parser and the argv
of an engine subprocess.

``CaptureSettings`` holds every choice a capture makes, with the defaults a user gets; the CLI, the
Blender operators (in a worker thread or an engine subprocess) and batch all build one and hand it
to ``pipeline``. ``FLAGS`` says, per field, which command-line flag sets it and which stages read
it: ``add_flags(parser, stage)`` adds them to an argparse parser, ``settings_from_args(args)`` turns
the parsed flags back into settings, and ``to_argv(settings, stage)`` writes the flags a subprocess
needs to rebuild the same settings. A new option is one field and one ``Flag`` row.
"""
from __future__ import annotations

import argparse
import importlib.util
from dataclasses import dataclass, fields, replace
from pathlib import Path

from .errors import InputError, MissingAssetError

CAMERA_MODES = ("auto", "static", "footage", "gyro", "colmap", "import")
OPEN_SOLVERS = ("", "baseline", "open_wham")
HAND_MODELS = ("lite", "full")  # "" = pipeline.default_solver()
MODELS_DIR = Path(__file__).resolve().parent / "models"
# File names the official releases use; a detector-models folder is searched for these.
MODEL_FILE_NAMES = {"hmr2": ("hmr2a.ckpt",), "vitpose": ("vitpose-h-multi-coco.pth", "vitpose-h-coco.pth"),
                    "yolo": ("yolov8x.pt", "yolov8l.pt", "yolov8m.pt")}


@dataclass(frozen=True)
class CaptureSettings:
    """Every choice a capture makes, with the defaults a user gets."""

    camera: str = "auto"            # auto: gyro if a log is given, else from footage (static detected);
                                    # import: a camera solved elsewhere (camera_path, a .chan file)
    camera_path: str = ""           # the solved camera of --camera import: a .chan file or a COLMAP model folder
    camera_scale: float = 1.0       # metres per unit of an imported COLMAP model (COLMAP has no scale)
    gyro_path: str = ""
    gyro_offset: float | None = None  # seconds added to the gyro clock; None = automatic sync
    gyro_orientation: str = ""      # Gyroflow IMU orientation string, e.g. "YxZ"; "" = from the log; "auto" = search
    gyro_units: str = ""            # "rad/s" or "deg/s" for CSV logs whose header does not say
    estimate_focal: bool | None = None  # self-calibrate the focal length: None = when clearly better (world/focal.py)
    refine: bool = True             # world stage: whole-clip refinement (world/refine.py); floor and gravity always
    foot_lock: bool = True          # world stage: planted feet held on their footprints by leg IK (world/footlock.py)
    segment_people: bool = False    # also mask people out of the background with MediaPipe segmentation
    camera_travel: bool = True      # the camera's own path from the footage (camera/translation.py), in
                                    # metres from the people (world/travel.py); off: the camera only turns
    person: str = "subject"         # "subject" (longest/largest track), "all", or ids "3" / "1,4"
    height: str = ""                # the actors' standing heights in metres: "1.62" for everyone solved, or
                                    # per track "0:1.62,3:1.85"; "" = unknown (solved from the clip: near 1.70 m)
    smpl_dir: str = ""              # folder with the SMPL neutral model and WHAM's regressors
    checkpoint: str = ""            # official WHAM checkpoint; "" = the open default model
    solver: str = ""                # without a checkpoint: "" = the default, "baseline" or "open_wham"
    open_model: str = ""            # trained open-WHAM weights (MODEL.pt + MODEL.json); "" = the shipped ones
    hmr2_checkpoint: str = ""       # hmr2a.ckpt: image features + first-frame init (official path)
    vitpose_checkpoint: str = ""    # vitpose-h-multi-coco.pth: official 2D keypoints
    yolo_weights: str = ""          # yolov8x.pt: official person boxes (needs ultralytics)
    onnx_detector: str = ""         # a person detector exported to ONNX (see docs/stage-people.md)
    search_interval: int = 10       # look for new people every N frames (tracked people: every frame)
    hog_proposals: bool = True      # OpenCV's HOG people detector adds proposals to the search
    min_track_frames: int = 30      # WHAM drops shorter tracks
    max_people: int = 0             # people followed in full at once; 0 = for the selection (followed_cap)
    min_person_height: float = 0.1  # people shorter than this fraction of the frame height are not followed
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
    hands: bool = True              # hand keypoints and finger rotations (wham_blender/solvers/hands.py)
    hand_model: str = "lite"        # MediaPipe hand models bundled in the wheel: "lite" or "full" (docs/hands.md)
    hand_stride: int = 1            # find each hand on every N-th frame and interpolate (2: half the cost)

    def validated(self) -> "CaptureSettings":
        """Return self, or raise InputError / MissingAssetError naming the bad setting."""
        if self.camera not in CAMERA_MODES:
            raise InputError(f"camera mode '{self.camera}' is not one of {', '.join(CAMERA_MODES)}")
        if self.gyro_units not in ("", "rad/s", "deg/s"):
            raise InputError(f"gyro units must be 'rad/s' or 'deg/s', got '{self.gyro_units}'")
        if self.camera == "import" and not self.camera_path:
            raise InputError("camera mode 'import' needs the solved camera (--camera-path FILE.chan)")
        if self.camera_path and not Path(self.camera_path).exists():
            raise MissingAssetError(f"camera file not found: {self.camera_path}")
        if not self.camera_scale > 0:
            raise InputError(f"camera_scale must be a positive number of metres per model unit, got {self.camera_scale}")
        if self.camera_path and self.camera != "import":
            raise InputError("--camera-path is the solved camera of --camera import; give both")
        if self.camera == "gyro" and not self.gyro_path:
            raise InputError("camera mode 'gyro' needs a gyro log (--gyro FILE)")
        if self.gyro_path and not Path(self.gyro_path).is_file():
            raise MissingAssetError(f"gyro log not found: {self.gyro_path}")
        if self.solver not in OPEN_SOLVERS:
            raise InputError(f"solver '{self.solver}' is not one of {', '.join(repr(x) for x in OPEN_SOLVERS)}")
        if self.solver == "open_wham" and not self.open_model and not open_model_available():
            raise MissingAssetError("solver 'open_wham' needs wham_blender/models/open_wham.pt (shipped with the "
                                    "add-on; restore it from the repository)")
        if self.open_model:
            if not Path(self.open_model).is_file():
                raise MissingAssetError(f"open WHAM model not found: {self.open_model}")
            if not Path(self.open_model).with_suffix(".json").is_file():
                raise MissingAssetError(f"open WHAM model {self.open_model} has no "
                                        f"{Path(self.open_model).with_suffix('.json').name} next to it "
                                        f"(`python -m wham_blender train` writes both)")
            if self.solver == "baseline":
                raise InputError("--model picks open WHAM weights; it cannot be used with --solver baseline")
        if self.checkpoint and not Path(self.checkpoint).is_file():
            raise MissingAssetError(f"WHAM checkpoint not found: {self.checkpoint}")
        if self.checkpoint and not self.smpl_dir:
            raise InputError("the WHAM checkpoint needs the SMPL model folder (--smpl DIR)")
        self.official_models().check()
        if self.smpl_dir and not Path(self.smpl_dir).is_dir():
            raise MissingAssetError(f"SMPL model folder not found: {self.smpl_dir}")
        if self.onnx_detector and not Path(self.onnx_detector).is_file():
            raise MissingAssetError(f"ONNX detector not found: {self.onnx_detector}")
        if self.max_people < 0:
            raise InputError(f"max_people must be 0 (for the selection) or at least 1, got {self.max_people}")
        if not 0.0 <= self.min_person_height < 1.0:
            raise InputError(f"min_person_height is a fraction of the frame height in [0, 1), got {self.min_person_height}")
        if self.search_interval < 1 or self.min_track_frames < 1:
            raise InputError("search_interval and min_track_frames must be at least 1")
        if self.hand_stride < 1:
            raise InputError(f"hand_stride must be at least 1, got {self.hand_stride}")
        if self.stride < 1 or self.frame_start < 0:
            raise InputError("frame_start must be ≥ 0 and stride ≥ 1")
        if self.frame_stop is not None and self.frame_stop <= self.frame_start:
            raise InputError(f"frame_stop ({self.frame_stop}) must be after frame_start ({self.frame_start})")
        if self.hand_model not in HAND_MODELS:
            raise InputError(f"hand model '{self.hand_model}' is not one of {', '.join(HAND_MODELS)}")
        parse_person(self.person)
        parse_height(self.height)
        return self

    def height_of(self, track_id: int) -> float | None:
        """The given standing height of track ``track_id`` in metres, or None when not given."""
        heights = parse_height(self.height)
        return heights.get(int(track_id), heights.get(-1))

    def followed_cap(self) -> int:
        """How many people are followed in full at once: ``max_people``, or 8 for ``person='all'``
        and 3 otherwise (the subject and two others passing close by). Track ids name the tracks
        of a run with the subject's cap, so ``--person 1,4`` tracks with that same cap: the ids it
        names stay the ones the user saw (and the cached tracks are reused)."""
        if self.max_people:
            return int(self.max_people)
        return 8 if parse_person(self.person) == "all" else 3

    def official_models(self):
        """The user's official front-end files (see wham_blender/people/official.py)."""
        from .people.official import OfficialModels

        return OfficialModels(hmr2=self.hmr2_checkpoint, vitpose=self.vitpose_checkpoint, yolo=self.yolo_weights,
                              device=self.device)

    @property
    def official(self) -> bool:
        """True when the whole official path is configured (WHAM + HMR2.0 + ViTPose)."""
        return bool(self.checkpoint and self.hmr2_checkpoint and self.vitpose_checkpoint)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def with_overrides(settings: CaptureSettings, **changes) -> CaptureSettings:
    """Copy of settings with some fields changed (unknown names raise TypeError)."""
    return replace(settings, **changes)


def open_model_available() -> bool:
    """True when the shipped open WHAM weights and their solver are present."""
    return (importlib.util.find_spec(f"{__package__}.solvers.open_solver") is not None
            and (MODELS_DIR / "open_wham.pt").is_file())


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


def parse_height(height: str) -> dict[int, float]:
    """'1.62' → {-1: 1.62} (everyone); '0:1.62,3:1.85' → {0: 1.62, 3: 1.85}; '' → {}. Heights 0.5–2.5 m."""
    text = str(height or "").strip()
    if not text:
        return {}
    out = {}
    for part in text.split(","):
        key, _, value = part.rpartition(":")
        try:
            tid, metres = (int(key) if key.strip() else -1), float(value)
        except ValueError:
            raise InputError(f"height must be metres like 1.62, or per track like 0:1.62,3:1.85; got '{height}'") from None
        if not 0.5 <= metres <= 2.5:
            raise InputError(f"height {metres:g} m is not a person's standing height (0.5–2.5 m)")
        out[tid] = metres
    return out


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


# --- the flag table ----------------------------------------------------------------------------

TRACK, CAMERA, SOLVE = "track", "camera", "solve"
STAGE_NAMES = (TRACK, CAMERA, SOLVE)
ALL = frozenset(STAGE_NAMES)


@dataclass(frozen=True)
class Flag:
    """One command-line flag of a CaptureSettings field.

    ``stages``: the stages that read the field (a command gets the flags of the stages it runs).
    ``kind``: "value" (``--flag VALUE``), "true" (``--flag`` sets True), "false" (``--flag`` sets
    False), "bool" (``--flag`` / ``--no-flag``, the field's default when neither is given), or
    "alias" (a shorthand that sets other fields, see ``_ALIASES``; never written).
    """

    flag: str
    field: str
    stages: frozenset
    help: str
    type: type = str
    choices: tuple = ()
    kind: str = "value"


FLAGS: tuple[Flag, ...] = (
    Flag("--start", "frame_start", ALL, "first video frame to use (default 0)", int),
    Flag("--stop", "frame_stop", ALL, "stop before this video frame", int),
    Flag("--stride", "stride", ALL, "use every N-th frame (default 1)", int),
    Flag("--cache", "cache_dir", ALL, "cache folder for per-clip stage results"),
    Flag("--vitpose", "vitpose_checkpoint", frozenset({TRACK, SOLVE}),
         "ViTPose-H checkpoint (vitpose-h-multi-coco.pth) for official keypoints"),
    Flag("--yolo", "yolo_weights", frozenset({TRACK, SOLVE}), "YOLOv8 weights (.pt, needs ultralytics) for official person boxes"),
    Flag("--onnx-detector", "onnx_detector", frozenset({TRACK}), "person detector exported to ONNX (YOLO-style outputs)"),
    Flag("--search-interval", "search_interval", frozenset({TRACK}), "look for new people every N frames (default 10)", int),
    Flag("--fast", "search_interval", frozenset({TRACK}), "search for new people once a second and skip HOG", kind="alias"),
    Flag("--no-hog", "hog_proposals", frozenset({TRACK}), "do not use OpenCV's HOG people detector for proposals", kind="false"),
    Flag("--min-track-frames", "min_track_frames", frozenset({TRACK}), "drop tracks shorter than this (WHAM: 30)", int),
    Flag("--max-people", "max_people", frozenset({TRACK}), "follow at most N people in full at once (default 0: "
         "8 for --person all, 3 otherwise); everyone else is tracked by their boxes only", int),
    Flag("--min-person-height", "min_person_height", frozenset({TRACK}),
         "do not follow people shorter than this fraction of the frame height (default 0.1)", float),
    Flag("--camera", "camera", frozenset({CAMERA}), "camera motion source (auto: gyro if --gyro is given, else footage)",
         choices=CAMERA_MODES),
    Flag("--camera-path", "camera_path", frozenset({CAMERA}), "the solved camera for --camera import: a Nuke-style "
         ".chan file (frame tx ty tz rx ry rz [vfov]; y-up metres, degrees, ZXY) or a COLMAP model folder "
         "(docs/stage-camera.md)"),
    Flag("--camera-scale", "camera_scale", frozenset({CAMERA}), "metres per unit of an imported COLMAP model "
         "(default 1: the model is in metres)", float),
    Flag("--gyro", "gyro_path", frozenset({CAMERA}), "gyro log (.gcsv, Sensor Logger CSV, plain CSV, or camera file)"),
    Flag("--gyro-offset", "gyro_offset", frozenset({CAMERA}), "gyro time offset in seconds (default: automatic sync)", float),
    Flag("--gyro-orientation", "gyro_orientation", frozenset({CAMERA}),
         "IMU-to-camera axis mapping, Gyroflow style (e.g. YxZ), or 'auto'"),
    Flag("--gyro-units", "gyro_units", frozenset({CAMERA}), "rate units of a CSV log without them in its header",
         choices=("", "rad/s", "deg/s")),
    Flag("--estimate-focal", "estimate_focal", frozenset({CAMERA}),
         "self-calibrate the focal length from the footage's rotation (default: when no focal is given, the camera "
         "turns and the estimate fits clearly better)", kind="bool"),
    Flag("--camera-travel", "camera_travel", frozenset({CAMERA}), "the camera's own path from the footage, in metres "
         "from the people's planted feet (default on; off: the camera only turns, as on a tripod)", kind="bool"),
    Flag("--segment-people", "segment_people", frozenset({CAMERA}), "also mask people with MediaPipe segmentation", kind="true"),
    Flag("--focal", "focal_px", frozenset({CAMERA}), "focal length in pixels", float),
    Flag("--focal-mm", "focal_mm", frozenset({CAMERA}), "focal length in mm (needs --sensor-mm)", float),
    Flag("--sensor-mm", "sensor_mm", frozenset({CAMERA}), "sensor width in mm", float),
    Flag("--fov", "fov_deg", frozenset({CAMERA}), "horizontal field of view in degrees", float),
    Flag("--person", "person", frozenset({TRACK, SOLVE}), "'subject' (default), 'all', or track ids like 1,4 "
         "(also sets how many people tracking follows in full, see --max-people)"),
    Flag("--height", "height", frozenset({SOLVE}), "the actors' standing heights in metres: 1.62 for everyone, or per "
         "track 0:1.62,3:1.85 (default: solved from the clip, which keeps it near 1.70 m: one view shows no "
         "stature); fixes the scale, hence the depth and the world path"),
    Flag("--smpl", "smpl_dir", frozenset({SOLVE}), "SMPL model folder (SMPL_NEUTRAL.pkl + WHAM regressors)"),
    Flag("--checkpoint", "checkpoint", frozenset({SOLVE}), "official WHAM checkpoint (.pth.tar); default: open model"),
    Flag("--solver", "solver", frozenset({SOLVE}), "open solver without a checkpoint (default: the benchmark's winner)",
         choices=OPEN_SOLVERS),
    Flag("--model", "open_model", frozenset({SOLVE}),
         "trained open WHAM weights (MODEL.pt from `train`, MODEL.json next to it); implies --solver open_wham"),
    Flag("--device", "device", frozenset({SOLVE}), "torch device, e.g. cpu or cuda"),
    Flag("--no-flip-test", "flip_test", frozenset({SOLVE}), "turn the flip test off for the WHAM checkpoint", kind="false"),
    Flag("--refine", "refine", frozenset({SOLVE}), "whole-clip refinement of the world motion (default on; gravity and "
         "floor always)", kind="bool"),
    Flag("--foot-lock", "foot_lock", frozenset({SOLVE}), "hold planted feet exactly still by leg IK after the world "
         "stage (default on)", kind="bool"),
    Flag("--no-hands", "hands", frozenset({SOLVE}), "do not find hands or solve finger rotations", kind="false"),
    Flag("--hand-model", "hand_model", frozenset({SOLVE}), "MediaPipe hand models: lite (default, half the cost) or full",
         choices=HAND_MODELS),
    Flag("--hand-stride", "hand_stride", frozenset({SOLVE}), "find each hand on every N-th frame and interpolate (default 1)",
         int),
    Flag("--hmr2", "hmr2_checkpoint", frozenset({SOLVE}), "HMR2.0 checkpoint (hmr2a.ckpt) for image features and initialisation"),
)
_DEFAULTS = CaptureSettings()
# "--fast" = search once a second (every 30 frames at least) and no HOG proposals.
_ALIASES = {"--fast": lambda values: dict(values, search_interval=max(values["search_interval"], 30),
                                          hog_proposals=False)}


def _dest(flag: Flag) -> str:
    return flag.flag.lstrip("-").replace("-", "_")


def flags_for(stages) -> list[Flag]:
    """The flags a command needs that runs ``stages`` (names from STAGE_NAMES)."""
    wanted = frozenset(stages)
    return [f for f in FLAGS if f.stages & wanted]


def add_flags(parser: argparse.ArgumentParser, stages) -> None:
    """Add the flags of ``stages`` to ``parser`` (defaults come from CaptureSettings)."""
    for f in flags_for(stages):
        default = getattr(_DEFAULTS, f.field)
        if f.kind == "value":
            parser.add_argument(f.flag, dest=_dest(f), type=f.type, default=default, help=f.help,
                                **({"choices": f.choices} if f.choices else {}))
        elif f.kind == "bool":
            parser.add_argument(f.flag, dest=_dest(f), action=argparse.BooleanOptionalAction, default=default,
                                help=f.help)
        else:
            parser.add_argument(f.flag, dest=_dest(f), action="store_true", help=f.help)


def settings_from_args(args) -> CaptureSettings:
    """CaptureSettings from parsed flags (fields a command has no flag for keep their defaults)."""
    values = _DEFAULTS.to_dict()
    aliases = []
    for f in FLAGS:
        if not hasattr(args, _dest(f)):
            continue
        given = getattr(args, _dest(f))
        if f.kind in ("value", "bool"):
            values[f.field] = given
        elif f.kind == "true" and given:
            values[f.field] = True
        elif f.kind == "false" and given:
            values[f.field] = False
        elif f.kind == "alias" and given:
            aliases.append(f.flag)
    for name in aliases:
        values = _ALIASES[name](values)
    return CaptureSettings(**values).validated()


def settings_over(base: dict, args) -> CaptureSettings:
    """``base`` (e.g. the settings a results file records) with the flags the command line set to
    something other than their default (``resolve``: options not given keep the capture's own)."""
    return merged_settings(base, settings_from_args(args))


def merged_settings(base: dict, given: CaptureSettings) -> CaptureSettings:
    """``base`` (a settings dict, e.g. a results file's) with every field of ``given`` that is not its
    default (the CLI's flags, the add-on's panels); unknown keys of ``base`` are dropped."""
    names = {f.name for f in fields(CaptureSettings)}
    values = {k: v for k, v in dict(base or {}).items() if k in names}
    values.update({k: v for k, v in given.to_dict().items() if v != getattr(_DEFAULTS, k)})
    try:
        return CaptureSettings(**values).validated()
    except TypeError as exc:
        raise InputError(f"the results file's settings cannot be read back ({exc})") from None


def to_argv(settings: CaptureSettings, stages) -> list[str]:
    """Flags that make ``settings_from_args`` rebuild ``settings`` in a command running ``stages``."""
    argv: list[str] = []
    for f in flags_for(stages):
        value, default = getattr(settings, f.field), getattr(_DEFAULTS, f.field)
        if f.kind == "alias" or value == default:
            continue
        if f.kind == "value":
            if value is not None:
                argv += [f.flag, str(value)]
        elif f.kind == "true" and value is True:
            argv.append(f.flag)
        elif f.kind == "bool" and value is not None:
            argv.append(f.flag if value else "--no-" + f.flag[2:])
        elif f.kind == "false" and value is False:
            argv.append(f.flag)
    return argv
