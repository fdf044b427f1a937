"""Import results made elsewhere: the official WHAM demo's ``wham_output.pkl`` and GVHMR's
``hmr4d_results.pt``, converted to the results contract (results.py) without running pickled code.

Reading safely:
- ``wham_output.pkl`` is a joblib pickle. joblib writes each array as a small
  ``NumpyArrayWrapper`` pickle object followed by the raw array bytes. ``_SafeJoblibUnpickler``
  admits only numpy array/dtype reconstruction, ``collections.defaultdict`` of ``dict`` (what the
  demo dumps) and an inert stand-in for the wrapper whose bytes it reads itself; any other
  global, and arrays of Python objects, are refused with :class:`UnsafeFileError`. Plain
  ``pickle`` files of arrays and joblib's zlib/gzip/bz2/xz-compressed files load the same way.
- ``hmr4d_results.pt`` is read with ``torch.load(weights_only=True)``.

Converting (wham-network.md §4.1, §4.2, §5.3):
- rotations: axis-angle (F, 72) → matrices (F, 24, 3, 3); GVHMR's SMPL-X body has 21 body
  joints, so SMPL's hands (22, 23) are identity;
- SMPL ``transl`` → pelvis position: ``pelvis = transl + J₀(β)``, the rest pelvis of the body
  model with that frame's betas. With no SMPL model given, the default skeleton's convention
  (pelvis at the model origin, J₀ = 0) is used — exact for a model built that way, off by the
  model's own pelvis offset otherwise;
- WHAM's ``trans_world`` is the hip centre (midpoint of the COCO hips), not the pelvis: the
  pelvis is ``hip centre − R_root · d`` with ``d`` the rest hip-centre offset from the pelvis
  (COCO hip rows of ``J_regressor_wham`` when the model carries them, else SMPL's hip joints);
- camera: ``cam_R = R_root,cam · R_root,worldᵀ`` per tracked frame (mean over people, slerped
  across untracked frames), its centre from ``pelvis_world − cam_Rᵀ · pelvis_cam``, and the
  intrinsics WHAM assumes (focal √(W² + H²), principal point at the centre) or GVHMR's ``K``;
- contacts are not in either file: they come from the motion with the one contact detector
  (:func:`wham_blender.body.ground.detect_contacts`), and the file says so in ``info["contact_source"]``.
"""
from __future__ import annotations

import bz2
import collections
import gzip
import io
import lzma
import pickle
import zlib
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..io import results as results_mod
from ..body import ground, skeleton
from ..errors import InputError, MissingAssetError, UnsafeFileError

WHAM_KEYS = ("pose", "trans", "pose_world", "trans_world", "betas", "frame_ids")
GVHMR_KEYS = ("smpl_params_global", "smpl_params_incam")
GVHMR_FPS = 30.0          # GVHMR's demo re-encodes every clip at 30 fps


# --- safe reading ------------------------------------------------------------------------------

class _ArrayStandIn:
    """Placeholder for joblib's NumpyArrayWrapper: only its pickled attributes are kept."""


