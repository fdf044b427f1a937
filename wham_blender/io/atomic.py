"""The one atomic writer: every file the engine or the add-on writes appears whole or not at all.

``atomic_path(path)`` yields a temporary path in the target's folder; when the block ends without an
error the temporary file is moved onto ``path`` (``os.replace``, atomic on one filesystem) with the
usual file mode, otherwise it is removed and an existing ``path`` is left untouched. ``write_npz`` is
the common case for the engine's ``.npz`` files (no pickles).
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "", create: bool = True):
    """Yield a temporary path beside ``path``; move it onto ``path`` when the block succeeds.

    ``create=False`` hands the writer a path that does not exist yet (writers such as Blender's
    ``save_as_mainfile`` or its exporters create the file themselves). The block may check the
    written file and raise to abandon it. Leftovers (``.blend1`` backups of the temporary name)
    are removed either way.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{suffix or path.suffix}", dir=path.parent)
    os.close(fd)
    if not create:
        os.remove(tmp)
    try:
        yield tmp
        if not os.path.isfile(tmp):
            raise OSError(f"nothing was written to {path}")
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600 files; give the usual mode
        os.replace(tmp, path)
    finally:
        for leftover in (tmp, tmp + "1"):
            if os.path.exists(leftover):
                os.remove(leftover)


def write_npz(path: str | os.PathLike, arrays: dict, compressed: bool = False) -> Path:
    """Write ``arrays`` to ``path`` as an ``.npz`` atomically (no pickles: object arrays are
    refused).

    The zip is written here rather than by ``np.savez``, which leaves its ZipFile open when a
    write fails (a full disk): the garbage collector then retries the close and prints a
    traceback after the error. Here every handle is closed on the way out and the one
    ``OSError`` propagates. The layout is ``np.savez``'s (``<name>.npy`` members).
    """
    import zipfile

    mode = zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED
    with atomic_path(path, suffix=".npz") as tmp:
        with zipfile.ZipFile(tmp, "w", compression=mode, allowZip64=True) as archive:
            for name, value in arrays.items():
                with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
    return Path(path)
