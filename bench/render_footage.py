"""Rendered test footage with exact ground truth (headless bpy, Workbench or Cycles CPU).

A CC0 MakeHuman body (bench.render_body) is driven by a CMU clip retargeted to the default
skeleton (or by a procedural walk), walks on paved ground among textured buildings, and is filmed
by a camera that pans and tilts (``pan_tilt``), also travels (``moving``) or stands still
(``static``). Output: an H.264 MP4 (bpy's FFmpeg) and a results-contract truth file
(camera_source "truth").

Usage::

    python -m bench.render_footage --bvh ../shared/data/cmu/002/002_01.bvh --variant pan_tilt \\
        --start 0 --duration 6 --out out/clip.mp4          # + out/clip_truth.npz
    python -m bench.render_footage --two-people --out tests/data/two_people_cross.mp4   # + .json

Library: ``from bench.render_footage import render_clip, render_two_people_cross``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from wham_blender import progress as progress_mod
from wham_blender.body import skeleton
from wham_blender.errors import InputError, WhamError
from wham_blender.io.results import Results

from .render_body import load_body
from .render_camera import VARIANTS, CameraPath, camera_track, look_at
from .render_motion import Motion, cmu_motion, fit_to_body, walk_motion
from .render_truth import BODY_CREDIT, crossing_annotations, person_truth, project, projected_vertices

CMU_TERMS = ("CMU Graphics Lab Motion Capture Database (mocap.cs.cmu.edu): free for research; may be "
             "included in commercial products, not resold as data")


def _check_out(out_path: str | Path) -> Path:
    out_path = Path(out_path)
    if out_path.suffix.lower() != ".mp4":
        raise InputError(f"output must be an .mp4 file, got {out_path.name}")
    return out_path


def _motion_for(bvh, start_s: float, duration_s: float, fps: float) -> tuple[Motion, bool]:
    if not duration_s > 0:
        raise InputError(f"duration must be positive, got {duration_s}")
    if bvh is None:
        n = int(round(duration_s * fps))
        return walk_motion(n, fps, start_xz=(-0.65 * duration_s, 0.0), heading=np.pi / 2, plant_feet=True), True
    bvh = Path(bvh)
    if not bvh.is_file():
        raise InputError(f"BVH clip not found: {bvh}")
    return cmu_motion(bvh, start_s, duration_s, fps), False


def _render(scene, out_path: Path, n_frames: int, settings, progress) -> float:
    """Render the animation to ``out_path``; progress per written frame. Returns seconds.

    A cancel request cannot interrupt bpy's animation render from its handler, so it is noted and
    raised (CancelledError) once the render returns; the MP4 is then not moved into place.
    """
    import bpy

    from wham_blender.errors import CancelledError

    from .render_scene import render_video
    state = {"done": 0, "cancelled": False}

    def on_write(*_):
        state["done"] += 1
        try:
            progress.update("render", state["done"], n_frames)
        except CancelledError:
            state["cancelled"] = True

    bpy.app.handlers.render_write.append(on_write)
    t0 = time.monotonic()
    try:
        render_video(scene, out_path.resolve(), n_frames, settings, keep=lambda: not state["cancelled"])
    finally:
        bpy.app.handlers.render_write.remove(on_write)
    if state["cancelled"]:
        raise CancelledError("rendering cancelled by the user")
    return time.monotonic() - t0


@dataclass
class ClipScene:
    """A built (not yet rendered) single-person clip: the live bpy scene and its numpy truth inputs."""

    scene: object
    body: object
    fitted: object
    cam_R: np.ndarray
    cam_pos: np.ndarray
    K: np.ndarray
    settings: object
    camera: CameraPath
    variant: str
    bvh: str | None
    start_s: float
    duration_s: float
    seed: int
    stature_m: float | None = None

    @property
    def n_frames(self) -> int:
        return int(len(self.cam_R))


def prepare_clip(bvh: str | Path | None = None, start_s: float = 0.0, duration_s: float = 4.0,
                 variant: str = "pan_tilt", settings=None, camera: CameraPath | None = None,
                 seed: int = 0, stature_m: float | None = None) -> ClipScene:
    """Build the scene of :func:`render_clip` in the current bpy session (replacing what was there).

    Raises InputError for a bad clip path, window or variant before the scene is touched.
    """
    from .render_rig import Outfit, animate_body, build_blender_body
    from .render_scene import RenderSettings, add_camera, add_sun, build_environment, intrinsics, reset_scene
    settings = settings or RenderSettings()
    if variant not in VARIANTS:
        raise InputError(f"camera variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
    camera = replace(camera or CameraPath(), variant=variant, seed=seed)
    motion, procedural = _motion_for(bvh, start_s, duration_s, settings.fps)
    body = load_body(stature_m)
    fitted = fit_to_body(body, motion, per_frame_floor=procedural)
    cam_pos, cam_R = camera_track(fitted.posed.joints[:, 0], settings.fps, camera)
    scene = reset_scene(settings)
    build_environment(seed)
    add_sun()
    arm, _ = build_blender_body(body, "person0", Outfit(seed=seed))
    animate_body(arm, fitted.posed)
    add_camera(settings, cam_R, cam_pos)
    return ClipScene(scene=scene, body=body, fitted=fitted, cam_R=cam_R, cam_pos=cam_pos, K=intrinsics(settings),
                     settings=settings, camera=camera, variant=variant, bvh=None if bvh is None else str(bvh),
                     start_s=start_s, duration_s=duration_s, seed=seed, stature_m=stature_m)


def clip_truth(clip: ClipScene, video_name: str, render_s: float = float("nan")) -> Results:
    """The truth Results (camera_source "truth") of a prepared clip."""
    from wham_blender.camera.motion import angvel_from_rotations
    s = clip.settings
    uv, _ = projected_vertices(clip.body, clip.fitted, clip.K, clip.cam_R, clip.cam_pos)
    person = person_truth(clip.fitted, clip.body, clip.cam_R, clip.cam_pos, clip.K, 0, uv)
    n = clip.n_frames
    return Results(
        fps=float(s.fps), n_frames=n, width=s.width, height=s.height, intrinsics=clip.K, cam_R=clip.cam_R,
        cam_angvel=angvel_from_rotations(clip.cam_R, s.fps), camera_source="truth", persons={0: person},
        cam_position=clip.cam_pos, timestamps=np.arange(n) / s.fps, video_path=video_name,
        info={"generator": "bench.render_footage.render_clip", "variant": clip.variant,
              "bvh": None if clip.bvh is None else Path(clip.bvh).name, "start_s": clip.start_s,
              "duration_s": clip.duration_s, "seed": clip.seed,
              "stature_m": clip.stature_m or round(clip.body.stature_m, 4), "settings": asdict(s), "camera": asdict(clip.camera),
              "render_s": round(render_s, 2), "body_licence": BODY_CREDIT,
              "motion_licence": CMU_TERMS if clip.bvh else "procedural walk",
              "world": "y-up metres, floor y = 0; cam_R world-to-camera (OpenCV axes)"})


def render_clip(out_path: str | Path, bvh: str | Path | None = None, start_s: float = 0.0,
                duration_s: float = 4.0, variant: str = "pan_tilt", settings=None,
                camera: CameraPath | None = None, truth_path: str | Path | None = None,
                seed: int = 0, progress=None, stature_m: float | None = None) -> Results:
    """Render one person and write the MP4 and its truth (results contract, camera_source "truth").

    Args:
        out_path: the .mp4 to write (replaced only when rendering succeeds).
        bvh: CMU clip (retargeted with wham_blender.cmu_retarget); None = procedural walk.
        start_s, duration_s: window of the clip, seconds.
        variant: "pan_tilt", "moving", "dolly", "static" or "front" (ahead of the walker, facing it) camera.
        settings: bench.render_scene.RenderSettings (default Workbench 640×360, 30 fps).
        camera: CameraPath tuning (its variant and seed are replaced by the arguments).
        truth_path: where the truth .npz goes (default ``<out stem>_truth.npz``).
        stature_m: the subject's standing height (soles to crown); None = the mesh as modelled, 1.666 m.
    Returns the truth Results (also saved to ``truth_path``).
    Raises InputError for a bad path, window or variant, before the scene or any file is touched.
    """
    progress = progress_mod.ensure(progress)
    out_path = _check_out(out_path)
    truth_path = Path(truth_path) if truth_path else out_path.with_name(out_path.stem + "_truth.npz")
    progress.update("scene", 0, 1)
    clip = prepare_clip(bvh, start_s, duration_s, variant, settings, camera, seed, stature_m)
    render_s = _render(clip.scene, out_path, clip.n_frames, clip.settings, progress)
    results = clip_truth(clip, out_path.name, render_s)
    results.save(truth_path)
    return results


def cached_render(cache_dir: str | Path, bvh: str | Path | None, start_s: float, duration_s: float,
                  variant: str = "pan_tilt", seed: int = 0, settings=None,
                  stature_m: float | None = None) -> tuple[Path, Path]:
    """Render a clip into ``cache_dir`` once per argument set (for test sessions); returns (mp4, truth)."""
    import hashlib
    key = json.dumps([None if bvh is None else Path(bvh).name, start_s, duration_s, variant, seed,
                      None if settings is None else asdict(settings)] + ([] if stature_m is None else [stature_m]))
    stem = f"{Path(bvh).stem if bvh else 'walk'}_{variant}_{hashlib.sha1(key.encode()).hexdigest()[:10]}"
    mp4, truth = Path(cache_dir) / f"{stem}.mp4", Path(cache_dir) / f"{stem}_truth.npz"
    if not (mp4.is_file() and truth.is_file()):
        render_clip(mp4, bvh, start_s, duration_s, variant, settings, truth_path=truth, seed=seed,
                    stature_m=stature_m)
    return mp4, truth


def crossing_motions(fps: float, duration_s: float) -> list[Motion]:
    """Two procedural walkers on parallel lines 2 m apart, in opposite directions, crossing mid-clip."""
    n = int(round(duration_s * fps))
    speed = 1.3
    half = speed * duration_s / 2
    near = walk_motion(n, fps, start_xz=(-half, 0.6), heading=np.pi / 2, speed=speed, name="walker_near")
    far = walk_motion(n, fps, start_xz=(half, -1.4), heading=-np.pi / 2, speed=speed, phase=1.3, name="walker_far")
    return [near, far]


def render_two_people_cross(out_path: str | Path, json_path: str | Path | None = None,
                            duration_s: float = 3.0, settings=None, progress=None) -> dict:
    """Two people walk past each other, the near one briefly hiding the far one; static camera.

    Writes the MP4 and a JSON of per-frame boxes and COCO keypoints per person id (see
    bench.render_truth.crossing_annotations); returns that dict.
    """
    from .render_rig import Outfit, animate_body, build_blender_body
    from .render_scene import RenderSettings, add_camera, add_sun, build_environment, intrinsics, reset_scene
    settings = settings or RenderSettings()
    progress = progress_mod.ensure(progress)
    out_path = _check_out(out_path)
    json_path = Path(json_path) if json_path else out_path.with_suffix(".json")
    motions = crossing_motions(settings.fps, duration_s)
    n = motions[0].n_frames
    body = load_body()
    fitted = [fit_to_body(body, m, per_frame_floor=True) for m in motions]
    cam_pos = np.tile([0.0, 1.45, 6.8], (n, 1))
    cam_R = look_at(cam_pos, np.tile([0.0, 0.85, -0.4], (n, 1)))
    scene = reset_scene(settings)
    build_environment(seed=3)
    add_sun()
    outfits = [Outfit(seed=1), Outfit(shirt=(0.85, 0.7, 0.12), trousers=(0.25, 0.22, 0.2),
                                      skin=(0.35, 0.2, 0.12), hair=(0.01, 0.01, 0.01), seed=2)]
    for i, (fit, outfit) in enumerate(zip(fitted, outfits)):
        arm, _ = build_blender_body(body, f"person{i}", outfit)
        animate_body(arm, fit.posed)
    add_camera(settings, cam_R, cam_pos)
    render_s = _render(scene, out_path, n, settings, progress)
    K = intrinsics(settings)
    uvs, depths, cocos = [], [], []
    for fit in fitted:
        uv, depth = projected_vertices(body, fit, K, cam_R, cam_pos)
        kuv, kdepth = project(fit.posed.coco, K, cam_R, cam_pos)
        uvs.append(uv)
        depths.append(depth)
        cocos.append(np.concatenate([kuv, kdepth[..., None]], axis=2))
    ann = crossing_annotations(uvs, depths, cocos, body.faces, settings.width, settings.height)
    ann = {"generator": "bench.render_footage.render_two_people_cross", "video": out_path.name,
           "fps": settings.fps, "width": settings.width, "height": settings.height, "n_frames": n,
           "intrinsics": K.tolist(), "cam_R": cam_R[0].tolist(), "cam_position": cam_pos[0].tolist(),
           "coco_names": list(skeleton.COCO_NAMES),
           "conventions": ("pixels with pixel i spanning [i, i+1); boxes (x0, y0, x1, y1) of the rendered "
                           "silhouette clipped to the image (null when out of view); keypoint flag 2 visible, "
                           "1 behind the other person, 0 outside the image; person 0 walks nearer the camera "
                           "towards +x (image right), person 1 further away towards image left"),
           "render_s": round(render_s, 2), "body_licence": BODY_CREDIT, "motion": "procedural walk", **ann}
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(ann, separators=(",", ":")))
    return ann


def main(argv=None) -> int:
    """Command line: render one clip (or the two-people fixture) and print where it went."""
    from .render_scene import ENGINES, RenderSettings
    ap = argparse.ArgumentParser(prog="python -m bench.render_footage", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="output .mp4 (truth goes next to it)")
    ap.add_argument("--bvh", help="CMU BVH clip; omitted: a procedural walk")
    ap.add_argument("--start", type=float, default=0.0, help="window start, seconds")
    ap.add_argument("--duration", type=float, help="window length, seconds (default 4; two-people 3)")
    ap.add_argument("--variant", choices=VARIANTS, default="pan_tilt")
    ap.add_argument("--engine", choices=ENGINES, default="WORKBENCH")
    ap.add_argument("--samples", type=int, default=4, help="Cycles samples per pixel")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--crf", default="MEDIUM", help="bpy FFmpeg quality preset (HIGH, MEDIUM, LOW, ...)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stature", type=float, help="the subject's standing height, metres (default: the body "
                                                 "as modelled, 1.666 m)")
    ap.add_argument("--two-people", action="store_true", help="render the two-people crossing fixture")
    args = ap.parse_args(argv)
    settings = RenderSettings(width=args.width, height=args.height, engine=args.engine,
                              samples=args.samples, crf=args.crf)
    sink = progress_mod.JsonLinesProgress(min_interval=2.0)
    try:
        if args.two_people:
            ann = render_two_people_cross(args.out, duration_s=args.duration or 3.0, settings=settings,
                                          progress=sink)
            print(f"wrote {args.out} and its .json ({ann['n_frames']} frames, render {ann['render_s']} s)")
        else:
            res = render_clip(args.out, args.bvh, args.start, args.duration or 4.0, args.variant, settings,
                              seed=args.seed, progress=sink, stature_m=args.stature)
            print(f"wrote {args.out} and its truth ({res.n_frames} frames, render {res.info['render_s']} s)")
    except WhamError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
