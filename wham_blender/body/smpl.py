"""SMPL body model: safe loaders for the official files and a batched LBS forward in torch.

Files (the user supplies them; none ships with the extension):

- the neutral SMPL model, ``SMPL_NEUTRAL.pkl`` or ``basicModel_neutral_lbs_10_207_0_v1.0.0.pkl``
  (a Python-2 pickle holding numpy arrays, chumpy objects and a ``scipy.sparse`` regressor), or
  an ``.npz`` with the same fields;
- WHAM's regressors ``J_regressor_wham.npy`` (31, V) and ``J_regressor_feet.npy`` (4, V), plus
  the optional ``J_regressor_h36m.npy`` / ``J_regressor_extra.npy``, in the same folder.

Pickles are read by a restricted unpickler: it only admits numpy array/dtype reconstruction,
scipy sparse matrices and inert stand-ins for chumpy objects (their stored value ``x`` is kept;
no chumpy code runs). Any other global, e.g. ``os.system``, is refused with
:class:`UnsafeFileError` before anything is called.

Conventions: vertices and joints in metres in SMPL's canonical frame (y up, +x = body left,
+z = body front). ``posedirs`` uses the smplx layout (207, V·3): row = pose-feature index
(joint 1..23 × 9 entries of ``R - I``), column = 3·vertex + coordinate. Rotations are matrices
acting on column vectors; joint 0's rotation is the global orientation.
"""
from __future__ import annotations

import io
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError, MissingAssetError, UnsafeFileError
from .skeleton import PARENTS

SMPL_MODEL_NAMES = ("SMPL_NEUTRAL.pkl", "basicModel_neutral_lbs_10_207_0_v1.0.0.pkl",
                    "SMPL_NEUTRAL.npz", "smpl_neutral.npz")
REQUIRED_REGRESSORS = ("J_regressor_wham", "J_regressor_feet")
OPTIONAL_REGRESSORS = ("J_regressor_h36m", "J_regressor_extra")
HIP_ROWS = (11, 12)  # COCO left/right hip rows of J_regressor_wham: their midpoint is the body offset
NUM_BETAS = 10


@dataclass
class SMPLData:
    """SMPL model arrays (float32 unless noted).

    v_template (V, 3); shapedirs (V, 3, B); posedirs (207, V·3) smplx layout; J_regressor (24, V)
    dense; weights (V, 24); faces (Fc, 3) int64; parents (24,) int64 with the root -1.
    ``regressors`` holds extra ``J_regressor_*`` arrays found in the same file (npz only).
    """

    v_template: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray
    J_regressor: np.ndarray
    weights: np.ndarray
    faces: np.ndarray
    parents: np.ndarray
    regressors: dict = field(default_factory=dict)
    source: str = ""

    @property
    def num_vertices(self) -> int:
        return int(self.v_template.shape[0])


# ----------------------------------------------------------------------------------------------
# Restricted unpickling


class _ChumpyStandIn:
    """Inert replacement for any chumpy class: records the pickled state, runs nothing."""

    def __init__(self, *args, **kwargs):
        self.state = None

    def __setstate__(self, state):
        self.state = state

    def to_array(self, name: str) -> np.ndarray:
        if isinstance(self.state, dict) and isinstance(self.state.get("x"), np.ndarray):
            return self.state["x"]
        raise InputError(f"SMPL field '{name}' is a chumpy expression without a stored value; "
                             "convert the model to .npz with the official tools")


class _SparseStandIn:
    """Inert replacement for scipy sparse matrix classes; rebuilt with scipy afterwards."""

    fmt = "csc"

    def __init__(self, *args, **kwargs):
        self.state = None

    def __setstate__(self, state):
        self.state = state

    def to_array(self, name: str) -> np.ndarray:
        import scipy.sparse

        state = self.state if isinstance(self.state, dict) else {}
        try:
            parts = (np.asarray(state["data"]), np.asarray(state["indices"]), np.asarray(state["indptr"]))
            shape = tuple(int(s) for s in state.get("_shape", state.get("shape")))
            cls = scipy.sparse.csr_matrix if self.fmt == "csr" else scipy.sparse.csc_matrix
            return np.asarray(cls(parts, shape=shape).toarray())
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"SMPL field '{name}': malformed sparse matrix ({exc})") from exc


