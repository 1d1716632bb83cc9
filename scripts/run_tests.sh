#!/usr/bin/env bash
# Runs every test: the C++ suite through ctest, then the Python suite through pytest.
# Called by `make test` after bootstrap; fails if either fails.
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD_DIR=${VITRAIL_BUILD_DIR:-build}
status=0
echo "== C++ tests (ctest) =="
ctest --test-dir "$BUILD_DIR" --output-on-failure -j "$(nproc)" || status=1
# The same GoogleTest binary under AddressSanitizer + UBSan, in its own incremental build
# (-O1 -g, no LTO, no Python module). Every report halts the run. The malloc-counting tests of
# test_l1ball.cpp / test_learning.cpp skip themselves there (the sanitizer owns malloc).
# VITRAIL_SKIP_ASAN=1 leaves this step out.
if [ "${VITRAIL_SKIP_ASAN:-0}" != 1 ]; then
  echo "== C++ tests under AddressSanitizer + UBSan (build-asan) =="
  ASAN_BUILD_DIR=${VITRAIL_ASAN_BUILD_DIR:-build-asan}
  launcher=()
  if command -v ccache >/dev/null 2>&1; then launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache); fi
  if { [ -f "$ASAN_BUILD_DIR/build.ninja" ] || cmake -S . -B "$ASAN_BUILD_DIR" -G Ninja -DVITRAIL_SANITIZE=ON \
         -DVITRAIL_BUILD_PYTHON=OFF -DCMAKE_BUILD_TYPE=Debug "-DCMAKE_CXX_FLAGS_DEBUG=-O1 -g" \
         -DCMAKE_INTERPROCEDURAL_OPTIMIZATION=OFF "${launcher[@]}"; } &&
     cmake --build "$ASAN_BUILD_DIR" --target vitrail_tests fuzz_ltm_reader -j "$(nproc)"; then
    ASAN_OPTIONS=halt_on_error=1:abort_on_error=1:detect_leaks=1:strict_init_order=1 \
    UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 \
      "$ASAN_BUILD_DIR/tests/cpp/vitrail_tests" --gtest_brief=1 || status=1
    # The LTM file readers against mutated files for a bounded time (tests/fuzz): a crash, a
    # sanitizer report or any exception but FormatError fails. VITRAIL_FUZZ_SECONDS (default 60;
    # 0 leaves it out).
    FUZZ_SECONDS=${VITRAIL_FUZZ_SECONDS:-60}
    if [ "$FUZZ_SECONDS" != 0 ]; then
      echo "== LTM file readers fuzzed for $FUZZ_SECONDS s under ASan + UBSan (tests/fuzz) =="
      FUZZ="$ASAN_BUILD_DIR/tests/fuzz/fuzz_ltm_reader"
      mkdir -p "$ASAN_BUILD_DIR/seeds"
      { ASAN_OPTIONS=detect_leaks=0 "$FUZZ" --make-seeds "$ASAN_BUILD_DIR/seeds" &&
        ASAN_OPTIONS=halt_on_error=1:abort_on_error=1:detect_leaks=0 UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 \
          "$FUZZ" --seconds "$FUZZ_SECONDS" "$ASAN_BUILD_DIR"/seeds/*.exr; } || status=1
    fi
  else
    status=1
  fi
fi
# The Blender extension as users get it: the portable manylinux_2_28 zip (zig, static OpenEXR/OCIO;
# its dependencies are cached in ~/.cache/vitrail after the first build). tests/blender/
# test_extension.py installs this zip into bpy, checks its shared objects and renders with it.
echo "== Blender extension, portable build (scripts/build_addon.py) =="
ADDON_ZIP="$(pwd)/dist/vitrail-blender-test.zip"
if .venv/bin/python scripts/build_addon.py --out "$ADDON_ZIP"; then
  export VITRAIL_ADDON_ZIP="$ADDON_ZIP"
else
  status=1
  export VITRAIL_ADDON_ZIP="$ADDON_ZIP.build-failed"  # the extension tests then fail at once, not rebuild
fi
echo "== Python tests (pytest) =="
.venv/bin/python -m pytest tests/python -q -ra ${PYTEST_ARGS:-} || status=1
exit $status
