"""Checks at the command-line boundary, before any work starts.

``cli.main`` calls :func:`check` once per command, right after parsing: every problem a user can
cause with options or paths is reported as one ``error:`` line before a clip is decoded, a model
is loaded or a file is written, and nothing (inputs, earlier outputs) is touched. The checks:

- numeric options in range (``--focal`` > 0, ``--fov`` in (0, 180), frame ranges, ...);
- every input file exists and is a file (folders for ``--smpl``);
- outputs are never one of the inputs (``track a.mp4 -o a.mp4``, ``bake r.npz --blend r.npz``),
  never an existing folder, never each other, and their folders are writable;
- clip size bounds: ``io.video.probe_video`` (``check_frame_size``), which every stage calls
  before it decodes a frame;
- ``solve``: the camera file's frame count agrees with the clip's frame range;
- weights and SMPL files: their *contents* (a safe look inside; a 62-byte pickle is not a
  checkpoint, a pickle that wants to run code is refused);
- results files: sizes from the ``.npz`` array headers (``io.npzfile.check_headers``).

:func:`install_warnings` makes Python warnings (``VideoWarning``, cache notes) print as one
``warning: ...`` line each.
"""
from __future__ import annotations

import importlib.util
import math
import os
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

from .errors import InputError, MissingAssetError


# --------------------------------------------------------------------------------------------
# warnings as one line
# --------------------------------------------------------------------------------------------

def install_warnings() -> None:
    """Print every warning as a single ``warning: <message>`` line on stderr."""
    def one_line(message, category, filename, lineno, line=None):
        text = " ".join(str(message).split())
        return f"warning: {text}\n"

    warnings.formatwarning = one_line


# --------------------------------------------------------------------------------------------
# the command checks
# --------------------------------------------------------------------------------------------

_INPUT_FILES = {  # args attribute -> what it is (for messages); folders are checked separately
    "clip": "clip", "tracks": "tracks file", "camera_file": "camera file", "results": "results file",
    "gyro": "gyro log", "camera_path": "camera file", "checkpoint": "WHAM checkpoint", "onnx_detector": "ONNX detector",
    "vitpose": "ViTPose checkpoint", "yolo": "YOLO weights", "hmr2": "HMR2 checkpoint",
}
_OUTPUTS = {"output": "-o/--output", "blend": "--blend", "fbx": "--fbx", "glb": "--glb", "chan": "--chan"}


def check(args) -> None:
    """Check a parsed command line (``argparse.Namespace`` of ``cli.build_parser``).

    Raises:
        WhamError: the first problem found, one line naming the option and the fix.
    """
    command = getattr(args, "command", "")
    if command == "check":  # `check` lists what is missing (an incomplete SMPL folder too);
        # only a checkpoint file given explicitly is looked into, so a 62-byte pickle is never "ok"
        if getattr(args, "checkpoint", "") and Path(args.checkpoint).is_file():
            check_checkpoint_contents(args.checkpoint)
        return
    check_numbers(args)
    if command == "batch":  # -o is a folder; the batch checks its clips folder and options itself
        check_folder_writable(args.output, "-o/--output")
        return
    inputs = check_inputs(args)
    check_outputs(args, inputs)
    cache = getattr(args, "cache", "")
    if cache:
        check_folder_writable(cache, "--cache")
    if command in ("solve", "capture", "bake"):
        check_model_files(args)
    if command == "solve":
        check_camera_file_matches_clip(args)
    if command in ("solve", "capture"):
        warn_ignored_options(args)
    if command in ("camera", "capture") and getattr(args, "gyro", ""):
        check_gyro_log(args.gyro, getattr(args, "gyro_units", "") or None,
                       getattr(args, "gyro_orientation", ""))
    if command == "bake":
        if not (getattr(args, "blend", "") or getattr(args, "fbx", "") or getattr(args, "glb", "")):
            raise InputError("nothing to write: give --blend, --fbx and/or --glb")
        check_results_file(args.results, getattr(args, "clip", ""), getattr(args, "smpl", ""))
    if command == "camera" and getattr(args, "tracks", ""):
        check_tracks_file(args.tracks)
    if command in ("solve", "follow"):
        check_tracks_file(args.tracks)


def check_numbers(args) -> None:
    """Numeric options: finite and in range."""
    def get(name):
        return getattr(args, name, None)

    def positive(name, flag):
        value = get(name)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise InputError(f"{flag} must be a positive number, got {value:g}")

    positive("focal", "--focal")
    positive("focal_mm", "--focal-mm")
    positive("sensor_mm", "--sensor-mm")
    fov = get("fov")
    if fov is not None and not (math.isfinite(fov) and 0 < fov < 180):
        raise InputError(f"--fov must be a horizontal field of view in degrees between 0 and 180 "
                             f"(exclusive), got {fov:g}")
    if (get("focal_mm") is None) != (get("sensor_mm") is None):
        raise InputError("--focal-mm and --sensor-mm go together (focal = focal_mm / sensor_mm × width)")
    offset = get("gyro_offset")
    if offset is not None and not math.isfinite(offset):
        raise InputError(f"--gyro-offset must be a finite number of seconds, got {offset}")
    start, stop, stride = get("start"), get("stop"), get("stride")
    if start is not None and start < 0:
        raise InputError(f"--start must be ≥ 0, got {start}")
    if stride is not None and stride < 1:
        raise InputError(f"--stride must be ≥ 1, got {stride}")
    if stop is not None and start is not None and stop <= start:
        raise InputError(f"--stop ({stop}) must be after --start ({start})")
    for name, flag in (("search_interval", "--search-interval"), ("min_track_frames", "--min-track-frames")):
        value = get(name)
        if value is not None and value < 1:
            raise InputError(f"{flag} must be ≥ 1, got {value}")


