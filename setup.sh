#!/usr/bin/env bash
# One-command setup for a fresh Debian/Ubuntu machine:
#   1. the apt packages for off-screen MuJoCo rendering (EGL, with OSMesa as the fallback): only where
#      apt can run (root, or password-less sudo); elsewhere a warning names them and setup goes on,
#   2. a virtual environment in .venv with the project and its pinned dependencies (`.[full,dev]`).
#
#   bash setup.sh                      # apt (if it can) + .venv
#   bash setup.sh --no-apt             # no apt, on purpose (the warning names the libraries)
#   bash setup.sh --venv-only          # stop once .venv exists (nothing installed into it)
#
# A machine without network (a cluster's GPU node): build a bundle where there is network, copy it and
# this repository over, install from it (README, "On a GPU node without network"):
#   bash setup.sh --bundle DIR [--python-version 3.12] [--platform manylinux_2_28_x86_64] [--slim] [--have FILE]
#   bash setup.sh --offline DIR        # pip install --no-index from DIR; its EGL .debs into .venv/egl
set -euo pipefail
cd "$(dirname "$0")"

PYTHON="${PYTHON:-python3}"
# EGL: libegl1 libgl1 libgl1-mesa-dri (+ libglib2.0-0 for opencv); OSMesa: libosmesa6 (envs/rendering.py)
APT_PACKAGES="libegl1 libgl1 libgl1-mesa-dri libglib2.0-0 libosmesa6"

warn() { echo "setup.sh: warning: $*" >&2; }
die() { echo "setup.sh: error: $*" >&2; exit 2; }

usage() {
  sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'
}

apt_warning() {   # $1: why apt is skipped
  warn "$1: the apt packages for off-screen rendering are NOT installed." \
       "Install them yourself (or ask an administrator): $APT_PACKAGES" \
       "(EGL: libEGL, libGL, Mesa's DRI drivers, glib for OpenCV; OSMesa: libOSMesa)." \
       "dreamer-peac reports at its first render which backend works (MUJOCO_GL)."
}

install_apt() {   # $1: 1 = apt allowed
  if [ "$1" != 1 ]; then apt_warning "--no-apt"; return; fi
  if ! command -v apt-get >/dev/null 2>&1; then apt_warning "apt-get not found"; return; fi
  local sudo=""
  if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
      sudo="sudo"
    else
      apt_warning "not root and no password-less sudo"; return
    fi
  fi
  if ! $sudo apt-get update -qq; then apt_warning "apt-get update failed"; return; fi
  if ! $sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
      $APT_PACKAGES >/dev/null; then
    apt_warning "apt-get install failed"
  fi
}

make_venv() {
  if [ ! -x .venv/bin/python ]; then "$PYTHON" -m venv .venv || die "'$PYTHON -m venv .venv' failed (Debian/Ubuntu: the python3-venv package)"; fi
}

