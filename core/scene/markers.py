"""Foot contacts, the ground, tracking gaps and the world trajectory, as editable scene data.

What a bake adds per person (all in the capture collection or its own markers):
- timeline markers ``P<id> L down`` / ``P<id> L up`` (and R) where a foot's contact starts/ends,
  and ``P<id> lost`` / ``P<id> found`` around frames where the person was not tracked;
- four animated custom properties on the armature: ``contact_left_heel`` … ``contact_right_toe``
  (probabilities, 0–1) and ``tracked`` (1 on tracked frames, 0 in gaps);
- in a child collection ``… footprints``: one footprint empty per contact interval at the foot's
  mean ground location, with custom
  properties ``foot``, ``frame_start``, ``frame_end``; its child ``… ankle`` empty is where the
  ankle was during the contact (the foot-lock target, see core/scene/foot_lock.py);
- a curve object tracing the pelvis through the world, one spline per tracked stretch.

The ground is found from foot contacts: in every frame where the network says a heel or toe
touches the floor (probability > 0.5, WHAM's own threshold) the lowest such site is taken to be
on the floor, and the floor is the 20th percentile of those heights.
"""
from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np

from ...wham_blender.body import skeleton
from ...wham_blender.body.ground import frame_runs
from . import coords

CONTACT_THRESHOLD = 0.5
HELPERS_TAG = "wham_helpers"   # collection property: Blender-only helpers, excluded while exporting
GROUND_PERCENTILE = 20
FOOT_CHANNELS = {"L": (0, 1), "R": (2, 3)}   # foot → (heel, toe) columns of ``contact``
FOOT_NAMES = {"L": "left", "R": "right"}
ANKLE_JOINTS = {"L": 7, "R": 8}


@dataclass(frozen=True)
class ContactInterval:
    """Rows ``start``..``end`` (inclusive) of a person's tracked frames where one foot is planted."""

    foot: str
    start: int
    end: int