def check_inputs(args) -> dict[str, Path]:
    """Every given input file exists and is a file; returns ``{option: absolute path}``."""
    found = {}
    for name, what in _INPUT_FILES.items():
        value = getattr(args, name, "") or ""
        if not value:
            continue
        path = Path(value).expanduser()
        if not path.exists():
            raise MissingAssetError(f"{what} not found: {path}")
        if not path.is_file() and not (name == "camera_path" and path.is_dir()):  # a COLMAP model is a folder
            raise InputError(f"{what} {path} is not a file")
        if path.is_file():
            found[name] = path.resolve()
    smpl = getattr(args, "smpl", "") or ""
    if smpl:
        path = Path(smpl).expanduser()
        if not path.exists():
            raise MissingAssetError(f"SMPL model folder not found: {path}")
        found["smpl"] = path.resolve()
        if path.is_dir():
            for child in path.iterdir():
                if child.is_file():
                    found[f"smpl:{child.name}"] = child.resolve()
    return found


def check_outputs(args, inputs: dict[str, Path]) -> None:
    """Outputs never overwrite an input or each other, are not folders, and can be written."""
    seen: dict[Path, str] = {}
    for name, flag in _OUTPUTS.items():
        value = getattr(args, name, "") or ""
        if not value:
            continue
        path = Path(value).expanduser()
        resolved = path.resolve()
        for key, source in inputs.items():
            if resolved == source or (path.exists() and source.exists() and _same_file(path, source)):
                what = _INPUT_FILES.get(key.split(":")[0], "SMPL model file" if key.startswith("smpl") else key)
                raise InputError(f"{flag} {path} is the {what} given as input; writing it would "
                                     "destroy the input: choose another output path")
        if resolved in seen:
            raise InputError(f"{flag} and {seen[resolved]} are the same file {path}")
        seen[resolved] = flag
        if path.is_dir():
            raise InputError(f"{flag} {path} is a folder; give a file path")
        folder = path.parent if str(path.parent) else Path(".")
        check_folder_writable(folder, f"the folder of {flag}")
        if getattr(args, "command", "") == "bake" and not folder.is_dir():
            # Blender's writers do not create folders (core/bake_file refuses them too)
            raise InputError(f"the folder of {flag}: {folder.absolute()} does not exist; create it first")


def check_folder_writable(folder, what: str) -> None:
    """``folder`` is (or can be created as) a writable folder."""
    folder = Path(folder).expanduser().absolute()
    probe = folder
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise InputError(f"{what}: {probe} is a file, not a folder, so {folder} cannot be made")
    if not os.access(probe, os.W_OK | os.X_OK):
        missing = "" if probe == folder else f" (to create {folder})"
        raise InputError(f"{what}: the folder {probe} is not writable{missing}")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


# --------------------------------------------------------------------------------------------
# file contents
# --------------------------------------------------------------------------------------------

WHAM_NETWORK_TENSORS = 83  # io/checkpoint.py: the official Network's tensors, SMPL buffers aside


def check_checkpoint_contents(path) -> None:
    """A safe look inside a WHAM checkpoint: loaded weights-only (nothing in it runs), it must
    hold the official layout with the network's tensors — a 62-byte pickle is not a checkpoint."""
    from .io.checkpoint import SMPL_PREFIX, _state_dict_of, read_checkpoint

    obj = read_checkpoint(path)
    state = _state_dict_of(obj, Path(path))
    tensors = [k for k, v in state.items() if not str(k).startswith(SMPL_PREFIX)
               and hasattr(v, "shape") and hasattr(v, "dtype")]
    if len(tensors) != WHAM_NETWORK_TENSORS:
        raise InputError(f"{path} is not an official WHAM checkpoint: it holds {len(tensors)} "
                              f"network tensors, the WHAM network has {WHAM_NETWORK_TENSORS}")


def check_smpl_folder(folder) -> None:
    """The SMPL model in ``folder`` (or the file itself) loads with the safe loader."""
    from .body.smpl import find_smpl_model, load_smpl

    path = Path(folder)
    load_smpl(path if path.is_file() else find_smpl_model(path))


