"""The world stage (issue 15): every solver's output goes through it before the results are written.

0. :mod:`.paths` — the world root orientation and path rebuilt from the camera-frame motion
   through each frame's camera (the solver's world velocities kept over 0.3 s), so the world
   follows the camera rotation exactly whatever the solver.
1. :mod:`.floor` — gravity and one floor for all people: the world is turned so that gravity is −y
   and shifted so that the floor is y = 0 (cameras turned and moved with it).
2. :mod:`.refine` — whole-track refinement in torch on the CPU (``refine``, on by default):
   2D reprojection, smoothness, planted feet still and on the floor, no penetration, one
   bone-length scale per person, a prior holding the solver's pose.
3. The floor height is re-fitted on the refined feet (one shift, same for everyone), and every
   person's contacts are detected on the final motion (body/ground.py: the one detector for every
   solver, refined or not).
4. :mod:`.footlock` — those contacts' heel/toe points held exactly on their footprints by leg IK
   (``foot_lock``, on by default in a capture).

:mod:`.focal` (the focal length's source) runs earlier, in the camera stage.
Importing this package is cheap: torch is imported only when refinement runs.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .. import progress as progress_mod


@dataclass(frozen=True)
class WorldSettings:
    refine: bool = True
    camera_consistent: bool = True   # paths.py: the world motion follows the cameras exactly
    anchor_seconds: float = 0.3      # ... keeping the solver's own world velocities over this time
    floor: object = None      # floor.FloorSettings (None = defaults)
    refinement: object = None  # refine.RefineSettings (None = defaults)
    side_lean: object = None   # lean.SideLean: undo a solver's lean away from a side camera (None = off)
    foot_lock: object = None   # footlock.FootLockSettings: planted feet held still by leg IK (None = off)


@dataclass
class WorldOutput:
    persons: dict
    cam_R: np.ndarray
    cam_position: np.ndarray
    info: dict = field(default_factory=dict)


def run_world(persons: dict, cam_R: np.ndarray, cam_position, tracks, camera, settings: WorldSettings = WorldSettings(),
              progress=None) -> WorldOutput:
    """Level, ground and (optionally) refine every person; cam_R (T, 3, 3) y-up world-to-camera."""
    from . import floor as floor_mod

    sink = progress_mod.ensure(progress)
    fps = float(getattr(camera, "fps", 0) or getattr(tracks, "fps", 30.0))
    info = {}
    if not persons:
        centres = np.zeros((len(cam_R), 3)) if cam_position is None else np.asarray(cam_position, np.float64)
        return WorldOutput(persons, np.asarray(cam_R, np.float64), centres, {"floor": None})
    sink.update("world", 0, 3, "gravity and floor")
    if settings.camera_consistent:
        from .paths import camera_consistent

        persons = {tid: camera_consistent(p, cam_R, cam_position, fps, settings.anchor_seconds) for tid, p in persons.items()}
    gravity = (getattr(camera, "info", None) or {}).get("gravity_cam")
    floor_settings = settings.floor or floor_mod.FloorSettings()
    lines_down = None
    if gravity is None and getattr(camera, "line_segments", None) is not None:   # an accelerometer wins
        from ..camera.vertical import down_from_lines

        lines_down, info["vertical_lines"] = down_from_lines(camera.line_segments, cam_R, camera.intrinsics)
    floor = floor_mod.estimate_floor(persons, cam_R, fps, None if gravity is None else np.asarray(gravity),
                                     floor_settings, lines_down)
    if settings.side_lean is not None:   # the baseline's MediaPipe body leans away from a side camera
        from .lean import upright_side_lean

        persons = {tid: upright_side_lean(p, cam_R, cam_position, settings.side_lean, fps, level=floor)
                   for tid, p in persons.items()}
        info["side_lean"] = {str(tid): p.info.get("side_lean", {}) for tid, p in persons.items()}
        floor = floor_mod.estimate_floor(persons, cam_R, fps, None if gravity is None else np.asarray(gravity),
                                         floor_settings, lines_down)   # the turned bodies' feet
    persons = {tid: floor_mod.apply_floor(p, floor) for tid, p in persons.items()}
    cam_R, centres = floor_mod.apply_floor_camera(cam_R, cam_position, floor)
    info["floor"] = floor.info
    if settings.refine:
        from . import refine as refine_mod

        refine_settings = settings.refinement or refine_mod.RefineSettings()
        out, rinfo = {}, {}
        for n, (tid, person) in enumerate(persons.items()):
            sink.update("world", 1, 3, f"refining person {tid} ({n + 1} of {len(persons)})")
            track = tracks.tracks.get(tid) if hasattr(tracks, "tracks") else None
            # a given height (--height) fixes the person's bone lengths; otherwise one scale is refined
            own = replace(refine_settings, fix_scale=True) if person.info.get("height_source") == "given" \
                else refine_settings
            out[tid] = refine_mod.refine_person(person, track, cam_R, centres, np.asarray(camera.intrinsics), fps,
                                                own, sink)
            rinfo[str(tid)] = out[tid].info.get("refine", {})
        persons = out
        info["refine"] = rinfo
    else:
        info["refine"] = "off"
    sink.update("world", 2, 3, "floor height")
    # one height shift for everyone so that the (refined) planted feet stand on y = 0
    pts = np.concatenate([floor_mod.person_planted_points(p, fps, floor_at_zero=True) for p in persons.values()])
    shift = float(np.median(pts[:, 1])) if len(pts) else 0.0
    final = floor_mod.Floor(R=np.eye(3), t=np.array([0.0, -shift, 0.0]))
    persons = {tid: floor_mod.apply_floor(p, final) for tid, p in persons.items()}
    # the contacts every solver writes: the one detector on the final motion, floor y = 0
    persons = {tid: replace(p, contact=floor_mod.person_contacts(p, fps, floor_at_zero=True))
               for tid, p in persons.items()}
    if settings.foot_lock is not None:
        from .footlock import lock_feet

        persons = {tid: lock_feet(p, settings.foot_lock) for tid, p in persons.items()}
        info["foot_lock"] = {str(tid): p.info.get("foot_lock", {}) for tid, p in persons.items()}
    cam_R, centres = floor_mod.apply_floor_camera(cam_R, centres, final)
    info["floor"]["final_shift_m"] = round(-shift, 4)
    # p_results = R p_source + t, p_source in the camera source's y-up world (chan.py exports back through it)
    info["from_camera_world"] = {"R": np.asarray(floor.R, np.float64).tolist(),
                                 "t": (np.asarray(floor.t, np.float64) + final.t).tolist()}
    info["floor"]["camera_height_m"] = round(float(np.median(centres[:, 1])), 4)
    sink.update("world", 3, 3, "done")
    return WorldOutput(persons, cam_R, centres, info)
