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

MAX_ARRAY_BYTES = 8 << 30   # no file of ours holds more; a larger claim is forged or damaged
MAX_META_BYTES = 16 << 20


def read_npz(path: str | os.PathLike, what: str, meta_key: str = "meta", check_meta=None,
             check_arrays=None) -> tuple[dict, dict]:
    """``(meta, {name: array})`` of the ``.npz`` at ``path`` (``what`` names the kind of file).

    The ``.npy`` headers are checked before anything loads (:func:`check_headers`);
    ``check_arrays(headers)`` may refuse more (e.g. too many frames), still before loading."""
    path = Path(path)
    if not path.is_file():
        raise MissingAssetError(f"{what} not found: {path}")
    if not zipfile.is_zipfile(path):
        raise InputError(f"cannot read {what} {path}: it is not a {what} (an .npz zip archive; truncated, "
                         "damaged or another kind of file)")
    headers = check_headers(path, what)
    if headers.get(meta_key, ((), None, 0, 0))[2] > MAX_META_BYTES:
        raise InputError(f"{what} key '{meta_key}': {headers[meta_key][2]} bytes of metadata is not plausible")
    if check_arrays is not None:
        check_arrays(headers)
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
            raise InputError(f"{what} key '{meta_key}': expected a JSON object, got a JSON {type(meta).__name__}")
        if check_meta is not None:
            check_meta(meta)
        try:
            arrays = {name: data[name] for name in data.files if name != meta_key}
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
            raise InputError(f"{path} is damaged or not a {what}: {exc}") from exc
    return meta, arrays


def npz_headers(path: str | os.PathLike, what: str = "file") -> dict[str, tuple[tuple, np.dtype, int, int]]:
    """``{array name: (shape, dtype, declared data bytes, stored member bytes)}`` of an ``.npz``,
    read from the ``.npy`` headers only (a few hundred bytes per array; no data is loaded).

    Raises:
        InputError: not a zip of ``.npy`` members, or a header is damaged.
    """
    import zipfile

    out = {}
    try:
        with zipfile.ZipFile(path) as archive:
            for info in archive.infolist():
                if not info.filename.endswith(".npy"):
                    raise InputError(f"{path}: member '{info.filename}' is not an .npy array")
                with archive.open(info) as handle:
                    version = np.lib.format.read_magic(handle)
                    if version == (1, 0):
                        shape, fortran, dtype = np.lib.format.read_array_header_1_0(handle)
                    elif version == (2, 0):
                        shape, fortran, dtype = np.lib.format.read_array_header_2_0(handle)
                    else:
                        raise InputError(f"{path}: array '{info.filename}' has .npy version {version}")
                    header_bytes = handle.tell() if hasattr(handle, "tell") else 0
                count = int(np.prod(shape, dtype=object)) if len(shape) else 1
                out[info.filename[:-4]] = (tuple(shape), dtype, count * int(dtype.itemsize),
                                           int(info.file_size) - int(header_bytes))
    except InputError:
        raise
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, TypeError, SyntaxError) as exc:
        raise InputError(f"{path} is not a {what} (a readable .npz; truncated or another format?): "
                                 f"{exc}") from exc
    return out


def check_headers(path, what: str, max_bytes: int = MAX_ARRAY_BYTES) -> dict:
    """Refuse, before anything loads, a file with object arrays, arrays larger than their stored data
    (truncated or forged) or more than ``max_bytes`` of arrays. Returns the headers."""
    headers = npz_headers(path, what)
    total = 0
    for name, (shape, dtype, declared, stored) in headers.items():
        if dtype.hasobject:
            raise InputError(f"{what} key '{name}': holds Python objects ({dtype}); arrays must be plain "
                             "numbers or text")
        if declared > stored:
            raise InputError(f"{what} key '{name}': its header claims shape {shape} ({declared} bytes) but "
                             f"the file stores {max(stored, 0)} bytes (truncated or forged)")
        total += declared
    if total > max_bytes:
        raise InputError(f"{path}: its arrays would take {total / 2**30:.1f} GiB, more than the "
                         f"{max_bytes / 2**30:.0f} GiB a {what} may hold")
    return headers
