# CMake toolchain: build with zig's clang against glibc 2.28 (manylinux_2_28).
#
# zig ships glibc stubs for every version and libc++, and links libc++
# statically, so an object built here needs only libc/libm/libpthread/libdl/
# ld-linux, at symbol versions <= 2.28, whatever the build machine's glibc is.
#
# Inputs (a -D cache entry wins over the environment variable of the same name):
#   VITRAIL_ZIG_PYTHON  a Python that has the `ziglang` package
#                       (default: <repo>/.venv/bin/python).
#   VITRAIL_ZIG_TARGET  zig target triple (default: x86_64-linux-gnu.2.28).
#   VITRAIL_ZIG_DEPS    ON only for the third-party builds of
#                       scripts/portable/build_deps.sh: adds the baseline ISA and
#                       hidden visibility, and confines find_*() to
#                       CMAKE_PREFIX_PATH.
#
# Note for consumers: zig spells CPUs with underscores. `-march=x86-64-v2`
# means "cpu x86 minus features 64 and v2" and fails; write -march=x86_64_v2
# (or haswell, ...). The -march of the *link* line also picks the CPU that
# zig builds libc++ for, so a shared object must be linked with the baseline
# -march, never with the -march of one of its SIMD translation units (put
# those in per-source COMPILE_OPTIONS, not in CMAKE_CXX_FLAGS, which CMake
# also passes to the linker). zig's linker has no --exclude-libs: to keep the
# static libraries' API out of a module's dynamic symbol table, link with a
# version script ({ global: PyInit_<name>; local: *; };), as the selftest does.

# Not CMAKE_SYSTEM_NAME: the target is this machine's OS and CPU family, only
# with an older glibc, so the built programs run here (selftests, try_run) and
# CMake must not switch into cross-compiling mode.

foreach(_v VITRAIL_ZIG_PYTHON VITRAIL_ZIG_TARGET VITRAIL_ZIG_DEPS)
  if(NOT DEFINED ${_v} AND DEFINED ENV{${_v}})
    set(${_v} "$ENV{${_v}}")
  endif()
endforeach()
if(NOT VITRAIL_ZIG_PYTHON)
  get_filename_component(VITRAIL_ZIG_PYTHON "${CMAKE_CURRENT_LIST_DIR}/../../.venv/bin/python" ABSOLUTE)
endif()
if(NOT VITRAIL_ZIG_TARGET)
  set(VITRAIL_ZIG_TARGET "x86_64-linux-gnu.2.28")
endif()

# try_compile() projects read this file again in another binary dir: hand them
# the values resolved by the top-level run so they reuse the same wrappers.
list(APPEND CMAKE_TRY_COMPILE_PLATFORM_VARIABLES
     VITRAIL_ZIG_PYTHON VITRAIL_ZIG_TARGET VITRAIL_ZIG_DEPS VITRAIL_ZIG_EXE VITRAIL_ZIG_EXE_FOR
     VITRAIL_ZIG_WRAPPER_DIR)

# The zig binary itself, so that each compile does not start a Python;
# resolved again when the build tree is pointed at another Python.
if(NOT VITRAIL_ZIG_EXE OR NOT VITRAIL_ZIG_EXE_FOR STREQUAL VITRAIL_ZIG_PYTHON)
  execute_process(
    COMMAND "${VITRAIL_ZIG_PYTHON}" -c "import os, ziglang; print(os.path.join(os.path.dirname(ziglang.__file__), 'zig'))"
    OUTPUT_VARIABLE VITRAIL_ZIG_EXE OUTPUT_STRIP_TRAILING_WHITESPACE
    RESULT_VARIABLE _rc)
  if(NOT _rc EQUAL 0 OR NOT EXISTS "${VITRAIL_ZIG_EXE}")
    message(FATAL_ERROR "zig-toolchain: '${VITRAIL_ZIG_PYTHON}' has no usable ziglang package "
                        "(pip install ziglang, or set VITRAIL_ZIG_PYTHON).")
  endif()
  set(VITRAIL_ZIG_EXE "${VITRAIL_ZIG_EXE}" CACHE FILEPATH "zig executable (from the ziglang wheel)" FORCE)
  set(VITRAIL_ZIG_EXE_FOR "${VITRAIL_ZIG_PYTHON}" CACHE INTERNAL "")
endif()

