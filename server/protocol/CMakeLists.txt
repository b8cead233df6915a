# volstream::protocol — message types, encode/decode, limits. Depends on nothing.
add_library(volstream_protocol INTERFACE)
add_library(volstream::protocol ALIAS volstream_protocol)
target_include_directories(volstream_protocol INTERFACE
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_compile_features(volstream_protocol INTERFACE cxx_std_20)
