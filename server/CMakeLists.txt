# volstream::server — the streaming render server (HTTP + WebSocket on one
# port, sessions, the render thread, frame encoding); and the `volstream`
# command-line tool, the one binary users run.
add_library(volstream_server
  src/dataset_catalog.cpp
  src/frame_encoder.cpp
  src/http_session.cpp
  src/render_service.cpp
  src/server.cpp
  src/websocket_session.cpp
)
add_library(volstream::server ALIAS volstream_server)
target_include_directories(volstream_server
  PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_compile_definitions(volstream_server PRIVATE VS_VERSION="${PROJECT_VERSION}")
target_link_libraries(volstream_server
  PUBLIC volstream::render volstream::brickstore volstream::protocol
  PRIVATE volstream::options Boost::headers Threads::Threads fmt::fmt spdlog::spdlog
          PkgConfig::TURBOJPEG)

add_executable(volstream
  app/main.cpp
  app/cli_support.cpp
  app/command_import_info.cpp
  app/command_build.cpp
  app/command_phantom.cpp
  app/command_store.cpp
  app/command_render.cpp
  app/command_serve.cpp
  app/command_bench.cpp
  app/bench_plot.cpp
)
# OpenImageIO and OpenVDB are not linked: the formats module is loaded when an
# input or output needs it (brickstore/format_module.h), so `render` and
# `serve` start without mapping them.
target_link_libraries(volstream PRIVATE volstream::server volstream::render volstream::brickstore
                      volstream::options CLI11::CLI11 fmt::fmt nlohmann_json::nlohmann_json
                      spdlog::spdlog)
add_dependencies(volstream volstream_formats)
target_compile_definitions(volstream PRIVATE VS_VERSION="${PROJECT_VERSION}"
                           VS_WEB_ROOT="${PROJECT_SOURCE_DIR}/client/web")
