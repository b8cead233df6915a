cmake_minimum_required(VERSION 3.25)
project(volstream VERSION 0.1.0 LANGUAGES C CXX)

option(VS_BUILD_TESTS "Build the GoogleTest suites" ON)
option(VS_BUILD_BENCH "Build the benchmarks under tests/bench" ON)
option(VS_FUZZ "Build libFuzzer targets (needs clang)" OFF)
option(VS_WERROR "Treat warnings as errors" OFF)
option(VS_SANITIZE "Build with ASan+UBSan" OFF)
option(VS_TSAN "Build with ThreadSanitizer (not with VS_SANITIZE or VS_FUZZ)" OFF)
option(VS_BUILD_SERVER "Build render/server modules (need EGL, Boost)" ON)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

# Shared libraries: the formats module (brickstore/format_module.h), loaded with
# dlopen, must share one copy of brickstore and codec with the program.
set(BUILD_SHARED_LIBS ON)

list(APPEND CMAKE_MODULE_PATH "${CMAKE_CURRENT_SOURCE_DIR}/cmake")
include(VolstreamWarnings)
include(VolstreamDependencies)

add_subdirectory(codec)
add_subdirectory(brickstore)
add_subdirectory(server/protocol)
if(VS_BUILD_SERVER)
  add_subdirectory(render)
  add_subdirectory(server)
  add_subdirectory(client)
endif()

if(VS_BUILD_TESTS OR VS_FUZZ OR VS_BUILD_BENCH)
  enable_testing()
  add_subdirectory(tests)
endif()