def check_model_files(args) -> None:
    """Weights' and SMPL files' contents, before any stage runs."""
    checkpoint = getattr(args, "checkpoint", "") or ""
    smpl = getattr(args, "smpl", "") or ""
    if checkpoint:
        check_checkpoint_contents(checkpoint)
    if smpl and (checkpoint or getattr(args, "command", "") == "bake"):  # else unused (a warning)
        check_smpl_folder(smpl)


def check_camera_file_matches_clip(args) -> None:
    """``solve``: the camera file covers exactly the clip's frames (it is estimated per video
    frame), read from the array header without loading it."""
    from .io.npzfile import npz_headers
    from .io.video import probe_video

    headers = npz_headers(args.camera_file, "camera file")
    if "cam_R" not in headers:
        raise InputError(f"{args.camera_file} is not a camera file (no cam_R array); make one with "
                             "`python -m wham_blender camera`")
    shape = headers["cam_R"][0]
    n_clip = probe_video(args.clip).n_frames
    if len(shape) != 3 or shape[0] != n_clip:
        frames = shape[0] if shape else "no"
        raise InputError(f"the camera file {args.camera_file} has {frames} frames but the clip "
                             f"{args.clip} has {n_clip}: it belongs to another clip; run `camera` on this one")


def warn_ignored_options(args) -> None:
    """Options that the chosen solver does not use get a warning line instead of silence."""
    if getattr(args, "smpl", "") and not getattr(args, "checkpoint", ""):
        solver = getattr(args, "solver", "") or "default (baseline)"
        warnings.warn(f"--smpl is used only with --checkpoint (the official WHAM solver); the {solver} "
                      "solver ignores it", UserWarning, stacklevel=2)
    if getattr(args, "hmr2", "") and not getattr(args, "checkpoint", ""):
        warnings.warn("--hmr2 is used only with --checkpoint (the official WHAM solver); it is ignored",
                      UserWarning, stacklevel=2)


FOREIGN_SUFFIXES = (".pkl", ".pt", ".pth")


def check_results_file(path, clip: str = "", smpl: str = "") -> None:
    """A results file (.npz: headers first, then the contract) or, for ``bake``, a WHAM demo
    ``wham_output.pkl`` / GVHMR ``hmr4d_results.pt`` read with the safe importers."""
    if Path(path).suffix.lower() in FOREIGN_SUFFIXES:
        from .solvers.foreign_results import load_foreign

        smpl_data = None
        if smpl:
            from .body.smpl import find_smpl_model, load_smpl

            folder = Path(smpl)
            smpl_data = load_smpl(folder if folder.is_file() else find_smpl_model(folder))
        load_foreign(path, video_path=clip or "", smpl=smpl_data)
        return
    from .io.results import load

    load(path)


def check_gyro_log(path, units=None, orientation: str = "") -> None:
    """The gyro log parses, with plausible values (before tracking, not after it)."""
    from .camera.gyro import load_gyro_log
    from .io.gyro_formats import check_orientation

    if orientation and orientation != "auto":
        check_orientation(orientation, "--gyro-orientation")
    load_gyro_log(path, units=units)


def check_tracks_file(path) -> None:
    from .people.tracking import Tracks

    Tracks.load(path)


# --- what the engine needs installed (no numpy here: this runs in a Python that may lack it) ----

INSTALL_COMMAND = 'blender -b --python-expr "import bpy; bpy.ops.wham.install_engine()"'


def setup_fix() -> str:
    """The one command that gives the engine its packages, true for this copy of the engine: a source
    checkout has scripts/setup.sh (it makes .venv); an installed extension has Install Engine (the
    same pinned set, from ``requirements/``, in the extension's own environment)."""
    root = Path(__file__).resolve().parents[1]
    if (root / "scripts" / "setup.sh").is_file():
        return f"run `bash {root / 'scripts' / 'setup.sh'}` and use {root / '.venv' / 'bin' / 'python'}"
    return f"run `{INSTALL_COMMAND}` (or Preferences → Add-ons → WHAM Capture → Install Engine)"


_DISTRIBUTIONS = {"cv2": "opencv-contrib-python-headless"}


def _version(module: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(_DISTRIBUTIONS.get(module, module))
    except metadata.PackageNotFoundError:
        return "version unknown"


@dataclass
class SetupCheck:
    """One line of "Check setup": what was looked for, whether it is there, and the fix."""

    name: str
    ok: bool
    detail: str
    fix: str = ""


def package_checks() -> list[SetupCheck]:
    """One line per package the engine imports: its version, or the one command that installs them."""
    checks = []
    for module, why in (("numpy", "arrays"), ("cv2", "video decoding (opencv-contrib-python-headless)"),
                        ("mediapipe", "people detection and keypoints"), ("torch", "the motion networks"),
                        ("pycolmap", "camera motion estimation"), ("scipy", "rotations and filters")):
        found = importlib.util.find_spec(module) is not None
        checks.append(SetupCheck(module, found, f"{_version(module)}, {why}" if found else
                                 f"{module} is not importable in {sys.executable}", "" if found else setup_fix()))
    return checks
