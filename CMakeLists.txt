# VITRAIL — digitise stained-glass windows and relight them under any sky.
cmake_minimum_required(VERSION 3.22)
project(vitrail VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(VITRAIL_BUILD_PYTHON "Build the Python module (pybind11)" ON)
option(VITRAIL_BUILD_TESTS "Build the GoogleTest suite" ON)
option(VITRAIL_SANITIZE "Build with AddressSanitizer and UBSan" OFF)
# The Blender extension's portable build (scripts/build_addon.py) turns these off: zig's
# toolchain has no OpenMP runtime (parallelFor then runs on std::thread), and OpenImageIO's
# dependency tree is what made the module unloadable elsewhere (images are then OpenEXR only).
option(VITRAIL_WITH_OPENMP "Parallel loops and Eigen's GEMM through OpenMP (OFF: std::thread)" ON)
option(VITRAIL_WITH_OIIO "Image files through OpenImageIO (OFF: OpenEXR files only)" ON)
set(VITRAIL_ARCH "x86-64-v3" CACHE STRING "Target ISA passed to -march (x86-64-v3 = AVX2+FMA; 'native'; empty for the compiler default)")
# Portable wheels (pip install ., the Blender extension) carry the module twice: built for
# VITRAIL_ARCH (the baseline, x86-64-v2) and, as _vitrail_v3, for VITRAIL_V3_ARCH; the package
# imports the second where the CPU has AVX2/FMA/F16C (python/vitrail/_native.py).
option(VITRAIL_MODULE_V3 "Also build the library and module for VITRAIL_V3_ARCH (_vitrail_v3)" OFF)
set(VITRAIL_V3_ARCH "x86-64-v3" CACHE STRING "-march of the _vitrail_v3 module (zig spells it x86_64_v3)")

# Portable builds (zig for glibc 2.28): header-only packages that live in the host's /usr/include
# (pybind11, toml++, nlohmann-json) must not put it before zig's own libc headers. CMake drops
# the include directories it believes implicit, and -idirafter searches them last.
set(VITRAIL_HOST_INCLUDE_AFTER "" CACHE PATH "Host include directory searched after the compiler's own (portable builds)")
if(VITRAIL_HOST_INCLUDE_AFTER)
  list(APPEND CMAKE_CXX_IMPLICIT_INCLUDE_DIRECTORIES ${VITRAIL_HOST_INCLUDE_AFTER})
  add_compile_options(-idirafter ${VITRAIL_HOST_INCLUDE_AFTER})
endif()

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
if(VITRAIL_WITH_OPENMP)
  find_package(OpenMP REQUIRED COMPONENTS CXX)
endif()

add_library(vitrail_options INTERFACE)
target_compile_options(vitrail_options INTERFACE -Wall -Wextra -Wno-unused-parameter)
include(CheckCXXCompilerFlag)
# -march is the library's own PUBLIC option (libvitrail/CMakeLists.txt), not vitrail_options',
# so that the _vitrail_v3 variant can carry another.
set(VITRAIL_ARCH_FLAG "")
if(VITRAIL_ARCH)
  check_cxx_compiler_flag("-march=${VITRAIL_ARCH}" VITRAIL_HAS_ARCH)
  if(VITRAIL_HAS_ARCH)
    set(VITRAIL_ARCH_FLAG "-march=${VITRAIL_ARCH}")
  endif()
endif()
if(NOT VITRAIL_WITH_OPENMP)
  # `#pragma omp simd` still vectorises; no runtime is needed for it.
  check_cxx_compiler_flag(-fopenmp-simd VITRAIL_HAS_OPENMP_SIMD)
  if(VITRAIL_HAS_OPENMP_SIMD)
    target_compile_options(vitrail_options INTERFACE -fopenmp-simd)
  endif()
endif()
if(VITRAIL_SANITIZE)
  target_compile_options(vitrail_options INTERFACE -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  target_link_options(vitrail_options INTERFACE -fsanitize=address,undefined)
endif()

add_subdirectory(libvitrail)

if(VITRAIL_BUILD_PYTHON)
  add_subdirectory(libvitrail/python)
endif()

if(VITRAIL_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests/cpp)
  add_subdirectory(tests/fuzz)
endif()
