#!/usr/bin/env bash
# One-command setup for a fresh Debian/Ubuntu machine:
#   1. the apt packages for off-screen MuJoCo rendering (EGL, with OSMesa as the fallback),
#   2. a virtual environment in .venv with the project and its pinned dependencies.
set -euo pipefail
cd "$(dirname "$0")"

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
if command -v apt-get >/dev/null 2>&1; then
  $SUDO apt-get update -qq
  # EGL: libegl1 libgl1 libgl1-mesa-dri (+ libglib2.0-0 for opencv); OSMesa: libosmesa6
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    libegl1 libgl1 libgl1-mesa-dri libglib2.0-0 libosmesa6 >/dev/null
else
  echo "apt-get not found: install the EGL/OSMesa libraries (libEGL, libGL, Mesa DRI, libOSMesa) yourself" >&2
fi

PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then "$PYTHON" -m venv .venv; fi
.venv/bin/python -m pip install -q --upgrade pip
# torch is pinned to 2.13.0 in setup.cfg; a CPU wheel of it is found by pip where one lies on disk.
.venv/bin/python -m pip install -q -e '.[dev]'
.venv/bin/python -m pip check
echo "setup done: activate with 'source .venv/bin/activate' or call .venv/bin/dreamer-peac"
