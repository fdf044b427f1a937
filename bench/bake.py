"""Bake and export timings: ``.venv/bin/python bench/bake.py [--frames 1000 10000 50000] [--render PNG]``.

Prints a table of seconds for
- ``keys``: bone channels (numpy) + F-curves filled with ``foreach_set`` for 24 bones (+ pelvis
  location), the fast path the 10 k-frame target (< 0.5 s) is about;
- ``bake``: the whole ``bake_results`` (armature, keys, mesh, contacts, footprints, trajectory,
  camera) — only up to 10 k frames, since footprints are one object per contact;
- ``fbx``/``glb``: exporting that capture (generic FBX preset, GLB), up to 10 k frames.

With ``--render PNG`` it also writes the README image: a Workbench render of the baked sample
(samples/sample_truth.npz) composited over the same frame of samples/sample.mp4
(``--frames 0 --render docs/bake_render.png`` renders without timing anything).
The synthetic captures come from tests/test_bake_data.py, so the bench runs what the tests run.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / "tests"), str(REPO)]

import conftest  # noqa: E402  (sets BLENDER_USER_RESOURCES, imports the extension)

pkg = conftest.load_extension()
import bpy  # noqa: E402
import numpy as np  # noqa: E402
from test_bake_data import walk_results, write_clip  # noqa: E402

from wham_capture.core.scene import armature, bake, scene  # noqa: E402
from wham_capture.core.capture import bake_file  # noqa: E402
from wham_capture.core.export import export  # noqa: E402
from wham_capture.wham_blender.body import skeleton  # noqa: E402


def _reset():
    bpy.ops.wm.read_factory_settings(use_empty=True)


def time_keys(res) -> float:
    """Seconds for bone channels + bulk keying of one person (armature built beforehand)."""
    _reset()
    person = res.persons[1]
    rest = armature.rest_skeleton(person)
    coll = scene.new_capture_collection(bpy.context.scene, "bench")
    arm = armature.create_armature("bench", rest, coll, with_root_bone=False)
    rest_mats = armature.bone_rest_matrices(arm, skeleton.JOINT_NAMES)
    pelvis = np.asarray(person.trans_world, dtype=np.float64)
    frames = 1.0 + person.frame_ids
    start = time.perf_counter()
    channels = bake.bone_channels(person.pose_world, pelvis, rest_mats, None, res.fps)
    interp = bake.key_interpolation(person.frame_ids, False)
    bake.keyframe_channels(arm, channels, frames, interp, "bench motion")
    return time.perf_counter() - start


def time_full(res, folder: Path) -> tuple[float, float, float]:
    _reset()
    start = time.perf_counter()
    cap = bake_file.bake_results(res, bake_file.BakeSettings())
    t_bake = time.perf_counter() - start
    start = time.perf_counter()
    export.export_fbx(str(folder / "bench.fbx"), cap, "generic")
    t_fbx = time.perf_counter() - start
    start = time.perf_counter()
    export.export_glb(str(folder / "bench.glb"), cap)
    return t_bake, t_fbx, time.perf_counter() - start


def render_overlay(png: Path, results_path: Path | None = None, clip: Path | None = None,
                   frame: int = 90) -> Path:
    """Workbench render of a baked capture composited over its clip frame, written to ``png``.

    Default: the bundled sample (samples/sample_truth.npz over samples/sample.mp4); without it,
    the synthetic walk over its stick-figure clip.
    """
    import cv2

    sample = REPO / "samples" / "sample_truth.npz"
    if results_path is None and sample.is_file():
        results_path, clip = sample, REPO / "samples" / "sample.mp4"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if results_path is None:
            clip = write_clip(tmp / "walk.mp4", walk_results())
            source, frame = walk_results(video_path=str(clip)), min(frame, 40)
        else:
            source = str(results_path)
        _reset()
        cap = bake_file.bake_results(source, bake_file.BakeSettings(clip_path=str(clip or "")))
        sc = bpy.context.scene
        sc.render.engine = "BLENDER_WORKBENCH"
        sc.render.film_transparent = True
        sc.display.shading.light = "STUDIO"
        sc.display.shading.color_type = "SINGLE"
        sc.display.shading.single_color = (0.85, 0.55, 0.35)
        for name in cap.armature_names:       # show the body, not the bones
            bpy.data.objects[name].hide_render = True
        sc.frame_set(frame)
        sc.render.filepath = str(tmp / "body.png")
        bpy.ops.render.render(write_still=True)
        body = cv2.imread(str(tmp / "body.png"), cv2.IMREAD_UNCHANGED).astype(np.float64)
        video = cv2.VideoCapture(str(clip))
        video.set(cv2.CAP_PROP_POS_FRAMES, frame - cap.frame_range[0])
        ok, background = video.read()
        video.release()
        if not ok:
            raise RuntimeError("could not read the clip frame for the overlay")
        alpha = 0.65 * body[..., 3:] / 255.0
        out = background * (1 - alpha) + body[..., :3] * alpha
        png.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(png), out.astype(np.uint8), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return png


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="+", default=[1000, 10000, 50000])
    parser.add_argument("--full-max", type=int, default=1000, help="largest clip for bake/fbx/glb")
    parser.add_argument("--render", type=Path, default=None, help="also write the README overlay PNG")
    parser.add_argument("--results", type=Path, default=None, help="results to render (default: the sample)")
    parser.add_argument("--clip", type=Path, default=None, help="clip behind the render")
    parser.add_argument("--frame", type=int, default=90, help="scene frame to render")
    args = parser.parse_args(argv)
    print(f"bpy {bpy.app.version_string}; times in seconds (one run each)")
    print(f"| frames | keys (24 bones) | bake (all) | FBX export | GLB export |")
    print(f"|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.frames if args.frames != [0] else []:
            res = walk_results(n_frames=n, gap=None)
            keys = time_keys(res)
            if n <= args.full_max:
                full = time_full(res, Path(tmp))
                cells = " | ".join(f"{t:.2f}" for t in full)
            else:
                cells = "– | – | –"
            print(f"| {n} | {keys:.3f} | {cells} |", flush=True)
    if args.render:
        print("wrote", render_overlay(args.render, args.results, args.clip, args.frame))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
