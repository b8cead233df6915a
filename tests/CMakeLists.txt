# Tests: one GoogleTest binary per module, linking only that module and what it may
# use, so a layering violation fails to link. Benchmarks under bench/, fuzz targets
# under fuzz/.
include(GoogleTest)

if(VS_BUILD_TESTS AND NOT VS_FUZZ)
  add_executable(brickstore_tests
    brickstore/phantom_test.cpp
    brickstore/volume_source_test.cpp
  )
  target_link_libraries(brickstore_tests PRIVATE volstream::brickstore volstream::options
                        GTest::gtest_main fmt::fmt)
  target_include_directories(brickstore_tests PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/support)
  gtest_discover_tests(brickstore_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS brickstore)
endif()