def _latin1_bytes(text, encoding="latin1"):
    """Protocol 0–2 pickles store bytes as ``_codecs.encode(str, 'latin1')``: only that is allowed."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise UnsafeFileError("refusing to load: unexpected use of _codecs.encode in the pickle")
    return text.encode("latin1")


def _allowed_globals() -> dict:
    from numpy.core import multiarray

    allowed = {("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): np.dtype,
               ("collections", "defaultdict"): collections.defaultdict, ("builtins", "dict"): dict,
               ("collections", "OrderedDict"): collections.OrderedDict, ("_codecs", "encode"): _latin1_bytes,
               ("joblib.numpy_pickle", "NumpyArrayWrapper"): _ArrayStandIn,
               ("sklearn.externals.joblib.numpy_pickle", "NumpyArrayWrapper"): _ArrayStandIn}
    for module in ("numpy.core.multiarray", "numpy._core.multiarray"):
        allowed[(module, "_reconstruct")] = multiarray._reconstruct
        allowed[(module, "scalar")] = multiarray.scalar
    return allowed


class _SafeJoblibUnpickler(pickle._Unpickler):
    """Pure-Python unpickler that admits array data only and reads joblib's inline arrays."""

    dispatch = dict(pickle._Unpickler.dispatch)

    def __init__(self, stream):
        super().__init__(stream)
        self._stream = stream
        self._allowed = _allowed_globals()

    def find_class(self, module, name):
        try:
            return self._allowed[(module, name)]
        except KeyError:
            raise UnsafeFileError(f"refusing to load: the pickle references '{module}.{name}', which is "
                                  f"not array data (a pickle can run code)") from None

    def _load_build(self):
        pickle._Unpickler.load_build(self)
        if isinstance(self.stack[-1], _ArrayStandIn):
            self.stack[-1] = self._read_inline_array(self.stack[-1].__dict__)

    dispatch[pickle.BUILD[0]] = _load_build

    def _read_inline_array(self, state: dict) -> np.ndarray:
        dtype = np.dtype(state["dtype"])
        if dtype.hasobject:
            raise UnsafeFileError("refusing to load: the file stores an array of Python objects")
        if state.get("numpy_array_alignment_bytes") is not None:
            padding = self._stream.read(1)
            self._stream.read(int.from_bytes(padding, "little"))
        shape = tuple(int(s) for s in state["shape"])
        count = int(np.prod(shape, dtype=np.int64)) if shape else 1
        raw = self._stream.read(count * dtype.itemsize)
        if len(raw) != count * dtype.itemsize:
            raise InputError("the file ends inside an array (truncated joblib file)")
        array = np.frombuffer(raw, dtype=dtype, count=count)
        if state.get("order") == "F":
            return array.reshape(shape[::-1]).transpose().copy()
        return array.reshape(shape).copy()


def _decompress(data: bytes) -> bytes:
    """joblib's compressed formats are whole-file streams of a standard codec."""
    if data[:2] == b"\x1f\x8b":
        return gzip.decompress(data)
    if data[:3] == b"BZh":
        return bz2.decompress(data)
    if data[:6] == b"\xfd7zXZ\x00":
        return lzma.decompress(data)
    if data[:1] == b"\x5d":   # raw .lzma — or a protocol-1 pickle starting with an empty list
        try:
            return lzma.decompress(data, format=lzma.FORMAT_ALONE)
        except lzma.LZMAError:
            return data
    if data[:1] == b"\x78":
        return zlib.decompress(data)
    return data


def safe_load_pickle(path: str | Path):
    """Load a joblib or plain pickle holding only containers and numpy arrays."""
    path = Path(path)
    if not path.is_file():
        raise MissingAssetError(f"results file not found: {path}")
    try:
        data = _decompress(path.read_bytes())
        return _SafeJoblibUnpickler(io.BytesIO(data)).load()
    except UnsafeFileError as exc:
        raise UnsafeFileError(f"{path}: {exc}") from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError,
            KeyError, zlib.error, OSError, lzma.LZMAError) as exc:
        raise InputError(f"{path} is not a readable joblib/pickle file: {exc}") from exc


def safe_load_torch(path: str | Path):
    """``torch.load`` with ``weights_only=True`` (tensors and plain containers only)."""
    path = Path(path)
    if not path.is_file():
        raise MissingAssetError(f"results file not found: {path}")
    import torch

    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise UnsafeFileError(f"{path}: refusing to load (not plain tensors): "
                              f"{str(exc).splitlines()[0]}") from None
    except (RuntimeError, EOFError, ValueError, OSError) as exc:
        raise InputError(f"{path} is not a readable torch file: {exc}") from exc


# --- conversion --------------------------------------------------------------------------------

def load_foreign(path, video_path: str = "", smpl=None, fps: float | None = None,
                 width: int | None = None, height: int | None = None) -> results_mod.Results:
    """Load ``wham_output.pkl`` (.pkl) or ``hmr4d_results.pt`` (.pt/.pth) as a Results."""
    suffix = Path(path).suffix.lower()
    if suffix == ".pkl":
        return load_wham_output(path, video_path, smpl, fps, width, height)
    if suffix in (".pt", ".pth"):
        return load_gvhmr_results(path, video_path, smpl, fps)
    raise InputError(f"{path}: expected a WHAM .pkl or a GVHMR .pt file")


