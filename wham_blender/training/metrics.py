"""Accuracy metrics with the definitions the WHAM paper evaluates with.

The definitions follow the paper's evaluation code (WHAM ``lib/eval``, which takes the world
metrics from SLAHMR); this is an independent numpy implementation of them:

- **MPJPE** (mm): per-frame mean joint distance after subtracting each skeleton's hip midpoint
  (SMPL joints 1 and 2, as the paper's evaluation does).
- **PA-MPJPE** (mm): the same after a per-frame similarity (Procrustes) alignment.
- **Accel** (m/s²): mean over joints of ‖a_pred − a_true‖, a = x[t−1] − 2x[t] + x[t+1] on the
  hip-centred joints, times fps².
- **W-MPJPE100** (mm): world joints in chunks of 100 frames; each chunk's prediction is aligned to
  the truth with the similarity transform that best fits the chunk's **first two frames**.
- **WA-MPJPE100** (mm): the same, aligned with the similarity fitted to the **whole chunk**.
  (:func:`world_mpjpe_starts`, not the paper's: W-MPJPE100 averaged over the chunks' start frame.)
- **RTE** (%): root (pelvis) trajectory rigidly aligned (rotation + translation, no scale) to the
  truth over the whole sequence; per-frame distance divided by the true path length, × 100.
- **Jitter** (10 m/s³): mean norm of the third difference of the predicted world joints × fps³,
  divided by 10 (the paper's unit).
- **Foot sliding** (mm): the predicted foot points' displacement between consecutive frames, over
  the frames where the true foot point moved less than 1 cm.

All functions take float arrays in metres and return per-frame (or per-contact-event) values, so
a benchmark can pool them over clips before averaging, as the paper does.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError

M_TO_MM = 1000.0
CHUNK = 100
FOOT_CONTACT_THRESHOLD = 0.01  # metres per frame


def _check_pair(pred, true, name: str) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    true = np.asarray(true, dtype=np.float64)
    if pred.shape != true.shape or pred.ndim < 2 or pred.shape[-1] != 3:
        raise InputError(f"{name}: prediction {pred.shape} and truth {true.shape} must have the same "
                         f"shape (..., 3)")
    if not (np.all(np.isfinite(pred)) and np.all(np.isfinite(true))):
        raise InputError(f"{name}: inputs contain NaN or infinite values")
    return pred, true


def similarity_align(Y: np.ndarray, X: np.ndarray, with_scale: bool = True):
    """Umeyama fit of ``s R X + t`` to ``Y``.

    Args:
        Y, X: (..., N, 3) corresponding point sets.
    Returns:
        s (...,), R (..., 3, 3), t (..., 3).
    """
    my, mx = Y.mean(axis=-2), X.mean(axis=-2)
    y0, x0 = Y - my[..., None, :], X - mx[..., None, :]
    n = Y.shape[-2]
    cov = np.einsum("...ni,...nj->...ij", y0, x0) / n
    U, D, Vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    sign = np.where(sign == 0, 1.0, sign)
    S = np.broadcast_to(np.eye(3), cov.shape).copy()
    S[..., 2, 2] = sign
    R = U @ S @ Vt
    if with_scale:
        var = np.sum(x0 ** 2, axis=(-1, -2)) / n
        s = np.einsum("...i,...i->...", D, np.diagonal(S, axis1=-2, axis2=-1)) / np.maximum(var, 1e-12)
    else:
        s = np.ones(Y.shape[:-2])
    t = my - s[..., None] * np.einsum("...ij,...j->...i", R, mx)
    return s, R, t


def _apply(s, R, t, X):
    return s[..., None, None] * np.einsum("...ij,...nj->...ni", R, X) + t[..., None, :]


# The paper centres camera-frame joints on the midpoint of the SMPL hips (joints 1 and 2).
HIP_JOINTS = (1, 2)


def _centre(joints, root):
    idx = list(root) if isinstance(root, (tuple, list)) else [root]
    return joints - joints[..., idx, :].mean(axis=-2, keepdims=True)


def mpjpe(pred, true, root=HIP_JOINTS) -> np.ndarray:
    """Per-frame MPJPE in mm after centring on the hip midpoint (``root`` joints); inputs (F, J, 3) metres."""
    pred, true = _check_pair(pred, true, "MPJPE")
    err = np.linalg.norm(_centre(pred, root) - _centre(true, root), axis=-1)
    return err.mean(axis=-1) * M_TO_MM


def pa_mpjpe(pred, true) -> np.ndarray:
    """Per-frame Procrustes-aligned MPJPE in mm; inputs (F, J, 3) metres."""
    pred, true = _check_pair(pred, true, "PA-MPJPE")
    s, R, t = similarity_align(true, pred)
    err = np.linalg.norm(_apply(s, R, t, pred) - true, axis=-1)
    return err.mean(axis=-1) * M_TO_MM


def accel_error(pred, true, fps: float = 30.0, root=HIP_JOINTS) -> np.ndarray:
    """Per-frame acceleration error in m/s² on hip-centred joints; (F, J, 3) → (F−2,)."""
    pred, true = _check_pair(pred, true, "Accel")
    if len(pred) < 3:
        raise InputError("Accel: needs at least 3 frames")
    p, g = _centre(pred, root), _centre(true, root)
    acc_p = p[:-2] - 2 * p[1:-1] + p[2:]
    acc_g = g[:-2] - 2 * g[1:-1] + g[2:]
    return np.linalg.norm(acc_p - acc_g, axis=-1).mean(axis=-1) * fps ** 2


def world_mpjpe(pred, true, chunk: int = CHUNK) -> tuple[np.ndarray, np.ndarray]:
    """W-MPJPE and WA-MPJPE per frame (mm) of world joints (F, J, 3), in chunks of ``chunk`` frames."""
    pred, true = _check_pair(pred, true, "W-MPJPE")
    w, wa = [], []
    for start in range(0, len(pred), chunk):
        p, g = pred[start:start + chunk], true[start:start + chunk]
        first = min(2, len(p))
        s, R, t = similarity_align(g[:first].reshape(-1, 3), p[:first].reshape(-1, 3))
        w.append(np.linalg.norm(_apply(s, R, t, p) - g, axis=-1).mean(axis=-1))
        s, R, t = similarity_align(g.reshape(-1, 3), p.reshape(-1, 3))
        wa.append(np.linalg.norm(_apply(s, R, t, p) - g, axis=-1).mean(axis=-1))
    return np.concatenate(w) * M_TO_MM, np.concatenate(wa) * M_TO_MM


def world_mpjpe_starts(pred, true, chunk: int = CHUNK, step: int = 5, share: float = 1 / 3) -> float:
    """W-MPJPE100 (mm) averaged over the chunks' start frame: the mean of :func:`world_mpjpe`'s
    W-MPJPE with the chunks beginning at frame 0, ``step``, 2·``step``, … up to ``share`` of the
    clip (or of one chunk). W-MPJPE aligns each chunk on its first two frames alone, so on a clip
    of one or two chunks it measures mostly those two frames' pose: on the bench's 3 s renders it
    ranges 97–289 mm over start frames 0–30 of one capture. Not a metric of the paper; for
    comparing two captures of the same clip (refined against unrefined, before against after)."""
    pred, true = _check_pair(pred, true, "W-MPJPE")
    last = max(int(min(len(pred), chunk) * share), 1)
    return float(np.mean([world_mpjpe(pred[k:], true[k:], chunk)[0].mean() for k in range(0, last, step)]))


def rte(pred_root, true_root) -> np.ndarray:
    """Root translation error per frame in % of the true path length; inputs (F, 3) metres."""
    pred_root, true_root = _check_pair(pred_root, true_root, "RTE")
    _, R, t = similarity_align(true_root, pred_root, with_scale=False)
    aligned = pred_root @ R.T + t
    path = np.linalg.norm(np.diff(true_root, axis=0), axis=-1).sum()
    if path <= 1e-6:
        raise InputError("RTE: the true root does not move; the metric is undefined for a static subject")
    return np.linalg.norm(aligned - true_root, axis=-1) / path * 100.0


def jitter(pred, fps: float = 30.0) -> np.ndarray:
    """Per-frame jitter of world joints (F, J, 3) in units of 10 m/s³ (the paper's)."""
    pred = np.asarray(pred, dtype=np.float64)
    if pred.ndim != 3 or len(pred) < 4:
        raise InputError(f"jitter: expected (F >= 4, J, 3) joints, got {pred.shape}")
    jerk = pred[3:] - 3 * pred[2:-1] + 3 * pred[1:-2] - pred[:-3]
    return np.linalg.norm(jerk * fps ** 3, axis=-1).mean(axis=-1) / 10.0


def foot_sliding(pred_feet, true_feet, threshold: float = FOOT_CONTACT_THRESHOLD) -> np.ndarray:
    """Predicted foot-point displacement (mm) over true contact events; inputs (F, P, 3) metres.

    A contact event is a (frame, point) pair whose true displacement to the next frame is below
    ``threshold`` (1 cm/frame by default).
    """
    pred_feet, true_feet = _check_pair(pred_feet, true_feet, "foot sliding")
    true_disp = np.linalg.norm(np.diff(true_feet, axis=0), axis=-1)
    pred_disp = np.linalg.norm(np.diff(pred_feet, axis=0), axis=-1)
    return pred_disp[true_disp < threshold] * M_TO_MM


def rotation_angle_deg(R_pred, R_true) -> np.ndarray:
    """Geodesic angle (degrees) between rotation matrices (..., 3, 3)."""
    R_pred = np.asarray(R_pred, dtype=np.float64)
    R_true = np.asarray(R_true, dtype=np.float64)
    rel = np.einsum("...ji,...jk->...ik", R_pred, R_true)
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def camera_rotation_error(cam_R_pred, cam_R_true) -> np.ndarray:
    """Per-frame camera orientation error (degrees) after aligning the first frames.

    Both inputs are world-to-camera rotations (F, 3, 3) whose world frames may differ by a
    constant rotation (e.g. one is anchored to the first camera); the prediction is re-anchored so
    that its first frame equals the truth's, then the geodesic angle is measured.
    """
    Rp = np.asarray(cam_R_pred, dtype=np.float64)
    Rt = np.asarray(cam_R_true, dtype=np.float64)
    if Rp.shape != Rt.shape or Rp.shape[-2:] != (3, 3):
        raise InputError(f"camera rotation error: shapes {Rp.shape} and {Rt.shape} differ or are not (F, 3, 3)")
    anchor = Rp[0].T @ Rt[0]
    return rotation_angle_deg(Rp @ anchor, Rt)


METRIC_NAMES = ("PA-MPJPE", "MPJPE", "Accel", "W-MPJPE100", "WA-MPJPE100", "RTE", "Jitter", "FS")
METRIC_UNITS = {"PA-MPJPE": "mm", "MPJPE": "mm", "Accel": "m/s²", "W-MPJPE100": "mm",
                "WA-MPJPE100": "mm", "RTE": "%", "Jitter": "10m/s³", "FS": "mm"}


def sequence_metrics(pred_cam_joints, true_cam_joints, pred_world_joints, true_world_joints,
                     pred_root, true_root, pred_feet, true_feet, fps: float = 30.0) -> dict[str, np.ndarray]:
    """All paper metrics of one sequence as per-frame arrays, keyed by METRIC_NAMES.

    Args:
        pred_cam_joints, true_cam_joints: (F, J, 3) camera-frame joints (joint 0 = pelvis).
        pred_world_joints, true_world_joints: (F, J, 3) world joints.
        pred_root, true_root: (F, 3) world pelvis positions.
        pred_feet, true_feet: (F, P, 3) world foot points (heels and toes).
    """
    w, wa = world_mpjpe(pred_world_joints, true_world_joints)
    return {
        "PA-MPJPE": pa_mpjpe(pred_cam_joints, true_cam_joints),
        "MPJPE": mpjpe(pred_cam_joints, true_cam_joints),
        "Accel": accel_error(pred_cam_joints, true_cam_joints, fps),
        "W-MPJPE100": w,
        "WA-MPJPE100": wa,
        "RTE": rte(pred_root, true_root),
        "Jitter": jitter(pred_world_joints, fps),
        "FS": foot_sliding(pred_feet, true_feet),
    }


def pool(per_sequence: list[dict[str, np.ndarray]]) -> dict[str, float]:
    """Mean of each metric over all frames of all sequences (the paper's pooling)."""
    out = {}
    for name in METRIC_NAMES:
        values = [np.ravel(d[name]) for d in per_sequence if name in d]
        values = np.concatenate(values) if values else np.zeros(0)
        out[name] = float(values.mean()) if values.size else float("nan")
    return out


def score_person(person, truth: dict, fps: float = 30.0) -> dict[str, np.ndarray]:
    """Paper metrics of a solved ``PersonResult`` against a synthetic sequence's truth.

    Args:
        person: a results-contract PersonResult on the default skeleton (``rest_joints``).
        truth: a sequence from ``synthetic.benchmark_sequence`` (``joints_cam`` pelvis-centred
            camera-frame joints, ``world_joints``, ``world_pelvis``, ``world_sites``).
    """
    from ..body import skeleton
    from ..body.kinematics import sites_from_joints

    rest = np.asarray(person.rest_joints if person.rest_joints is not None else skeleton.default_rest_joints(),
                      dtype=np.float64)
    _, cam_joints = skeleton.forward_kinematics(person.pose_cam, rest)
    glob_w, world_joints = skeleton.forward_kinematics(person.pose_world, rest, person.trans_world)
    feet = sites_from_joints(world_joints, glob_w, rest)
    return sequence_metrics(cam_joints, truth["joints_cam"], world_joints, truth["world_joints"],
                            person.trans_world, truth["world_pelvis"], feet, truth["world_sites"], fps)
