# libvitrail: the C++ library. Sources are grouped by part (model, solvers, recovery, relight,
# tiers, simulate, metrics, ...), headers mirror them under include/vitrail/<part>/; model/ is
# the base layer (docs/method.md).
file(GLOB_RECURSE VITRAIL_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
# Two back ends of io/image_io.h: OpenImageIO (every format) or OpenEXR alone.
if(VITRAIL_WITH_OIIO)
  list(FILTER VITRAIL_SOURCES EXCLUDE REGEX "/image_io_exr\\.cpp$")
else()
  list(FILTER VITRAIL_SOURCES EXCLUDE REGEX "/image_io\\.cpp$")
endif()
file(GLOB_RECURSE VITRAIL_HEADERS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/include/vitrail/*.h)

add_library(vitrail STATIC ${VITRAIL_SOURCES} ${VITRAIL_HEADERS})
add_library(vitrail::vitrail ALIAS vitrail)
target_include_directories(vitrail PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<BUILD_INTERFACE:${CMAKE_CURRENT_BINARY_DIR}/generated>)
# vitrail_options (warnings, sanitizers) and -march travel to everything linking the library.
target_link_libraries(vitrail PUBLIC Eigen3::Eigen vitrail_options)
if(VITRAIL_ARCH_FLAG)
  target_compile_options(vitrail PUBLIC ${VITRAIL_ARCH_FLAG})
endif()
if(VITRAIL_WITH_OPENMP)
  target_link_libraries(vitrail PUBLIC OpenMP::OpenMP_CXX)
endif()
# LTM and dictionary files are OpenEXR (src/io). PRIVATE: no OpenEXR header reaches the public
# headers, because the Blender add-on loads us beside bpy's own OpenEXR 3.3.
find_package(OpenEXR 3 CONFIG REQUIRED)
target_link_libraries(vitrail PRIVATE OpenEXR::OpenEXR)
# Colour management (color/): OCIO is PRIVATE, kept out of the public headers (pimpl), because
# the Blender add-on loads us next to bpy's own OCIO. Debian 12's OCIO CMake package is unusable
# (installed flat in /usr/share/cmake, its target then points at /include): where the CMake
# package is not found, pkg-config is asked. VITRAIL_OCIO_CONFIG_DIR is where
# ColorConfig::builtin() finds vitrail.ocio in a developer build (after the installed copies).
find_package(OpenColorIO 2.1 CONFIG QUIET)
if(NOT TARGET OpenColorIO::OpenColorIO)
  find_package(PkgConfig REQUIRED)
  pkg_check_modules(OCIO_PC REQUIRED IMPORTED_TARGET GLOBAL OpenColorIO>=2.1)
  add_library(OpenColorIO::OpenColorIO ALIAS PkgConfig::OCIO_PC)
endif()
target_link_libraries(vitrail PRIVATE OpenColorIO::OpenColorIO)
target_compile_definitions(vitrail PRIVATE VITRAIL_OCIO_CONFIG_DIR="${PROJECT_SOURCE_DIR}/ocio_configs")

# The light plane's sample loop (simulate/sky.cpp) vectorises only without errno from sqrt (nothing
# reads it; every result stays the correctly rounded one).
set_source_files_properties(${CMAKE_CURRENT_SOURCE_DIR}/src/simulate/sky.cpp PROPERTIES COMPILE_OPTIONS -fno-math-errno)

configure_file(${CMAKE_CURRENT_SOURCE_DIR}/version.h.in ${CMAKE_CURRENT_BINARY_DIR}/generated/vitrail/version.h @ONLY)

# Image files (io/image_io, io/image_stack): OpenImageIO, PRIVATE and out of the public headers
# like OCIO. Debian 12's OpenImageIO CMake package names /usr/include/opencv4 (not installed) in
# its include directories, which CMake refuses: then pkg-config is asked instead. Manifests
# (io/manifest) are TOML (toml++) or JSON (nlohmann-json).
if(VITRAIL_WITH_OIIO)
find_package(OpenImageIO CONFIG QUIET)
set(VITRAIL_OIIO_USABLE FALSE)
if(TARGET OpenImageIO::OpenImageIO)
  set(VITRAIL_OIIO_USABLE TRUE)
  get_target_property(_oiio_inc OpenImageIO::OpenImageIO INTERFACE_INCLUDE_DIRECTORIES)
  foreach(_d IN LISTS _oiio_inc)
    if(NOT _d MATCHES "^\\$<" AND NOT EXISTS "${_d}")
      set(VITRAIL_OIIO_USABLE FALSE)
    endif()
  endforeach()
endif()
if(VITRAIL_OIIO_USABLE)
  target_link_libraries(vitrail PRIVATE OpenImageIO::OpenImageIO)
else()
  find_package(PkgConfig REQUIRED)
  pkg_check_modules(OIIO_PC REQUIRED IMPORTED_TARGET GLOBAL OpenImageIO>=2.4)
  target_link_libraries(vitrail PRIVATE PkgConfig::OIIO_PC)
endif()
endif()
find_package(tomlplusplus 3 CONFIG REQUIRED)
find_package(nlohmann_json 3 CONFIG REQUIRED)
target_link_libraries(vitrail PRIVATE nlohmann_json::nlohmann_json)
# Debian's toml++ target links a compiled libtomlplusplus.so; a portable module must not depend on
# it, so it takes toml++ as the header-only library it also is.
option(VITRAIL_TOML_HEADER_ONLY "Use toml++ header-only (no libtomlplusplus.so)" OFF)
if(VITRAIL_TOML_HEADER_ONLY)
  get_target_property(_toml_inc tomlplusplus::tomlplusplus INTERFACE_INCLUDE_DIRECTORIES)
  target_include_directories(vitrail SYSTEM PRIVATE ${_toml_inc})
  target_compile_definitions(vitrail PRIVATE TOML_HEADER_ONLY=1)
else()
  target_link_libraries(vitrail PRIVATE tomlplusplus::tomlplusplus)
endif()

# The same library for VITRAIL_V3_ARCH (see VITRAIL_MODULE_V3): every property of `vitrail`
# copied, its -march replaced.
if(VITRAIL_MODULE_V3)
  add_library(vitrail_v3 STATIC ${VITRAIL_SOURCES} ${VITRAIL_HEADERS})
  foreach(_p LINK_LIBRARIES INCLUDE_DIRECTORIES COMPILE_DEFINITIONS COMPILE_OPTIONS INTERFACE_LINK_LIBRARIES
             INTERFACE_INCLUDE_DIRECTORIES INTERFACE_SYSTEM_INCLUDE_DIRECTORIES INTERFACE_COMPILE_DEFINITIONS
             INTERFACE_COMPILE_OPTIONS)
    get_target_property(_v vitrail ${_p})
    if(_v)
      if(VITRAIL_ARCH_FLAG)
        list(REMOVE_ITEM _v ${VITRAIL_ARCH_FLAG})
      endif()
      set_target_properties(vitrail_v3 PROPERTIES ${_p} "${_v}")
    endif()
  endforeach()
  target_compile_options(vitrail_v3 PUBLIC "-march=${VITRAIL_V3_ARCH}")
endif()
