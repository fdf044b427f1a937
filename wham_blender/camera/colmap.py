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


def _fill_poses(known: np.ndarray, R: np.ndarray, t: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cam_from_world rotations (N, 3, 3) and translations (N, 3) known at frames ``known`` (N,) →
    rotations and camera centres (model world) at ``times``: slerp and linear between, held at the ends."""
    from scipy.spatial.transform import Rotation, Slerp

    known = np.asarray(known, np.float64)
    C = -np.einsum("fji,fj->fi", R, t)
    times = np.clip(np.asarray(times, np.float64), known[0], known[-1])
    return (Slerp(known, Rotation.from_matrix(R))(times).as_matrix(),
            np.stack([np.interp(times, known, C[:, k]) for k in range(3)], axis=-1))


def _to_motion(poses: dict, all_indices: list[int], K, fps, sampled: list[int]) -> CameraMotion:
    """Re-anchor registered poses to the first frame and fill the unregistered frames."""
    got = sorted(poses)
    if len(got) < 2:
        raise CaptureError(f"pycolmap registered only {len(got)} frame(s) of {len(sampled)}")
    interp_R, interp_C = _fill_poses(np.asarray(got), np.stack([poses[i][0] for i in got]),
                                     np.stack([poses[i][1] for i in got]), all_indices)
    R0 = interp_R[0]
    cam_R = interp_R @ R0.T                                           # world = first frame's camera
    cam_position = (interp_C - interp_C[0]) @ R0.T
    info = {"method": "colmap", "registered": len(got), "sampled": len(sampled),
            "registered_share": round(len(got) / max(1, len(sampled)), 4)}
    return CameraMotion(cam_R=cam_R, cam_angvel=angvel_from_rotations(cam_R, fps), source="colmap",
                        intrinsics=np.asarray(K, np.float64), fps=float(fps), path_shape=cam_position,
                        info=info)


def read_model(folder, n_frames: int, fps: float, width: int, height: int, scale: float = 1.0) -> CameraMotion:
    """A COLMAP model you reconstructed (a ``sparse/0`` folder: cameras/images .bin or .txt) as the
    capture's camera (source ``"imported"``, like a .chan file).

    Image ``k`` of the model is the video frame given by the number at the end of its file name,
    counted from the lowest (``frame_000123.png`` … : the lowest number is video frame 0); frames the
    model did not register are interpolated (slerp, linear), and the ends held. The model's world is
    kept (OpenCV-style, as COLMAP's; the engine's native axes), its units times ``scale`` are metres
    (COLMAP models have no scale of their own: align yours, or give ``--camera-scale``). K is the
    model camera's, scaled to the clip's width.
    """
    import re

    import pycolmap

    from ..errors import InputError, MissingAssetError

    folder = Path(folder)
    if not folder.is_dir() or not any((folder / f"images.{e}").is_file() for e in ("bin", "txt")):
        raise MissingAssetError(f"not a COLMAP model folder (images.bin or images.txt): {folder}")
    try:
        model = pycolmap.Reconstruction(str(folder))
    except Exception as exc:  # pycolmap raises its own error types for unreadable models
        raise InputError(f"cannot read the COLMAP model {folder}: {exc}") from None
    numbered = {}
    for image in model.images.values():
        found = re.search(r"(\d+)$", Path(image.name).stem)
        if found and image.has_pose:
            numbered[int(found.group(1))] = image
    if len(numbered) < 2:
        raise InputError(f"the COLMAP model {folder} has {len(numbered)} posed image(s) named with a frame number; "
                         "it needs at least 2 (e.g. frame_000000.png …)")
    first = min(numbered)
    frames = np.array(sorted(k - first for k in numbered), np.float64)
    if frames[-1] >= n_frames:
        raise InputError(f"the COLMAP model's images reach frame {int(frames[-1])}; the clip has {n_frames}")
    poses = [numbered[int(f) + first].cam_from_world() for f in frames]
    cam_R, centres = _fill_poses(frames, np.stack([p.rotation.matrix() for p in poses]),
                                 np.stack([np.asarray(p.translation) for p in poses]), np.arange(n_frames))
    centres = centres * float(scale)
    camera = numbered[int(frames[0]) + first].camera
    f = float(camera.params[0])
    s = width / float(camera.width)
    K = np.array([[f * s, 0.0, width / 2.0], [0.0, f * s, height / 2.0], [0.0, 0.0, 1.0]])
    if camera.model.name in ("PINHOLE", "OPENCV", "FULL_OPENCV", "OPENCV_FISHEYE"):
        K[1, 1] = float(camera.params[1]) * s
        K[0, 2], K[1, 2] = float(camera.params[2]) * s, float(camera.params[3]) * s
    elif len(camera.params) >= 3:
        K[0, 2], K[1, 2] = float(camera.params[1]) * s, float(camera.params[2]) * s
    info = {"imported_from": str(folder.resolve()), "first_frame_number": int(first), "translation": {"source": "imported"},
            "format": "colmap", "registered": len(numbered), "scale_m_per_unit": float(scale),
            "focal_source": "imported"}
    return CameraMotion(cam_R=cam_R, cam_angvel=angvel_from_rotations(cam_R, fps), source="imported",
                        intrinsics=K, fps=float(fps), cam_position=centres, info=info)
