"""Camera rotation and position by a full pycolmap reconstruction (method 'colmap').

For clips where the camera really moves (parallax). Frames are written (downscaled) to a
temporary folder with COLMAP masks that blank the people, then pycolmap runs SIFT extraction with
the known pinhole intrinsics held fixed, sequential matching and incremental mapping. Frames the
mapper did not register get rotations interpolated (slerp) between registered neighbours and
positions interpolated linearly; the share of registered frames is reported in ``info``.

Positions are in the reconstruction's arbitrary scale, expressed in the world of camera_motion.py
(the first frame's camera frame, OpenCV axes).
"""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Iterable

import numpy as np

from .masks import ignore_mask
from .motion import CameraMotion, ColmapSettings, angvel_from_rotations
from ..errors import CaptureError


def reconstruct_camera(frames: Iterable[tuple[int, np.ndarray]], n_frames: int, K: np.ndarray, fps: float,
                       boxes: dict, start: int, settings: ColmapSettings, progress) -> CameraMotion:
    """Per-frame world-to-camera rotation (T, 3, 3) and camera centre (T, 3) from pycolmap."""
    import cv2
    import pycolmap

    with tempfile.TemporaryDirectory(prefix="wham_colmap_") as tmp:
        root = Path(tmp)
        images, masks = root / "images", root / "masks"
        images.mkdir()
        masks.mkdir()
        names, indices, scale, size = [], [], 1.0, None
        for count, (index, rgb) in enumerate(frames):
            if (index - start) % max(1, settings.stride):
                continue
            h, w = rgb.shape[:2]
            scale = min(1.0, settings.process_width / w)
            size = (max(1, int(round(w * scale))), max(1, int(round(h * scale))))
            small = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA) if scale < 1 else rgb
            name = f"{index:06d}.png"
            cv2.imwrite(str(images / name), cv2.cvtColor(small, cv2.COLOR_RGB2BGR))
            ignore = ignore_mask((size[1], size[0]), boxes.get(index, ()), scale, 0.1)
            cv2.imwrite(str(masks / f"{name}.png"), np.where(ignore, 0, 255).astype(np.uint8))
            names.append(name)
            indices.append(index)
            progress.update("camera: frames", count + 1, n_frames)
        if len(names) < 3:
            raise CaptureError("the colmap method needs at least 3 frames")
        Ks = np.asarray(K, np.float64).copy()
        Ks[:2] *= scale
        database = root / "database.db"
        reader = pycolmap.ImageReaderOptions(camera_model="PINHOLE", mask_path=str(masks),
                                             camera_params=",".join(f"{v:.6f}" for v in
                                                                    (Ks[0, 0], Ks[1, 1], Ks[0, 2], Ks[1, 2])))
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.sift.max_num_features = settings.max_features
        extraction.num_threads = settings.threads
        progress.update("camera: features", 0, 3)
        pycolmap.extract_features(database, images, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=extraction,
                                  device=pycolmap.Device.cpu)
        progress.update("camera: matching", 1, 3)
        pairing = pycolmap.SequentialPairingOptions(overlap=settings.overlap, quadratic_overlap=False)
        matching = pycolmap.FeatureMatchingOptions()
        matching.num_threads = settings.threads
        pairing.num_threads = settings.threads
        pycolmap.match_sequential(database, matching_options=matching, pairing_options=pairing,
                                  device=pycolmap.Device.cpu)
        progress.update("camera: mapping", 2, 3)
        options = pycolmap.IncrementalPipelineOptions()
        options.ba_refine_focal_length = False
        options.ba_refine_principal_point = False
        options.ba_refine_extra_params = False
        options.multiple_models = False
        options.num_threads = settings.threads
        options.random_seed = 0
        options.max_runtime_seconds = int(settings.max_mapping_s)
        models = pycolmap.incremental_mapping(database, images, root / "sparse", options)
        progress.update("camera: mapping", 3, 3)
        if not models:
            raise CaptureError("pycolmap could not reconstruct this clip (too little parallax or "
                                    "texture); use the 'footage' method for a camera that only turns")
        model = max(models.values(), key=lambda m: m.num_reg_images())
        poses = {}
        for image in model.images.values():
            if image.has_pose:
                pose = image.cam_from_world()
                poses[int(Path(image.name).stem)] = (pose.rotation.matrix(), np.asarray(pose.translation))
    return _to_motion(poses, list(range(start, start + n_frames)), K, fps, indices)


def _to_motion(poses: dict, all_indices: list[int], K, fps, sampled: list[int]) -> CameraMotion:
    """Re-anchor registered poses to the first frame and fill the unregistered frames."""
    from scipy.spatial.transform import Rotation, Slerp

    got = sorted(poses)
    if len(got) < 2:
        raise CaptureError(f"pycolmap registered only {len(got)} frame(s) of {len(sampled)}")
    R = np.stack([poses[i][0] for i in got])                          # cam_from_world rotations
    C = np.stack([-poses[i][0].T @ poses[i][1] for i in got])          # camera centres (model world)
    times = np.asarray(all_indices, np.float64)
    interp_R = Slerp(np.asarray(got, float), Rotation.from_matrix(R))(np.clip(times, got[0], got[-1])).as_matrix()
    interp_C = np.stack([np.interp(times, got, C[:, k]) for k in range(3)], axis=-1)
    R0 = interp_R[0]
    cam_R = interp_R @ R0.T                                           # world = first frame's camera
    cam_position = (interp_C - interp_C[0]) @ R0.T
    info = {"method": "colmap", "registered": len(got), "sampled": len(sampled),
            "registered_share": round(len(got) / max(1, len(sampled)), 4)}
    return CameraMotion(cam_R=cam_R, cam_angvel=angvel_from_rotations(cam_R, fps), source="colmap",
                        intrinsics=np.asarray(K, np.float64), fps=float(fps), cam_position=cam_position,
                        info=info)
