#!/usr/bin/env bash
# Create .venv and install WHAM Capture's pinned, co-installable dependencies.
# Idempotent: a second run finds the stamp of the same pins and does nothing.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=.venv
STAMP=$VENV/.wham_capture_pins
# One source of truth for the pins: requirements/ (shipped in the extension zip; Preferences →
# Install Engine installs requirements/engine.txt + engine-nodeps.txt under the same constraints).
want=$(cat scripts/requirements.txt requirements/engine.txt requirements/engine-nodeps.txt requirements/constraints.txt | sha256sum | cut -c1-16)

# External clients the export tests read files with (idempotent; each step skips when present):
# assimp 5.2.5 (Debian assimp-utils), node (Debian nodejs/npm) and the Khronos glTF-Validator,
# pinned, under .tools/ (git-ignored).
GLTF_VALIDATOR=2.0.0-dev.3.10
missing=""
command -v assimp >/dev/null || missing="$missing assimp-utils"
command -v node >/dev/null || missing="$missing nodejs"
command -v npm >/dev/null || missing="$missing npm"      # a NodeSource node brings its own npm
if [ -n "$missing" ]; then
  if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
    echo "setup: installing$missing from Debian"
    apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing >/dev/null
  else
    echo "setup: note: install$missing (Debian) for the export client tests"
  fi
fi
if command -v npm >/dev/null && [ "$(node -p "require('./.tools/node_modules/gltf-validator/package.json').version" 2>/dev/null)" != "$GLTF_VALIDATOR" ]; then
  echo "setup: installing gltf-validator@$GLTF_VALIDATOR under .tools/"
  npm install --prefix .tools --no-audit --no-fund --silent "gltf-validator@$GLTF_VALIDATOR"
fi

if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] && "$VENV/bin/python" -c "import bpy, torch, cv2, mediapipe, pycolmap" 2>/dev/null; then
  echo "setup: $VENV is up to date (pins $want); nothing to do"
  exit 0
fi
if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating $VENV with $($PY --version)"
  "$PY" -m venv "$VENV"
fi
echo "setup: installing pinned packages in one resolver run (constraints: requirements/constraints.txt)"
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check \
  -c requirements/constraints.txt -r scripts/requirements.txt 2>&1 | grep -v "is ignored: it is neither" || true
# mediapipe goes in without its declared dependencies: they would pull the GUI OpenCV build
# (a second cv2 in the same folder) and jax, neither of which the pose/segmentation
# solutions use. Its real runtime dependencies are in requirements/engine.txt.
echo "setup: installing requirements/engine-nodeps.txt (mediapipe) and anny==0.6.2 (CC0 MakeHuman assets for rendered test footage) without dependencies"
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps -r requirements/engine-nodeps.txt anny==0.6.2 2>&1 | grep -v "is ignored: it is neither" || true
"$VENV/bin/python" -c "import bpy, torch, cv2, mediapipe, pycolmap, trimesh, numpy, ray; print('setup: bpy', bpy.app.version_string, '| torch', torch.__version__, '| cv2', cv2.__version__, '| mediapipe', mediapipe.__version__, '| pycolmap', pycolmap.__version__, '| numpy', numpy.__version__, '| ray', ray.__version__)"
echo "$want" > "$STAMP"
echo "setup: done"
