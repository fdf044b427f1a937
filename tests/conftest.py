"""Shared test fixtures and helpers.

- ``SHARED``: path to ../shared (read-only facts and golden files); tests that need it skip
  with a clear message when it is absent.
- ``load_extension()``: import the repo root as the package ``wham_capture`` (the way Blender
  imports an extension), so ``core``/``operators`` relative imports resolve.
- **CI strictness** (environment ``CI=true``): a test or test module that skips — a missing
  dependency (``pytest.importorskip``), a missing ``../shared`` file, a missing fixture — FAILS
  instead, so a broken environment cannot pass with a hundred silent skips. Only tests that
  need licensed weights or a GPU may skip: mark them ``@pytest.mark.licensed_weights`` /
  ``@pytest.mark.gpu``, or give the skip a reason starting with ``licensed weights:`` or
  ``GPU:`` (module-level skips have no markers).
"""
from __future__ import annotations

import os
import re
import sys
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="wham_blender_user_"))
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


ALLOWED_SKIP_MARKERS = ("licensed_weights", "gpu")
ALLOWED_SKIP_REASON = re.compile(r"^(licensed weights|GPU):", re.IGNORECASE)


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def _skip_reason(report) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        return str(longrepr[2])
    return str(longrepr)


def _strict_skip(report, item=None) -> None:
    """Under CI, turn a skip that is not allowed into a failure naming the reason."""
    if not in_ci() or not report.skipped or hasattr(report, "wasxfail"):
        return
    reason = _skip_reason(report)
    if ALLOWED_SKIP_REASON.match(reason.removeprefix("Skipped: ")):
        return
    if item is not None and any(item.get_closest_marker(m) for m in ALLOWED_SKIP_MARKERS):
        return
    report.outcome = "failed"
    report.longrepr = (f"CI=true: skipped for a missing dependency or fact ({reason}); only "
                       "licensed-weights and GPU tests may skip (mark them, or start the reason "
                       "with 'licensed weights:' / 'GPU:')")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    _strict_skip(outcome.get_result(), item)


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    _strict_skip(outcome.get_result())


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
