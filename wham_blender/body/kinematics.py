"""Inverse and forward kinematics of the default 24-joint skeleton shared by the solvers and training.

- :func:`solve_global_rotations` turns joint positions (plus twist hints) into global joint rotations
  of the default skeleton: every bone points exactly where the observed bone points, the twist about
  it is the best fit to the hints (hinge planes of knees/elbows, hip/shoulder lines ...).
- :func:`coco_from_joints` / :func:`sites_from_joints` derive COCO-17 points and heel/toe sites.
- :func:`contact_labels` follows WHAM (spec §7): 1 / (1 + exp(α (v − v_t) / v_t)) on the heel and
  toe speed, v_t = 1 cm per 30 fps frame, α = 5.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import InputError
from . import skeleton

# Head landmarks of the default skeleton, in the head joint's frame, as fractions of height.
# Estimates from adult head anthropometry (eye height ≈ 0.936 H, interpupillary ≈ 0.037 H,
# head breadth at the ears ≈ 0.088 H, nose tip ≈ 6 cm ahead of the eyes' plane); they place
# COCO's face points and are the rest directions the eye line is fitted against.
HEAD_POINT_FRACTIONS = {
    "nose": (0.0, 0.030, 0.068),
    "left_eye": (0.0185, 0.046, 0.050), "right_eye": (-0.0185, 0.046, 0.050),
    "left_ear": (0.044, 0.036, -0.004), "right_ear": (-0.044, 0.036, -0.004),
}
# COCO body points taken straight from SMPL joints (COCO index → SMPL index).
COCO_BODY_JOINTS = {5: 16, 6: 17, 7: 18, 8: 19, 9: 20, 10: 21, 11: 1, 12: 2, 13: 4, 14: 5, 15: 7, 16: 8}

CONTACT_VELOCITY = 0.01  # v_t: metres per frame at 30 fps (spec §7)
CONTACT_ALPHA = 5.0      # α
WHAM_FPS = 30.0



# ------------------------------------------------------------------------------------------
# Rotation fitting
# ------------------------------------------------------------------------------------------
def _normalize(v: np.ndarray, eps: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors and lengths of (..., 3); zero / non-finite vectors give 0 and length 0."""
    v = np.where(np.isfinite(v), v, 0.0)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > eps, v / np.maximum(n, eps), 0.0), n[..., 0]


