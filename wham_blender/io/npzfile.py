"""The one reader of the engine's ``.npz`` files (results, camera motion, tracks, caches).

``read_npz(path, what, meta_key, check_meta)`` opens the file without pickles, reads its JSON
metadata entry, lets the caller check it, and returns ``(meta, arrays)`` with every array loaded.
Every way a file can be wrong (missing, not a zip, truncated, a pickled array, bad JSON, metadata of
another kind) becomes one InputError / MissingAssetError naming the file and the problem.
"""
from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

from ..errors import InputError, MissingAssetError


def read_npz(path: str | os.PathLike, what: str, meta_key: str = "meta", check_meta=None) -> tuple[dict, dict]:
    """``(meta, {name: array})`` of the ``.npz`` at ``path`` (``what`` names the kind of file)."""
    path = Path(path)
    if not path.is_file():
        raise MissingAssetError(f"{what} not found: {path}")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:  # zipfile/pickle/OS errors all mean "not our format"
        raise InputError(f"{path} is not a {what} (.npz): {exc}") from exc
    with data:
        if meta_key not in data.files:
            raise InputError(f"{path} is not a WHAM Capture {what}: key '{meta_key}' is missing")
        try:
            meta = json.loads(str(data[meta_key]))
        except (ValueError, TypeError) as exc:
            raise InputError(f"{path}: key '{meta_key}' is not valid JSON: {exc}") from exc
        if not isinstance(meta, dict):
            raise InputError(f"{path}: key '{meta_key}' must hold a JSON object, got {type(meta).__name__}")
        if check_meta is not None:
            check_meta(meta)
        try:
            arrays = {name: data[name] for name in data.files if name != meta_key}
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
            raise InputError(f"{path} is damaged or not a {what}: {exc}") from exc
    return meta, arrays
