// Frame encoding for the wire: JPEG through libjpeg-turbo and PNG through
// libpng, from the render thread's premultiplied RGBA8 (row 0 at the top)
// to the RGB image PROTOCOL.md specifies (the rendering over black, which is
// what premultiplied colour already is: alpha is dropped).
#pragma once

#include <cstdint>
#include <span>
#include <vector>

namespace volstream::server {

/// One encoder per thread (it keeps a libjpeg-turbo handle); not thread-safe.
class FrameEncoder {
 public:
  FrameEncoder();
  ~FrameEncoder();
  FrameEncoder(const FrameEncoder&) = delete;
  FrameEncoder& operator=(const FrameEncoder&) = delete;

  /// Baseline JPEG, 4:2:0, `quality` 1..100. Throws std::runtime_error with
  /// libjpeg-turbo's message.
  std::vector<std::uint8_t> jpeg(std::span<const std::uint8_t> rgba, int width, int height,
                                 int quality);
  /// 8-bit RGB PNG, zlib level 1 with the "sub" filter (the fast end: frames
  /// are sent once; render::encodePng). Throws render::Error (a std::runtime_error).
  std::vector<std::uint8_t> png(std::span<const std::uint8_t> rgba, int width, int height);

 private:
  void* jpeg_ = nullptr;  // tjhandle
};

}  // namespace volstream::server