def kabsch(rest: np.ndarray, obs: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Rotations R minimising Σ_k w_k |R a_k − b_k|² per frame.

    Args:
        rest: (K, 3) or (F, K, 3) vectors a_k.
        obs: (F, K, 3) vectors b_k.
        weights: (F, K) non-negative weights.
    Returns:
        (F, 3, 3) proper rotations (identity where every weight is zero).
    """
    rest = np.broadcast_to(rest, obs.shape)
    h = np.einsum("fk,fki,fkj->fij", weights, rest, obs)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    d = np.where(d == 0, 1.0, d)
    fix = np.broadcast_to(np.eye(3), h.shape).copy()
    fix[:, 2, 2] = d
    rot = np.swapaxes(vt, -1, -2) @ fix @ np.swapaxes(u, -1, -2)
    empty = weights.sum(axis=1) <= 0
    rot[empty] = np.eye(3)
    return rot


def rotation_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(F, 3, 3) smallest rotations taking unit vectors u (F, 3) onto v (F, 3)."""
    axis = np.cross(u, v)
    s = np.linalg.norm(axis, axis=-1)
    c = np.clip(np.sum(u * v, axis=-1), -1.0, 1.0)
    angle = np.arctan2(s, c)
    # Anti-parallel: any axis perpendicular to u.
    perp = np.cross(u, np.array([1.0, 0.0, 0.0]))
    small = np.linalg.norm(perp, axis=-1) < 1e-6
    perp[small] = np.cross(u[small], np.array([0.0, 1.0, 0.0]))
    axis = np.where((s < 1e-9)[:, None], perp, axis)
    axis = _normalize(axis)[0]
    return Rotation.from_rotvec(axis * angle[:, None]).as_matrix()


def two_bone_ik(hip: np.ndarray, knee: np.ndarray, end: np.ndarray, goal: np.ndarray,
                distance: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(R_upper, R_lower) (F, 3, 3): the world turns that bring the end of a two-bone chain
    hip → knee → end (F, 3 each) ``distance`` (F,) from the hip towards ``goal`` (F, 3) — by default
    the goal's own distance, clipped to what the chain reaches. The knee stays on its side of the
    hip → goal line; the upper bone turns by R_upper about the hip, the lower by R_lower @ R_upper."""
    l1 = np.linalg.norm(knee - hip, axis=-1)
    l2 = np.linalg.norm(end - knee, axis=-1)
    to = goal - hip
    if distance is None:
        distance = np.clip(np.linalg.norm(to, axis=-1), np.abs(l1 - l2) + 1e-6, l1 + l2 - 1e-6)
    u = _normalize(to, 1e-12)[0]
    along = (l1 ** 2 - l2 ** 2 + distance ** 2) / (2 * distance)
    out = np.sqrt(np.maximum(l1 ** 2 - along ** 2, 0.0))
    side = _normalize((knee - hip) - ((knee - hip) * u).sum(-1, keepdims=True) * u, 1e-12)[0]
    knee_new = hip + along[:, None] * u + out[:, None] * side
    end_new = hip + distance[:, None] * u
    r_upper = rotation_between(_normalize(knee - hip)[0], _normalize(knee_new - hip)[0])
    r_lower = rotation_between(_normalize(np.einsum("fij,fj->fi", r_upper, end - knee))[0],
                               _normalize(end_new - knee_new)[0])
    return r_upper, r_lower


def _hinge_weight(sin_angle: np.ndarray, full_at_deg: float = 25.0) -> np.ndarray:
    """Trust in a hinge axis from the sine of the bend angle: 0 when straight, 1 past ~25°."""
    return np.clip(sin_angle / np.sin(np.radians(full_at_deg)), 0.0, 1.0) ** 2


SPINE_JOINTS = (3, 6, 9)  # spine1, spine2, spine3


def solve_global_rotations(joints: np.ndarray, rest_joints: np.ndarray,
                           hints: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray | float]]] | None = None,
                           distribute_spine: bool = True) -> np.ndarray:
    """Global joint rotations of a skeleton whose joints should sit at ``joints``.

    Every limb joint with one child is turned so its bone points exactly at the child's target
    (swing); its twist is a weighted least-squares (Kabsch) fit of direction pairs: built-in
    ones (knee and elbow hinge planes) plus ``hints``, and a weak pull towards the parent's
    orientation so the twist stays defined when every other cue vanishes (a straight limb).

    The torso is fitted as two frames: the pelvis (hip line, hip centre → neck) and the chest
    = spine3 (collar line, spine3 → neck).  With ``distribute_spine`` the rotation between them
    is shared equally by spine1–3 (robust to spines whose joints differ from SMPL's, such as
    the iClone rig's short waist bone); otherwise each spine bone points at its own target.

    Args:
        joints: (F, 24, 3) target joint positions (any common frame; NaN = unknown).
        rest_joints: (24, 3) rest skeleton (skeleton.py convention).
        hints: joint index → list of (rest direction (3,), observed direction (F, 3),
            weight float or (F,)) extra pairs.
        distribute_spine: share the pelvis → chest rotation over the three spine joints.
    Returns:
        (F, 24, 3, 3) global rotations: R_j maps the rest frame to the observed frame.
    """
    joints = np.asarray(joints, dtype=np.float64)
    rest = np.asarray(rest_joints, dtype=np.float64)
    n = joints.shape[0]
    hints = hints or {}
    children = {j: [c for c in range(skeleton.NUM_JOINTS) if skeleton.PARENTS[c] == j]
                for j in range(skeleton.NUM_JOINTS)}

    def vec(a, b):  # observed and rest direction from joint a to joint b
        return joints[:, b] - joints[:, a], rest[b] - rest[a]

    hip_line, hip_line_rest = vec(2, 1)
    collar_line, collar_line_rest = vec(14, 13)
    hip_mid, hip_mid_rest = 0.5 * (joints[:, 1] + joints[:, 2]), 0.5 * (rest[1] + rest[2])
    if distribute_spine:  # hip centre → neck (see _solve_torso)
        up, up_rest = joints[:, 12] - hip_mid, rest[12] - hip_mid_rest
    else:
        up, up_rest = joints[:, 3] - hip_mid, rest[3] - hip_mid_rest
    pairs: dict[int, list] = {j: [] for j in range(skeleton.NUM_JOINTS)}
    pairs[0] += [(hip_line_rest, hip_line, 1.0), (up_rest, up, 1.0)]
    if not distribute_spine:
        pairs[3] += [(hip_line_rest, hip_line, 1.0)]
        mid_line = _normalize(hip_line)[0] + _normalize(collar_line)[0]
        pairs[6] += [(_normalize(hip_line_rest)[0] + _normalize(collar_line_rest)[0], mid_line, 1.0)]
    pairs[9] += [(collar_line_rest, collar_line, 1.0)]
    pairs[12] += [(collar_line_rest, collar_line, 0.5)]
    for hip, knee, ankle in ((1, 4, 7), (2, 5, 8)):
        pairs.update(_hinge_pairs(pairs, joints, rest, hip, knee, ankle, bend_rest=(0.0, 0.0, -1.0)))
    for shoulder, elbow, wrist in ((16, 18, 20), (17, 19, 21)):
        pairs.update(_hinge_pairs(pairs, joints, rest, shoulder, elbow, wrist, bend_rest=(0.0, 0.0, 1.0)))
    for j, extra in hints.items():
        pairs[j] += list(extra)

    glob = np.empty((n, skeleton.NUM_JOINTS, 3, 3))

    def solve(j, parent_rot, primary_child=None):
        # Weak pull to the parent orientation (two axes fix all three rotational DOF).
        fit = [(np.eye(3)[0], parent_rot[:, :, 0], 1e-3), (np.eye(3)[2], parent_rot[:, :, 2], 1e-3)]
        fit += pairs[j]
        if primary_child is None:
            return _fit(fit, n)
        obs_p, rest_p = vec(j, primary_child)
        fit.append((rest_p, obs_p, 1.0))
        rot = _fit(fit, n)
        return _swing_onto(rot, _normalize(rest_p)[0], *_normalize(obs_p))

    if distribute_spine:
        _solve_torso(glob, solve, pairs, joints, rest, n)
    for j in range(skeleton.NUM_JOINTS):
        if distribute_spine and j in (0,) + SPINE_JOINTS:
            continue  # the torso is solved above
        parent = skeleton.PARENTS[j]
        parent_rot = np.broadcast_to(np.eye(3), (n, 3, 3)) if parent < 0 else glob[:, parent]
        kids = children[j]
        if not kids and not pairs[j]:
            glob[:, j] = parent_rot  # leaf without cues: local identity
            continue
        primary = kids[0] if len(kids) == 1 else (12 if j == 9 else None)  # spine3: the neck
        glob[:, j] = solve(j, parent_rot, primary)
    return glob


def _swing_onto(rot: np.ndarray, rest_dir: np.ndarray, obs_dir: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Turn (F, 3, 3) rotations by the smallest rotation that maps rest_dir exactly onto obs_dir."""
    ok = length > 1e-9
    cur = np.einsum("fij,j->fi", rot, rest_dir)
    rot = rot.copy()
    rot[ok] = rotation_between(cur[ok], obs_dir[ok]) @ rot[ok]
    return rot


def _spine_local(pelvis: np.ndarray, chest: np.ndarray) -> np.ndarray:
    """(F, 3, 3) local rotation shared by spine1–3 so that pelvis · L³ = chest."""
    rel = Rotation.from_matrix(np.swapaxes(pelvis, 1, 2) @ chest).as_rotvec()
    return Rotation.from_rotvec(rel / 3.0).as_matrix()


def _solve_torso(glob, solve, pairs, joints, rest, n, iterations: int = 12) -> None:
    """Pelvis, spine1–3 and chest rotations with the spine bend shared by the three spine joints.

    The chest (spine3) comes from its neck bone and collar line.  The pelvis comes from the hip
    line and the hip-centre → neck direction; as the spine bends, that direction moves in the
    pelvis frame, so it is predicted from the current bend and the pelvis refitted (a few
    fixed-point steps), which inverts the skeleton's own FK exactly.
    """
    offsets = skeleton.bone_offsets(rest)
    hip_mid_rest = 0.5 * (rest[1] + rest[2]) - rest[0]
    up_obs = joints[:, 12] - 0.5 * (joints[:, 1] + joints[:, 2])
    hip_pair = pairs[0][0]
    identity = np.broadcast_to(np.eye(3), (n, 3, 3))
    pelvis = solve(0, identity)
    chest = solve(9, pelvis, 12)
    for _ in range(iterations):
        bend = _spine_local(pelvis, chest)
        bend2 = bend @ bend
        up_rest = (offsets[3] + bend @ offsets[6] + bend2 @ offsets[9] + bend2 @ bend @ offsets[12]
                   - hip_mid_rest)  # (F, 3)
        pelvis = _fit([(np.eye(3)[0], identity[:, :, 0], 1e-3), (np.eye(3)[2], identity[:, :, 2], 1e-3),
                       hip_pair, (up_rest, up_obs, 1.0)] + pairs[0][2:], n)
    bend = _spine_local(pelvis, chest)
    glob[:, 0] = pelvis
    glob[:, 3] = pelvis @ bend
    glob[:, 6] = glob[:, 3] @ bend
    glob[:, 9] = glob[:, 6] @ bend


def _hinge_pairs(pairs, joints, rest, a, b, c, bend_rest) -> dict:
    """Add the hinge-axis pair of a knee or elbow (joints a→b→c) to joints a and b.

    The hinge axis is (upper × lower) of the observed limb; its rest counterpart is
    (rest upper × the direction the lower limb swings to when the joint flexes).
    """
    upper, _ = _normalize(joints[:, b] - joints[:, a])
    lower, _ = _normalize(joints[:, c] - joints[:, b])
    axis = np.cross(upper, lower)
    sin_angle = np.linalg.norm(axis, axis=-1)
    rest_upper = _normalize(rest[b] - rest[a])[0]
    rest_axis = np.cross(rest_upper, np.asarray(bend_rest))
    w = _hinge_weight(sin_angle)
    out = {a: pairs[a] + [(rest_axis, axis, w)], b: pairs[b] + [(rest_axis, axis, w)]}
    return out


def _fit(fit: list, n: int) -> np.ndarray:
    """Kabsch over a list of (rest (3,) or (F, 3), obs (F, 3), weight) pairs, unit-normalised."""
    rest = np.stack([_normalize(np.broadcast_to(np.asarray(r, dtype=np.float64), (n, 3)))[0]
                     for r, _, _ in fit], axis=1)
    obs_list, w_list = [], []
    for _, o, w in fit:
        unit, length = _normalize(np.broadcast_to(o, (n, 3)))
        obs_list.append(unit)
        w_list.append(np.broadcast_to(np.asarray(w, dtype=np.float64), (n,)) * (length > 1e-9))
    return kabsch(rest, np.stack(obs_list, axis=1), np.stack(w_list, axis=1))


def local_from_global(global_rot: np.ndarray) -> np.ndarray:
    """(…, 24, 3, 3) local rotations R_parentᵀ · R_joint from global ones."""
    local = np.array(global_rot, dtype=np.float64, copy=True)
    for j in range(1, skeleton.NUM_JOINTS):
        p = skeleton.PARENTS[j]
        local[..., j, :, :] = np.swapaxes(global_rot[..., p, :, :], -1, -2) @ global_rot[..., j, :, :]
    return local


# ------------------------------------------------------------------------------------------
# Derived points and labels
# ------------------------------------------------------------------------------------------
def head_points(height: float = skeleton.DEFAULT_HEIGHT) -> np.ndarray:
    """(5, 3) nose, left/right eye, left/right ear offsets in the head joint's rest frame."""
    return np.array([HEAD_POINT_FRACTIONS[k] for k in skeleton.COCO_NAMES[:5]]) * height


def coco_from_joints(joints: np.ndarray, global_rot: np.ndarray,
                     height: float = skeleton.DEFAULT_HEIGHT) -> np.ndarray:
    """COCO-17 points of the default skeleton.

    Body points are SMPL joints (shoulders, elbows, wrists, hips, knees, ankles); the face
    points are fixed offsets (:data:`HEAD_POINT_FRACTIONS` × height) carried by the head joint.

    Args:
        joints: (…, 24, 3) joint positions.
        global_rot: (…, 24, 3, 3) global joint rotations.
        height: body height the face offsets scale with.
    Returns:
        (…, 17, 3) points in COCO order.
    """
    joints = np.asarray(joints, dtype=np.float64)
    out = np.empty(joints.shape[:-2] + (17, 3))
    head = skeleton.JOINT_NAMES.index("head")
    out[..., :5, :] = joints[..., head:head + 1, :] + np.einsum(
        "...ij,kj->...ki", np.asarray(global_rot)[..., head, :, :], head_points(height))
    for coco, smpl in COCO_BODY_JOINTS.items():
        out[..., coco, :] = joints[..., smpl, :]
    return out


def sites_from_joints(joints: np.ndarray, global_rot: np.ndarray, rest_joints: np.ndarray,
                      height: float = skeleton.DEFAULT_HEIGHT) -> np.ndarray:
    """(…, 4, 3) heel and toe points (skeleton.CONTACT_NAMES order) carried by the foot joints."""
    rest_sites = skeleton.default_sites(height)
    out = np.empty(np.asarray(joints).shape[:-2] + (4, 3))
    for k, name in enumerate(skeleton.CONTACT_NAMES):
        j = skeleton.SITE_PARENTS[name]
        out[..., k, :] = joints[..., j, :] + np.einsum("...ij,j->...i", global_rot[..., j, :, :],
                                                        rest_sites[k] - rest_joints[j])
    return out


def contact_labels(sites: np.ndarray, fps: float) -> np.ndarray:
    """WHAM's soft contact labels from heel/toe speed (spec §7).

    label = 1 / (1 + exp(α (v − v_t) / v_t)), v = site speed in metres per 30 fps frame,
    v_t = 0.01, α = 5.  Frame 0 takes the speed of frame 1.

    Args:
        sites: (F, 4, 3) heel/toe positions, metres.
        fps: frame rate of ``sites``.
    Returns:
        (F, 4) labels in [0, 1].
    """
    sites = np.asarray(sites, dtype=np.float64)
    if sites.ndim != 3 or sites.shape[1:] != (4, 3):
        raise InputError(f"contact_labels: sites must be (F, 4, 3), got {sites.shape}")
    if not fps > 0:
        raise InputError(f"contact_labels: fps must be positive, got {fps}")
    if len(sites) < 2:
        return np.ones(sites.shape[:2])
    speed = np.linalg.norm(np.diff(sites, axis=0), axis=-1) * (fps / WHAM_FPS)
    speed = np.concatenate([speed[:1], speed], axis=0)
    z = np.clip(CONTACT_ALPHA * (speed - CONTACT_VELOCITY) / CONTACT_VELOCITY, -60.0, 60.0)
    return 1.0 / (1.0 + np.exp(z))
