"""Command line: ``python -m wham_blender {track,camera,solve,capture,bake,retarget,batch,train,check} ...``.

The stage commands come from ``pipeline.STAGES`` and their options from the one flag table in
``settings.py`` (the add-on builds an engine subprocess's argv from the same table). Every
subcommand exits 0 on success and 1 with a one-line ``error: <reason>`` on stderr on any failure a
user can cause; ``--progress json`` streams JSON lines (stage, done, total, message, eta) to stderr
for the add-on's subprocess mode. ``bake`` runs through bpy via ``headless``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

from . import preflight
from . import progress as progress_mod
from . import settings as settings_mod
from .errors import CancelledError, WhamError

# Files a stage command reads, by the name of the earlier stage's result: (flag, help, required).
INPUT_FLAGS = {"tracks": ("--tracks", "tracks file from `track`"),
               "camera": ("--camera-file", "camera file from `camera`")}
STAGE_HELP = {"track": "detect and track people, write TRACKS.npz",
              "camera": "estimate camera rotation (footage or gyro), write CAMERA.npz",
              "solve": "solve motion from TRACKS.npz and CAMERA.npz, write RESULT.npz"}
OPTIONAL_INPUTS = {("camera", "tracks")}  # camera: the tracks only mask people out of the background


def _sink(args):
    """The command's progress sink, made once: JSON lines when asked (scripts and the add-on), a
    progress bar per stage when stderr is a terminal (not with ``--quiet``), else a silent sink
    that still times the stages for the summary line."""
    if getattr(args, "_sink_made", None) is None:
        if args.progress == "json":
            sink = progress_mod.JsonLinesProgress(sys.stderr)
        elif not getattr(args, "quiet", False) and getattr(args, "_terminal", sys.stderr.isatty()):
            sink = progress_mod.TerminalProgress(sys.stderr)
        else:
            sink = progress_mod.NullProgress()
        args._sink_made = sink
    return args._sink_made


def _advice(info: dict) -> str:
    """Warnings the camera stage left for the user (wrong focal length, a translating camera)."""
    from .world.focal import describe

    notes = [str(info[k]) for k in ("advice", "advice_focal") if info.get(k)]
    focal = describe(info)
    return (f", {focal}" if focal else "") + "".join(f"\nnote: {n}" for n in notes)


def _summary(name: str, result, output: str) -> str:
    if name == "tracks":
        people = result.settings.get("people", {})
        seen = f", {people['seen']} people seen at box level (`follow --seen ID` follows one in full)" \
            if people.get("seen") else ""
        return f"{len(result.tracks)} track(s){seen} → {output}"
    if name == "camera":
        return f"camera ({result.source}) → {output}" + _advice(result.info)
    solver = result.info.get("solver", "?")
    people = result.info.get("people", {})
    seen = f" of {people['seen']} seen" if people.get("seen") else ""
    return (f"{len(result.persons)} person(s){seen}, camera {result.camera_source}, solver {solver} → {output}"
            + _advice(result.info.get("camera", {})))


def cmd_stage(args) -> str:
    """One stage of ``pipeline.STAGES`` on a clip, its inputs read from the files given."""
    from . import pipeline

    stage = pipeline.STAGE_BY_NAME[args.command]
    done = {}
    for name in stage.inputs:
        path = getattr(args, INPUT_FLAGS[name][0].lstrip("-").replace("-", "_"))
        done[name] = pipeline.STAGE_BY_NAME[_producer(name)].load(path) if path else None
    result = pipeline.run_stages(args.clip, settings_mod.settings_from_args(args), _sink(args), (stage,), done)
    result[stage.result].save(args.output)
    return _summary(stage.result, result[stage.result], args.output) + _timing(args)


def _producer(result_name: str) -> str:
    from . import pipeline

    return next(s.name for s in pipeline.STAGES if s.result == result_name)


def cmd_capture(args) -> str:
    from .pipeline import capture

    results = capture(args.clip, args.output, settings_mod.settings_from_args(args), _sink(args))
    return _summary("results", results, args.output) + _timing(args)


def _timing(args) -> str:
    """`` in 13.2 s (track people 8.7 s, …)`` for the summary line."""
    sink = _sink(args)
    times = progress_mod.stage_times(sink)
    total = time.monotonic() - sink.started
    return f" in {total:.1f} s" + (f" ({times})" if times else "")


def cmd_follow(args) -> str:
    """A person seen at box level followed in full over their frames, added to the tracks file."""
    from .people.tracking import Tracks, follow_seen

    from dataclasses import replace

    tracks = Tracks.load(args.tracks)
    tracks.video = replace(tracks.video, path=str(args.clip))  # the clip as given (the file may have moved)
    updated, new_id = follow_seen(args.clip, tracks, args.seen, progress=_sink(args))
    updated.save(args.output)
    return f"seen person {args.seen} is track {new_id} ({len(updated.tracks[new_id])} frames) → {args.output}"


def cmd_export_camera(args) -> str:
    """The solved camera of a results file as a Nuke-style .chan file."""
    from .camera.chan import export_results_camera
    from .io.results import load

    results = load(args.results)
    export_results_camera(results, args.chan, args.world)
    return f"camera ({results.camera_source}, {results.n_frames} frames, {args.world} world) → {args.chan}"


def cmd_resolve(args) -> str:
    """Frames A-B of a results file solved again with the options given, spliced in."""
    from .io.results import load
    from .pipeline import resolve

    from .world.pins import load_pins

    results = load(args.results)
    pins = load_pins(args.pins) if args.pins else None
    settings = settings_mod.settings_over(results.info.get("settings", {}), args)
    new, record = resolve(results, args.frames, settings, _sink(args), video_path=args.clip or None, pins=pins)
    new.save(args.output)
    people = ", ".join(f"person {tid} ({p['rows_replaced']} rows)" for tid, p in record["persons"].items())
    return f"frames {record['frames'][0]}–{record['frames'][1]} solved again: {people} → {args.output}"


def cmd_check(args) -> str:
    from .pipeline import check_setup
    from .preflight import setup_fix

    checks = check_setup(settings_mod.settings_from_args(args))
    for c in checks:
        print(f"{'ok ' if c.ok else 'MISSING'} {c.name}: {c.detail}" + (f"  → {c.fix}" if c.fix and not c.ok else ""))
    if not all(c.ok for c in checks):
        missing = ", ".join(c.name for c in checks if not c.ok)
        packages = any(not c.ok and c.fix == setup_fix() for c in checks)
        raise WhamError(f"missing: {missing}" + (f"; to fix: {setup_fix()}" if packages else " (see the list above)"))
    return "setup complete"


def cmd_bake(args) -> str:
    from . import headless

    capture = headless.bake(args.results, blend=args.blend, fbx=args.fbx, glb=args.glb, preset=args.preset,
                            root_mode=args.root_mode, with_mesh=not args.no_mesh, smpl_dir=args.smpl,
                            with_hands=not args.no_hands, record_results=args.record_results,
                            clip=args.clip, progress=_sink(args))
    outputs = ", ".join(p for p in (args.blend, args.fbx, args.glb) if p)
    return (f"baked {len(capture.armature_names)} armature(s), frames {capture.frame_range[0]}–"
            f"{capture.frame_range[1]} → {outputs}")


def cmd_retarget(args) -> str:
    from . import headless

    result, written = headless.retarget(args.results, args.rig, armature_name=args.armature, bone_map=args.map,
                                        person_id=args.person, blend=args.blend, fbx=args.fbx, glb=args.glb,
                                        preset=args.preset, save_map=args.save_map)
    return (f"retargeted person {result.person_id} onto {result.armature_name} "
            f"(map {result.bone_map.name}, {len(result.bone_map.bones)} bones, leg scale {result.leg_scale:.3f}), "
            f"frames {result.frame_range[0]}–{result.frame_range[1]} → {', '.join(written)}")


def cmd_train(args) -> str:
    """Train or fine-tune the open WHAM on a BVH folder (imports the training package lazily: the
    capture path never loads it)."""
    try:
        from .training.library import train_library
    except ImportError as exc:  # the extension zip leaves the training package out
        raise WhamError(f"training is not part of this installation ({exc.name} is missing): run the command "
                        f"from a clone of the repository") from None
    meta = train_library(args.bvh, args.output, init=args.init or None, config=args.config or None,
                         steps=args.steps, batch=args.batch, seed=args.seed, device=args.device,
                         threads=args.threads, resume=args.resume, held_out=args.held_out,
                         name_map=args.name_map or None, progress=_sink(args))
    return (f"trained {meta['steps_done']} steps on {len(meta['train_clips'])} clip(s) → {args.output} "
            f"(use it with --model {args.output})")


def _progress_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--progress", choices=("none", "json"), default="none", help="progress output on stderr")
    p.add_argument("--verbose", action="store_true",
                   help="let MediaPipe, TFLite and absl print their own log lines (hidden by default)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary line (errors still print)")


def cmd_batch(args) -> str:
    from . import batch

    try:
        return batch.command(args)
    except KeyboardInterrupt:
        raise CancelledError("cancelled") from None


def build_parser() -> argparse.ArgumentParser:
    from .pipeline import STAGES

    parser = argparse.ArgumentParser(prog="python -m wham_blender",
                                     description="WHAM Capture engine: world-grounded motion capture from video.")
    sub = parser.add_subparsers(dest="command", required=True)
    for stage in STAGES:
        p = sub.add_parser(stage.name, help=STAGE_HELP[stage.name])
        p.add_argument("clip")
        for name in stage.inputs:
            flag, help_text = INPUT_FLAGS[name]
            required = (stage.name, name) not in OPTIONAL_INPUTS
            p.add_argument(flag, required=required, default="", help=help_text + ("" if required else " (optional)"))
        p.add_argument("-o", "--output", required=True, help=f"{stage.result} file to write (.npz)")
        settings_mod.add_flags(p, [stage.name])
        _progress_flag(p)
        p.set_defaults(func=cmd_stage)

    p = sub.add_parser("follow", help="follow in full a person tracking saw only at box level, add them to TRACKS.npz")
    p.add_argument("clip")
    p.add_argument("--tracks", required=True, help="tracks file from `track` (its `seen` rows)")
    p.add_argument("--seen", type=int, required=True, help="the seen person's id (rows of `seen`; "
                                                            "`python -m wham_blender track` counts them)")
    p.add_argument("-o", "--output", required=True, help="tracks file to write (.npz), with the new track")
    _progress_flag(p)
    p.set_defaults(func=cmd_follow)

    p = sub.add_parser("capture", help="all stages: clip → RESULT.npz")
    p.add_argument("clip")
    p.add_argument("-o", "--output", required=True, help="results file to write (.npz)")
    settings_mod.add_flags(p, settings_mod.STAGE_NAMES)
    _progress_flag(p)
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
    p.add_argument("--no-hands", action="store_true", help="bake without the finger bones")
    p.add_argument("--smpl", default="", help="SMPL model folder for the SMPL rest pose and mesh")
    p.add_argument("--clip", default="", help="clip for the camera background (default: the one in the results)")
    p.add_argument("--record-results", default="", help="results file the .blend's capture record names "
                                                        "(default: RESULTS; batch names the file's final place)")
    _progress_flag(p)
    p.set_defaults(func=cmd_bake)

    p = sub.add_parser("resolve", help="solve frames A-B of RESULT.npz again with other options and splice them in")
    p.add_argument("results")
    p.add_argument("--frames", required=True, help="video frames A-B (inclusive), e.g. 60-120")
    p.add_argument("-o", "--output", required=True, help="results file to write (.npz); frames outside A-B are "
                                                         "the input's, bit for bit")
    p.add_argument("--clip", default="", help="the clip (default: the one the results name)")
    p.add_argument("--pins", default="", help="JSON of poses the re-solve must keep: {person: {frame: {joint: "
                                              "[w,x,y,z], 'trans_world': [x,y,z]}}} (docs/cli.md#pins)")
    settings_mod.add_flags(p, settings_mod.STAGE_NAMES)
    _progress_flag(p)
    p.set_defaults(func=cmd_resolve)

    p = sub.add_parser("export-camera", help="the solved camera of RESULT.npz as a Nuke-style .chan file")
    p.add_argument("results")
    p.add_argument("--chan", required=True, help=".chan file to write (frame tx ty tz rx ry rz vfov; y-up metres, "
                                                 "degrees, ZXY)")
    p.add_argument("--world", default="results", choices=("results", "camera"),
                   help="results: the results' world (floor at y = 0); camera: the world of the camera it was "
                        "captured with (an imported camera's own)")
    _progress_flag(p)
    p.set_defaults(func=cmd_export_camera)

    p = sub.add_parser("retarget", help="bake RESULT.npz onto your own rig (.blend/.fbx/.glb) and export it (runs through bpy)")
    p.add_argument("results")
    p.add_argument("--rig", required=True, help="rig file: .blend, .fbx or .glb")
    p.add_argument("--armature", default="", help="armature object in the rig file (needed when it holds several)")
    p.add_argument("--map", default="auto", help="bone map: auto, mixamo, rigify, rigify_generated, unreal, cmu, or a .json file")
    p.add_argument("--person", type=int, default=None, help="track id to retarget (default: the longest track)")
    p.add_argument("--blend", default="", help=".blend file to save")
    p.add_argument("--fbx", default="", help="FBX file to export")
    p.add_argument("--glb", default="", help="glTF binary file to export")
    p.add_argument("--preset", default="generic", choices=("unity", "unreal", "generic"), help="export preset")
    p.add_argument("--save-map", default="", help="also write the bone map used as JSON (to edit and pass to --map)")
    _progress_flag(p)
    p.set_defaults(func=cmd_retarget)

    p = sub.add_parser("batch", help="every clip in a folder → .npz/.blend/.fbx/.glb per clip (local or on Ray)")
    from .batch import add_batch_options

    add_batch_options(p)
    settings_mod.add_flags(p, settings_mod.STAGE_NAMES)
    _progress_flag(p)
    p.set_defaults(func=cmd_batch)

    p = sub.add_parser("train", help="train or fine-tune the open WHAM on a folder of BVH files, write MODEL.pt")
    p.add_argument("--bvh", required=True, help="folder searched recursively for .bvh files")
    p.add_argument("-o", "--output", required=True, help="weights to write (MODEL.pt; MODEL.json and the resume "
                                                          "checkpoint MODEL.ckpt go next to it)")
    p.add_argument("--init", default="", help="weights to fine-tune from (e.g. wham_blender/models/open_wham.pt)")
    p.add_argument("--config", default="", help="training config JSON (default: wham_blender/models/open_wham_train.json)")
    p.add_argument("--steps", type=int, default=None, help="training steps (default: the config's)")
    p.add_argument("--batch", type=int, default=None, help="windows per step (default: the config's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--held-out", type=float, default=0.1, help="fraction of clips kept for the accuracy table")
    p.add_argument("--name-map", default="", help="JSON {joint name in the files: CMU/iClone name}")
    p.add_argument("--resume", action="store_true", help="continue from MODEL.ckpt")
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu or cuda")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    _progress_flag(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("check", help="list what the engine finds and what is missing")
    for flag, field in (("--smpl", "smpl_dir"), ("--checkpoint", "checkpoint"), ("--device", "device")):
        p.add_argument(flag, dest=flag.lstrip("-"), default=getattr(settings_mod.CaptureSettings(), field))
    _progress_flag(p)
    p.set_defaults(func=cmd_check)
    return parser


def main(argv=None) -> int:
    try:
        parser = build_parser()
    except ModuleNotFoundError as exc:   # a Python without the engine's packages: say which, and the fix
        return _without_packages(exc, sys.argv[1:] if argv is None else list(argv))
    args = parser.parse_args(argv)
    args._terminal = sys.stderr.isatty()  # asked before the chatter filter puts a pipe there
    if getattr(args, "verbose", False):
        return _run(args)
    from .io.chatter import QuietNative

    with QuietNative():
        return _run(args)


def _without_packages(exc: ModuleNotFoundError, argv: list[str]) -> int:
    """``check`` lists each package (found or not); any other command prints one line."""
    if argv[:1] == ["check"]:
        checks = preflight.package_checks()
        for c in checks:
            print(f"{'ok ' if c.ok else 'MISSING'} {c.name}: {c.detail}")
        missing = ", ".join(c.name for c in checks if not c.ok) or exc.name
    else:
        missing = exc.name
    print(f"error: missing: {missing}; to fix: {preflight.setup_fix()}", file=sys.stderr)
    return 1


def _run(args) -> int:
    preflight.install_warnings()
    try:
        preflight.check(args)  # options, paths, outputs, file contents: before any work
        try:
            message = args.func(args)
        finally:
            sink = getattr(args, "_sink_made", None)
            if hasattr(sink, "close"):
                sink.close()  # a bar that is still open ends its line before anything else prints
    except CancelledError:
        print("error: cancelled", file=sys.stderr)
        return 130
    except (WhamError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        if getattr(args, "progress", "none") == "json":
            print(json.dumps({"event": "error", "message": str(exc)}), file=sys.stderr)
        return 1
    except Exception as exc:  # a bug, not a user's mistake: still one line, never a traceback
        reason = f"internal error ({type(exc).__name__}: {' '.join(str(exc).split())[:300]}); please report it"
        print(f"error: {reason}", file=sys.stderr)
        if getattr(args, "progress", "none") == "json":
            print(json.dumps({"event": "error", "message": reason}), file=sys.stderr)
        return 1
    if not getattr(args, "quiet", False):
        print(message)
    return 0
