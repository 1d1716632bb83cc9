#!/usr/bin/env bash
# Builds the LTM-reader fuzz driver (tests/fuzz/fuzz_ltm_reader.cpp) against the library under
# AddressSanitizer + UBSan and writes its seeds (small valid files of every kind, calibrated maps
# included). With clang++ and libFuzzer: a libFuzzer binary in build-fuzz/; otherwise the
# standalone mutator in build-asan/ (the tree scripts/run_tests.sh builds, which runs it for a
# bounded time in every `make test`).
#
#   tests/fuzz/build.sh
#   build-fuzz/tests/fuzz/fuzz_ltm_reader -max_len=65536 -rss_limit_mb=2048 build-fuzz/seeds   # libFuzzer
#   build-asan/tests/fuzz/fuzz_ltm_reader --seconds 60 build-asan/seeds/*.exr                 # standalone
set -euo pipefail
cd "$(dirname "$0")/../.."
configure() {  # build dir, extra cmake args...
  local dir=$1
  shift
  [ -f "$dir/build.ninja" ] || cmake -S . -B "$dir" -G Ninja -DVITRAIL_SANITIZE=ON -DVITRAIL_BUILD_PYTHON=OFF \
    -DCMAKE_BUILD_TYPE=Debug "-DCMAKE_CXX_FLAGS_DEBUG=-O1 -g" -DCMAKE_INTERPROCEDURAL_OPTIMIZATION=OFF "$@"
  cmake --build "$dir" --target fuzz_ltm_reader -j "$(nproc)"
}
ASAN=${VITRAIL_ASAN_BUILD_DIR:-build-asan}
configure "$ASAN"
mkdir -p "$ASAN/seeds"
ASAN_OPTIONS=detect_leaks=0 "$ASAN/tests/fuzz/fuzz_ltm_reader" --make-seeds "$ASAN/seeds"
if command -v clang++ >/dev/null && echo 'extern "C" int LLVMFuzzerTestOneInput(const unsigned char*, unsigned long){return 0;}' |
     clang++ -x c++ -fsanitize=fuzzer - -o /dev/null 2>/dev/null; then
  configure build-fuzz -DCMAKE_CXX_COMPILER=clang++ -DVITRAIL_LIBFUZZER=ON
  mkdir -p build-fuzz/seeds && cp "$ASAN"/seeds/*.exr build-fuzz/seeds/
  echo "[fuzz] libFuzzer: build-fuzz/tests/fuzz/fuzz_ltm_reader build-fuzz/seeds"
else
  echo "[fuzz] no libFuzzer here (install clang and libclang-rt-dev for it): $ASAN/tests/fuzz/fuzz_ltm_reader"
fi
