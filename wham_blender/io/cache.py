"""The one result cache: files keyed by the *content* of their inputs, never by path or date.

``content_key(path)`` is the SHA-256 of a file's bytes; it is computed once per file version in a
process (memoised on the resolved path, size and modification time), so a capture hashes its clip
once however many stages ask. ``cache_file(cache_dir, kind, **parts)`` names the cache entry of a
stage from its inputs (content keys, settings, model versions); every stage that caches (tracking,
HMR2.0 features, the add-on's per-step files) uses it. Entries are written with ``io.atomic``.
"""
from __future__ import annotations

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
