# Reference consumer of the portable dependency prefix: configured exactly as
# the vitrail extension is meant to be, i.e.
#   cmake -G Ninja -DCMAKE_BUILD_TYPE=Release \
#     -DCMAKE_TOOLCHAIN_FILE=<repo>/scripts/portable/zig-toolchain.cmake \
#     -DCMAKE_PREFIX_PATH=<prefix printed by build_deps.sh> ...
# build_deps.sh builds it and checks the shared object's NEEDED entries,
# glibc symbol versions and exports.
cmake_minimum_required(VERSION 3.16)
project(vitrail_portable_selftest LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_VISIBILITY_PRESET hidden)
set(CMAKE_VISIBILITY_INLINES_HIDDEN ON)

find_package(Imath CONFIG REQUIRED)
find_package(OpenEXR CONFIG REQUIRED)
find_package(OpenColorIO CONFIG REQUIRED)

# The shape of a Python extension: one shared object, the libraries inside it.
add_library(vitrail_portable_selftest SHARED selftest.cpp)
target_link_libraries(vitrail_portable_selftest PRIVATE
  OpenColorIO::OpenColorIO OpenEXR::OpenEXR Imath::Imath)

# The static libraries' API keeps default visibility (their export macros), so
# it would be exported from the shared object; zig's linker has no
# --exclude-libs, a version script does the same. A Python extension lists
# PyInit_<name> here instead.
set(_map "${CMAKE_CURRENT_BINARY_DIR}/exports.map")
file(WRITE "${_map}" "{ global: vitrail_portable_selftest; local: *; };\n")
target_link_options(vitrail_portable_selftest PRIVATE "LINKER:--version-script=${_map}")
set_property(TARGET vitrail_portable_selftest APPEND PROPERTY LINK_DEPENDS "${_map}")

add_executable(vitrail_portable_selftest_main selftest.cpp)
target_compile_definitions(vitrail_portable_selftest_main PRIVATE SELFTEST_MAIN)
target_link_libraries(vitrail_portable_selftest_main PRIVATE vitrail_portable_selftest)
set_target_properties(vitrail_portable_selftest_main PROPERTIES OUTPUT_NAME vitrail_portable_selftest)