def foot_sites(local_rotations: np.ndarray, pelvis: np.ndarray, canonical: np.ndarray,
               site_offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heel/toe sites (F, 4, 3) and joint positions (F, 24, 3) in the results world (y-up)."""
    rot, pos = skeleton.forward_kinematics(local_rotations, canonical, pelvis)
    parents = list(skeleton.SITE_PARENTS.values())
    sites = pos[:, parents] + np.einsum("fsij,sj->fsi", rot[:, parents], site_offsets)
    return sites, pos


def ground_height(sites: list[np.ndarray], contacts: list[np.ndarray]) -> float:
    """Floor height (results-world y) from every person's sites (F, 4, 3) and contacts (F, 4).

    Per frame with any planted site, the lowest planted site is taken as touching the floor;
    the floor is the ``GROUND_PERCENTILE`` of those heights (contact probabilities stay high
    for a few frames of heel lift and toe roll, which a median would average in).
    """
    lowest_planted = []
    for s, c in zip(sites, contacts):
        heights = np.where(c > CONTACT_THRESHOLD, s[..., 1], np.inf).min(axis=1)   # (F,)
        lowest_planted.append(heights[np.isfinite(heights)])
    planted = np.concatenate(lowest_planted) if lowest_planted else np.zeros(0)
    if planted.size:
        return float(np.percentile(planted, GROUND_PERCENTILE))
    lowest = np.concatenate([s[..., 1].min(axis=1) for s in sites]) if sites else np.zeros(1)
    return float(np.percentile(lowest, 5))  # no contact at all: the feet's usual lowest point


def contact_intervals(contact: np.ndarray, frame_ids: np.ndarray) -> list[ContactInterval]:
    """Planted stretches per foot; a tracking gap always ends a stretch."""
    out = []
    for foot, cols in FOOT_CHANNELS.items():
        planted = contact[:, cols].max(axis=1) > CONTACT_THRESHOLD
        out.extend(ContactInterval(foot, start, stop - 1) for start, stop in frame_runs(planted, frame_ids))
    return out


def tracked_mask(frame_ids: np.ndarray, n_frames: int, interpolate_gaps: bool) -> np.ndarray:
    """(n_frames,) bool: where the body is shown (tracked, or inside the span when interpolating)."""
    mask = np.zeros(n_frames, dtype=bool)
    if len(frame_ids) == 0:
        return mask
    if interpolate_gaps:
        mask[frame_ids[0]:frame_ids[-1] + 1] = True
    else:
        mask[frame_ids] = True
    return mask


def add_markers(scene, label: str, frame_start: int, frame_ids: np.ndarray, n_frames: int,
                intervals: list[ContactInterval]) -> list[tuple[str, int]]:
    """Contact and gap markers of one person; returns the (name, frame) pairs it added."""
    added = []

    def mark(name, frame):
        scene.timeline_markers.new(name, frame=int(frame))
        added.append((name, int(frame)))

    for iv in intervals:
        mark(f"{label} {iv.foot} down", frame_start + frame_ids[iv.start])
        mark(f"{label} {iv.foot} up", frame_start + frame_ids[iv.end])
    seen = np.zeros(n_frames, dtype=bool)
    seen[frame_ids] = True
    changes = np.flatnonzero(np.diff(seen.astype(np.int8)))
    for idx in changes:
        mark(f"{label} {'found' if seen[idx + 1] else 'lost'}", frame_start + idx + 1)
    if n_frames and not seen[0]:
        mark(f"{label} lost", frame_start)
    return added


def add_unsure_markers(scene, label: str, frame_start: int, frame_ids: np.ndarray,
                       stretches: list[tuple[int, int]]) -> list[tuple[str, int]]:
    """``P<id> unsure`` / ``P<id> sure`` around the low-confidence stretches (video frame indices) that
    hold tracked frames (untracked ones have their lost/found markers already)."""
    tracked = set(int(f) for f in frame_ids)
    added = []
    for first, last in stretches:
        if not any(f in tracked for f in range(first, last + 1)):
            continue
        for name, frame in ((f"{label} unsure", frame_start + first), (f"{label} sure", frame_start + last + 1)):
            scene.timeline_markers.new(name, frame=int(frame))
            added.append((name, int(frame)))
    return added


def add_footprints(collection, label: str, parent_name: str, frame_start: int, frame_ids: np.ndarray,
                   intervals: list[ContactInterval], sites_bl: np.ndarray, joints_bl: np.ndarray) -> list:
    """Footprint empties (with ankle-target children) in a child collection; returns the footprints.

    They live in their own collection (``<parent_name>``, tagged ``HELPERS_TAG``) under the
    capture so exports can exclude them from the view layer: every object costs the depsgraph
    time on each frame change, and exporters step through every frame.
    ``sites_bl`` (F, 4, 3) and ``joints_bl`` (F, 24, 3) are in Blender world coordinates.
    """
    helpers = bpy.data.collections.new(parent_name)
    helpers[HELPERS_TAG] = True
    collection.children.link(helpers)
    collection = helpers
    group = bpy.data.objects.new(parent_name, None)
    group.empty_display_size = 0.05
    collection.objects.link(group)
    prints = []
    for n, iv in enumerate(intervals):
        heel, toe = FOOT_CHANNELS[iv.foot]
        rows = slice(iv.start, iv.end + 1)
        ground = sites_bl[rows][:, [heel, toe]].mean(axis=(0, 1))
        ground[2] = 0.0
        ankle = joints_bl[rows, ANKLE_JOINTS[iv.foot]].mean(axis=0)
        fp = bpy.data.objects.new(f"{label} {iv.foot} footprint {n:03d}", None)
        fp.empty_display_type = "CIRCLE"
        fp.empty_display_size = 0.08
        fp.location = ground
        fp.parent = group
        fp["foot"] = FOOT_NAMES[iv.foot]
        fp["frame_start"] = int(frame_start + frame_ids[iv.start])
        fp["frame_end"] = int(frame_start + frame_ids[iv.end])
        target = bpy.data.objects.new(f"{fp.name} ankle", None)
        target.empty_display_type = "SPHERE"
        target.empty_display_size = 0.03
        target.parent = fp
        target.location = ankle - ground
        collection.objects.link(fp)
        collection.objects.link(target)
        prints.append(fp)
    return prints


def add_trajectory(collection, name: str, frame_ids: np.ndarray, pelvis_bl: np.ndarray):
    """Curve object through the pelvis positions (F, 3), one poly spline per tracked stretch."""
    curve = bpy.data.curves.new(name, type="CURVE")
    curve.dimensions = "3D"
    cuts = np.flatnonzero(np.diff(frame_ids) > 1) + 1
    for segment in np.split(np.asarray(pelvis_bl, dtype=np.float64), cuts):
        spline = curve.splines.new("POLY")
        spline.points.add(len(segment) - 1)
        co = np.ones((len(segment), 4))
        co[:, :3] = segment
        spline.points.foreach_set("co", co.ravel())
    obj = bpy.data.objects.new(name, curve)
    collection.objects.link(obj)
    return obj


def sites_to_blender(points: np.ndarray, ground: float) -> np.ndarray:
    """Results-world points (..., 3) → Blender world with the floor at z = 0."""
    shifted = np.array(points, dtype=np.float64, copy=True)
    shifted[..., 1] -= ground
    return coords.points_to_blender(shifted)
