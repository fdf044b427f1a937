"""Command line: ``python -m wham_blender {track,camera,solve,capture,bake,check} ...``.

Every subcommand exits 0 on success and 1 with a one-line ``error: <reason>`` on stderr on any
failure a user can cause; ``--progress json`` streams JSON lines (stage, done, total, message,
eta) to stderr for the Blender add-on's subprocess mode. ``bake`` runs through bpy: it imports
the extension folder as the package ``wham_capture`` (as Blender does) and calls its core.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from pathlib import Path

from . import progress as progress_mod
from .errors import CancelledError, WhamError

REPO_ROOT = Path(__file__).resolve().parent.parent


def _add_capture_options(p: argparse.ArgumentParser, camera: bool = True, solve: bool = True) -> None:
    p.add_argument("--start", type=int, default=0, help="first video frame to use (default 0)")
    p.add_argument("--stop", type=int, default=None, help="stop before this video frame")
    p.add_argument("--stride", type=int, default=1, help="use every N-th frame (default 1)")
    p.add_argument("--cache", default="", help="cache folder for per-clip stage results")
    p.add_argument("--vitpose", default="", help="ViTPose-H checkpoint (vitpose-h-multi-coco.pth) for official keypoints")
    p.add_argument("--yolo", default="", help="YOLOv8 weights (.pt, needs ultralytics) for official person boxes")
    p.add_argument("--onnx-detector", default="", help="person detector exported to ONNX (YOLO-style outputs)")
    p.add_argument("--search-interval", type=int, default=10, help="look for new people every N frames (default 10)")
    p.add_argument("--fast", action="store_true", help="search for new people once a second and skip HOG")
    p.add_argument("--no-hog", action="store_true", help="do not use OpenCV's HOG people detector for proposals")
    p.add_argument("--min-track-frames", type=int, default=30, help="drop tracks shorter than this (WHAM: 30)")
    if camera:
        p.add_argument("--camera", default="auto", choices=("auto", "static", "footage", "gyro", "colmap"),
                       help="camera motion source (auto: gyro if --gyro is given, else footage)")
        p.add_argument("--gyro", default="", help="gyro log (.gcsv, Sensor Logger CSV, plain CSV, or camera file)")
        p.add_argument("--gyro-offset", type=float, default=None, help="gyro time offset in seconds (default: automatic sync)")
        p.add_argument("--gyro-orientation", default="", help="IMU-to-camera axis mapping, Gyroflow style (e.g. YxZ), or 'auto'")
        p.add_argument("--gyro-units", default="", choices=("", "rad/s", "deg/s"), help="rate units of a CSV log without them in its header")
        p.add_argument("--estimate-focal", action=argparse.BooleanOptionalAction, default=None,
                       help="self-calibrate the focal length from the footage's rotation (default: when no focal is "
                            "given, the camera turns and the estimate fits clearly better)")
        p.add_argument("--segment-people", action="store_true", help="also mask people with MediaPipe segmentation")
        p.add_argument("--focal", type=float, default=None, help="focal length in pixels")
        p.add_argument("--focal-mm", type=float, default=None, help="focal length in mm (needs --sensor-mm)")
        p.add_argument("--sensor-mm", type=float, default=None, help="sensor width in mm")
        p.add_argument("--fov", type=float, default=None, help="horizontal field of view in degrees")
    if solve:
        p.add_argument("--person", default="subject", help="'subject' (default), 'all', or track ids like 1,4")
        p.add_argument("--smpl", default="", help="SMPL model folder (SMPL_NEUTRAL.pkl + WHAM regressors)")
        p.add_argument("--checkpoint", default="", help="official WHAM checkpoint (.pth.tar); default: open model")
        p.add_argument("--solver", default="", choices=("", "baseline", "open_wham"),
                       help="open solver without a checkpoint (default: the benchmark's winner)")
        p.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
        p.add_argument("--no-flip-test", action="store_true", help="turn the flip test off for the WHAM checkpoint")
        p.add_argument("--refine", action=argparse.BooleanOptionalAction, default=True,
                       help="whole-clip refinement of the world motion (default on; gravity and floor always)")
        p.add_argument("--hmr2", default="", help="HMR2.0 checkpoint (hmr2a.ckpt) for image features and initialisation")
    p.add_argument("--progress", choices=("none", "json"), default="none", help="progress output on stderr")


def _settings(args):
    from .pipeline import CaptureSettings

    def get(name, default=None):
        return getattr(args, name, default)

    return CaptureSettings(
        camera=get("camera", "auto"), gyro_path=get("gyro", ""), gyro_offset=get("gyro_offset"),
        gyro_orientation=get("gyro_orientation", ""), gyro_units=get("gyro_units", ""),
        estimate_focal=get("estimate_focal"), refine=get("refine", True), segment_people=get("segment_people", False), person=get("person", "subject"),
        smpl_dir=get("smpl", ""), checkpoint=get("checkpoint", ""), solver=get("solver", ""), device=get("device", "cpu"),
        flip_test=False if get("no_flip_test", False) else None, focal_px=get("focal"),
        focal_mm=get("focal_mm"), sensor_mm=get("sensor_mm"), fov_deg=get("fov"),
        onnx_detector=get("onnx_detector", ""), min_track_frames=get("min_track_frames", 30),
        search_interval=max(get("search_interval", 10), 30 if get("fast", False) else 1),
        hog_proposals=not (get("no_hog", False) or get("fast", False)),
        hmr2_checkpoint=get("hmr2", ""), vitpose_checkpoint=get("vitpose", ""), yolo_weights=get("yolo", ""),
        frame_start=args.start, frame_stop=args.stop, stride=args.stride, cache_dir=args.cache,
    ).validated()


def _sink(args):
    return progress_mod.JsonLinesProgress(sys.stderr) if args.progress == "json" else None


def cmd_track(args) -> str:
    from .pipeline import run_tracking

    tracks = run_tracking(args.clip, _settings(args), _sink(args))
    tracks.save(args.output)
    return f"{len(tracks.tracks)} track(s) → {args.output}"


def cmd_camera(args) -> str:
    from .pipeline import run_camera

    tracks = None
    if args.tracks:
        from .people.tracking import Tracks

        tracks = Tracks.load(args.tracks)
    camera = run_camera(args.clip, tracks, _settings(args), _sink(args))
    camera.save(args.output)
    return f"camera ({camera.source}) → {args.output}" + _advice(camera.info)


def _advice(info: dict) -> str:
    """Warnings the camera stage left for the user (wrong focal length, a translating camera)."""
    from .world.focal import describe

    notes = [str(info[k]) for k in ("advice", "advice_focal") if info.get(k)]
    focal = describe(info)
    return (f", {focal}" if focal else "") + "".join(f"\nnote: {n}" for n in notes)


def cmd_solve(args) -> str:
    from .camera.motion import CameraMotion
    from .pipeline import run_solve
    from .people.tracking import Tracks

    results = run_solve(args.clip, Tracks.load(args.tracks), CameraMotion.load(args.camera_file),
                        _settings(args), _sink(args))
    results.save(args.output)
    return f"{len(results.persons)} person(s) → {args.output}"


def cmd_capture(args) -> str:
    from .pipeline import capture

    results = capture(args.clip, args.output, _settings(args), _sink(args))
    solver = results.info.get("solver", "?")
    return (f"{len(results.persons)} person(s), camera {results.camera_source}, solver {solver} → {args.output}"
            + _advice(results.info.get("camera", {})))


def cmd_check(args) -> str:
    from .pipeline import check_setup

    checks = check_setup(_settings(args))
    for c in checks:
        print(f"{'ok ' if c.ok else 'MISSING'} {c.name}: {c.detail}" + (f"  → {c.fix}" if c.fix and not c.ok else ""))
    if not all(c.ok for c in checks):
        raise WhamError("some parts are missing (see the list above)")
    return "setup complete"


def load_extension_package(name: str = "wham_capture"):
    """Import the extension folder (the repo root) as a package, as Blender does."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, REPO_ROOT / "__init__.py",
                                                  submodule_search_locations=[str(REPO_ROOT)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def cmd_bake(args) -> str:
    from .io.results import load

    load(args.results)  # validate the file before starting Blender-side work
    if not (args.blend or args.fbx or args.glb):
        raise WhamError("nothing to write: give --blend, --fbx and/or --glb")
    if importlib.util.find_spec("bpy") is None:
        raise WhamError("bake needs Blender's Python module: run it with the .venv (pip install bpy==5.0.1) or inside Blender")
    package = load_extension_package()
    bake_file = importlib.import_module(f"{package.__name__}.core.bake_file")
    bpy = importlib.import_module("bpy")
    # A command-line bake starts from an empty file, not Blender's default cube scene.
    bpy.ops.wm.read_factory_settings(use_empty=True)
    settings = bake_file.BakeSettings(root_mode=args.root_mode, with_mesh=not args.no_mesh,
                                      smpl_dir=args.smpl, clip_path=args.clip or "")
    capture = bake_file.bake_file(args.results, blend=args.blend, fbx=args.fbx, glb=args.glb,
                                  preset=args.preset, settings=settings, progress=_sink(args))
    outputs = ", ".join(p for p in (args.blend, args.fbx, args.glb) if p)
    return f"baked {len(capture.armature_names)} armature(s), frames {capture.frame_range[0]}–{capture.frame_range[1]} → {outputs}"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m wham_blender",
                                     description="WHAM Capture engine: world-grounded motion capture from video.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("track", help="detect and track people, write TRACKS.npz")
    p.add_argument("clip")
    p.add_argument("-o", "--output", required=True, help="tracks file to write (.npz)")
    _add_capture_options(p, camera=False, solve=False)
    p.set_defaults(func=cmd_track)

    p = sub.add_parser("camera", help="estimate camera rotation (footage or gyro), write CAMERA.npz")
    p.add_argument("clip")
    p.add_argument("-o", "--output", required=True, help="camera file to write (.npz)")
    p.add_argument("--tracks", default="", help="tracks file, to mask people out of the background")
    _add_capture_options(p, solve=False)
    p.set_defaults(func=cmd_camera)

    p = sub.add_parser("solve", help="solve motion from TRACKS.npz and CAMERA.npz, write RESULT.npz")
    p.add_argument("clip")
    p.add_argument("--tracks", required=True, help="tracks file from `track`")
    p.add_argument("--camera-file", required=True, help="camera file from `camera`")
    p.add_argument("-o", "--output", required=True, help="results file to write (.npz)")
    _add_capture_options(p, camera=False)
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("capture", help="all stages: clip → RESULT.npz")
    p.add_argument("clip")
    p.add_argument("-o", "--output", required=True, help="results file to write (.npz)")
    _add_capture_options(p)
    p.set_defaults(func=cmd_capture)

    p = sub.add_parser("bake", help="bake RESULT.npz into a Blender scene and export it (runs through bpy)")
    p.add_argument("results")
    p.add_argument("--blend", default="", help=".blend file to save")
    p.add_argument("--fbx", default="", help="FBX file to export")
    p.add_argument("--glb", default="", help="glTF binary file to export")
    p.add_argument("--preset", default="generic", choices=("unity", "unreal", "generic"), help="FBX export preset")
    p.add_argument("--root-mode", default="pelvis", choices=("pelvis", "root_bone"),
                   help="translation on the pelvis, or a ground 'root' bone for engine root motion")
    p.add_argument("--no-mesh", action="store_true", help="bake the armature without a body mesh")
    p.add_argument("--smpl", default="", help="SMPL model folder for the SMPL rest pose and mesh")
    p.add_argument("--clip", default="", help="clip for the camera background (default: the one in the results)")
    p.add_argument("--progress", choices=("none", "json"), default="none")
    p.set_defaults(func=cmd_bake)

    p = sub.add_parser("check", help="list what the engine finds and what is missing")
    p.add_argument("--smpl", default="")
    p.add_argument("--checkpoint", default="")
    p.add_argument("--device", default="cpu")
    p.set_defaults(func=cmd_check, start=0, stop=None, stride=1, cache="", progress="none")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        message = args.func(args)
    except CancelledError:
        print("error: cancelled", file=sys.stderr)
        return 130
    except (WhamError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        if getattr(args, "progress", "none") == "json":
            print(json.dumps({"event": "error", "message": str(exc)}), file=sys.stderr)
        return 1
    print(message)
    return 0
