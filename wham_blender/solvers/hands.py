"""Fingers for solved people: hand keypoints (people/hands.py) → finger rotations (body/fingers.py).

``attach_hands`` runs inside the solve stage (one hook in pipeline.run_solve) on the people being
solved: it finds both hands of each (cached by clip content, tracks and settings), solves the 30
finger joints, turns the wrists towards the hands' measured orientation, and fills the results'
``pose_hands`` (F, 30, 3, 3) and ``hand_confidence`` (F, 2). A person whose frames have no hand
landmarks gets the rest pose with confidence 0, so the contract's arrays are always complete.
"""
from __future__ import annotations

import numpy as np

from .. import progress as progress_mod
from ..body import fingers as fg


def hands_for_person(person, hand_track, fps: float, refine_wrists: bool = True):
    """Fill ``person.pose_hands`` / ``hand_confidence`` from one HandTrack (rows matched by frame id)."""
    F = person.n_frames
    world = np.full((F, 2, 21, 3), np.nan)
    conf = np.zeros((F, 2))
    if hand_track is not None and len(hand_track):
        rows = {int(f): i for i, f in enumerate(hand_track.frame_ids)}
        for k, f in enumerate(np.asarray(person.frame_ids)):
            i = rows.get(int(f))
            if i is not None:
                world[k] = hand_track.world[i]
                conf[k] = hand_track.confidence[i]
    pose_hands, hand_rot, weight = fg.solve_hands(world, conf, fps)
    person.pose_hands = pose_hands.astype(np.float32)
    person.hand_confidence = weight.astype(np.float32)
    if refine_wrists and weight.any():
        refined = fg.refine_wrists(person.pose_cam, hand_rot, weight)
        for side in fg.SIDES:
            j = fg.WRIST_OF_SIDE[side]
            person.pose_cam = np.asarray(person.pose_cam).copy()
            person.pose_world = np.asarray(person.pose_world).copy()
            person.pose_cam[:, j] = refined[:, j]
            person.pose_world[:, j] = refined[:, j]  # local rotations: the same in both chains
    person.info["hands"] = {"detected_fraction": [float(x) for x in (conf >= 0.5).mean(0)] if F else [0.0, 0.0],
                            "model": "mediapipe hand landmarks", "wrists_refined": bool(refine_wrists)}
    return person


def hand_settings(settings):
    """The people/hands settings of a capture's ``CaptureSettings``."""
    from ..people.hands import HandSettings

    return HandSettings(model_complexity=1 if getattr(settings, "hand_model", "lite") == "full" else 0,
                        stride=int(getattr(settings, "hand_stride", 1)))


def attach_hands(video_path, tracks, persons: dict, settings, progress=None) -> dict:
    """Hands of every solved person (``persons`` {track id: PersonResult}, changed in place).

    Rows whose hands were found during tracking (``tracks.live["hands"]``, the one-decode capture)
    are taken from there; only the rest of the clip is read again."""
    from ..people.hands import detect_hands

    sink = progress_mod.ensure(progress)
    ids = [tid for tid in persons if tid in tracks.tracks]
    sink.update("find hands", 0, 1, f"{len(ids)} person(s)")
    found = detect_hands(str(video_path), tracks, hand_settings(settings), progress=progress,
                         cache_dir=settings.cache_dir or None, track_ids=ids,
                         live=getattr(tracks, "live", {}).get("hands")) if ids else None
    for tid, person in persons.items():
        hand_track = None if found is None else found.hands.get(tid)
        hands_for_person(person, hand_track, float(tracks.fps))
    return persons
