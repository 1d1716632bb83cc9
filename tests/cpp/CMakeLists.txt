find_package(GTest REQUIRED)
file(GLOB VITRAIL_CPP_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
add_executable(vitrail_tests ${VITRAIL_CPP_TESTS})
target_link_libraries(vitrail_tests PRIVATE vitrail GTest::gtest GTest::gtest_main)
include(GoogleTest)
gtest_discover_tests(vitrail_tests DISCOVERY_TIMEOUT 60)

# parallelFor as builds without OpenMP run it (the portable wheel and the Blender extension): its
# worker pool, from parallel.cpp alone, compiled here without OpenMP whatever the library uses.
find_package(Threads REQUIRED)
add_executable(vitrail_parallel_tests test_parallel.cpp ${PROJECT_SOURCE_DIR}/libvitrail/src/model/parallel.cpp)
target_include_directories(vitrail_parallel_tests PRIVATE ${PROJECT_SOURCE_DIR}/libvitrail/include)
target_compile_features(vitrail_parallel_tests PRIVATE cxx_std_17)
target_link_libraries(vitrail_parallel_tests PRIVATE GTest::gtest GTest::gtest_main Threads::Threads)
gtest_discover_tests(vitrail_parallel_tests TEST_PREFIX "NoOpenMP." DISCOVERY_TIMEOUT 60)