# ---- --offline DIR: the node's side of the bundle ------------------------------------------------
egl_prefix() {   # $1: bundle dir. Unpacks its .debs into .venv/egl (no root), writes .venv/egl/env.sh
  local bundle="$1" prefix=.venv/egl debs
  debs=$(ls "$bundle"/debs/*.deb 2>/dev/null || true)
  [ -n "$debs" ] || { echo "offline: the bundle has no .deb files (built with --no-debs)"; return; }
  mkdir -p "$prefix"
  local deb
  for deb in $debs; do
    if command -v dpkg >/dev/null 2>&1; then dpkg -x "$deb" "$prefix"
    else "$PYTHON" scripts/bundle.py unpack-deb "$deb" "$prefix"; fi
  done
  local libdir
  libdir=$(dirname "$(find "$prefix" -name 'libGLdispatch.so.0' -print -quit)")
  libdir=$(cd "$libdir" && pwd)
  # the unversioned names too (libEGL.so -> libEGL.so.1, ...): PyOpenGL asks for libEGL.so first, and a
  # system copy of that name would otherwise win over LD_LIBRARY_PATH's libEGL.so.1
  local so
  for so in "$libdir"/lib*.so.[0-9]; do
    [ -e "${so%.[0-9]}" ] || ln -s "$(basename "$so")" "${so%.[0-9]}"
  done
  local env_sh="$prefix/env.sh" system_egl=0 vendor_file="" nvidia_lib="" ldconfig libs
  # what the node's loader knows (ldconfig is in /sbin, outside a user's PATH on Debian)
  ldconfig=$(command -v ldconfig || ls /sbin/ldconfig /usr/sbin/ldconfig 2>/dev/null | head -n 1 || true)
  libs=$( ([ -n "$ldconfig" ] && "$ldconfig" -p 2>/dev/null) || true)
  if grep -q 'libEGL\.so\.1 ' <<< "$libs" && grep -q 'libOpenGL\.so\.0 ' <<< "$libs"; then system_egl=1; fi
  for f in /usr/share/glvnd/egl_vendor.d/*nvidia*.json /etc/glvnd/egl_vendor.d/*nvidia*.json; do
    [ -f "$f" ] && { vendor_file="$f"; break; }
  done
  nvidia_lib=$(awk '/libEGL_nvidia\.so\.0 /{print $NF; exit}' <<< "$libs")
  {
    echo "# written by setup.sh --offline; source it before a run: source .venv/egl/env.sh"
    if [ "$system_egl" = 1 ]; then
      echo "# this node has libEGL.so.1 and libOpenGL.so.0 (ldconfig): its own are used, not $libdir"
    else
      echo "export LD_LIBRARY_PATH=\"$libdir\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}\""
    fi
  } > "$env_sh"
  if [ -n "$nvidia_lib" ] && [ -z "$vendor_file" ]; then
    # the driver's EGL library is there but GLVND has no vendor file naming it (a container without
    # NVIDIA's graphics capability files): name it here
    mkdir -p "$prefix/share/glvnd/egl_vendor.d"
    vendor_file="$(cd "$prefix/share/glvnd/egl_vendor.d" && pwd)/10_nvidia.json"
    printf '{\n  "file_format_version" : "1.0.0",\n  "ICD" : { "library_path" : "libEGL_nvidia.so.0" }\n}\n' > "$vendor_file"
    echo "export __EGL_VENDOR_LIBRARY_FILENAMES=\"$vendor_file\"" >> "$env_sh"
  fi
  grep -q 'egl/env.sh' .venv/bin/activate 2>/dev/null || \
    printf '\n# EGL libraries of the offline bundle (setup.sh --offline)\n[ -f "$VIRTUAL_ENV/egl/env.sh" ] && . "$VIRTUAL_ENV/egl/env.sh"\n' >> .venv/bin/activate
  echo "offline: $(echo "$debs" | wc -w) .deb files unpacked into $prefix (no root); libraries in $libdir"
  if [ "$system_egl" = 1 ]; then
    echo "offline: this node already has libEGL.so.1 and libOpenGL.so.0; the unpacked copies stay unused"
  else
    echo "offline: this node lacks libEGL.so.1/libOpenGL.so.0: run 'source .venv/egl/env.sh' (sets LD_LIBRARY_PATH) before dreamer-peac"
  fi
  if [ -z "$nvidia_lib" ]; then
    echo "offline: no libEGL_nvidia.so.0 on this node (ldconfig): EGL cannot reach the GPU here. In a container," \
         "set NVIDIA_DRIVER_CAPABILITIES=all (or include 'graphics'); otherwise dreamer-peac falls back to OSMesa if present."
  elif [ -n "$vendor_file" ] && [[ "$vendor_file" == "$PWD"/* ]]; then
    echo "offline: GLVND had no vendor file for $nvidia_lib: wrote $vendor_file (__EGL_VENDOR_LIBRARY_FILENAMES in env.sh)"
  else
    echo "offline: NVIDIA EGL: $nvidia_lib, vendor file $vendor_file"
  fi
}

offline_install() {   # $1: bundle dir
  local bundle
  bundle=$(cd "$1" 2>/dev/null && pwd) || die "--offline $1: no such folder"
  "$PYTHON" scripts/bundle.py check "$bundle" --python "$PYTHON" || exit 2
  echo "offline: apt is not used (no network); the bundle's EGL libraries go into .venv/egl"
  make_venv
  # the node's own packages (its CUDA torch, numpy, ...) stay visible in .venv, after .venv's own:
  # site.addsitedir also reads the .pth files of those folders
  local site node_sites
  site=$(.venv/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
  node_sites=$("$PYTHON" -c 'import os, site
paths = site.getsitepackages() + [site.getusersitepackages()]
print("\n".join(p for p in paths if os.path.isdir(p)))')
  : > "$site/_node_site_packages.pth"
  local d
  while IFS= read -r d; do
    [ -n "$d" ] && [ "$d" != "$site" ] && echo "import site; site.addsitedir('$d')" >> "$site/_node_site_packages.pth"
  done <<< "$node_sites"
  echo "offline: .venv sees the packages of $PYTHON ($(echo "$node_sites" | tr '\n' ' '))"
  egl_prefix "$bundle"
  local extras spec="."
  extras=$("$PYTHON" scripts/bundle.py check "$bundle" --field extras)
  [ -n "$extras" ] && spec=".[$extras]"
  # no index: the project's requirements come from the bundle's wheels or the node's packages, and
  # its build requirements (pyproject.toml) from the bundle
  if ! .venv/bin/python -m pip install -q --no-index --find-links "$bundle/wheels" -e "$spec"; then
    die "pip install --no-index from $bundle/wheels failed: the node lacks a package the bundle does not carry." \
        "Rebuild the bundle with '--have FILE', FILE from 'python -m pip list --format=freeze' on this node."
  fi
  .venv/bin/python -m pip check || warn "pip check reports conflicts (the node's own packages are included in its view)"
  .venv/bin/python -c 'import torch, numpy, dm_control, dreamer_peac, envs
print(f"offline: done: torch {torch.__version__} (CUDA available: {torch.cuda.is_available()}), numpy {numpy.__version__}")' \
    || die "the installed project does not import (above)"
  echo "setup done: activate with 'source .venv/bin/activate' (it sources .venv/egl/env.sh) or call .venv/bin/dreamer-peac"
}

# ---- arguments -----------------------------------------------------------------------------------
APT=1
VENV_ONLY=0
case "${1:-}" in
  --bundle)
    shift
    [ $# -ge 1 ] || die "--bundle DIR: give the folder to write"
    exec "$PYTHON" scripts/bundle.py build "$@" ;;
  --offline)
    shift
    [ $# -eq 1 ] || die "--offline DIR: give the bundle's folder (and nothing else)"
    offline_install "$1"
    exit 0 ;;
esac
while [ $# -gt 0 ]; do
  case "$1" in
    --no-apt) APT=0 ;;
    --venv-only) VENV_ONLY=1 ;;
    -h|--help) usage; exit 0 ;;
    *) die "unknown option $1 (see: bash setup.sh --help)" ;;
  esac
  shift
done

install_apt "$APT"
make_venv
if [ "$VENV_ONLY" = 1 ]; then echo "setup: .venv created (--venv-only: nothing installed into it)"; exit 0; fi
.venv/bin/python -m pip install -q --upgrade pip
# torch is pinned to 2.13.0 in setup.cfg's `full`; a CPU wheel of it is found by pip where one lies on disk.
.venv/bin/python -m pip install -q -e '.[full,dev]'
.venv/bin/python -m pip check
echo "setup done: activate with 'source .venv/bin/activate' or call .venv/bin/dreamer-peac"
