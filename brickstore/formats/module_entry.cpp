// The formats module's entry point (libvolstream_formats.so; format_module.h):
// the OpenVDB and image-stack importers, and image files through OpenImageIO.
#include <OpenImageIO/imageio.h>
#include <fmt/format.h>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/format_module.h>

namespace volstream::brickstore {
namespace {

void writeImageFile(const std::string& path, int width, int height, const float* rgba) {
  auto out = OIIO::ImageOutput::create(path);
  if (!out)
    throw Error(Errc::kIo,
                fmt::format("{}: no image writer for this extension ({})", path, OIIO::geterror()));
  const bool isFloat = path.ends_with(".exr");
  OIIO::ImageSpec spec(width, height, 4, isFloat ? OIIO::TypeDesc::HALF : OIIO::TypeDesc::UINT8);
  // The pixels are premultiplied (associated alpha), which is what OIIO
  // expects; writers of straight-alpha formats un-premultiply.
  if (!out->open(path, spec) || !out->write_image(OIIO::TypeDesc::FLOAT, rgba) || !out->close())
    throw Error(Errc::kIo, fmt::format("{}: {}", path, out->geterror()));
}

const FormatModule kModule{kFormatModuleAbi, &makeVdbImporter, &makeImageStackImporter,
                           &writeImageFile};

}  // namespace
}  // namespace volstream::brickstore

extern "C" __attribute__((visibility("default"))) const volstream::brickstore::FormatModule*
volstream_format_module() {
  return &volstream::brickstore::kModule;
}
