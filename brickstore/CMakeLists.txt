# volstream::brickstore — volume import (phantoms, raw, NIfTI), octree layout,
# store format, CPU cache. It links neither OpenImageIO nor OpenVDB.
add_library(volstream_brickstore
  src/atomic_file.cpp
  src/brick_cache.cpp
  src/builder.cpp
  src/errc.cpp
  src/file_io.cpp
  src/format_module.cpp
  src/http_source.cpp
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
  PRIVATE volstream::options fmt::fmt ZLIB::ZLIB PkgConfig::XXHASH Threads::Threads
          CURL::libcurl nlohmann_json::nlohmann_json ${CMAKE_DL_LIBS})
# Where the build puts the formats module, tried before the directory of this
# library (format_module.h).
set_source_files_properties(src/format_module.cpp PROPERTIES COMPILE_DEFINITIONS
  "VS_FORMATS_MODULE_PATH=\"$<TARGET_FILE:volstream_formats>\"")

# volstream::formats (formats/) — the formats module: the OpenVDB and
# TIFF/PNG-stack importers and image output through OpenImageIO. The importer
# registry and the CLI load it with dlopen on first use (format_module.h);
# tests and benchmarks that call its importers directly link it.
add_library(volstream_formats SHARED
  formats/image_stack_importer.cpp
  formats/module_entry.cpp
  formats/vdb_importer.cpp
)
add_library(volstream::formats ALIAS volstream_formats)
target_include_directories(volstream_formats PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(volstream_formats
  PUBLIC volstream::brickstore
  PRIVATE volstream::options fmt::fmt OpenVDB::openvdb OpenImageIO::OpenImageIO)
