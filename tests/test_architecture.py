"""The shape of the code: stage packages with one-way dependencies, no import loops, training off the
capture path, no bpy in the engine. Read from the source with ``ast`` (every import counts, also the
ones inside functions), so a new upward or circular import fails here before it confuses a reader."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ENGINE = REPO / "wham_blender"

# Lower ranks never import higher ones. Entry points (cli, headless, batch, __main__) sit on top.
RANKS = {"errors": 0, "progress": 0, "body": 1, "io": 2, "people": 3, "camera": 3, "solvers": 4, "world": 5,
         "hands": 5, "settings": 6, "pipeline": 7, "preflight": 7, "batch": 8, "headless": 8, "cli": 9, "__main__": 9,
         "training": 9, "__init__": 0, "models": 0}
ENTRY_POINTS = {"cli", "__main__"}  # may start training (the `train` command)


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _engine_imports(path: Path) -> set[str]:
    """Engine modules (dotted, 'wham_blender.x.y') imported anywhere in ``path``."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not mod.startswith("wham_blender"):
                continue
            for alias in node.names:  # "from . import tracking" imports a module
                candidate = f"{mod}.{alias.name}"
                found.add(candidate if _exists(candidate) else mod)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("wham_blender"))
    return {m for m in found if _exists(m)} - {name}


def _exists(dotted: str) -> bool:
    p = REPO.joinpath(*dotted.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _unit(dotted: str) -> str:
    """The layer unit of a module: its stage package, or the top-level module's name."""
    parts = dotted.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


GRAPH = {_module_name(p): _engine_imports(p) for p in sorted(ENGINE.rglob("*.py"))}


def test_every_engine_module_belongs_to_a_known_layer():
    assert {_unit(m) for m in GRAPH} <= set(RANKS), sorted({_unit(m) for m in GRAPH} - set(RANKS))


def test_no_module_imports_a_higher_layer():
    upward = sorted(f"{m} → {d}" for m, deps in GRAPH.items() for d in deps
                    if RANKS[_unit(d)] > RANKS[_unit(m)] and not (_unit(d) == "training" and _unit(m) in ENTRY_POINTS))
    assert not upward, "upward imports:\n" + "\n".join(upward)


def test_no_import_loops_between_modules():
    state: dict[str, int] = {}
    loops = []

    def visit(node, stack):
        state[node] = 1
        for dep in GRAPH.get(node, ()):
            if state.get(dep) == 1:
                loops.append(" → ".join(stack[stack.index(dep):] + [dep]))
            elif dep not in state:
                visit(dep, stack + [dep])
        state[node] = 2

    for module in GRAPH:
        if module not in state:
            visit(module, [module])
    assert not loops, "import loops:\n" + "\n".join(loops)


@pytest.mark.parametrize("entry", ["wham_blender.pipeline", "wham_blender.headless", "wham_blender.settings"])
def test_the_capture_path_never_reaches_training(entry):
    seen, todo = set(), [entry]
    while todo:
        module = todo.pop()
        if module in seen:
            continue
        seen.add(module)
        todo.extend(GRAPH.get(module, ()))
    assert not [m for m in seen if _unit(m) == "training"], sorted(m for m in seen if _unit(m) == "training")


def test_the_engine_never_imports_bpy():
    offenders = []
    for path in ENGINE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(n == "bpy" or n.startswith("bpy.") for n in names):
                offenders.append(str(path.relative_to(REPO)))
    assert not offenders, offenders


# --- the Blender side: panels > operators > preferences/properties > core > wham_blender ----------

BLENDER_TOP = ("core", "operators", "panels", "preferences", "properties")
BLENDER_RANKS = {"wham_blender": 0, "core": 1, "preferences": 2, "properties": 2, "operators": 3, "panels": 4,
                 "": 5}  # "": the extension's __init__ (register/unregister)
CORE_RANKS = {"": 0, "scene": 0, "export": 1, "retarget": 2, "capture": 3, "jobs": 4}  # inside core


def _blender_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _blender_exists(dotted: str) -> bool:
    p = REPO.joinpath(*dotted.split(".")) if dotted else REPO
    return (p.with_suffix(".py").is_file() if dotted else False) or (p / "__init__.py").is_file()


def _blender_imports(path: Path) -> set[str]:
    """Blender-side modules (dotted from the extension root) and 'wham_blender' imported anywhere in
    ``path``, imports inside functions included."""
    name = _blender_name(path)
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    package = [p for p in package if p]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.ImportFrom) or not node.level:
            continue  # the extension imports itself only relatively; absolute imports are third-party
        base = package[: len(package) - node.level + 1]
        mod = ".".join(base + ([node.module] if node.module else []))
        if mod.split(".")[0] == "wham_blender":
            found.add("wham_blender")
            continue
        for alias in node.names:  # "from ..scene import bake" imports a module
            candidate = f"{mod}.{alias.name}" if mod else alias.name
            found.add(candidate if _blender_exists(candidate) else mod)
    return {m for m in found if m == "wham_blender" or _blender_exists(m)} - {name}


