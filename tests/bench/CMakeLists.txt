# Benchmarks: print tables, never run by ctest.
add_executable(import_bench import_bench.cpp)
target_link_libraries(import_bench PRIVATE volstream::brickstore volstream::options fmt::fmt
                      OpenImageIO::OpenImageIO ZLIB::ZLIB)

add_executable(build_bench build_bench.cpp)
target_link_libraries(build_bench PRIVATE volstream::brickstore volstream::options fmt::fmt)

add_executable(codec_rd codec_rd.cpp)
target_link_libraries(codec_rd PRIVATE volstream::brickstore volstream::codec volstream::options
                      fmt::fmt OpenImageIO::OpenImageIO)

if(TARGET volstream::render)
  add_executable(render_bench render_bench.cpp)
  target_link_libraries(render_bench PRIVATE volstream::render volstream::brickstore volstream::options
                        fmt::fmt spdlog::spdlog nlohmann_json::nlohmann_json OpenImageIO::OpenImageIO)
endif()

foreach(bench import_bench build_bench codec_rd render_bench)
  if(TARGET ${bench})
    target_include_directories(${bench} PRIVATE ${PROJECT_SOURCE_DIR}/tests/support)
  endif()
endforeach()
