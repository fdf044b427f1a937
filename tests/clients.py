"""The external clients the export tests check files with: Khronos glTF-Validator and assimp.

Both are real programs the project did not write, installed by scripts/setup.sh:
- ``gltf-validator`` 2.0.0-dev.3.10 from npm (under ``.tools/node_modules``, run with Debian/NodeSource node);
- ``assimp`` 5.2.5 (Debian ``assimp-utils``), whose ``export … -fassjson`` dumps the scene it read
  (node tree with transforms, meshes, bones, materials, animations with key times) as JSON.

Tests that need a client skip with the command that installs it when it is absent.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
VALIDATOR_VERSION = "2.0.0-dev.3.10"
_VALIDATOR_JS = r"""
const validator = require(process.argv[2]);
const fs = require('fs');
(async () => {
  const out = {};
  for (const f of process.argv.slice(3)) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(f)),
      {maxIssues: 0, ignoredIssues: []});
    out[f] = {version: report.validatorVersion, errors: report.issues.numErrors,
              warnings: report.issues.numWarnings, infos: report.issues.numInfos,
              messages: report.issues.messages.map(m => `${m.code} ${m.pointer || ''}: ${m.message}`)};
  }
  process.stdout.write(JSON.stringify(out));
})().catch(e => { console.error(e); process.exit(1); });
"""


def _validator_dir() -> Path | None:
    for base in (os.environ.get("GLTF_VALIDATOR_DIR", ""), str(REPO / ".tools")):
        if base and (Path(base) / "node_modules" / "gltf-validator").is_dir():
            return Path(base) / "node_modules" / "gltf-validator"
    return None


def validate_glb(*paths) -> dict:
    """{path: {errors, warnings, infos, messages, version}} from the Khronos validator."""
    module = _validator_dir()
    if shutil.which("node") is None or module is None:
        pytest.skip("glTF-Validator is not installed: run scripts/setup.sh (node + npm gltf-validator)")
    with tempfile.NamedTemporaryFile("w", suffix=".js", delete=False) as js:
        js.write(_VALIDATOR_JS)
    try:
        done = subprocess.run(["node", js.name, str(module), *map(str, paths)], capture_output=True,
                              text=True, timeout=120, check=True)
    finally:
        os.remove(js.name)
    return json.loads(done.stdout)


def assert_glb_clean(*paths) -> None:
    """Every GLB validates with 0 errors and 0 warnings (infos such as NODE_EMPTY are allowed)."""
    for path, report in validate_glb(*paths).items():
        assert report["version"] == VALIDATOR_VERSION
        assert report["errors"] == 0 and report["warnings"] == 0, (path, report["messages"][:8])


def assimp_read(path) -> dict:
    """The scene assimp reads from ``path`` (its ``assjson`` dump)."""
    if shutil.which("assimp") is None:
        pytest.skip("assimp is not installed: run scripts/setup.sh (Debian assimp-utils)")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "scene.json"
        subprocess.run(["assimp", "export", str(path), str(out), "-fassjson"], capture_output=True,
                       text=True, timeout=120, check=True)
        return json.loads(out.read_text())


def node_matrix(node) -> np.ndarray:
    return np.array(node["transformation"], dtype=np.float64).reshape(4, 4)


def walk_nodes(node, parent=np.eye(4), depth=0):
    """(node, world matrix, depth) for every node under ``node``, depth first."""
    world = parent @ node_matrix(node)
    yield node, world, depth
    for child in node.get("children", []):
        yield from walk_nodes(child, world, depth + 1)


def node_scales(node) -> np.ndarray:
    """Column lengths (3,) of a node's local transform."""
    return np.linalg.norm(node_matrix(node)[:3, :3], axis=0)


def find_node(root, name):
    for node, world, _ in walk_nodes(root):
        if node["name"] == name:
            return node, world
    return None, None


def animations(scene) -> list[dict]:
    """[{name, start_s, end_s}] of every animation: earliest and latest key over all channels."""
    out = []
    for anim in scene.get("animations", []):
        tps = anim.get("tickspersecond") or 25.0
        times = [k[0] for ch in anim["channels"]
                 for kind in ("positionkeys", "rotationkeys", "scalingkeys") for k in ch.get(kind, [])]
        out.append({"name": anim["name"], "start_s": min(times) / tps, "end_s": max(times) / tps,
                    "duration_s": anim["duration"] / tps})
    return out


def material_names(scene) -> list[str]:
    names = []
    for mat in scene.get("materials", []):
        names += [p["value"] for p in mat["properties"] if p["key"] == "?mat.name"]
    return names
