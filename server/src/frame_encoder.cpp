#include "frame_encoder.h"

#include <stdexcept>
#include <string>

#include <turbojpeg.h>

#include <volstream/render/png.h>

namespace volstream::server {

FrameEncoder::FrameEncoder() : jpeg_(tjInitCompress()) {
  if (!jpeg_) throw std::runtime_error(std::string("libjpeg-turbo: ") + tjGetErrorStr());
}

FrameEncoder::~FrameEncoder() {
  if (jpeg_) tjDestroy(static_cast<tjhandle>(jpeg_));
}

std::vector<std::uint8_t> FrameEncoder::jpeg(std::span<const std::uint8_t> rgba, int width,
                                             int height, int quality) {
  if (rgba.size() != std::size_t(width) * std::size_t(height) * 4)
    throw std::invalid_argument("jpeg: image buffer does not match its size");
  auto handle = static_cast<tjhandle>(jpeg_);
  unsigned char* out = nullptr;
  unsigned long size = 0;
  // TJPF_RGBX reads the alpha byte as padding: no conversion pass.
  if (tjCompress2(handle, rgba.data(), width, 0, height, TJPF_RGBX, &out, &size, TJSAMP_420,
                  quality, TJFLAG_FASTDCT) != 0) {
    const std::string message = tjGetErrorStr2(handle);
    tjFree(out);
    throw std::runtime_error("libjpeg-turbo: " + message);
  }
  std::vector<std::uint8_t> bytes(out, out + size);
  tjFree(out);
  return bytes;
}

std::vector<std::uint8_t> FrameEncoder::png(std::span<const std::uint8_t> rgba, int width,
                                            int height) {
  // Level 1 and the SUB filter: a frame is sent once, so speed beats size.
  return render::encodePng(rgba, width, height, 4,
                           {.compressionLevel = 1, .fastFilter = true, .keepAlpha = false});
}

}  // namespace volstream::server
