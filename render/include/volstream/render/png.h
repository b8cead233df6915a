// PNG encoding through libpng, for frames sent to clients and image files
// written by the CLI and the benchmarks (PNG needs no OpenImageIO; see
// brickstore/format_module.h for the other formats).
#pragma once

#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include <volstream/render/image.h>

namespace volstream::render {

struct PngOptions {
  int compressionLevel = 6;  ///< zlib level, 0..9
  bool fastFilter = false;   ///< the SUB filter only, instead of libpng's adaptive choice
  bool keepAlpha = true;     ///< 4-channel input: write RGBA; false: RGB, the 4th byte ignored
};

/// 8-bit pixels of `channels` (3: RGB, 4: RGBA with straight alpha) per pixel,
/// row 0 at the top, as PNG bytes. Throws Error(kImageWrite) when the buffer
/// does not match the size or libpng fails.
std::vector<std::uint8_t> encodePng(std::span<const std::uint8_t> pixels, int width, int height,
                                    int channels, const PngOptions& options = {});

/// encodePng() into the file `path`. Throws Error(kImageWrite) naming the path.
void writePngFile(const std::string& path, std::span<const std::uint8_t> pixels, int width,
                  int height, int channels, const PngOptions& options = {});

/// A premultiplied image as straight-alpha RGBA8 (colour divided by alpha,
/// rounded to nearest): what a PNG of it holds.
std::vector<std::uint8_t> toStraightRgba8(const Image& image);

}  // namespace volstream::render
