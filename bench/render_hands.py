"""Rendered hand clips with exact finger truth: the CC0 MakeHuman body with 30 finger bones.

The body of bench.render_body (24 SMPL joints) gets the 30 MANO finger joints at the hm08 mesh's
finger joint cubes; the fingers' skinning weights are the CC0 ``weights.default.json`` of the
MakeHuman default rig (bones ``finger1..5-1..3``; finger 1 = thumb), taken out of the body's
weights. The person stands with both upper arms out to the sides and the forearms up, palms to
the front, and the hands play a fixed program (:func:`finger_program`): a curl cycle, a spread
cycle, a fist, and a wave of the wrist with open fingers. The camera is static, in front of the
person (``front``) or at the person's left (``side``: the right hand is hidden behind the head
and the left hand, and is marked occluded).

Truth file (``<clip>_hands.npz``): ``pose_hands`` (F, 30, 3, 3) the local finger rotations
(wham_blender.body.fingers conventions, SMPL-H order), ``points_2d`` (F, 2, 21, 2) projected
wrist + 20 finger points in MediaPipe order, ``visible`` (F, 2) the hand is unoccluded,
``K``, ``fps``, ``view``.

Usage::

    python -m bench.render_hands --view front --width 854 --height 480 --frames 48 --out /tmp/h/front.mp4
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from wham_blender.body import fingers as fg
from wham_blender.body import skeleton
from wham_blender.errors import InputError

from .render_body import _group_indices, load_body, mpfb2_dir

VIEWS = ("front", "side")
# MakeHuman finger number of each SMPL-H finger (1 = thumb).
_MH_FINGER = {"index": 2, "middle": 3, "pinky": 5, "ring": 4, "thumb": 1}


@dataclass(frozen=True)
class HandBody:
    """The render body plus finger joints: weights (V, 54), mesh_joints (54, 3) in the A-pose."""

    body: object
    weights: np.ndarray
    mesh_joints: np.ndarray
    parents: tuple
    names: tuple


@lru_cache(maxsize=1)
def load_hand_body() -> HandBody:
    body = load_body()
    root = mpfb2_dir()
    groups = json.loads((root / "mesh_metadata/basemesh_vertex_groups.json").read_text())
    raw = json.loads((root / "rigs/standard/weights.default.json").read_text())["weights"]
    V = len(body.vertices)
    fingers = np.zeros((V, 30))
    joints = np.zeros((30, 3))
    parents = list(skeleton.PARENTS)
    for s, (side, tag) in enumerate((("left", "l"), ("right", "r"))):
        for f, finger in enumerate(fg.FINGERS):
            n = _MH_FINGER[finger]
            for k in range(1, 4):
                j = s * 15 + f * 3 + (k - 1)
                cube = _group_indices(groups, f"joint-{tag}-finger-{n}-{k}")
                joints[j] = body.vertices[cube].mean(0)
                pairs = np.asarray(raw.get(f"finger{n}-{k}.{tag.upper()}", []), float).reshape(-1, 2)
                np.add.at(fingers[:, j], pairs[:, 0].astype(int), pairs[:, 1])
                parents.append(skeleton.JOINT_NAMES.index(f"{side}_wrist") if k == 1 else 24 + j - 1)
    fingers = np.round(fingers, 3)
    total = np.clip(fingers.sum(1, keepdims=True), 0, 1)
    fingers = np.where(total > 0, fingers / np.maximum(fingers.sum(1, keepdims=True), 1e-9) * total, 0)
    w24 = body.weights * (1 - total)
    weights = np.concatenate([w24, fingers], axis=1)
    weights = np.round(weights, 3)
    weights /= weights.sum(1, keepdims=True)
    names = skeleton.JOINT_NAMES + fg.HAND_JOINT_NAMES
    return HandBody(body, weights, np.concatenate([body.mesh_joints, joints]), tuple(parents), names)


def rest_template(hb: HandBody, side: str) -> np.ndarray:
    """The hand rest (20, 3) of the render body in the T-pose frame (MediaPipe order 1..20)."""
    j = skeleton.JOINT_NAMES.index(f"{side}_wrist")
    A, w = hb.body.correction[j], hb.body.mesh_joints[j]
    pts = np.zeros((20, 3))
    s = fg.SIDES.index(side)
    for f, finger in enumerate(fg.FINGERS):
        chain = fg.MP_CHAINS[finger]
        for k in range(3):
            pts[chain[k] - 1] = A @ (hb.mesh_joints[24 + s * 15 + f * 3 + k] - w)
    root = mpfb2_dir()
    groups = json.loads((root / "mesh_metadata/basemesh_vertex_groups.json").read_text())
    tag = side[0]
    for finger in fg.FINGERS:
        cube = _group_indices(groups, f"joint-{tag}-finger-{_MH_FINGER[finger]}-4")
        pts[fg.MP_CHAINS[finger][3] - 1] = A @ (hb.body.vertices[cube].mean(0) - w)
    return pts


def finger_program(n_frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flexion (F, 15), spread (F, 15) radians and wrist wave angle (F,) of the hand program.

    Four equal parts: curl cycle, spread cycle, fist (close and hold), wave with open fingers."""
    F = n_frames
    t = np.arange(F) / max(F - 1, 1)
    flex, spread, wave = np.zeros((F, 15)), np.zeros((F, 15)), np.zeros(F)
    full = np.radians([[70, 90, 60]] * 4 + [[25, 40, 50]])          # curl cycle maxima (index..thumb)
    fist = np.radians([[85, 100, 70]] * 4 + [[35, 50, 60]])
    spread_max = np.radians([15, 0, -22, -10, 25])                     # index, middle, pinky, ring, thumb
    for i in range(F):
        part, u = min(int(t[i] * 4), 3), (t[i] * 4) % 1 if t[i] < 1 else 1.0
        if part == 0:
            flex[i] = (0.5 - 0.5 * np.cos(2 * np.pi * u)) * full.ravel()
        elif part == 1:
            for f in range(5):
                spread[i, f * 3] = np.sin(2 * np.pi * u) * spread_max[f]
            flex[i] = np.radians(8.0)
        elif part == 2:
            flex[i] = min(1.0, 2 * u) * fist.ravel()
        else:
            flex[i] = np.radians(5.0)
            wave[i] = np.radians(25.0) * np.sin(3 * np.pi * u)
    return flex, spread, wave


