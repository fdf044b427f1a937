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


def test_blender_side_packages_depend_one_way():
    """core never imports operators or panels; operators never import panels."""
    forbidden = {"core": ("operators", "panels"), "operators": ("panels",)}
    bad = []
    for package, banned in forbidden.items():
        for path in (REPO / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.level >= 2 and (node.module or "").split(".")[0] in banned:
                    bad.append(f"{path.relative_to(REPO)} imports {node.module}")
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
