# volstream::codec — brick codecs (encode/decode one brick), error metrics. Uses zstd only.
add_library(volstream_codec
  src/builtin_codecs.cpp
  src/errc.cpp
  src/metrics.cpp
  src/raw_codec.cpp
  src/registry.cpp
  src/zstd_codec.cpp
)
add_library(volstream::codec ALIAS volstream_codec)
target_include_directories(volstream_codec PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_compile_features(volstream_codec PUBLIC cxx_std_20)
target_link_libraries(volstream_codec PRIVATE volstream::options zstd::libzstd_shared)
