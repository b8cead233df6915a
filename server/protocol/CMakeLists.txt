# volstream::protocol — message types, their JSON encoding and decoding with full
# validation, the binary frame header, limits (server/PROTOCOL.md). Shared by the
# server and volstream-client; nlohmann-json is used privately (no third-party
# type in the public header).
add_library(volstream_protocol STATIC
  src/camera_fields.cpp
  src/client_messages.cpp
  src/errc.cpp
  src/frame_header.cpp
  src/json_support.cpp
  src/names.cpp
  src/server_messages.cpp
  src/utf8.cpp
)
add_library(volstream::protocol ALIAS volstream_protocol)
target_include_directories(volstream_protocol PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_include_directories(volstream_protocol PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_compile_features(volstream_protocol PUBLIC cxx_std_20)
target_link_libraries(volstream_protocol PRIVATE volstream::options nlohmann_json::nlohmann_json)
set_target_properties(volstream_protocol PROPERTIES POSITION_INDEPENDENT_CODE ON)
