#!/usr/bin/env bash
# Sets up everything VITRAIL needs on a Debian 12 machine and builds it. Idempotent and quick
# when rerun: packages already present are not reinstalled, the virtual environment is only
# refreshed when requirements change, and the build is incremental.
#
#   scripts/bootstrap.sh            # apt packages, .venv, build/
#   VITRAIL_BUILD_DIR=build-asan VITRAIL_CMAKE_ARGS=-DVITRAIL_SANITIZE=ON scripts/bootstrap.sh
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
BUILD_DIR=${VITRAIL_BUILD_DIR:-build}
VENV=${VITRAIL_VENV:-.venv}
say() { printf '\033[1m[bootstrap]\033[0m %s\n' "$*"; }

# 1. Debian packages -----------------------------------------------------------------------
APT_PACKAGES=(
  build-essential cmake ninja-build pkg-config
  libeigen3-dev pybind11-dev libgtest-dev
  libopenexr-dev libimath-dev openexr               # the LTM container (exrheader)
  libopenimageio-dev openimageio-tools              # image stacks (oiiotool, iinfo)
  libopencolorio-dev opencolorio-tools              # colour pipeline (ociocheck)
  libcli11-dev nlohmann-json3-dev libtomlplusplus-dev # command line and capture manifests
  dpkg-dev                                          # apt-get source: the Blender extension's static deps
)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  say "installing Debian packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

# 2. Python 3.11 virtual environment (3.11: the bpy wheel needs it) ---------------------------
find_python() {
  for c in "${VITRAIL_PYTHON:-}" python3.11 /usr/bin/python3.11; do
    [ -n "$c" ] && command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys, venv; assert sys.version_info[:2] == (3, 11)' 2>/dev/null && { echo "$c"; return; }
  done
  return 1
}
if ! PY=$(find_python); then
  say "installing Debian's python3.11 with venv and headers"
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends python3.11 python3.11-venv python3.11-dev
  PY=$(find_python)
fi
if [ ! -x "$VENV/bin/python" ]; then
  say "creating $VENV with $PY"
  "$PY" -m venv "$VENV"
fi
REQ_HASH=$(cat requirements/*.txt | sha256sum | cut -c1-16)
if [ "$(cat "$VENV/.requirements-hash" 2>/dev/null)" != "$REQ_HASH" ]; then
  say "installing Python requirements into $VENV"
  "$VENV/bin/python" -m pip install -q --upgrade pip
  "$VENV/bin/python" -m pip install -q -r requirements/dev.txt
  echo "$REQ_HASH" > "$VENV/.requirements-hash"
fi

# 3. Build (CMake + Ninja, incremental) ------------------------------------------------------
if [ ! -f "$BUILD_DIR/build.ninja" ]; then
  say "configuring $BUILD_DIR"
  cmake -S . -B "$BUILD_DIR" -G Ninja -DCMAKE_BUILD_TYPE=Release \
    -DPython_EXECUTABLE="$ROOT/$VENV/bin/python" ${VITRAIL_CMAKE_ARGS:-} >/dev/null
fi
# VITRAIL_BUILD_TARGET narrows the build (make demo needs only the Python module, not the tests).
say "building $BUILD_DIR${VITRAIL_BUILD_TARGET:+ (target $VITRAIL_BUILD_TARGET)}"
cmake --build "$BUILD_DIR" -j "$(nproc)" ${VITRAIL_BUILD_TARGET:+--target "$VITRAIL_BUILD_TARGET"}

# 4. Make the developer build importable from the venv (python -c 'import vitrail').
SITE=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
echo "$ROOT/$BUILD_DIR/python" > "$SITE/vitrail-dev.pth"
say "ready: $VENV/bin/python -c 'import vitrail'"
