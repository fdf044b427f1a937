"""Where a bake is unsure (issue 30, deliverable 1): the per-frame confidence keyed on each baked
armature (``["wham_confidence"]``, core/capture/bake_file._key_confidence), read back for the sidebar's strip
and for jumping to the next or previous unsure stretch."""
from __future__ import annotations

import numpy as np

from . import bake

CONFIDENCE_PATH = '["wham_confidence"]'


def confidence_series(arm) -> tuple[np.ndarray, np.ndarray]:
    """(scene frames (N,), confidence (N,)) keyed on ``arm``; empty when it has none."""
    for fc in bake.object_fcurves(arm):
        if fc.data_path == CONFIDENCE_PATH:
            co = np.zeros(2 * len(fc.keyframe_points), np.float32)
            fc.keyframe_points.foreach_get("co", co)
            co = co.reshape(-1, 2)
            return co[:, 0].astype(np.int64), co[:, 1].astype(np.float64)
    return np.zeros(0, np.int64), np.zeros(0)


def low_threshold(arm) -> float:
    return float(arm.get("wham_confidence_low", 0.5))


def unsure_starts(arm) -> np.ndarray:
    """Scene frames where an unsure stretch begins: the engine's stretches (``low_stretches``: at least
    3 frames below the bake's threshold), the same ones the timeline's ``P<id> unsure`` markers
    show; a single frame that dips below it is no stretch to jump to."""
    from ...wham_blender.world.confidence import low_stretches

    frames, values = confidence_series(arm)
    if not len(frames):
        return frames
    return np.array([frames[first] for first, _ in low_stretches(values, low_threshold(arm))], np.int64)


def jump_target(armatures, frame: int, forward: bool = True) -> int | None:
    """The nearest start of an unsure stretch after (or before) ``frame`` over all ``armatures``."""
    starts = np.concatenate([unsure_starts(a) for a in armatures]) if armatures else np.zeros(0)
    starts = starts[starts > frame] if forward else starts[starts < frame]
    if not len(starts):
        return None
    return int(starts.min() if forward else starts.max())


def strip(arm, bins: int = 24) -> list[float]:
    """The lowest confidence in each of ``bins`` equal parts of the baked range (for the sidebar strip)."""
    frames, values = confidence_series(arm)
    if not len(frames):
        return []
    parts = np.array_split(values, min(bins, len(values)))
    return [float(p.min()) for p in parts]


def value_at(arm, frame: int) -> float | None:
    frames, values = confidence_series(arm)
    if not len(frames):
        return None
    return float(np.interp(frame, frames, values))
