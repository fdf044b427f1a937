"""Time Preferences → Install Engine from a folder of wheels, in a fresh Blender user folder.

    .venv/bin/python bench/install_engine.py [--wheels DIR] [--python PY]

``--wheels``: the pinned engine set as wheels (default ``.cache/engine-wheels``, made by
``tests/test_install_engine.py`` or ``pip download -d DIR -c requirements/constraints.txt -r
requirements/engine.txt`` plus ``--no-deps -r requirements/engine-nodeps.txt``). ``--python``: the
"Blender" Python (default this one; the tests use ``.cache/stock-blender/venv/bin/python``, bpy and
numpy only). Builds the zip, installs it as an extension, runs ``wham.install_engine`` twice
(``--no-index --find-links``) and prints a table: the first install, the second run (nothing to do)
and the environment's size.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CODE = """
import json, sys, time
import bpy
assert bpy.ops.extensions.package_install_files(filepath={zip!r}, repo="user_default",
                                                enable_on_install=True) == {{'FINISHED'}}
rows = []
for label in ("first install", "second run (nothing to do)"):
    t = time.monotonic()
    bpy.ops.wham.install_engine(wheels_dir={wheels!r})
    rows.append((label, time.monotonic() - t, bpy.context.scene.wham_capture.last_report))
from bl_ext.user_default.wham_capture.core.jobs import engine_env
print("RESULT " + json.dumps(dict(rows=rows, venv=str(engine_env.engine_env().venv))))
"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wheels", default=str(REPO / ".cache" / "engine-wheels"))
    parser.add_argument("--python", default=sys.executable)
    args = parser.parse_args()
    args.python, args.wheels = str(Path(args.python).absolute()), str(Path(args.wheels).resolve())
    if not any(n.endswith(".whl") for n in os.listdir(args.wheels)):
        print(f"error: no wheels in {args.wheels}", file=sys.stderr)
        return 1
    tool = sorted(Path(importlib.util.find_spec("bpy").submodule_search_locations[0])
                  .glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))[-1]
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, str(tool), "build", "--source-dir", str(REPO), "--output-dir", tmp],
                       check=True, capture_output=True)
        (zip_path,) = Path(tmp).glob("wham_capture-*.zip")
        env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV", "PIP_"))}
        env.update(BLENDER_USER_RESOURCES=str(Path(tmp) / "user"), PIP_CONFIG_FILE=os.devnull)
        started = time.monotonic()
        proc = subprocess.run([args.python, "-c", textwrap.dedent(CODE.format(zip=str(zip_path), wheels=args.wheels))],
                              env=env, capture_output=True, text=True, cwd=tmp)
        lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
        if proc.returncode != 0 or not lines:
            print(proc.stderr[-2000:], file=sys.stderr)
            return 1
        result = json.loads(lines[-1][len("RESULT "):])
        size = subprocess.run(["du", "-sm", result["venv"]], capture_output=True, text=True).stdout.split()[0]
        wheels_mb = sum(p.stat().st_size for p in Path(args.wheels).glob("*.whl")) / 2**20
        print(f"Install Engine from {args.wheels} ({wheels_mb:.0f} MB of wheels), Python {args.python}")
        print(f"{'run':<30} {'seconds':>8}  report")
        for label, seconds, report in result["rows"]:
            print(f"{label:<30} {seconds:>8.1f}  {report[:90]}")
        print(f"{'environment size':<30} {size + ' MB':>8}")
        print(f"{'whole script':<30} {time.monotonic() - started:>8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
