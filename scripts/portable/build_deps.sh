#!/usr/bin/env bash
# Build the C++ dependencies of the portable (Blender extension / manylinux_2_28)
# build of the vitrail module: zlib, Imath, OpenEXR, expat, yaml-cpp, pystring
# and OpenColorIO, as static position-independent libraries made with zig
# against glibc 2.28 (see zig-toolchain.cmake), installed into one prefix.
#
#   scripts/portable/build_deps.sh [--python PY] [PREFIX]
#
# PY (or $VITRAIL_ZIG_PYTHON, default <repo>/.venv/bin/python) must have the
# ziglang package. PREFIX defaults to $VITRAIL_PORTABLE_DEPS, else to a cache
# outside the repository named after a hash of this script, the toolchain file
# and the zig version, so other clones on the machine share it and any change
# to how the deps are built lands in a fresh prefix. Each dependency leaves a
# stamp with that hash: a rerun with nothing changed only reruns the selftest.
# Sources and build trees go to $VITRAIL_PORTABLE_WORK (default
# <repo>/build-portable/deps-work). Progress and logs go to stderr; the last
# line of stdout is the prefix.
#
# Consumers: configure with
#   -DCMAKE_TOOLCHAIN_FILE=<repo>/scripts/portable/zig-toolchain.cmake
#   -DCMAKE_PREFIX_PATH=PREFIX
# and find_package(Imath|OpenEXR|OpenColorIO CONFIG); scripts/portable/selftest
# is the reference consumer and runs at the end of every invocation.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../.." && pwd)
toolchain=$here/zig-toolchain.cmake

zig_python=${VITRAIL_ZIG_PYTHON:-$repo/.venv/bin/python}
prefix_arg=
while (($#)); do
  case $1 in
    --python) zig_python=$2; shift 2 ;;
    --python=*) zig_python=${1#*=}; shift ;;
    -h|--help) sed -n '2,24p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
    -*) echo "build_deps.sh: unknown option $1" >&2; exit 2 ;;
    *) prefix_arg=$1; shift ;;
  esac
done

log() { printf '[portable-deps] %s\n' "$*" >&2; }
die() { log "ERROR: $*"; exit 1; }
as_root() { if [[ $(id -u) == 0 ]]; then "$@"; else sudo "$@"; fi; }

# ---------------------------------------------------------------------------
# Pinned sources. Debian bookworm's source packages, so Debian's patches (CVE
# fixes for expat, visibility for yaml-cpp) come with them. Two exceptions,
# because the package mirror this project can reach does not serve every file:
#  - pystring: only the orig tarball is served (no debian.tar.xz), and Debian's
#    packaging only adds a shared-library build; we compile the one .cpp.
#  - OpenColorIO: bookworm's 2.1.2+dfsg1 tarballs are not served at all; the
#    orig tarball of trixie's 2.1.3+dfsg (same 2.1 ABI, bug fixes only) is, and
#    is checked against the SHA-256 from trixie's Sources index.
# ---------------------------------------------------------------------------
debian_mirror=http://deb.debian.org/debian
ocio_url=$debian_mirror/pool/main/o/opencolorio/opencolorio_2.1.3+dfsg.orig.tar.xz
ocio_sha256=516420206151e76b5515f5ae7e976c97a9920b13dbfb50ceada1dc4bd67116de

