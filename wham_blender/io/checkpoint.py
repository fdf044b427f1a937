"""Load official WHAM checkpoints (``wham_vit_w_3dpw.pth.tar``, ``wham_vit_bedlam_w_3dpw.pth.tar``).

Layout (spec §2.1): a dict with ``epoch``, ``model``, ``performance`` and ``optimizer``; the weights
are ``checkpoint['model']``, the plain ``Network.state_dict()`` of the official code, which also
holds the SMPL wrapper's buffers under ``smpl.``. Those come from the user's body-model files
here, so every ``smpl.*`` key is dropped; the remaining keys must equal the network's 83 tensors
exactly (strict: missing, unexpected or mis-shaped keys raise :class:`InputError` listing them).

The file is read with ``torch.load(weights_only=True)``: tensors, containers and plain numbers
only (plus numpy scalar/array reconstruction, which is data). A checkpoint that tries to run
pickled code is refused; nothing in it is executed.
"""
from __future__ import annotations

import pickle
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from ..errors import InputError, MissingAssetError
from .video import file_sha256

SMPL_PREFIX = "smpl."
_MAX_LISTED = 12


def _numpy_safe_globals() -> list:
    """numpy reconstruction helpers and dtype classes: data only, no code paths."""
    try:  # numpy >= 1.26 has numpy._core; numpy 2 warns on numpy.core
        from numpy._core import multiarray
    except ImportError:
        from numpy.core import multiarray

    safe = [multiarray.scalar, multiarray._reconstruct, np.ndarray, np.dtype]
    dtypes = getattr(np, "dtypes", None)
    if dtypes is not None:
        safe += [getattr(dtypes, name) for name in dir(dtypes) if name.endswith("DType")]
    return safe


def read_checkpoint(path: str | Path) -> dict:
    """``torch.load`` the file safely onto the CPU; returns the top-level object."""
    path = Path(path)
    if not path.is_file():
        raise MissingAssetError(f"WHAM checkpoint not found: {path}. Download wham_vit_bedlam_w_3dpw.pth.tar "
                                "(the official demo default) and put it there")
    try:
        safe_globals = getattr(torch.serialization, "safe_globals", None)
        if safe_globals is None:  # torch < 2.5: plain weights-only loading
            return torch.load(path, map_location="cpu", weights_only=True)
        with safe_globals(_numpy_safe_globals()):
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"{path}: refused to load, the file needs more than plain tensors "
                              f"(it could run code): {first}") from None
    except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(f"{path} is not a readable PyTorch checkpoint (truncated or another "
                              f"format?): {exc}") from exc


def _state_dict_of(obj, path: Path) -> Mapping:
    if isinstance(obj, Mapping) and isinstance(obj.get("model"), Mapping):
        return obj["model"]
    if isinstance(obj, Mapping) and obj and all(isinstance(v, torch.Tensor) for v in obj.values()):
        return obj  # a bare state dict
    keys = ", ".join(map(str, list(obj)[:_MAX_LISTED])) if isinstance(obj, Mapping) else type(obj).__name__
    raise InputError(f"{path}: no network weights found; expected the official layout with a 'model' "
                          f"entry, got {keys}")


def _listing(names) -> str:
    names = sorted(names)
    shown = ", ".join(names[:_MAX_LISTED])
    return shown + (f" … (+{len(names) - _MAX_LISTED} more)" if len(names) > _MAX_LISTED else "")


def load_checkpoint(path: str | Path, network: torch.nn.Module, body_model: torch.nn.Module | None = None,
                    hash_file: bool = True) -> dict:
    """Load the official weights into ``network`` (strict on the 83 network tensors).

    Returns info: path, sha256 (when ``hash_file``), epoch, performance, n_tensors,
    dropped_smpl_keys and, when a ``body_model`` with WHAM's regressors is given and the
    checkpoint carries its own copies, ``regressors_match`` (bool) per regressor.
    Raises InputError listing missing / unexpected / mis-shaped keys; the network is left
    untouched on any error.
    """
    path = Path(path)
    obj = read_checkpoint(path)
    state = _state_dict_of(obj, path)
    smpl_keys = [k for k in state if str(k).startswith(SMPL_PREFIX)]
    weights = {k: v for k, v in state.items() if not str(k).startswith(SMPL_PREFIX)}
    expected = network.state_dict()
    missing = set(expected) - set(weights)
    unexpected = set(weights) - set(expected)
    problems = []
    if missing:
        problems.append(f"missing keys ({len(missing)}): {_listing(missing)}")
    if unexpected:
        problems.append(f"unexpected keys ({len(unexpected)}): {_listing(unexpected)}")
    mis_shaped = [f"{k} {tuple(weights[k].shape) if isinstance(weights[k], torch.Tensor) else type(weights[k]).__name__}"
                  f" != {tuple(expected[k].shape)}" for k in set(weights) & set(expected)
                  if not isinstance(weights[k], torch.Tensor) or weights[k].shape != expected[k].shape]
    if mis_shaped:
        problems.append(f"wrong shapes ({len(mis_shaped)}): {_listing(mis_shaped)}")
    if problems:
        raise InputError(f"{path} does not fit the WHAM network: " + "; ".join(problems))
    bad = [k for k, v in weights.items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise InputError(f"{path}: NaN or infinite values in {_listing(bad)}")
    network.load_state_dict({k: v.to(expected[k].dtype) for k, v in weights.items()}, strict=True)
    info = {"path": str(path), "n_tensors": len(weights), "dropped_smpl_keys": len(smpl_keys)}
    if isinstance(obj, Mapping):
        for key in ("epoch", "performance"):
            value = obj.get(key)
            if isinstance(value, (int, float, np.floating, np.integer)):
                info[key] = float(value) if key == "performance" else int(value)
    if hash_file:
        info["sha256"] = file_sha256(path)
    if body_model is not None:
        info["regressors_match"] = {
            name: bool(torch.allclose(state[SMPL_PREFIX + name].float().cpu(), getattr(body_model, name).float().cpu(),
                                      atol=1e-6))
            for name in ("J_regressor_wham", "J_regressor_feet")
            if SMPL_PREFIX + name in state and hasattr(body_model, name)
            and tuple(state[SMPL_PREFIX + name].shape) == tuple(getattr(body_model, name).shape)}
    return info
