# Benchmarks: print tables, never run by ctest.
add_executable(import_bench import_bench.cpp)
target_link_libraries(import_bench PRIVATE volstream::brickstore volstream::options fmt::fmt
                      OpenImageIO::OpenImageIO ZLIB::ZLIB)
target_include_directories(import_bench PRIVATE ${PROJECT_SOURCE_DIR}/tests/support)

add_executable(build_bench build_bench.cpp)
target_link_libraries(build_bench PRIVATE volstream::brickstore volstream::options fmt::fmt)