def load_wham_output(path, video_path: str = "", smpl=None, fps: float | None = None,
                     width: int | None = None, height: int | None = None) -> results_mod.Results:
    """Convert the official WHAM demo's ``wham_output.pkl`` (wham-network.md §5.3).

    The pickle holds no frame size or rate: they come from ``video_path`` (probed with OpenCV)
    or from ``fps``/``width``/``height``; without either an InputError says what to give.
    """
    raw = safe_load_pickle(path)
    if not isinstance(raw, dict) or not raw:
        raise InputError(f"{path}: expected a dict of track id → results, got {type(raw).__name__}")
    fps, width, height, n_video = _clip_facts(path, video_path, fps, width, height)
    tracks = {}
    for tid, track in raw.items():
        missing = [k for k in WHAM_KEYS if not isinstance(track, dict) or k not in track]
        if missing:
            raise InputError(f"{path}: track {tid!r} lacks key(s) {', '.join(missing)} of wham_output.pkl")
        tracks[int(tid)] = {k: np.asarray(track[k]) for k in WHAM_KEYS}
    n_frames = max(n_video, max(int(t["frame_ids"].max()) + 1 for t in tracks.values()))
    persons = {}
    for tid, t in tracks.items():
        frame_ids = t["frame_ids"].astype(np.int64).reshape(-1)
        betas = _array(t["betas"], (len(frame_ids), None), f"track {tid} betas", path)
        pose_cam = _axis_angle_pose(t["pose"], len(frame_ids), f"track {tid} pose", path)
        pose_world = _axis_angle_pose(t["pose_world"], len(frame_ids), f"track {tid} pose_world", path)
        J0, hip_offset = _pelvis_offsets(smpl, betas)
        pelvis_cam = _array(t["trans"], (len(frame_ids), 3), f"track {tid} trans", path) + J0
        hips = _array(t["trans_world"], (len(frame_ids), 3), f"track {tid} trans_world", path)
        pelvis_world = hips - np.einsum("fij,j->fi", pose_world[:, 0], hip_offset)
        persons[tid] = _person(tid, frame_ids, pose_cam, pose_world, betas, pelvis_cam, pelvis_world,
                               fps, smpl, "wham-official")
    return _results(persons, n_frames, fps, width, height, _wham_intrinsics(width, height), video_path,
                    {"imported_from": str(path), "format": "wham_output.pkl"})


def load_gvhmr_results(path, video_path: str = "", smpl=None, fps: float | None = None) -> results_mod.Results:
    """Convert GVHMR's ``hmr4d_results.pt`` (one person, every frame, SMPL-X parameters)."""
    raw = safe_load_torch(path)
    if not isinstance(raw, dict) or any(k not in raw for k in GVHMR_KEYS):
        raise InputError(f"{path}: expected keys {', '.join(GVHMR_KEYS)} of hmr4d_results.pt")
    glob, incam = (_numpy_dict(raw[k], k, path) for k in GVHMR_KEYS)
    n = len(glob["global_orient"])
    K = np.asarray(raw["K_fullimg"], dtype=np.float64) if "K_fullimg" in raw else None
    K = (K[0] if K is not None and K.ndim == 3 else K)
    if video_path:
        fps_v, width, height, n_video = _clip_facts(path, video_path, fps, None, None)
    elif K is not None:   # GVHMR's estimated K has the principal point at the frame centre
        fps_v, width, height, n_video = fps or GVHMR_FPS, int(round(2 * K[0, 2])), int(round(2 * K[1, 2])), n
    else:
        raise InputError(f"{path}: no K_fullimg in the file; give the clip to know the frame size")
    K = K if K is not None else _wham_intrinsics(width, height)
    betas = _array(glob["betas"], (n, None), "smpl_params_global.betas", path)
    pose_world = _smplx_pose(glob, n, path, "smpl_params_global")
    pose_cam = _smplx_pose(incam, n, path, "smpl_params_incam")
    J0, _ = _pelvis_offsets(smpl, betas)
    pelvis_world = _array(glob["transl"], (n, 3), "smpl_params_global.transl", path) + J0
    pelvis_cam = _array(incam["transl"], (n, 3), "smpl_params_incam.transl", path) + J0
    frame_ids = np.arange(n, dtype=np.int64)
    persons = {0: _person(0, frame_ids, pose_cam, pose_world, betas, pelvis_cam, pelvis_world, fps_v, smpl,
                          "gvhmr")}
    return _results(persons, max(n, n_video), fps_v, width, height, K, video_path,
                    {"imported_from": str(path), "format": "hmr4d_results.pt",
                     "note": "SMPL-X body joints mapped to SMPL; hands are identity"})