def _arm_pose(n_frames: int, wave: np.ndarray) -> np.ndarray:
    """Body local rotations (F, 24, 3, 3): upper arms out, forearms up, palms forward."""
    local = np.tile(np.eye(3), (n_frames, 24, 1, 1))
    left_fa = np.array([[0.0, 0, -1], [1, 0, 0], [0, -1, 0]])   # +x → +y (up), palm (−y) → +z
    right_fa = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # −x → +y, palm → +z
    J = skeleton.JOINT_NAMES.index
    local[:, J("left_elbow")] = left_fa
    local[:, J("right_elbow")] = right_fa
    for side in fg.SIDES:
        p = fg.palm_direction(side)
        local[:, J(f"{side}_wrist")] = fg.axis_angle(np.tile(p, (n_frames, 1)), wave * (1 if side == "left" else -1))
    return local


@dataclass(frozen=True)
class HandClip:
    view: str
    width: int
    height: int
    n_frames: int
    distance: float
    fps: int = 30


def pose_hand_body(hb: HandBody, local24: np.ndarray, pose_hands: np.ndarray):
    """Joints (F, 54, 3), deform (F, 54, 3, 4) and the 21 hand points per side (F, 2, 21, 3)."""
    from .render_body import pose_body

    body = hb.body
    root = np.tile(body.rest_joints[0], (len(local24), 1))
    posed = pose_body(body, local24, root)
    F = len(local24)
    joints = np.zeros((F, 54, 3))
    joints[:, :24] = posed.joints
    lin = np.zeros((F, 54, 3, 3))
    lin[:, :24] = posed.global_rot @ body.correction[None]
    hand_pts = np.zeros((F, 2, 21, 3))
    for s, side in enumerate(fg.SIDES):
        wj = skeleton.JOINT_NAMES.index(f"{side}_wrist")
        A, G0 = body.correction[wj], posed.global_rot[:, wj]
        tmpl = np.concatenate([np.zeros((1, 3)), rest_template(hb, side)])
        hand_pts[:, s, 0] = posed.joints[:, wj]
        for f, finger in enumerate(fg.FINGERS):
            chain = fg.MP_CHAINS[finger]
            G = G0
            base = posed.joints[:, wj] + np.einsum("fab,b->fa", G0, tmpl[chain[0]])
            hand_pts[:, s, chain[0]] = base
            for k in range(3):
                j = 24 + s * 15 + f * 3 + k
                G = G @ pose_hands[:, s * 15 + f * 3 + k]
                joints[:, j] = hand_pts[:, s, chain[k]]
                lin[:, j] = G @ A[None]
                hand_pts[:, s, chain[k + 1]] = hand_pts[:, s, chain[k]] + np.einsum(
                    "fab,b->fa", G, tmpl[chain[k + 1]] - tmpl[chain[k]])
    offset = joints - np.einsum("fjab,jb->fja", lin, hb.mesh_joints)
    deform = np.concatenate([lin, offset[..., None]], axis=-1)
    return joints, deform, hand_pts


def _build_blender(hb: HandBody, name: str):
    from .render_rig import Outfit, _assign_weights_and_parts, _delete_unkept, _import_mesh, build_armature

    mesh_obj = _import_mesh(hb.body, name + "_mesh")
    _assign_weights_and_parts(mesh_obj, replace(hb.body, weights=hb.weights[:, :24]), Outfit())
    for j in range(24, 54):
        group = mesh_obj.vertex_groups.new(name=hb.names[j])
        col = hb.weights[:, j]
        idx = np.nonzero(col > 0)[0]
        for w in np.unique(col[idx]):
            group.add(idx[col[idx] == w].tolist(), float(w), "REPLACE")
    _delete_unkept(mesh_obj, hb.body.keep)
    obj = build_armature(name, hb.names, hb.parents, hb.mesh_joints, tail=0.02)
    mesh_obj.parent = obj
    mod = mesh_obj.modifiers.new("Armature", "ARMATURE")
    mod.object = obj
    return obj, mesh_obj


