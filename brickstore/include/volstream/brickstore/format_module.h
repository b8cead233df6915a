// The formats module, libvolstream_formats.so: the parts of import and image
// output that need OpenImageIO or OpenVDB (TIFF/PNG slice stacks, OpenVDB
// grids, image files other than PNG). Those two libraries pull in some 270
// shared objects (GDAL, FFmpeg, Poppler, ...), 450 MB to map at every process
// start; so nothing that only renders or serves a store links them, and the
// module is loaded with dlopen the first time an input or output needs it.
//
// The module is found at $VOLSTREAM_FORMATS_MODULE if that is set, else where
// the build put it, else beside libvolstream_brickstore.so (a carried bundle).
#pragma once

#include <memory>
#include <string>

#include <volstream/brickstore/importer.h>

namespace volstream::brickstore {

/// What the module provides, by function pointer (the module's one exported
/// symbol, kFormatModuleSymbol, returns it).
struct FormatModule {
  int abiVersion = 0;  ///< kFormatModuleAbi of the build that made the module
  std::unique_ptr<Importer> (*makeVdbImporter)() = nullptr;
  std::unique_ptr<Importer> (*makeImageStackImporter)() = nullptr;
  /// Writes a premultiplied RGBA float image (row 0 at the top) to `path`, in
  /// the format its extension names (EXR as half floats, others as 8 bits;
  /// formats without associated alpha get it un-premultiplied). Throws
  /// Error(kIo) with a one-line message.
  void (*writeImage)(const std::string& path, int width, int height, const float* rgba) = nullptr;
};

inline constexpr int kFormatModuleAbi = 1;
inline constexpr const char* kFormatModuleSymbol = "volstream_format_module";

/// Loads the module once (thread-safe) and returns it. Throws
/// Error(kUnsupportedType) naming the path and the loader's reason when it
/// cannot be loaded or is of another build.
const FormatModule& formatModule();

/// The path formatModule() loads (see the file comment).
std::string formatModulePath();

/// Why the last load failed ("" when it did not fail or was not tried).
std::string formatModuleLoadError();

/// The registry's stand-ins for the module's importers: each loads the module
/// on its first accepts() and delegates to the real importer. When the module
/// cannot be loaded, accepts() says false (so raw and NIfTI inputs still
/// import) and the registry's "cannot tell the format" error gives the reason.
std::unique_ptr<Importer> makeDeferredVdbImporter();
std::unique_ptr<Importer> makeDeferredImageStackImporter();

}  // namespace volstream::brickstore
