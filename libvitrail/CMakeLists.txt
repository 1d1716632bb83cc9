# libvitrail: the C++ library. Sources are grouped by part (model, solvers, recovery,
# relight, simulate, metrics, ...), headers mirror them under include/vitrail/<part>/.
file(GLOB_RECURSE VITRAIL_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
file(GLOB_RECURSE VITRAIL_HEADERS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/include/vitrail/*.h)

add_library(vitrail STATIC ${VITRAIL_SOURCES} ${VITRAIL_HEADERS})
add_library(vitrail::vitrail ALIAS vitrail)
target_include_directories(vitrail PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<BUILD_INTERFACE:${CMAKE_CURRENT_BINARY_DIR}/generated>)
# vitrail_options (warnings, -march, sanitizers) travel to everything linking the library.
target_link_libraries(vitrail PUBLIC Eigen3::Eigen OpenMP::OpenMP_CXX vitrail_options)

configure_file(${CMAKE_CURRENT_SOURCE_DIR}/version.h.in ${CMAKE_CURRENT_BINARY_DIR}/generated/vitrail/version.h @ONLY)