def _animate(obj, hb: HandBody, deform: np.ndarray) -> None:
    from .render_rig import Y_TO_Z, _mat4, _quat_wxyz, key_channels

    conv = _mat4(Y_TO_Z, np.zeros(3))
    deform_b = conv @ _mat4(deform[..., :3], deform[..., 3]) @ conv.T
    bones = obj.data.bones
    rest = np.asarray([np.asarray(bones[n].matrix_local) for n in hb.names])
    posed = deform_b @ rest[None]
    basis = np.empty_like(posed)
    for j in range(len(hb.names)):
        p = hb.parents[j]
        basis[:, j] = np.linalg.inv(rest[j]) @ (posed[:, j] if p < 0 else rest[p] @ np.linalg.inv(posed[:, p]) @ posed[:, j])
    quats = _quat_wxyz(basis[..., :3, :3])
    channels = {}
    for j, name in enumerate(hb.names):
        channels[f'pose.bones["{name}"].location'] = basis[:, j, :3, 3]
        channels[f'pose.bones["{name}"].rotation_quaternion'] = quats[:, j]
    key_channels(obj, channels, 1)


def camera_for(clip: HandClip, hb: HandBody) -> tuple[np.ndarray, np.ndarray]:
    from .render_camera import look_at

    lift = 0.28 if clip.view == "front" else 0.0  # the side view also shows the torso (for the body tracker)
    target = np.array([0.0, hb.body.rest_joints[skeleton.JOINT_NAMES.index("left_shoulder"), 1] + lift, 0.0])
    offset = np.array([0, 0, clip.distance]) if clip.view == "front" else np.array([clip.distance, 0, 0])
    pos = np.tile(target + offset, (clip.n_frames, 1))
    return pos, look_at(pos, np.tile(target, (clip.n_frames, 1)))


def render_hand_clip(out_path, clip: HandClip) -> dict:
    """Render one clip to ``out_path`` (.mp4) and write ``<stem>_hands.npz``; returns a summary."""
    out_path = Path(out_path)
    if out_path.suffix.lower() != ".mp4":
        raise InputError(f"output must be an .mp4 file, got {out_path.name}")
    if clip.view not in VIEWS:
        raise InputError(f"view must be one of {', '.join(VIEWS)}, got {clip.view!r}")
    if clip.n_frames < 4:
        raise InputError(f"frames must be at least 4, got {clip.n_frames}")
    from wham_blender.io.atomic import write_npz

    from .render_scene import RenderSettings, add_camera, add_sun, build_environment, intrinsics, reset_scene
    from .render_truth import project

    hb = load_hand_body()
    flex, spread, wave = finger_program(clip.n_frames)
    pose_hands = np.concatenate([fg.compose(side, flex, spread) for side in fg.SIDES], axis=1)
    local24 = _arm_pose(clip.n_frames, wave)
    joints, deform, hand_pts = pose_hand_body(hb, local24, pose_hands)
    settings = RenderSettings(width=clip.width, height=clip.height, fps=clip.fps, lens_mm=35.0)
    cam_pos, cam_R = camera_for(clip, hb)
    K = intrinsics(settings)
    scene = reset_scene(settings)
    build_environment(0)
    add_sun()
    obj, _ = _build_blender(hb, "person0")
    _animate(obj, hb, deform)
    add_camera(settings, cam_R, cam_pos)
    from .render_scene import render_video

    t0 = time.monotonic()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    render_video(scene, out_path.resolve(), clip.n_frames, settings)
    render_s = time.monotonic() - t0
    uv, _ = project(hand_pts.reshape(clip.n_frames, 42, 3), K, cam_R, cam_pos)
    visible = np.ones((clip.n_frames, 2), bool)
    if clip.view == "side":
        visible[:, 1] = False  # the right hand is behind the head and the left hand
    truth = out_path.with_name(out_path.stem + "_hands.npz")
    write_npz(truth, {"pose_hands": pose_hands.astype(np.float32), "points_2d": uv.reshape(clip.n_frames, 2, 21, 2),
                      "points_3d": hand_pts, "visible": visible, "K": K, "fps": np.float64(clip.fps),
                      "view": np.array(clip.view), "local24": local24})
    return {"video": str(out_path), "truth": str(truth), "render_s": render_s}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--view", default="front", choices=VIEWS)
    ap.add_argument("--width", type=int, default=854)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--distance", type=float, default=1.6)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    try:
        print(json.dumps(render_hand_clip(a.out, HandClip(a.view, a.width, a.height, a.frames, a.distance))))
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
