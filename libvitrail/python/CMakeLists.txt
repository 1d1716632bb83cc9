# The private extension `vitrail._vitrail`; the pure-Python package lives in python/vitrail.
find_package(Python 3.9 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 CONFIG REQUIRED)

file(GLOB VITRAIL_BINDINGS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
# pybind11 turns on LTO for the module unless told otherwise. The hot loops live in the static
# library (not compiled for LTO), so LTO here only made every link serial and slow (13 LTRANS
# jobs, minutes on 2 cores) for no measurable speed.
if(NOT DEFINED CMAKE_INTERPROCEDURAL_OPTIMIZATION)
  set(CMAKE_INTERPROCEDURAL_OPTIMIZATION OFF)
endif()
pybind11_add_module(_vitrail ${VITRAIL_BINDINGS})
target_link_libraries(_vitrail PRIVATE vitrail)
target_compile_definitions(_vitrail PRIVATE VITRAIL_PYTHON_VERSION="${PROJECT_VERSION}")

if(SKBUILD)
  # pip install . : the extension goes into the wheel's vitrail/ package.
  install(TARGETS _vitrail LIBRARY DESTINATION vitrail)
  # The colour config travels with the module (ColorConfig::builtin() looks beside _vitrail).
  install(FILES ${PROJECT_SOURCE_DIR}/ocio_configs/vitrail.ocio DESTINATION vitrail/ocio_configs)
else()
  # Developer build: lay out an importable package in the build tree (build/python/vitrail),
  # the pure-Python files linked from the source tree so edits need no rebuild.
  set(VITRAIL_PY_OUT ${PROJECT_BINARY_DIR}/python/vitrail)
  set_target_properties(_vitrail PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${VITRAIL_PY_OUT})
  file(GLOB_RECURSE VITRAIL_PY_FILES CONFIGURE_DEPENDS RELATIVE ${PROJECT_SOURCE_DIR}/python/vitrail
       ${PROJECT_SOURCE_DIR}/python/vitrail/*.py ${PROJECT_SOURCE_DIR}/python/vitrail/*.pyi ${PROJECT_SOURCE_DIR}/python/vitrail/py.typed)
  foreach(f ${VITRAIL_PY_FILES})
    get_filename_component(d ${VITRAIL_PY_OUT}/${f} DIRECTORY)
    file(MAKE_DIRECTORY ${d})
    file(CREATE_LINK ${PROJECT_SOURCE_DIR}/python/vitrail/${f} ${VITRAIL_PY_OUT}/${f} SYMBOLIC)
  endforeach()
endif()
