# volstream::brickstore — volume import, octree layout, store format, CPU cache.
add_library(volstream_brickstore
  src/atomic_file.cpp
  src/errc.cpp
  src/file_io.cpp
  src/image_stack_importer.cpp
  src/importer_registry.cpp
  src/nifti_importer.cpp
  src/phantom.cpp
  src/raw_importer.cpp
  src/vdb_importer.cpp
  src/volume.cpp
  src/volume_source.cpp
  src/volume_stats.cpp
)
add_library(volstream::brickstore ALIAS volstream_brickstore)
target_include_directories(volstream_brickstore PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(volstream_brickstore
  PUBLIC volstream::codec
  PRIVATE volstream::options fmt::fmt ZLIB::ZLIB OpenVDB::openvdb OpenImageIO::OpenImageIO
          PkgConfig::XXHASH Threads::Threads)
