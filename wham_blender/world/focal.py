"""Which focal length a capture uses, and where it came from.

Sources, in order of precedence:

1. ``given``: the user's ``focal_px`` / ``focal_mm`` + ``sensor_mm`` / ``fov_deg`` — always wins.
2. ``metadata``: a 35 mm-equivalent focal length stored in the clip's container tags (phones write
   ``com.apple.quicktime.camera.focal_length.35mm_equivalent`` and similar).
3. ``estimated``: self-calibration from the footage's rotation (camera.footage.estimate_focal:
   pure rotations must explain the background tracks). On by default when no focal is known and
   the camera turns; used only when its fit is **clearly better** than the default's — its cost
   at most :data:`ACCEPT_RATIO` of the default's (a camera that barely turns, or one that
   translates, fits both about equally and keeps the default).
4. ``default``: WHAM's guess, the frame diagonal √(W² + H²).

``estimate_focal`` in the capture settings: None = automatic (3 as above), True = always use the
estimate when the clip turns enough, False = never estimate.
"""
from __future__ import annotations

import math
import re

ACCEPT_RATIO = 0.8           # "clearly better": the estimate's rotation-fit cost ≤ 80 % of the default's
FULL_FRAME_DIAGONAL_MM = 43.27

SOURCES = ("given", "metadata", "estimated", "default")


def focal_given(settings) -> bool:
    return any(getattr(settings, k, None) is not None for k in ("focal_px", "focal_mm", "fov_deg"))


def metadata_focal_px(video_path, width: int, height: int) -> float | None:
    """Focal length in pixels from a 35 mm-equivalent focal tag of the container, or None."""
    try:
        import av
    except ImportError:
        return None
    try:
        with av.open(str(video_path)) as container:
            tags = dict(container.metadata)
            for stream in container.streams.video[:1]:
                tags.update(stream.metadata)
    except Exception:  # unreadable tags are no focal length, the clip itself is checked elsewhere
        return None
    for key, value in tags.items():
        k = key.lower()
        if "focal" in k and ("35" in k or "equiv" in k):
            match = re.search(r"[0-9]+(\.[0-9]+)?", str(value))
            if match and 5.0 <= float(match.group()) <= 2000.0:
                return float(match.group()) * math.hypot(width, height) / FULL_FRAME_DIAGONAL_MM
    return None


def camera_focal(video_path, width: int, height: int, settings) -> tuple[dict, str, bool, float]:
    """Intrinsics arguments for the camera stage, the source so far, whether to self-calibrate, and
    the acceptance ratio: ``(intrinsics kwargs, source, estimate, accept_ratio)``."""
    choice = getattr(settings, "estimate_focal", None)
    if focal_given(settings):
        return ({"focal_px": settings.focal_px, "focal_mm": settings.focal_mm,
                 "sensor_width_mm": settings.sensor_mm, "fov_deg": settings.fov_deg}, "given", False, 1.0)
    f = metadata_focal_px(video_path, width, height)
    if f is not None:
        return {"focal_px": f}, "metadata", bool(choice), 1.0
    if choice is False:
        return {}, "default", False, 1.0
    return {}, "default", True, (1.0 if choice else ACCEPT_RATIO)


def record_focal(motion, source: str) -> str:
    """Note the focal length's source in the camera info; returns it."""
    if source != "given" and motion.info.get("focal_estimate_used"):
        source = "estimated"
    motion.info["focal_source"] = source
    motion.info["focal_px"] = round(float(motion.intrinsics[0, 0]), 2)
    return source


def describe(info: dict) -> str:
    """'focal 533 px (estimated)' for the CLI, from a camera info dict."""
    if "focal_px" not in info:
        return ""
    return f"focal {float(info['focal_px']):.0f} px ({info.get('focal_source', '?')})"
