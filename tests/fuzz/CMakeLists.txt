# The LTM-reader fuzz driver (fuzz_ltm_reader.cpp). Against the library as configured: under
# VITRAIL_SANITIZE (scripts/run_tests.sh's build-asan) a standalone mutator with ASan/UBSan;
# with VITRAIL_LIBFUZZER and clang (tests/fuzz/build.sh) a libFuzzer binary.
option(VITRAIL_LIBFUZZER "Build fuzz_ltm_reader as a libFuzzer target (clang)" OFF)
add_executable(fuzz_ltm_reader EXCLUDE_FROM_ALL fuzz_ltm_reader.cpp)
target_link_libraries(fuzz_ltm_reader PRIVATE vitrail)
if(VITRAIL_LIBFUZZER)
  target_compile_definitions(fuzz_ltm_reader PRIVATE VITRAIL_LIBFUZZER)
  target_compile_options(fuzz_ltm_reader PRIVATE -fsanitize=fuzzer)
  target_link_options(fuzz_ltm_reader PRIVATE -fsanitize=fuzzer)
endif()
