#!/usr/bin/env bash
# Builds the LTM-reader fuzz target (tests/fuzz/fuzz_ltm_reader.cpp) into build-fuzz/, with
# AddressSanitizer and UBSan: as a libFuzzer binary when clang++ supports -fsanitize=fuzzer,
# else (g++) as a standalone driver that replays files and mutates seeds. Compiles only the
# sources the readers need (io, model, learning/dictionary), so it does not touch build/.
#
#   tests/fuzz/build.sh                 # then, with libFuzzer:
#   build-fuzz/fuzz_ltm_reader -max_len=65536 -rss_limit_mb=2048 build-fuzz/seeds
#   # or, standalone:
#   build-fuzz/fuzz_ltm_reader --mutate 20000 build-fuzz/seeds/*.exr
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=${VITRAIL_FUZZ_DIR:-build-fuzz}
mkdir -p "$OUT/generated/vitrail" "$OUT/seeds"
VERSION=$(sed -n 's/^project(vitrail VERSION \([0-9.]*\).*/\1/p' CMakeLists.txt)
IFS=. read -r MAJOR MINOR PATCH <<<"$VERSION"
sed -e "s/@PROJECT_VERSION@/$VERSION/" -e "s/@PROJECT_VERSION_MAJOR@/$MAJOR/" \
    -e "s/@PROJECT_VERSION_MINOR@/$MINOR/" -e "s/@PROJECT_VERSION_PATCH@/$PATCH/" \
    libvitrail/version.h.in >"$OUT/generated/vitrail/version.h"

SOURCES=(libvitrail/src/io/*.cpp libvitrail/src/model/*.cpp libvitrail/src/learning/dictionary.cpp
         tests/fuzz/fuzz_ltm_reader.cpp)
FLAGS=(-std=c++17 -O1 -g -fno-omit-frame-pointer -fopenmp -Ilibvitrail/include -I"$OUT/generated"
       -isystem /usr/include/eigen3 -isystem /usr/include/OpenEXR -isystem /usr/include/Imath)
LIBS=(-lOpenEXR-3_1 -lIex-3_1 -lIlmThread-3_1 -lImath-3_1 -lz)

CXX=${CXX:-}
if [ -z "$CXX" ] && command -v clang++ >/dev/null && echo 'extern "C" int LLVMFuzzerTestOneInput(const unsigned char*, unsigned long){return 0;}' |
     clang++ -x c++ -fsanitize=fuzzer - -o /dev/null 2>/dev/null; then
  echo "[fuzz] clang++ with libFuzzer"
  clang++ "${FLAGS[@]}" -DVITRAIL_LIBFUZZER -fsanitize=fuzzer,address,undefined "${SOURCES[@]}" "${LIBS[@]}" \
    -o "$OUT/fuzz_ltm_reader"
  # Seeds come from the standalone driver's --make-seeds (same sources, no libFuzzer).
  clang++ "${FLAGS[@]}" "${SOURCES[@]}" "${LIBS[@]}" -o "$OUT/make_seeds"
  "$OUT/make_seeds" --make-seeds "$OUT/seeds"
else
  echo "[fuzz] no libFuzzer (install clang and libclang-rt-dev for it): standalone driver with ${CXX:-g++}"
  ${CXX:-g++} "${FLAGS[@]}" -fsanitize=address,undefined -fno-sanitize-recover=undefined "${SOURCES[@]}" \
    "${LIBS[@]}" -o "$OUT/fuzz_ltm_reader"
  ASAN_OPTIONS=detect_leaks=0 "$OUT/fuzz_ltm_reader" --make-seeds "$OUT/seeds"
fi
echo "[fuzz] built $OUT/fuzz_ltm_reader; seeds in $OUT/seeds"
