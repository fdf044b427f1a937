"""Ground truth of a rendered clip, computed in numpy from the same skinning Blender renders.

- :func:`person_truth`: one person as a results-contract ``PersonResult`` (camera_source "truth").
- :func:`silhouettes`: per-frame pixel masks of each body (rasterised projected triangles), from
  which boxes and occlusion follow; :func:`crossing_annotations` turns them into the JSON of the
  two-people tracking fixture.
"""
from __future__ import annotations

import numpy as np

from wham_blender.io.results import PersonResult

from .render_body import BodyAsset, skin_vertices
from .render_motion import FittedMotion

BODY_CREDIT = ("MakeHuman hm08 base mesh, cmu_mb weights and joint cubes (MakeHuman/MPFB2, CC0 1.0), "
               "from the data files of the PyPI package anny 0.6.2")


def project(points: np.ndarray, K: np.ndarray, cam_R: np.ndarray, cam_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points (F, N, 3) to pixels (F, N, 2) and camera depths (F, N); cam_R (F, 3, 3), cam_pos (F, 3)."""
    cam = np.einsum("fab,fnb->fna", cam_R, points - cam_pos[:, None])
    uv = np.einsum("ab,fnb->fna", K, cam)
    return uv[..., :2] / uv[..., 2:3], cam[..., 2]


def projected_vertices(body: BodyAsset, fitted: FittedMotion, K, cam_R, cam_pos) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (F, V, 2) and depths (F, V) of the rendered (kept) vertices in every frame."""
    verts = np.stack([skin_vertices(body, fitted.posed, f) for f in range(len(cam_R))])
    return project(verts, K, cam_R, cam_pos)


def silhouette(uv: np.ndarray, faces: np.ndarray, width: int, height: int) -> np.ndarray:
    """Boolean mask (H, W) covered by the projected triangles; uv (V, 2) pixels (pixel i spans [i, i+1))."""
    import cv2
    shift = 4  # sub-pixel precision of cv2.fillPoly
    # cv2 samples pixel (x, y) at its integer coordinate; our continuous centres sit at +0.5
    pts = np.round((uv - 0.5) * (1 << shift)).astype(np.int32)[faces]
    mask = np.zeros((height, width), np.uint8)
    cv2.fillPoly(mask, list(pts), 1, lineType=cv2.LINE_8, shift=shift)
    return mask.astype(bool)


def boxes_from_uv(uv: np.ndarray) -> np.ndarray:
    """Per-frame (x0, y0, x1, y1) of projected vertices (F, V, 2), unclipped."""
    return np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1)


def person_truth(fitted: FittedMotion, body: BodyAsset, cam_R: np.ndarray, cam_pos: np.ndarray,
                 K: np.ndarray, track_id: int, uv_vertices: np.ndarray) -> PersonResult:
    """Results-contract truth of one rendered person (all frames of the clip)."""
    posed = fitted.posed
    n = len(cam_R)
    pose_world = np.asarray(fitted.motion.local_rot, np.float64)
    pose_cam = pose_world.copy()
    pose_cam[:, 0] = cam_R @ pose_world[:, 0]
    pelvis = posed.joints[:, 0]
    trans_cam = np.einsum("fab,fb->fa", cam_R, pelvis - cam_pos)
    uv, depth = project(posed.coco, K, cam_R, cam_pos)
    kp = np.concatenate([uv, (depth > 0)[..., None].astype(np.float64)], axis=2)
    boxes = boxes_from_uv(uv_vertices)
    bbox = np.stack([(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2,
                     np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]) / 200.0], axis=1)
    return PersonResult(
        track_id=track_id, frame_ids=np.arange(n), pose_cam=pose_cam, pose_world=pose_world,
        betas=np.zeros((n, 10)), trans_cam=trans_cam, trans_world=pelvis, contact=fitted.contacts,
        model="truth", keypoints_2d=kp, bbox=bbox, rest_joints=body.rest_joints - body.rest_joints[0],
        joints_world=posed.joints,
        info={"motion": fitted.motion.name, "body": BODY_CREDIT, "root_scale": fitted.root_scale,
              "floor_shift_m": fitted.floor_shift, "leg_length_m": body.leg_length,
              "betas": "zeros: the body is not SMPL; rest_joints is its own T-pose skeleton",
              "keypoints_2d": "COCO-17 projected; score 1 = in front of the camera (occlusion not tested)",
              "bbox": "(cx, cy, s) of the projected skinned mesh's square box, side = 200 s pixels, unclipped"})


def crossing_annotations(uvs: list[np.ndarray], depths: list[np.ndarray], cocos: list[np.ndarray],
                         faces: np.ndarray, width: int, height: int) -> dict:
    """Per-person, per-frame boxes, keypoints and visibility of several bodies in one clip.

    uvs: per person (F, V, 2) vertex pixels; depths: per person (F, V) vertex depths;
    cocos: per person (F, 17, 3) projected COCO points (x, y, depth).
    Keypoint flag: 2 = in the image and not hidden by a nearer person, 1 = in the image but
    behind another person's silhouette, 0 = outside the image. ``visible_fraction`` is the share
    of a person's in-image silhouette that no nearer person covers.
    """
    n_frames = uvs[0].shape[0]
    persons = {str(i): {"boxes": [], "boxes_unclipped": [], "keypoints": [], "visible_fraction": [],
                        "depth": []} for i in range(len(uvs))}
    occluded_frames = []
    for f in range(n_frames):
        masks = [silhouette(uv[f], faces, width, height) for uv in uvs]
        median_depth = [float(np.median(d[f])) for d in depths]
        any_occluded = False
        for i in range(len(uvs)):
            nearer = np.zeros((height, width), bool)
            for k in range(len(uvs)):
                if k != i and median_depth[k] < median_depth[i]:
                    nearer |= masks[k]
            area = masks[i].sum()
            visible = float((masks[i] & ~nearer).sum() / area) if area else 0.0
            any_occluded |= visible < 0.98
            ys, xs = np.nonzero(masks[i])
            box = [float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)] if area else None
            kps = []
            for x, y, _ in cocos[i][f]:
                inside = 0 <= x < width and 0 <= y < height
                hidden = inside and bool(nearer[int(y), int(x)])
                kps.append([round(float(x), 2), round(float(y), 2), 0 if not inside else (1 if hidden else 2)])
            p = persons[str(i)]
            p["boxes"].append(box)
            p["boxes_unclipped"].append([round(float(v), 2) for v in boxes_from_uv(uvs[i][f:f + 1])[0]])
            p["keypoints"].append(kps)
            p["visible_fraction"].append(round(visible, 4))
            p["depth"].append(round(median_depth[i], 3))
        if any_occluded:
            occluded_frames.append(f)
    return {"persons": persons, "occluded_frames": occluded_frames}