BLENDER_FILES = [REPO / "__init__.py"] + sorted(p for top in BLENDER_TOP
                                               for p in ([REPO / f"{top}.py"] if (REPO / f"{top}.py").is_file()
                                                         else (REPO / top).rglob("*.py")))
BLENDER_GRAPH = {_blender_name(p): _blender_imports(p) for p in BLENDER_FILES}


def _layer(module: str) -> str:
    return module.split(".")[0]


def _core_unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in CORE_RANKS) else ""


def _loops(graph: dict) -> list[str]:
    state: dict[str, int] = {}
    loops = []

    def visit(node, stack):
        state[node] = 1
        for dep in graph.get(node, ()):
            if state.get(dep) == 1:
                loops.append(" → ".join(stack[stack.index(dep):] + [dep]))
            elif dep not in state:
                visit(dep, stack + [dep])
        state[node] = 2

    for module in graph:
        if module not in state:
            visit(module, [module])
    return loops


def test_the_blender_side_graph_sees_the_imports():
    """The graph is not empty by mistake: known edges are found, imports inside functions included."""
    assert "core.jobs.settings" in BLENDER_GRAPH["preferences"]          # inside a function
    assert "core.scene.bake" in BLENDER_GRAPH["core.export.export"]
    assert "wham_blender" in BLENDER_GRAPH["core.scene.armature"]
    assert {"operators", "panels", "preferences", "properties"} <= BLENDER_GRAPH[""]
    assert set(map(_layer, BLENDER_GRAPH)) <= set(BLENDER_RANKS), sorted(set(map(_layer, BLENDER_GRAPH)))
    assert {_core_unit(m) for m in BLENDER_GRAPH if _layer(m) == "core"} <= set(CORE_RANKS)


def test_no_import_loops_on_the_blender_side():
    """No circle between modules of core, operators, panels, preferences and properties."""
    loops = _loops(BLENDER_GRAPH)
    assert not loops, "import loops:\n" + "\n".join(loops)


def test_no_import_loops_between_core_packages():
    graph: dict[str, set] = {}
    for m, deps in BLENDER_GRAPH.items():
        if _layer(m) == "core":
            graph.setdefault(_core_unit(m), set()).update(
                _core_unit(d) for d in deps if _layer(d) == "core" and _core_unit(d) != _core_unit(m))
    loops = _loops(graph)
    assert not loops, "package loops inside core:\n" + "\n".join(loops)


def test_no_blender_side_module_imports_a_higher_layer():
    """panels > operators > preferences/properties > core > wham_blender, and inside core
    scene > export > retarget > capture > jobs read from the bottom up."""
    upward = []
    for m, deps in BLENDER_GRAPH.items():
        for d in deps:
            if BLENDER_RANKS[_layer(d)] > BLENDER_RANKS[_layer(m)]:
                upward.append(f"{m} → {d}")
            elif _layer(m) == _layer(d) == "core" and CORE_RANKS[_core_unit(d)] > CORE_RANKS[_core_unit(m)]:
                upward.append(f"{m} → {d}")
    assert not upward, "upward imports:\n" + "\n".join(sorted(upward))


def test_the_engine_top_level_holds_at_most_eight_modules():
    top = sorted(p.stem for p in ENGINE.glob("*.py") if not p.stem.startswith("__"))
    assert len(top) <= 8, top


def test_the_engine_never_imports_the_blender_side():
    bad = sorted(f"{m} → {d}" for m, deps in GRAPH.items() for d in deps if not d.startswith("wham_blender"))
    for path in ENGINE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level and \
                    node.level > len(path.relative_to(REPO).parts) - 1:
                bad.append(f"{path.relative_to(REPO)} imports {'.' * node.level}{node.module or ''}")
    assert not bad, bad


def test_the_extension_zip_leaves_training_out():
    import tomllib

    manifest = tomllib.loads((REPO / "blender_manifest.toml").read_text())
    assert "/wham_blender/training/" in manifest["build"]["paths_exclude_pattern"]


def test_bench_scripts_name_only_engine_attributes_that_exist():
    """A restructure that renames an engine function must not leave a bench script calling the old
    name (bench/camera.py and bench/motion_quality.py once did): every ``module.name`` of an
    imported wham_blender module in bench/*.py exists."""
    import importlib

    missing = []
    for path in sorted((REPO / "bench").glob("*.py")):
        tree = ast.parse(path.read_text())
        aliases = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("wham_blender"):
                for a in node.names:
                    try:
                        importlib.import_module(f"{node.module}.{a.name}")
                        aliases[a.asname or a.name] = f"{node.module}.{a.name}"
                    except ImportError:
                        if not hasattr(importlib.import_module(node.module), a.name):
                            missing.append(f"{path.name}: {node.module}.{a.name}")
            elif isinstance(node, ast.Import):
                aliases.update({a.asname or a.name: a.name for a in node.names if a.name.startswith("wham_blender")})
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
                if not hasattr(importlib.import_module(aliases[node.value.id]), node.attr):
                    missing.append(f"{path.name}:{node.lineno}: {aliases[node.value.id]}.{node.attr}")
    assert not missing, missing
