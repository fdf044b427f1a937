"""The one result cache: files keyed by the *content* of their inputs, never by path or date.

``content_key(path)`` is the SHA-256 of a file's bytes; it is computed once per file version in a
process (memoised on the resolved path, size and modification time), so a capture hashes its clip
once however many stages ask. ``cache_file(cache_dir, kind, **parts)`` names the cache entry of a
stage from its inputs (content keys, settings, model versions); every stage that caches (tracking,
HMR2.0 features, the add-on's per-step files) uses it. Entries are written with ``io.atomic``.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
from pathlib import Path

from ..errors import MissingAssetError

_KEYS: dict[tuple, str] = {}


def content_key(path, chunk_size: int = 1 << 20) -> str:
    """Hex SHA-256 of the file's bytes (memoised per path, size and mtime in this process)."""
    if not os.path.isfile(path):
        raise MissingAssetError(f"file not found: {path}")
    real = os.path.realpath(path)
    stat = os.stat(real)
    memo = (real, stat.st_size, stat.st_mtime_ns)
    if memo not in _KEYS:
        digest = hashlib.sha256()
        with open(real, "rb") as handle:
            for block in iter(lambda: handle.read(chunk_size), b""):
                digest.update(block)
        _KEYS[memo] = digest.hexdigest()
    return _KEYS[memo]


def digest(**parts) -> str:
    """A short stable hex digest of JSON-able ``parts`` (sorted keys)."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def cache_file(cache_dir, kind: str, **parts) -> str | None:
    """``cache_dir/<kind>-<digest of parts>.npz``, or None when there is no cache folder."""
    if not cache_dir:
        return None
    os.makedirs(cache_dir, exist_ok=True)
    return str(Path(cache_dir) / f"{kind}-{digest(kind=kind, **parts)}.npz")




class CacheWarning(UserWarning):
    """A cache entry was damaged (a kill or a full disk mid-write before writes were atomic, or a
    damaged disk) and is rebuilt."""


def read_cache(path: str | os.PathLike | None, loader):
    """``loader(path)`` for an existing cache entry, or None when there is none.

    A damaged entry (truncated zip, ``BadZipFile``, a missing or unreadable array, any error of
    the loader) is removed with a one-line :class:`CacheWarning`, and None is returned so the
    caller rebuilds it; a damaged cache never stops a run.
    """
    import warnings
    import zipfile

    if path is None or not os.path.exists(path):
        return None
    try:
        return loader(path)
    except (zipfile.BadZipFile, OSError, ValueError, KeyError, EOFError, TypeError) as exc:
        first = " ".join(str(exc).split())[:200] or type(exc).__name__
        warnings.warn(CacheWarning(f"cache entry {path} is damaged ({first}); rebuilding it"),
                      stacklevel=2)
        with contextlib.suppress(OSError):
            os.remove(path)
        return None
