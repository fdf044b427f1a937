"""Reading a user's JSON file (a config, a name map) with one error line for a missing or broken one."""
from __future__ import annotations

import json
from pathlib import Path

from ..errors import InputError, MissingAssetError


def read_json(path: str | Path, what: str):
    """The parsed JSON of ``path``; ``what`` names the file in the errors ("training config")."""
    path = Path(path)
    if not path.is_file():
        raise MissingAssetError(f"{what} not found: {path}")
    try:
        return json.loads(path.read_text())
    except ValueError as exc:
        raise InputError(f"{what} {path} is not valid JSON: {exc}") from exc
