# volstream::brickstore — volume import, octree layout, store format, CPU cache.
add_library(volstream_brickstore
  src/atomic_file.cpp
  src/brick_cache.cpp
  src/builder.cpp
  src/errc.cpp
  src/file_io.cpp
  src/http_source.cpp
  src/image_stack_importer.cpp
  src/importer_registry.cpp
  src/nifti_header.cpp
  src/nifti_importer.cpp
  src/octree_layout.cpp
  src/phantom.cpp
  src/raw_importer.cpp
  src/store.cpp
  src/store_access.cpp
  src/store_format.cpp
  src/store_writer.cpp
  src/sidecar_header.cpp
  src/vdb_importer.cpp
  src/volume.cpp
  src/volume_source.cpp
  src/volume_stats.cpp
  src/voxel_file.cpp
)
add_library(volstream::brickstore ALIAS volstream_brickstore)
target_include_directories(volstream_brickstore PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(volstream_brickstore
  PUBLIC volstream::codec
  PRIVATE volstream::options fmt::fmt ZLIB::ZLIB OpenVDB::openvdb OpenImageIO::OpenImageIO
          PkgConfig::XXHASH Threads::Threads CURL::libcurl nlohmann_json::nlohmann_json)