# ---------------------------------------------------------------------------
# Host tools.
# ---------------------------------------------------------------------------
need_pkgs=()
command -v cmake >/dev/null || need_pkgs+=(cmake)
command -v ninja >/dev/null || need_pkgs+=(ninja-build)
command -v dpkg-source >/dev/null || need_pkgs+=(dpkg-dev)
command -v curl >/dev/null || need_pkgs+=(curl ca-certificates)
command -v xz >/dev/null || need_pkgs+=(xz-utils)
command -v readelf >/dev/null || need_pkgs+=(binutils)
if ((${#need_pkgs[@]})); then
  log "installing ${need_pkgs[*]}"
  as_root apt-get update -q >&2
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${need_pkgs[@]}" >&2
fi

[[ -x $zig_python ]] || die "no Python at $zig_python (pass --python or set VITRAIL_ZIG_PYTHON)"
zig_exe=$("$zig_python" -c 'import os, ziglang; print(os.path.join(os.path.dirname(ziglang.__file__), "zig"))') \
  || die "$zig_python has no ziglang package"
zig_version=$("$zig_exe" version)

# The key covers everything that changes the produced binaries; the selftest
# is not in it, so editing the selftest never rebuilds the dependencies.
key=$( { cat "${BASH_SOURCE[0]}" "$toolchain"; echo "zig $zig_version"; } | sha256sum | cut -c1-16)

prefix=${prefix_arg:-${VITRAIL_PORTABLE_DEPS:-$HOME/.cache/vitrail/portable-deps-$key}}
mkdir -p "$prefix"
prefix=$(cd "$prefix" && pwd)
work=${VITRAIL_PORTABLE_WORK:-$repo/build-portable/deps-work}
mkdir -p "$work/src" "$work/build" "$work/logs"
jobs=${VITRAIL_PORTABLE_JOBS:-$(nproc)}
stamps=$prefix/.stamps
marker=$prefix/.vitrail-portable-deps

# Never clear or write into a directory this script did not make.
if [[ ! -f $marker && -n $(ls -A "$prefix" | grep -v -x '\.lock') ]]; then
  die "$prefix is not empty and was not made by this script; pick another PREFIX"
fi
# Clones of the repository share the default prefix: one builder at a time.
exec 9>"$prefix/.lock"
if ! flock -n 9; then
  log "waiting for another build_deps.sh working on $prefix"
  flock 9
fi
# A prefix built with another key holds stale files that a rebuild would only
# partly overwrite: start it afresh.
if [[ -f $marker && $(cat "$marker") != "$key" ]]; then
  log "prefix $prefix was built with key $(cat "$marker"); clearing it"
  find "$prefix" -mindepth 1 -maxdepth 1 ! -name .lock -exec rm -rf {} +
fi
mkdir -p "$stamps"
echo "$key" > "$marker"

log "zig $zig_version ($zig_exe), key $key"
log "prefix $prefix"
log "work   $work"

# ---------------------------------------------------------------------------
# Sources.
# ---------------------------------------------------------------------------
# apt-get source needs a deb-src entry for bookworm main; a fresh CI machine
# only has binary entries. Checked by what apt can see, so any equivalent entry
# the machine already has is enough.
ensure_deb_src() {
  if apt-cache showsrc --only-source imath 2>/dev/null | grep -qx 'Version: 3.1.6-1'; then
    return
  fi
  log "adding a deb-src entry for bookworm main"
  as_root tee /etc/apt/sources.list.d/vitrail-deb-src.sources >/dev/null <<EOF
Types: deb-src
URIs: $debian_mirror
Suites: bookworm
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
EOF
  as_root apt-get update -q >&2
  apt-cache showsrc --only-source imath 2>/dev/null | grep -qx 'Version: 3.1.6-1' \
    || die "apt still does not list the imath 3.1.6-1 source package"
}

# Sources are unpacked afresh whenever the key changes, so that no edit this
# script made to an older unpacked tree survives into a new build.
is_unpacked() { [[ -f $work/src/$1/.vitrail-unpacked && $(cat "$work/src/$1/.vitrail-unpacked") == "$key" ]]; }

# apt_source NAME VERSION DIR: unpack Debian source package NAME=VERSION (with
# its patches applied by dpkg-source) into $work/src/DIR.
apt_source() {
  local name=$1 version=$2 dir=$3
  is_unpacked "$dir" && return
  ensure_deb_src
  rm -rf "${work:?}/src/$dir"
  log "fetching $name $version (apt-get source)"
  (cd "$work/src" && apt-get source -q --only-source "$name=$version") >"$work/logs/fetch-$name.log" 2>&1 \
    || { tail -20 "$work/logs/fetch-$name.log" >&2; die "apt-get source $name=$version failed"; }
  [[ -d $work/src/$dir ]] || die "apt-get source $name did not produce $work/src/$dir"
  echo "$key" > "$work/src/$dir/.vitrail-unpacked"
}

fetch_pystring() {
  local dir=pystring-1.1.4
  is_unpacked "$dir" && return
  ensure_deb_src
  rm -rf "${work:?}/src/$dir"
  log "fetching pystring 1.1.4 (apt-get source --tar-only)"
  (cd "$work/src" && apt-get source -q --tar-only --only-source pystring=1.1.4-1) >"$work/logs/fetch-pystring.log" 2>&1 \
    || { tail -20 "$work/logs/fetch-pystring.log" >&2; die "apt-get source pystring failed"; }
  tar -C "$work/src" -xzf "$work/src/pystring_1.1.4.orig.tar.gz"
  echo "$key" > "$work/src/$dir/.vitrail-unpacked"
}

fetch_ocio() {
  local dir=OpenColorIO-2.1.3 tarball=$work/src/opencolorio_2.1.3+dfsg.orig.tar.xz
  is_unpacked "$dir" && return
  rm -rf "${work:?}/src/$dir"
  if ! echo "$ocio_sha256  $tarball" | sha256sum -c --status 2>/dev/null; then
    log "fetching OpenColorIO 2.1.3 ($ocio_url)"
    curl -fsSL --retry 3 -o "$tarball.part" "$ocio_url" || die "download of $ocio_url failed"
    echo "$ocio_sha256  $tarball.part" | sha256sum -c --status || die "checksum mismatch for $ocio_url"
    mv "$tarball.part" "$tarball"
  fi
  tar -C "$work/src" -xJf "$tarball"
  echo "$key" > "$work/src/$dir/.vitrail-unpacked"
}

# ---------------------------------------------------------------------------
# Building.
# ---------------------------------------------------------------------------
common_cmake_args=(
  -G Ninja
  -DCMAKE_BUILD_TYPE=Release
  -DCMAKE_TOOLCHAIN_FILE="$toolchain"
  -DVITRAIL_ZIG_PYTHON="$zig_python"
  -DVITRAIL_ZIG_DEPS=ON
  -DCMAKE_PREFIX_PATH="$prefix"
  -DCMAKE_INSTALL_PREFIX="$prefix"
  -DCMAKE_INSTALL_LIBDIR=lib
  -DBUILD_SHARED_LIBS=OFF
  -DBUILD_TESTING=OFF
  -DCMAKE_POSITION_INDEPENDENT_CODE=ON
  -DCMAKE_INSTALL_MESSAGE=NEVER
  # A user or system package registry could point find_package() elsewhere.
  -DCMAKE_FIND_PACKAGE_NO_PACKAGE_REGISTRY=ON
  -DCMAKE_FIND_PACKAGE_NO_SYSTEM_PACKAGE_REGISTRY=ON
)
# pkg-config is asked by some find modules; only our own .pc files may answer.
export PKG_CONFIG_LIBDIR=$prefix/lib/pkgconfig:$prefix/share/pkgconfig
export PKG_CONFIG_PATH=

# cmake_dep NAME SRCDIR [CMAKE ARGS...]: configure, build, install, stamp.
cmake_dep() {
  local name=$1 src=$2; shift 2
  local bld=$work/build/$name logf=$work/logs/$name.log t0=$SECONDS seconds
  rm -rf "$bld"
  log "building $name (log: $logf)"
  {
    cmake -S "$src" -B "$bld" "${common_cmake_args[@]}" "$@" &&
    cmake --build "$bld" -j "$jobs" &&
    cmake --install "$bld"
  } >"$logf" 2>&1 || { tail -40 "$logf" >&2; die "$name failed; full log: $logf"; }
  # Catch a host header or library slipping into the build despite the
  # toolchain's find-root confinement (Debian's -dev packages are installed).
  if grep -q -E '(^|[ =:"])/usr/(local/)?(include|lib)' "$bld/build.ninja"; then
    die "$name: build.ninja references /usr headers or libraries; see $bld/build.ninja"
  fi
  rm -rf "$bld"
  seconds=$((SECONDS - t0))
  printf '%s %s\n' "$key" "$seconds" > "$stamps/$name"
  log "$name: built in $seconds s"
}

is_stamped() { [[ -f $stamps/$1 && $(cut -d' ' -f1 "$stamps/$1") == "$key" ]]; }

build_zlib() {
  apt_source zlib 1:1.2.13.dfsg-1 zlib-1.2.13.dfsg
  # Debian's .dfsg tarball drops win32/, which zlib 1.2.13's CMakeLists needs
  # even on Linux (Debian itself builds with ./configure), and that
  # CMakeLists always builds the shared library and renames zconf.h in the
  # source tree. These few lines build just libz.a. Only libz.a may be in the
  # prefix, so that FindZLIB (which OpenEXRConfig.cmake calls in every
  # consumer) picks it rather than a host libz.so.
  local src=$work/src/zlib-cmake z=$work/src/zlib-1.2.13.dfsg
  mkdir -p "$src"
  cat >"$src/CMakeLists.txt" <<EOF
cmake_minimum_required(VERSION 3.16)
project(zlib VERSION 1.2.13 LANGUAGES C)
set(z "$z")
add_library(z STATIC
  \${z}/adler32.c \${z}/compress.c \${z}/crc32.c \${z}/deflate.c \${z}/gzclose.c
  \${z}/gzlib.c \${z}/gzread.c \${z}/gzwrite.c \${z}/infback.c \${z}/inffast.c
  \${z}/inflate.c \${z}/inftrees.c \${z}/trees.c \${z}/uncompr.c \${z}/zutil.c)
# What ./configure finds on Linux; HAVE_HIDDEN marks zlib's internals hidden.
target_compile_definitions(z PRIVATE HAVE_UNISTD_H HAVE_STDARG_H HAVE_HIDDEN _LARGEFILE64_SOURCE=1)
install(TARGETS z ARCHIVE DESTINATION lib)
install(FILES \${z}/zlib.h \${z}/zconf.h DESTINATION include)
EOF
  cmake_dep zlib "$src"
}

build_imath() {
  apt_source imath 3.1.6-1 imath-3.1.6
  cmake_dep imath "$work/src/imath-3.1.6" \
    -DPYTHON=OFF -DDOCS=OFF -DIMATH_INSTALL_SYM_LINK=OFF
}

build_openexr() {
  apt_source openexr 3.1.5-5 openexr-3.1.5
  # Threading stays on: IlmThread is part of the OpenEXR API and only needs
  # libpthread, which is on the manylinux list. Nothing may be fetched from
  # the network: zlib and Imath must be found, never "internal".
  cmake_dep openexr "$work/src/openexr-3.1.5" \
    -DOPENEXR_BUILD_TOOLS=OFF -DOPENEXR_INSTALL_TOOLS=OFF \
    -DOPENEXR_INSTALL_EXAMPLES=OFF -DDOCS=OFF \
    -DOPENEXR_ENABLE_THREADING=ON \
    -DOPENEXR_FORCE_INTERNAL_ZLIB=OFF -DOPENEXR_FORCE_INTERNAL_IMATH=OFF \
    -DOPENEXR_INSTALL_PKG_CONFIG=ON \
    -DZLIB_USE_STATIC_LIBS=ON
}

build_expat() {
  apt_source expat 2.5.0-1+deb12u2 expat-2.5.0
  # Debian builds expat with autotools; its two CMake-related patches touch
  # the autotools-generated config files only. The CVE patches are in the
  # C sources and apply to this CMake build too, except that Debian's
  # backport of the CVE-2024-8176 fix tests `#if XML_DTD == 1`, which holds
  # for autotools' config.h but not for CMake's empty `#define XML_DTD`
  # (a preprocessor error). Define it as 1, as expat >= 2.6 does.
  sed -i 's/^#cmakedefine XML_DTD$/#cmakedefine XML_DTD 1/' "$work/src/expat-2.5.0/expat/expat_config.h.cmake"
  cmake_dep expat "$work/src/expat-2.5.0/expat" \
    -DEXPAT_SHARED_LIBS=OFF -DEXPAT_BUILD_TOOLS=OFF -DEXPAT_BUILD_EXAMPLES=OFF \
    -DEXPAT_BUILD_TESTS=OFF -DEXPAT_BUILD_DOCS=OFF -DEXPAT_BUILD_FUZZERS=OFF \
    -DEXPAT_BUILD_PKGCONFIG=ON
}

build_yaml_cpp() {
  apt_source yaml-cpp 0.7.0+dfsg-8 yaml-cpp-0.7.0+dfsg
  cmake_dep yaml-cpp "$work/src/yaml-cpp-0.7.0+dfsg" \
    -DYAML_BUILD_SHARED_LIBS=OFF -DYAML_CPP_BUILD_TESTS=OFF \
    -DYAML_CPP_BUILD_TOOLS=OFF -DYAML_CPP_BUILD_CONTRIB=OFF -DYAML_CPP_INSTALL=ON
}

build_pystring() {
  fetch_pystring
  # Upstream's CMakeLists forces a shared library and installs no header.
  # This one gives what OCIO's Findpystring.cmake looks for
  # (include/pystring/pystring.h, lib/libpystring.a) plus a CMake package
  # with pystring::pystring, which the static OCIO's consumers need.
  local src=$work/src/pystring-cmake
  mkdir -p "$src"
  cat >"$src/CMakeLists.txt" <<EOF
cmake_minimum_required(VERSION 3.16)
project(pystring VERSION 1.1.4 LANGUAGES CXX)
add_library(pystring STATIC "$work/src/pystring-1.1.4/pystring.cpp")
target_include_directories(pystring INTERFACE \$<INSTALL_INTERFACE:include>)
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)
install(TARGETS pystring EXPORT pystringTargets ARCHIVE DESTINATION lib)
install(FILES "$work/src/pystring-1.1.4/pystring.h" DESTINATION include/pystring)
install(EXPORT pystringTargets NAMESPACE pystring:: DESTINATION lib/cmake/pystring
        FILE pystringConfig.cmake)
write_basic_package_version_file(pystringConfigVersion.cmake COMPATIBILITY SameMinorVersion)
install(FILES "\${CMAKE_CURRENT_BINARY_DIR}/pystringConfigVersion.cmake" DESTINATION lib/cmake/pystring)
EOF
  cmake_dep pystring "$src"
}

build_opencolorio() {
  fetch_ocio
  local src=$work/src/OpenColorIO-2.1.3
  # OCIO 2.1's package config only includes its targets file, whose static
  # OpenColorIO::OpenColorIO lists as link-only dependencies expat::expat,
  # yaml-cpp, pystring::pystring, Imath::Imath and three header-only targets
  # of its own build tree (sampleicc::sampleicc, utils::from_chars,
  # utils::strings): a consumer fails with "target was not found" unless all
  # exist first. Find the real ones in this same prefix (the exact builds
  # OCIO was compiled against) and stand in for the header-only ones with
  # empty targets; OCIO 2.2+ does the former itself.
  cat >"$src/src/cmake/Config.cmake.in" <<'EOF'
@PACKAGE_INIT@

include(CMakeFindDependencyMacro)

# Added by vitrail's scripts/portable/build_deps.sh: the static library's
# private dependencies, installed in the same prefix.
if(NOT @BUILD_SHARED_LIBS@)
    get_filename_component(_ocio_prefix "${CMAKE_CURRENT_LIST_DIR}/../../.." ABSOLUTE)
    foreach(_ocio_dep expat yaml-cpp pystring Imath)
        find_dependency(${_ocio_dep} CONFIG PATHS "${_ocio_prefix}" NO_DEFAULT_PATH)
    endforeach()
    foreach(_ocio_dep sampleicc::sampleicc utils::from_chars utils::strings)
        if(NOT TARGET ${_ocio_dep})
            add_library(${_ocio_dep} INTERFACE IMPORTED)
        endif()
    endforeach()
    unset(_ocio_dep)
    unset(_ocio_prefix)
endif()

include(${CMAKE_CURRENT_LIST_DIR}/@PROJECT_NAME@Targets.cmake)
EOF
  # Library only: no apps (they need lcms2/OpenEXR/GL), no GPU tests, no
  # python/java/docs/OpenFX/Nuke. NONE: use the prefix's expat, yaml-cpp,
  # pystring and Imath, and never try to download them.
  cmake_dep opencolorio "$src" \
    -DOCIO_INSTALL_EXT_PACKAGES=NONE \
    -DOCIO_BUILD_APPS=OFF -DOCIO_BUILD_TESTS=OFF -DOCIO_BUILD_GPU_TESTS=OFF \
    -DOCIO_BUILD_PYTHON=OFF -DOCIO_BUILD_DOCS=OFF -DOCIO_BUILD_JAVA=OFF \
    -DOCIO_BUILD_OPENFX=OFF -DOCIO_BUILD_NUKE=OFF -DOCIO_USE_SSE=ON \
    -DOCIO_WARNING_AS_ERROR=OFF
}

# Dependency order: zlib, Imath -> OpenEXR; expat, yaml-cpp, pystring, Imath -> OCIO.
for dep in zlib imath openexr expat yaml-cpp pystring opencolorio; do
  if is_stamped "$dep"; then
    log "$dep: up to date (built in $(cut -d' ' -f2 "$stamps/$dep") s)"
  else
    "build_${dep//-/_}"
  fi
done

# ---------------------------------------------------------------------------
# Selftest: the reference consumer (scripts/portable/selftest), rebuilt
# incrementally and checked on every run.
# ---------------------------------------------------------------------------
selftest() {
  local bld=$work/selftest logf=$work/logs/selftest.log so exe
  log "selftest (log: $logf)"
  # Reused for speed, but a cache made under another key has that key's
  # compiler flags (CMake reads the toolchain's *_FLAGS_INIT only once).
  if [[ ! -f $bld/.vitrail-key || $(cat "$bld/.vitrail-key") != "$key" ]]; then
    rm -rf "$bld"; mkdir -p "$bld"; echo "$key" > "$bld/.vitrail-key"
  fi
  {
    cmake -S "$here/selftest" -B "$bld" -G Ninja -DCMAKE_BUILD_TYPE=Release \
      -DCMAKE_TOOLCHAIN_FILE="$toolchain" -DVITRAIL_ZIG_PYTHON="$zig_python" \
      -DCMAKE_PREFIX_PATH="$prefix" &&
    cmake --build "$bld" -j "$jobs"
  } >"$logf" 2>&1 || { tail -40 "$logf" >&2; die "selftest build failed; full log: $logf"; }
  so=$bld/libvitrail_portable_selftest.so
  exe=$bld/vitrail_portable_selftest

  # Only what manylinux_2_28 allows (and only what zig links: no libstdc++,
  # libgcc_s or libz), at glibc symbol versions <= 2.28.
  local needed bad glibc_max
  needed=$(readelf -d "$so" | sed -n 's/.*(NEEDED).*\[\(.*\)\]/\1/p' | sort | tr '\n' ' ')
  log "selftest: NEEDED $needed"
  bad=$(tr ' ' '\n' <<<"$needed" | grep -v -x -E 'libc\.so\.6|libm\.so\.6|libpthread\.so\.0|libdl\.so\.2|librt\.so\.1|ld-linux-x86-64\.so\.2|' || true)
  [[ -z $bad ]] || die "selftest: unexpected NEEDED entries: $bad"
  glibc_max=$(objdump -T "$so" | grep -o 'GLIBC_[0-9.]*' | sort -u -V | tail -1)
  log "selftest: highest glibc symbol version $glibc_max"
  [[ $(printf '%s\n' "$glibc_max" GLIBC_2.28 | sort -V | tail -1) == GLIBC_2.28 ]] \
    || die "selftest: needs $glibc_max > GLIBC_2.28"
  if objdump -T "$so" | grep -q -E 'GLIBCXX_|CXXABI_|GCC_[0-9]'; then
    die "selftest: references libstdc++/libgcc symbol versions"
  fi
  # The version script must leave the entry point as the only export, so
  # that nothing of the static OCIO/OpenEXR can interpose on, or be
  # interposed by, the copies a host application (Blender) loads itself.
  local exported
  exported=$(nm -D --defined-only "$so" | awk '{print $NF}' | sort | tr '\n' ' ')
  log "selftest: exported $exported"
  [[ $exported == "vitrail_portable_selftest " ]] || die "selftest: unexpected exports: $exported"

  "$exe" >&2 || die "selftest: $exe failed"
}
selftest

summary=
for dep in zlib imath openexr expat yaml-cpp pystring opencolorio; do
  summary+=" $dep=$(cut -d' ' -f2 "$stamps/$dep")s"
done
log "build times (when built):$summary"
echo "$prefix"
