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
                        fmt::fmt spdlog::spdlog nlohmann_json::nlohmann_json)

  # Adaptive sampling against the fixed step, frames paired (issue 10 item 2).
  add_executable(adaptive_bench adaptive_bench.cpp)
  target_link_libraries(adaptive_bench PRIVATE volstream::render volstream::brickstore
                        volstream::codec fmt::fmt)

  # Deferred filtering of VQ bricks on the GPU, wavelet decoding on the loader
  # threads (issue 10 item 4). Uses render's private decoder classes directly.
  add_executable(vq_gpu_bench vq_gpu_bench.cpp)
  target_link_libraries(vq_gpu_bench PRIVATE volstream::render volstream::brickstore
                        volstream::codec OpenGL::OpenGL fmt::fmt)
  target_include_directories(vq_gpu_bench PRIVATE ${PROJECT_SOURCE_DIR}/render/src)
  target_compile_definitions(vq_gpu_bench PRIVATE GL_GLEXT_PROTOTYPES=1)

  # The streaming server end to end: an in-process Server on a loopback port,
  # N WebSocket clients speaking the protocol (latencies, fps, fairness, bytes),
  # and the frame encoders (libjpeg-turbo / libpng against OpenImageIO's).
  if(TARGET volstream::server)
    add_executable(stream_bench stream_bench.cpp)
    target_link_libraries(stream_bench PRIVATE volstream::server volstream::render
                          volstream::brickstore volstream::protocol volstream::options Boost::headers
                          Threads::Threads fmt::fmt spdlog::spdlog nlohmann_json::nlohmann_json
                          OpenImageIO::OpenImageIO PkgConfig::TURBOJPEG PNG::PNG)
    target_compile_definitions(stream_bench PRIVATE VS_WEB_ROOT="${PROJECT_SOURCE_DIR}/client/web")

    # A store over HTTP from nginx through a delaying TCP forwarder (issue 13):
    # open, first and complete frame, bricks/s, bytes at 0/20/80 ms RTT.
    add_executable(http_bench http_bench.cpp)
    target_link_libraries(http_bench PRIVATE volstream::render volstream::brickstore
                          volstream::codec volstream::options Threads::Threads fmt::fmt)

    # The server under sustained load (tests/support/soak.h, as the suite's soak test).
    add_executable(soak_bench soak_bench.cpp)
    target_link_libraries(soak_bench PRIVATE volstream::server volstream::brickstore
                          volstream::protocol volstream::options Boost::headers Threads::Threads
                          fmt::fmt)
    target_compile_definitions(soak_bench PRIVATE VS_WEB_ROOT="${PROJECT_SOURCE_DIR}/client/web")
  endif()
endif()

foreach(bench import_bench build_bench codec_rd render_bench stream_bench soak_bench http_bench)
  if(TARGET ${bench})
    target_include_directories(${bench} PRIVATE ${PROJECT_SOURCE_DIR}/tests/support)
  endif()
endforeach()
