# volstream::server — sessions, frame encoding, HTTP/WebSocket, config; and the
# `volstream` command-line tool, the one binary users run.
add_library(volstream_server INTERFACE)
add_library(volstream::server ALIAS volstream_server)
target_include_directories(volstream_server INTERFACE
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(volstream_server INTERFACE volstream::render volstream::brickstore
                      volstream::protocol Boost::headers)

add_executable(volstream
  app/main.cpp
  app/cli_support.cpp
  app/command_import_info.cpp
  app/command_build.cpp
  app/command_phantom.cpp
  app/command_store.cpp
  app/command_render.cpp
)
target_link_libraries(volstream PRIVATE volstream::server volstream::render volstream::brickstore
                      volstream::options CLI11::CLI11 fmt::fmt nlohmann_json::nlohmann_json
                      OpenImageIO::OpenImageIO spdlog::spdlog)
target_compile_definitions(volstream PRIVATE VS_VERSION="${PROJECT_VERSION}")