# CMake wants a compiler to be one executable, not "zig cc -target ...":
# one small wrapper per tool, in the build tree.
if(NOT VITRAIL_ZIG_WRAPPER_DIR)
  set(VITRAIL_ZIG_WRAPPER_DIR "${CMAKE_BINARY_DIR}/zig-toolchain")
endif()
set(VITRAIL_ZIG_WRAPPER_DIR "${VITRAIL_ZIG_WRAPPER_DIR}" CACHE PATH "zig wrapper scripts" FORCE)

function(_vitrail_zig_wrapper name args)
  set(_path "${VITRAIL_ZIG_WRAPPER_DIR}/${name}")
  set(_text "#!/bin/sh\nexec \"${VITRAIL_ZIG_EXE}\" ${args} \"$@\"\n")
  if(EXISTS "${_path}")
    file(READ "${_path}" _old)
  endif()
  # Rewriting an unchanged wrapper would bump its mtime and make every build
  # tree that uses it think its compiler changed.
  if(NOT _old STREQUAL _text)
    file(WRITE "${_path}.tmp" "${_text}")
    file(CHMOD "${_path}.tmp" PERMISSIONS OWNER_READ OWNER_WRITE OWNER_EXECUTE
         GROUP_READ GROUP_EXECUTE WORLD_READ WORLD_EXECUTE)
    file(RENAME "${_path}.tmp" "${_path}")
  endif()
endfunction()
_vitrail_zig_wrapper(zig-cc     "cc -target ${VITRAIL_ZIG_TARGET}")
_vitrail_zig_wrapper(zig-c++    "c++ -target ${VITRAIL_ZIG_TARGET}")
_vitrail_zig_wrapper(zig-ar     "ar")
_vitrail_zig_wrapper(zig-ranlib "ranlib")

set(CMAKE_C_COMPILER   "${VITRAIL_ZIG_WRAPPER_DIR}/zig-cc")
set(CMAKE_CXX_COMPILER "${VITRAIL_ZIG_WRAPPER_DIR}/zig-c++")
# The host's GNU ar would do, but zig's keeps the toolchain self-contained.
set(CMAKE_AR     "${VITRAIL_ZIG_WRAPPER_DIR}/zig-ar"     CACHE FILEPATH "" FORCE)
set(CMAKE_RANLIB "${VITRAIL_ZIG_WRAPPER_DIR}/zig-ranlib" CACHE FILEPATH "" FORCE)

# Everything ends up inside a Python extension module.
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
# Unlike gcc and clang, zig cc emits DWARF unless told not to (the static
# OCIO is 105 MB with it, 14 MB without). -g0 first, so that the -g of Debug
# and RelWithDebInfo, which comes later on the command line, still wins.
# (Also zig's own default: without any -O, i.e. in CMake's Debug, zig adds
# UBSan and links its runtime in; Release builds get neither.)
set(_flags "-fPIC -g0")

if(VITRAIL_ZIG_DEPS)
  # Baseline ISA of the wheel; hidden visibility so that only the libraries'
  # explicitly exported API keeps default visibility.
  string(APPEND _flags " -march=x86_64_v2 -fvisibility=hidden")
  set(CMAKE_C_FLAGS_INIT   "${_flags}")
  set(CMAKE_CXX_FLAGS_INIT "${_flags} -fvisibility-inlines-hidden")
  set(CMAKE_C_VISIBILITY_PRESET hidden)
  set(CMAKE_CXX_VISIBILITY_PRESET hidden)
  set(CMAKE_VISIBILITY_INLINES_HIDDEN ON)

  # The build machine has Debian's -dev packages of the same libraries (built
  # for glibc 2.36 and libstdc++); a find_*() that falls back to /usr would
  # mix them in silently. Re-rooting every search under CMAKE_PREFIX_PATH
  # leaves only the locally built prefix visible (programs are still found
  # on the host).
  if(CMAKE_PREFIX_PATH)
    set(CMAKE_FIND_ROOT_PATH ${CMAKE_PREFIX_PATH})
  else()
    set(CMAKE_FIND_ROOT_PATH "${CMAKE_BINARY_DIR}/no-prefix")
  endif()
  set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
  set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
  set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
  set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)
else()
  set(CMAKE_C_FLAGS_INIT   "${_flags}")
  set(CMAKE_CXX_FLAGS_INIT "${_flags}")
endif()