def _clip_facts(path, video_path, fps, width, height) -> tuple[float, int, int, int]:
    if video_path:
        from ..io.video import probe_video

        info = probe_video(video_path)
        return float(fps or info.fps), int(width or info.width), int(height or info.height), int(info.n_frames)
    if width and height:
        return float(fps or 30.0), int(width), int(height), 0
    raise InputError(f"{path} does not record the clip's size: give the clip (video_path) or width and height")


def _wham_intrinsics(width: int, height: int) -> np.ndarray:
    from ..camera.intrinsics import intrinsics_matrix

    return intrinsics_matrix(width, height)


def _numpy_dict(value, name, path) -> dict:
    if not isinstance(value, dict):
        raise InputError(f"{path}: {name} should be a dict of SMPL parameters")
    out = {k: (v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)) for k, v in value.items()}
    missing = [k for k in ("global_orient", "body_pose", "betas", "transl") if k not in out]
    if missing:
        raise InputError(f"{path}: {name} lacks {', '.join(missing)}")
    return out


def _array(value, shape, name, path) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != len(shape) or any(w is not None and w != g for w, g in zip(shape, arr.shape)):
        raise InputError(f"{path}: {name} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{path}: {name} contains NaN or infinite values")
    return arr


def _axis_angle_pose(value, n, name, path) -> np.ndarray:
    """(n, 72) axis-angle → (n, 24, 3, 3)."""
    aa = _array(value, (n, 72), name, path).reshape(n * 24, 3)
    return Rotation.from_rotvec(aa).as_matrix().reshape(n, 24, 3, 3)


def _smplx_pose(params, n, path, name) -> np.ndarray:
    """SMPL-X global_orient (n, 3) + body_pose (n, 63) → SMPL (n, 24, 3, 3), hands identity."""
    orient = _array(params["global_orient"], (n, 3), f"{name}.global_orient", path)
    body = _array(params["body_pose"], (n, 63), f"{name}.body_pose", path)
    aa = np.zeros((n, 24, 3))
    aa[:, 0], aa[:, 1:22] = orient, body.reshape(n, 21, 3)
    return Rotation.from_rotvec(aa.reshape(-1, 3)).as_matrix().reshape(n, 24, 3, 3)


def _shaped_joints(smpl, betas: np.ndarray) -> np.ndarray:
    """Rest joints (F, 24, 3) of an SMPL-like model for per-frame betas (F, B), model origin kept."""
    n = min(betas.shape[1], smpl.shapedirs.shape[-1])
    J = np.asarray(smpl.J_regressor, dtype=np.float64)
    v_joints = J @ np.asarray(smpl.v_template, dtype=np.float64)                           # (24, 3)
    dirs = np.einsum("jv,vcb->jcb", J, np.asarray(smpl.shapedirs, dtype=np.float64)[..., :n])
    return v_joints[None] + np.einsum("jcb,fb->fjc", dirs, betas[:, :n])


