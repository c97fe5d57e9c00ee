#!/usr/bin/env bash
# Set up this project on a fresh Debian 12 machine (run by `make setup`):
#   1. Debian packages for headless rendering (EGL via Mesa; OSMesa as fallback) and g++ (torch.compile) if missing
#   2. .venv with torch/torchvision and the project with its test extras
#   3. a self-test that renders one frame
# Every package is installed at the exact version pinned in constraints.txt (refresh it with `make lock`).
# Overrides: PYTHON=python3.11  VENV=.venv  TORCH_SPEC="torch==2.14.1 torchvision==0.29.1"
#            CONSTRAINTS=constraints.txt (CONSTRAINTS= installs the newest allowed by pyproject.toml)
#            MUJOCO_GL=egl|osmesa (otherwise chosen automatically)
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
VENV=${VENV:-.venv}
# This machine's pip installs these two from local disk; elsewhere they come from PyPI.
TORCH_SPEC=${TORCH_SPEC:-"torch==2.14.1 torchvision==0.29.1"}
CONSTRAINTS=${CONSTRAINTS-constraints.txt}
GL_PACKAGES="libegl1 libegl-mesa0 libopengl0 libgl1-mesa-dri libosmesa6"
# g++: torch.compile of the cpu preset's updates (ddpg.compile_updates) builds C++ kernels
SYSTEM_PACKAGES="$GL_PACKAGES g++"

say() { printf '[setup] %s\n' "$*"; }

# --- 1. Debian packages -------------------------------------------------------------
if command -v dpkg-query >/dev/null 2>&1; then
  missing=()
  for pkg in $SYSTEM_PACKAGES; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
  done
  if [ ${#missing[@]} -gt 0 ]; then
    if [ "$(id -u)" -eq 0 ]; then
      say "installing Debian packages (headless rendering, C++ compiler): ${missing[*]}"
      export DEBIAN_FRONTEND=noninteractive
      apt-get update -qq
      apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
    elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
      say "installing Debian packages (headless rendering, C++ compiler; sudo): ${missing[*]}"
      sudo apt-get update -qq
      sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
    else
      say "WARNING: missing Debian packages ${missing[*]} and not root; run as root:"
      say "  apt-get install -y ${missing[*]}"
      say "continuing: the self-test below tells whether rendering works without them"
    fi
  else
    say "Debian packages for headless rendering and the C++ compiler present"
  fi
else
  say "not a Debian system: install EGL (libEGL + Mesa) or OSMesa yourself if the self-test fails"
fi

# --- 2. virtual environment -------------------------------------------------------------
if ! "$PYTHON" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 10) else 1)' 2>/dev/null; then
  say "ERROR: $PYTHON is missing or older than 3.10; set PYTHON=/path/to/python3.10+"
  exit 1
fi
if [ ! -x "$VENV/bin/python" ]; then
  say "creating $VENV"
  "$PYTHON" -m venv "$VENV"
fi
PIP="$VENV/bin/python -m pip"
PIN=()
if [ -n "$CONSTRAINTS" ]; then
  [ -f "$CONSTRAINTS" ] || { say "ERROR: constraints file $CONSTRAINTS not found (CONSTRAINTS= to install unpinned)"; exit 1; }
  PIN=(-c "$CONSTRAINTS")
  say "pinned versions from $CONSTRAINTS"
fi
say "installing $TORCH_SPEC (a few minutes the first time)"
# shellcheck disable=SC2086
$PIP install -q "${PIN[@]}" $TORCH_SPEC 2>&1 | grep -v "^WARNING: Location" || true
$VENV/bin/python -c "import torch, torchvision" || { say "ERROR: torch/torchvision did not install; set TORCH_SPEC"; exit 1; }
say "installing the project with its test extras"
$PIP install -q "${PIN[@]}" -e ".[test]" 2>&1 | grep -v "^WARNING: Location" || true
$VENV/bin/python -c "import control, perception, mujoco, gymnasium, cv2, pycocotools" \
  || { say "ERROR: the project's dependencies did not install (see pip's output above)"; exit 1; }

# --- 3. self-test ---------------------------------------------------------------------------
if ! "$VENV/bin/python" -m pipelines.selftest; then
  say "ERROR: rendering self-test failed. Install: apt-get install -y $GL_PACKAGES"
  say "       or pick a backend: MUJOCO_GL=egl make setup  /  MUJOCO_GL=osmesa make setup"
  exit 1
fi
touch "$VENV/.setup-done"
say "done. Next: make pipeline (the whole chain), make smoke (the same at toy sizes) or make test"
