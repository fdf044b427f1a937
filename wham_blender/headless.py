"""Headless entry points: baking results to .blend/FBX/GLB and enabling the extension in the bpy module.

The CLI (``python -m wham_blender bake``), batch and tests call these. The extension folder (the
repository root) is imported as the package ``wham_capture``, the way Blender imports an
extension, but its ``wham_capture.wham_blender`` *is* this engine package: an import hook maps
every ``<extension>.wham_blender.*`` module onto the ``wham_blender.*`` module already loaded, so
the engine is never imported twice (one set of classes, so a ``WhamError`` raised in the bake is
the CLI's ``WhamError``).
"""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
from pathlib import Path

from .errors import InputError, MissingAssetError

EXTENSION_ROOT = Path(__file__).resolve().parent.parent
EXTENSION_PACKAGE = "wham_capture"
ENGINE = __package__  # "wham_blender"


class _EngineAlias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Resolve ``<extension>.wham_blender[.x]`` to the already imported ``wham_blender[.x]``."""

    def __init__(self, prefix: str):
        self.prefix = prefix

    def find_spec(self, fullname, path=None, target=None):
        if fullname == self.prefix or fullname.startswith(self.prefix + "."):
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        module = importlib.import_module(ENGINE + spec.name[len(self.prefix):])
        self._own_spec = module.__spec__  # the import system sets __spec__ after this; put it back
        return module

    def exec_module(self, module):
        """The engine module ran when it was first imported: only restore its own spec."""
        module.__spec__ = self._own_spec


def load_extension(name: str = EXTENSION_PACKAGE):
    """Import the extension folder as package ``name`` (as Blender does), sharing this engine."""
    if name in sys.modules:
        return sys.modules[name]
    prefix = f"{name}.{ENGINE}"
    if not any(isinstance(f, _EngineAlias) and f.prefix == prefix for f in sys.meta_path):
        sys.meta_path.insert(0, _EngineAlias(prefix))
    spec = importlib.util.spec_from_file_location(name, EXTENSION_ROOT / "__init__.py",
                                                  submodule_search_locations=[str(EXTENSION_ROOT)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def _bpy():
    if importlib.util.find_spec("bpy") is None:
        raise MissingAssetError("baking needs Blender's Python module: run it with the .venv "
                                "(pip install bpy==5.0.1) or inside Blender")
    return importlib.import_module("bpy")


def bake(results, blend: str = "", fbx: str = "", glb: str = "", preset: str = "generic",
         root_mode: str = "pelvis", with_mesh: bool = True, smpl_dir: str = "", clip: str = "",
         progress=None, empty_scene: bool = True, with_hands: bool = True, record_results: str = ""):
    """Bake a results file (or a WHAM ``.pkl`` / GVHMR ``.pt``) into a scene and write the files asked.

    Starts from an empty file (not Blender's default cube scene) unless ``empty_scene`` is False.
    When ``blend`` names an existing .blend, the capture is added to *that* file's scene instead
    (an earlier capture of the same clip is replaced, everything else stays) and the previous
    version is kept as ``<name>.blend1``, as Blender does on save.
    ``record_results``: the results file the capture's record names (default: ``results``).
    Returns the extension's ``BakedCapture``.
    """
    if not (blend or fbx or glb):
        raise InputError("nothing to write: give --blend, --fbx and/or --glb")
    if Path(results).suffix.lower() == ".npz":
        from .io.results import load

        load(results)  # validate the file before starting Blender-side work
    bpy = _bpy()
    bake_file = importlib.import_module(f"{load_extension().__name__}.core.capture.bake_file")
    existing = bool(blend) and Path(blend).is_file()
    if existing:
        try:
            bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False)
        except RuntimeError as exc:
            raise InputError(f"{blend} exists but is not a .blend Blender can open "
                             f"({str(exc).strip().splitlines()[-1]}); choose another --blend path") from None
    elif empty_scene:
        bpy.ops.wm.read_factory_settings(use_empty=True)
    settings = bake_file.BakeSettings(root_mode=root_mode, with_mesh=with_mesh, smpl_dir=smpl_dir, with_hands=with_hands,
                                      clip_path=clip or "", results_name=record_results or "")
    return bake_file.bake_file(results, blend=blend or None, fbx=fbx or None, glb=glb or None, preset=preset,
                               settings=settings, progress=progress, keep_backup=existing)


def retarget(results, rig, blend: str = "", fbx: str = "", glb: str = "", preset: str = "generic", **options):
    """Bake a results file onto the user's rig (``.blend`` / ``.fbx`` / ``.glb``) and write the files asked
    (``core/capture/retarget_file.py``); ``options``: armature_name, bone_map, person_id, save_map.
    Returns ``(RetargetResult, written paths)``."""
    if not (blend or fbx or glb):
        raise InputError("nothing to write: give --blend, --fbx and/or --glb")
    if Path(results).suffix.lower() == ".npz":
        from .io.results import load

        load(results)  # validate the file before starting Blender-side work
    _bpy()
    core_retarget = importlib.import_module(f"{load_extension().__name__}.core.capture.retarget_file")
    return core_retarget.retarget_file(results, rig, blend=blend, fbx=fbx, glb=glb, preset=preset, **options)