class _CsrStandIn(_SparseStandIn):
    fmt = "csr"


def _reconstructor(cls, base, state):
    """Safe ``copy_reg._reconstructor``: only builds our own stand-ins."""
    if cls in (_ChumpyStandIn, _SparseStandIn, _CsrStandIn) and base is object and state is None:
        return cls.__new__(cls)
    raise pickle.UnpicklingError(f"copy_reg._reconstructor called for {cls!r}")


def _latin1_encode(text, encoding="latin1"):
    """Safe ``_codecs.encode``: protocol-2 pickles store bytes as latin-1 text."""
    if isinstance(text, str) and encoding in ("latin1", "latin-1"):
        return text.encode("latin1")
    raise pickle.UnpicklingError("_codecs.encode called with unexpected arguments")


def _numpy_globals() -> dict:
    try:  # numpy >= 1.26 has numpy._core; numpy 2 warns on numpy.core
        from numpy._core import multiarray
    except ImportError:
        from numpy.core import multiarray

    allowed = {("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): np.dtype}
    for module in ("numpy.core.multiarray", "numpy._core.multiarray"):
        allowed[(module, "_reconstruct")] = multiarray._reconstruct
        allowed[(module, "scalar")] = multiarray.scalar
    return allowed


# Plain containers that chumpy state dicts hold; constructing them runs no user code.
_SAFE_BUILTINS = {"object": object, "set": set, "frozenset": frozenset}


class _RestrictedUnpickler(pickle.Unpickler):
    """Admits numpy/scipy reconstruction and chumpy stand-ins; refuses every other global."""

    def find_class(self, module: str, name: str):
        allowed = _numpy_globals()
        if (module, name) in allowed:
            return allowed[(module, name)]
        if (module, name) in (("copy_reg", "_reconstructor"), ("copyreg", "_reconstructor")):
            return _reconstructor
        if (module, name) == ("_codecs", "encode"):
            return _latin1_encode
        if module in ("__builtin__", "builtins") and name in _SAFE_BUILTINS:
            return _SAFE_BUILTINS[name]
        if module.startswith("scipy.sparse") and name in ("csc_matrix", "csr_matrix"):
            return _CsrStandIn if name == "csr_matrix" else _SparseStandIn
        if module == "chumpy" or module.startswith("chumpy."):
            return _ChumpyStandIn
        raise UnsafeFileError(f"the pickle references '{module}.{name}', which is not array data; "
                                "refusing to load it (a pickle can run code; only numpy/scipy "
                                "arrays and chumpy values are admitted)")


def safe_load_pickle(path: str | Path) -> object:
    """Unpickle ``path`` with the restricted unpickler (latin-1 for Python-2 strings)."""
    path = Path(path)
    data = path.read_bytes()
    try:
        return _RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load()
    except UnsafeFileError as exc:
        raise UnsafeFileError(f"{path}: {exc}") from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError,
            IndexError, KeyError, ImportError) as exc:
        raise InputError(f"{path} is not a readable SMPL pickle: {exc}") from exc


def _plain(value, name: str):
    """Convert stand-ins to numpy arrays, recursively through dicts/lists/tuples."""
    if isinstance(value, (_ChumpyStandIn, _SparseStandIn)):
        return value.to_array(name)
    if isinstance(value, dict):
        return {k: _plain(v, f"{name}.{k}") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_plain(v, name) for v in value)
    return value


# ----------------------------------------------------------------------------------------------
# Loading and validation


def _field(raw: dict, name: str, path: Path) -> np.ndarray:
    if name not in raw:
        raise InputError(f"{path}: SMPL field '{name}' is missing "
                             f"(found: {', '.join(sorted(map(str, raw)))})")
    value = raw[name]
    if hasattr(value, "toarray"):  # a real scipy sparse matrix (npz never holds one; kept for safety)
        value = value.toarray()
    arr = np.asarray(value)
    if arr.dtype == object:
        raise InputError(f"{path}: SMPL field '{name}' is not numeric data")
    return arr


def _to_smpl_data(raw: dict, path: Path) -> SMPLData:
    """Validate the raw SMPL fields and convert them to :class:`SMPLData`."""
    v_template = _field(raw, "v_template", path).astype(np.float32)
    if v_template.ndim != 2 or v_template.shape[1] != 3:
        raise InputError(f"{path}: v_template has shape {v_template.shape}, expected (V, 3)")
    n_v = v_template.shape[0]
    shapedirs = _field(raw, "shapedirs", path).astype(np.float32)
    if shapedirs.ndim != 3 or shapedirs.shape[:2] != (n_v, 3) or shapedirs.shape[2] < NUM_BETAS:
        raise InputError(f"{path}: shapedirs has shape {shapedirs.shape}, expected ({n_v}, 3, B≥{NUM_BETAS})")
    posedirs = _field(raw, "posedirs", path).astype(np.float32)
    n_pose = 9 * (len(PARENTS) - 1)
    if posedirs.shape == (n_v, 3, n_pose):
        posedirs = np.ascontiguousarray(posedirs.reshape(n_v * 3, n_pose).T)
    elif posedirs.shape != (n_pose, n_v * 3):
        raise InputError(f"{path}: posedirs has shape {posedirs.shape}, expected ({n_v}, 3, {n_pose})")
    j_reg = _field(raw, "J_regressor", path).astype(np.float32)
    if j_reg.shape != (len(PARENTS), n_v):
        raise InputError(f"{path}: J_regressor has shape {j_reg.shape}, expected ({len(PARENTS)}, {n_v})")
    weights = _field(raw, "weights", path).astype(np.float32)
    if weights.shape != (n_v, len(PARENTS)):
        raise InputError(f"{path}: weights has shape {weights.shape}, expected ({n_v}, {len(PARENTS)})")
    faces = _field(raw, "f", path).astype(np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min(initial=0) < 0 or faces.max(initial=0) >= n_v:
        raise InputError(f"{path}: faces 'f' must be (Fc, 3) vertex indices below {n_v}")
    kintree = _field(raw, "kintree_table", path).astype(np.int64)
    if kintree.shape != (2, len(PARENTS)):
        raise InputError(f"{path}: kintree_table has shape {kintree.shape}, expected (2, {len(PARENTS)})")
    parents = kintree[0].copy()
    parents[0] = -1
    if tuple(parents) != PARENTS:
        raise InputError(f"{path}: the kinematic tree is not SMPL's 24-joint tree")
    regressors = {name: np.asarray(raw[name], dtype=np.float32) for name in (*REQUIRED_REGRESSORS, *OPTIONAL_REGRESSORS)
                  if name in raw}
    for name, reg in regressors.items():
        _check_regressor(name, reg, n_v, path)
    data = SMPLData(v_template=v_template, shapedirs=shapedirs, posedirs=posedirs, J_regressor=j_reg,
                    weights=weights, faces=faces, parents=parents, regressors=regressors, source=str(path))
    for name in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights"):
        if not np.all(np.isfinite(getattr(data, name))):
            raise InputError(f"{path}: SMPL field '{name}' holds NaN or infinite values")
    return data


def load_smpl(path: str | Path) -> SMPLData:
    """Load an SMPL model from ``.pkl`` (restricted unpickler) or ``.npz`` (no pickles)."""
    path = Path(path)
    if not path.is_file():
        raise MissingAssetError(f"SMPL model file not found: {path}")
    if path.suffix.lower() == ".npz":
        try:
            with np.load(path, allow_pickle=False) as npz:
                raw = {name: npz[name] for name in npz.files}
        except ValueError as exc:
            raise InputError(f"{path}: holds pickled objects, which are not loaded from .npz ({exc})") from exc
        except (OSError, EOFError) as exc:
            raise InputError(f"{path} is not a readable .npz file: {exc}") from exc
    elif path.suffix.lower() == ".pkl":
        raw = safe_load_pickle(path)
        if not isinstance(raw, dict):
            raise InputError(f"{path}: expected a dict of SMPL fields, got {type(raw).__name__}")
        raw = {k: _plain(v, str(k)) for k, v in raw.items() if k in
               ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "f", "kintree_table",
                *REQUIRED_REGRESSORS, *OPTIONAL_REGRESSORS)}
    else:
        raise InputError(f"{path}: unsupported SMPL model format (use the official .pkl or an .npz)")
    return _to_smpl_data(raw, path)


def find_smpl_model(folder: str | Path) -> Path:
    """The neutral SMPL model in ``folder`` (names in :data:`SMPL_MODEL_NAMES`, then any ``*.npz``)."""
    folder = Path(folder)
    for name in SMPL_MODEL_NAMES:
        if (folder / name).is_file():
            return folder / name
    npz = sorted(p for p in folder.glob("*.npz") if "regressor" not in p.name.lower()) if folder.is_dir() else []
    if npz:
        return npz[0]
    raise MissingAssetError(f"no SMPL neutral model in {folder}: tried {', '.join(SMPL_MODEL_NAMES)} and *.npz. "
                            "Download basicModel_neutral_lbs_10_207_0_v1.0.0.pkl from smplify.is.tue.mpg.de "
                            f"(registration needed) and put it there as SMPL_NEUTRAL.pkl")


def _check_regressor(name: str, reg: np.ndarray, n_vertices: int | None, path) -> None:
    if reg.ndim != 2 or (n_vertices is not None and reg.shape[1] != n_vertices):
        raise InputError(f"{path}: {name} has shape {reg.shape}, expected (J, {n_vertices or 'V'})")
    expected_rows = {"J_regressor_wham": 31, "J_regressor_feet": 4, "J_regressor_h36m": 17}.get(name)
    if expected_rows is not None and reg.shape[0] != expected_rows:
        raise InputError(f"{path}: {name} has {reg.shape[0]} rows, expected {expected_rows}")
    if not np.all(np.isfinite(reg)):
        raise InputError(f"{path}: {name} holds NaN or infinite values")


def load_regressors(folder: str | Path, n_vertices: int | None = None) -> dict:
    """WHAM's joint regressors from ``folder``: {'J_regressor_wham': (31, V), 'J_regressor_feet': (4, V), …}.

    ``.npy`` files are loaded without pickles. Missing required files raise MissingAssetError
    naming them; the optional h36m/extra regressors are included when present.
    """
    folder = Path(folder)
    missing = [f"{name}.npy" for name in REQUIRED_REGRESSORS if not (folder / f"{name}.npy").is_file()]
    if missing:
        raise MissingAssetError(f"missing WHAM body-model file(s) {', '.join(missing)} in {folder}; they come "
                                "with WHAM's auxiliary body_models archive (dataset/body_models/)")
    out = {}
    for name in (*REQUIRED_REGRESSORS, *OPTIONAL_REGRESSORS):
        path = folder / f"{name}.npy"
        if not path.is_file():
            continue
        try:
            reg = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise InputError(f"{path} is not a plain numeric .npy array: {exc}") from exc
        reg = np.asarray(reg, dtype=np.float32)
        _check_regressor(name, reg, n_vertices, path)
        out[name] = reg
    return out


def rest_joints(data: SMPLData, betas=None) -> np.ndarray:
    """Rest-pose (T-pose) joint positions with the pelvis at the origin: (24, 3) float32."""
    v = data.v_template.astype(np.float64)
    if betas is not None:
        betas = np.asarray(betas, dtype=np.float64).reshape(-1)
        v = v + data.shapedirs[:, :, :len(betas)].astype(np.float64) @ betas
    joints = data.J_regressor.astype(np.float64) @ v
    return (joints - joints[0]).astype(np.float32)
