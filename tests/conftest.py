"""Shared test fixtures and helpers.

- ``SHARED``: path to ../shared (read-only facts and golden files); tests that need it skip
  with a clear message when it is absent.
- ``load_extension()``: import the repo root as the package ``wham_capture`` (the way Blender
  imports an extension), so ``core``/``operators`` relative imports resolve.
"""
from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="wham_blender_user_"))
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def shared_path(*parts: str) -> Path:
    """Path under ../shared, or skip the calling test with a message naming it."""
    path = SHARED.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"../shared/{'/'.join(parts)} is absent (shared facts are not part of the repo)")
    return path


def load_extension(name: str = "wham_capture"):
    """Import the repository root as a package called ``name`` and return it."""
    from wham_blender.headless import load_extension as load

    return load(name)


@pytest.fixture
def empty_scene():
    """A factory-empty Blender scene before and after the test (bpy tests opt in with
    ``pytestmark = pytest.mark.usefixtures("empty_scene")``)."""
    bpy = pytest.importorskip("bpy")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield
    bpy.ops.wm.read_factory_settings(use_empty=True)