def _pelvis_offsets(smpl, betas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rest pelvis J₀ per frame (F, 3) and the hip-centre offset from the pelvis (3,)."""
    if smpl is None:
        rest = skeleton.default_rest_joints()
        return np.zeros((len(betas), 3)), (rest[1] + rest[2]) / 2 - rest[0]
    joints = _shaped_joints(smpl, betas)
    mean = joints.mean(axis=0)
    wham = getattr(smpl, "regressors", {}).get("J_regressor_wham") if hasattr(smpl, "regressors") else None
    if wham is not None:
        v = np.asarray(smpl.v_template, dtype=np.float64)
        hips = (np.asarray(wham[11], np.float64) @ v + np.asarray(wham[12], np.float64) @ v) / 2
        offset = hips - (np.asarray(smpl.J_regressor, np.float64)[0] @ v)
    else:
        offset = (mean[1] + mean[2]) / 2 - mean[0]
    return joints[:, 0], offset


def _rest_joints(smpl, betas) -> np.ndarray | None:
    if smpl is None:
        return None
    joints = _shaped_joints(smpl, betas.mean(axis=0, keepdims=True))[0]
    return (joints - joints[0]).astype(np.float32)


def _person(tid, frame_ids, pose_cam, pose_world, betas, pelvis_cam, pelvis_world, fps, smpl, model):
    betas10 = np.zeros((len(frame_ids), 10))
    betas10[:, :min(10, betas.shape[1])] = betas[:, :10]
    rest = _rest_joints(smpl, betas10)
    skel = skeleton.default_rest_joints() if rest is None else rest
    glob, joints = skeleton.forward_kinematics(pose_world, skel, pelvis_world)
    contact = ground.detect_contacts(ground.foot_sites(joints, glob, skel), fps, pelvis_world)
    return results_mod.PersonResult(
        track_id=int(tid), frame_ids=frame_ids, pose_cam=pose_cam.astype(np.float32),
        pose_world=pose_world.astype(np.float32), betas=betas10.astype(np.float32),
        trans_cam=pelvis_cam.astype(np.float32), trans_world=pelvis_world.astype(np.float32),
        contact=contact.astype(np.float32), model=model, rest_joints=rest,
        info={"contact_source": "detected from the motion (body.ground)"})


def _results(persons, n_frames, fps, width, height, K, video_path, info) -> results_mod.Results:
    cam_R, centre = _camera_from_people(persons, n_frames)
    from ..camera.motion import angvel_from_rotations

    res = results_mod.Results(
        fps=float(fps), n_frames=int(n_frames), width=int(width), height=int(height),
        intrinsics=np.asarray(K, dtype=np.float32), cam_R=cam_R.astype(np.float32),
        cam_angvel=angvel_from_rotations(cam_R, fps).astype(np.float32), camera_source="imported",
        persons=persons, cam_position=centre.astype(np.float32), video_path=str(video_path or ""), info=info)
    results_mod.validate(res)
    return res


def _camera_from_people(persons, n_frames) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera rotations (T, 3, 3) and centres (T, 3) implied by the people's two poses."""
    rots = collections.defaultdict(list)
    centres = collections.defaultdict(list)
    for p in persons.values():
        R = p.pose_cam[:, 0].astype(np.float64) @ np.swapaxes(p.pose_world[:, 0].astype(np.float64), 1, 2)
        c = p.trans_world - np.einsum("fji,fj->fi", R, p.trans_cam)
        for row, f in enumerate(p.frame_ids):
            rots[int(f)].append(R[row])
            centres[int(f)].append(c[row])
    known = np.array(sorted(rots))
    mean_R = Rotation.concatenate([Rotation.from_matrix(np.array(rots[f])).mean() for f in known])
    frames = np.clip(np.arange(n_frames), known[0], known[-1])
    cam_R = (Slerp(known, mean_R)(frames).as_matrix() if len(known) > 1
             else np.repeat(mean_R.as_matrix(), n_frames, axis=0))
    mean_c = np.array([np.mean(centres[f], axis=0) for f in known])
    centre = np.stack([np.interp(np.arange(n_frames), known, mean_c[:, k]) for k in range(3)], axis=1)
    return cam_R, centre
